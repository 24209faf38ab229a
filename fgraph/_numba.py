"""numba, when installed, and the decorators of fgraph's compiled kernels (see
:mod:`fgraph.kernels`); without numba the decorators return the Python functions."""

from __future__ import annotations

import contextlib
import struct
import threading
from collections.abc import Iterator

try:
    from numba import njit, types
    from numba.extending import intrinsic
except ImportError:  # pragma: no cover - numba is a dependency; the numpy paths remain
    njit = None

__all__ = ["AVAILABLE", "bits_float", "float_bits", "inline", "jit", "slp_vectorization"]

#: whether numba is importable
AVAILABLE = njit is not None


def jit(fn):
    """``numba.njit`` with the on-disk cache (compiled once per machine, ~1 s per kernel) and
    numpy's error model (a division by zero gives inf/NaN, as in numpy, instead of a check
    per division)."""
    return njit(cache=True, nogil=True, error_model="numpy")(fn) if AVAILABLE else fn


def inline(fn):
    """A kernel body, inlined into entry points that fix its dimension d: with d a
    compile-time constant the small loops unroll (about twice as fast as a generic d)."""
    return njit(inline="always", error_model="numpy")(fn) if AVAILABLE else fn


if AVAILABLE:
    @intrinsic
    def _float_bits(typingctx, x):  # pragma: no cover - compiled
        def codegen(context, builder, signature, args):
            return builder.bitcast(args[0], context.get_value_type(types.int64))
        return types.int64(types.float64), codegen

    @intrinsic
    def _bits_float(typingctx, i):  # pragma: no cover - compiled
        def codegen(context, builder, signature, args):
            return builder.bitcast(args[0], context.get_value_type(types.float64))
        return types.float64(types.int64), codegen

    @njit(inline="always")
    def float_bits(x):  # pragma: no cover - compiled
        """The IEEE 754 bits of the float64 ``x`` as an int64 (a bit cast: one register move,
        which LLVM vectorizes with its neighbours)."""
        return _float_bits(x)

    @njit(inline="always")
    def bits_float(i):  # pragma: no cover - compiled
        """The float64 whose IEEE 754 bits are the int64 ``i`` (the inverse of
        :func:`float_bits`)."""
        return _bits_float(i)
else:  # pragma: no cover - without numba
    def float_bits(x: float) -> int:
        """The IEEE 754 bits of the float ``x`` as a signed 64-bit integer."""
        return struct.unpack("<q", struct.pack("<d", x))[0]

    def bits_float(i: int) -> float:
        """The float whose IEEE 754 bits are the signed 64-bit integer ``i``."""
        return struct.unpack("<d", struct.pack("<q", i))[0]


_SLP_LOCK = threading.Lock()
_SLP_USERS = [0, 0]  # [contexts open, numba's setting before the first of them]


@contextlib.contextmanager
def slp_vectorization() -> Iterator[None]:
    """Compile with LLVM's SLP vectorizer on (numba's default is off since numba#8852, after
    miscompilations with older LLVMs): for code written out once per SIMD lane
    (:mod:`fgraph.fusion_vm_lanes`), whose compiled results the tests check bit for bit
    against the scalar interpreter. numba reads the setting when it compiles a function, so
    calls inside this context compile (or load from the on-disk cache) with it. The setting is
    process-wide: it stays on while any thread is inside the context and is restored when the
    last one leaves."""
    if not AVAILABLE:
        yield
        return
    from numba.core import config

    with _SLP_LOCK:
        if _SLP_USERS[0] == 0:
            _SLP_USERS[1] = getattr(config, "SLP_VECTORIZE", 0)
            config.SLP_VECTORIZE = 1
        _SLP_USERS[0] += 1
    try:
        yield
    finally:
        with _SLP_LOCK:
            _SLP_USERS[0] -= 1
            if _SLP_USERS[0] == 0:
                config.SLP_VECTORIZE = _SLP_USERS[1]
