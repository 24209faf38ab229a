"""glibc malloc's return of freed memory to the system, made tunable for batched runs.

A batched plan or closed-loop step allocates and frees arrays of a few hundred kB to a few MB
(the CKM's queries, the fused program's parameter block, the plan's outputs). glibc serves
those from fresh ``mmap`` pages or trims them off its heap when they are freed, so the next
call touches new pages again: a page fault per 4 kB (``docs/isac/model.md`` has what they
cost in ``benchmarks/bench_plan.py``). :func:`keep_freed_memory` sets two of glibc's ``mallopt``
parameters so that the freed memory stays in the process and is reused:

- ``M_TRIM_THRESHOLD``: free memory at the top of the heap kept before it is returned;
- ``M_MMAP_THRESHOLD``: the size from which an allocation gets its own ``mmap`` (setting it
  fixes it; glibc otherwise moves it with the sizes freed, up to 32 MiB).

The cost is memory: up to ``trim_threshold`` bytes of freed heap stay mapped. The setting is
process-wide, so fgraph never applies it on import; applications opt in (the ``isac`` console
script and the benchmarks do, with ``--default-allocator`` to opt out). The numbers computed
do not change. On a C library other than glibc it does nothing and returns ``False``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import resource

__all__ = ["keep_freed_memory", "minor_faults"]

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's malloc.h

#: the defaults of :func:`keep_freed_memory`: keep up to 512 MiB of freed heap; give
#: allocations of 32 MiB or more (glibc's own largest dynamic threshold) their own mapping
TRIM_THRESHOLD, MMAP_THRESHOLD = 512 << 20, 32 << 20


def _glibc() -> ctypes.CDLL | None:
    """The process's C library if it is glibc (it has ``mallopt`` and
    ``gnu_get_libc_version``), else ``None``."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None
    if not (hasattr(libc, "mallopt") and hasattr(libc, "gnu_get_libc_version")):
        return None
    return libc


def keep_freed_memory(trim_threshold: int = TRIM_THRESHOLD,
                      mmap_threshold: int = MMAP_THRESHOLD) -> bool:
    """Keep freed memory in the process for reuse (glibc's ``M_TRIM_THRESHOLD`` and
    ``M_MMAP_THRESHOLD``, in bytes; see the module). Returns ``True`` where glibc accepted
    both, ``False`` where the C library is not glibc. Raises ``ValueError`` naming an argument
    that is not a positive integer that fits a C ``int``, or that glibc refuses
    (``mmap_threshold`` above its limit: half its largest heap, 32 MiB or more on 64-bit
    systems)."""
    for name, value in (("trim_threshold", trim_threshold), ("mmap_threshold", mmap_threshold)):
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise ValueError(f"keep_freed_memory: {name} must be a positive number of bytes, "
                             f"got {value!r}")
        if value > 2**31 - 1:
            raise ValueError(f"keep_freed_memory: {name} = {value} does not fit mallopt's "
                             "int")
    libc = _glibc()
    if libc is None:
        return False
    libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    libc.mallopt.restype = ctypes.c_int
    if libc.mallopt(_M_MMAP_THRESHOLD, mmap_threshold) != 1:
        raise ValueError(f"keep_freed_memory: glibc refused mmap_threshold = {mmap_threshold} "
                         "(above its limit, half its largest heap)")
    if libc.mallopt(_M_TRIM_THRESHOLD, trim_threshold) != 1:
        raise ValueError(f"keep_freed_memory: glibc refused trim_threshold = {trim_threshold}")
    return True


def minor_faults() -> int:
    """The process's minor page faults so far (``getrusage``): the difference around a call
    counts the fresh pages it touched."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
