"""fgraph.allocator: glibc's trimming made tunable. The effect is checked in fresh processes
(the setting is process-wide): a churn like a batched plan's (many arrays of 1 MiB alive at
once, then freed) touches fresh pages on every round with glibc's defaults, which trim the
freed heap, and none once freed memory is kept."""

from __future__ import annotations

import subprocess
import sys

import pytest

from fgraph import allocator

_CHURN = """
import sys
import numpy as np
from fgraph import allocator
applied = allocator.keep_freed_memory() if sys.argv[1] == "keep" else None
def churn():
    before = allocator.minor_faults()
    for _ in range(20):
        arrays = [np.ones(1 << 17) for _ in range(8)]  # 8 × 1 MiB
        del arrays
    return allocator.minor_faults() - before
churn()
print(applied, churn())
"""


def _churn(mode: str) -> tuple[str, int]:
    out = subprocess.run([sys.executable, "-c", _CHURN, mode], capture_output=True, text=True,
                         check=True).stdout.split()
    return out[0], int(out[1])


@pytest.mark.skipif(allocator._glibc() is None, reason="the C library is not glibc")
def test_kept_memory_is_reused_without_page_faults():
    applied, kept = _churn("keep")
    _, default = _churn("default")
    assert applied == "True"
    # 20 × 8 MiB of fresh pages with glibc's defaults (2048 pages per round); none kept
    assert default > 20 * 1000
    assert kept < 100


@pytest.mark.parametrize("kwargs, name", [
    ({"trim_threshold": 0}, "trim_threshold"),
    ({"mmap_threshold": -5}, "mmap_threshold"),
    ({"mmap_threshold": 1.5e6}, "mmap_threshold"),
    ({"trim_threshold": True}, "trim_threshold"),
    ({"trim_threshold": 2**31}, "trim_threshold"),
])
def test_bad_thresholds_are_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        allocator.keep_freed_memory(**kwargs)


def test_other_c_libraries_are_left_alone(monkeypatch):
    monkeypatch.setattr(allocator, "_glibc", lambda: None)
    assert allocator.keep_freed_memory() is False


def test_minor_faults_count_fresh_pages():
    import numpy as np

    before = allocator.minor_faults()
    a = np.ones(1 << 23)  # 64 MiB, above every mmap threshold: fresh pages
    # at least one fault per 2 MiB (numpy asks for transparent huge pages for large arrays)
    assert allocator.minor_faults() - before >= 32
    del a
