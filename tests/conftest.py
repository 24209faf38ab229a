"""Test-session settings.

JAX's persistent compilation cache is process-wide: once an in-process call of the ``isac``
script's ``main()`` turned it on, every later compile of the session would read and write the
user's cache folder. The tests of the cache itself run in child processes with their own
``FGRAPH_JAX_CACHE``.

Every compiled XLA program keeps its kernels mapped in memory for as long as it is cached,
and Linux limits a process's memory mappings (``vm.max_map_count``, 65,530 by default). The
suite compiles hundreds of programs in one process, so after each test module that leaves
more than half of the limit in use, JAX's caches are cleared (the programs a later module
needs are compiled again). See :mod:`fgraph.core.xla`.
"""

import os

import pytest

os.environ["FGRAPH_JAX_CACHE"] = "off"


def _map_count() -> int:
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:  # not Linux
        return 0


def _map_limit() -> int:
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            return int(f.read())
    except (OSError, ValueError):
        return 65530


@pytest.fixture(autouse=True, scope="module")
def _bounded_compiled_programs():
    yield
    if _map_count() > _map_limit() // 2:
        import jax

        jax.clear_caches()
