"""How :mod:`fgraph.core` hands its programs to XLA: :func:`jit` is ``jax.jit`` with the
compiler options that suit fgraph's programs.

A compiled program of :mod:`fgraph.core` is thousands of small elementwise operations on
arrays whose last axis is the batch (the unrolled small-matrix algebra of
:mod:`fgraph.core.linalg`). XLA's CPU backend turns each fused group of them into its own
kernel, and its newer fusion emitters give every kernel its own code, constant and data
pages: about 1,700–1,900 memory mappings for one ISAC planning program (T = 10), so that a
process holding some 35 such programs reaches Linux's default limit of 65,530 mappings
(``vm.max_map_count``) and XLA aborts inside the next compile. With the older emitters
(``xla_cpu_use_fusion_emitters=False``) the same program takes about 260–290 mappings and
compiles and runs as fast or faster (one agent: 10.5 s against 10.9 s to compile, 1.01 ms
against 1.06 ms a call; 1000 agents: 12.5 s against 21.3 s, 39 ms against 57 ms; printed by
``benchmarks/bench_plan.py --compile-options``). The options name XLA debug fields that
every backend accepts and only the CPU backend reads.

Wrap your own functions of :meth:`fgraph.core.Program.function` with :func:`jit` to get the
same options.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import jax

__all__ = ["COMPILER_OPTIONS", "jit"]

#: the XLA compiler options :func:`jit` passes (``jax.jit(..., compiler_options=...)``)
COMPILER_OPTIONS: Mapping[str, Any] = {"xla_cpu_use_fusion_emitters": False}


def jit(fun: Callable[..., Any], *, compiler_options: Mapping[str, Any] | None = None,
        **kwargs: Any) -> Any:
    """``jax.jit(fun, **kwargs)`` with :data:`COMPILER_OPTIONS` (updated by
    ``compiler_options``)."""
    options = {**COMPILER_OPTIONS, **(compiler_options or {})}
    return jax.jit(fun, compiler_options=options, **kwargs)
