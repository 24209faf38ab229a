"""The free energy of a variational run sweep by sweep (to check that F does not increase)."""

from __future__ import annotations

from typing import Any

import numpy as np

from fgraph.core.free_energy_vmp import vmp_free_energy
from fgraph.core.program import compile
from fgraph.schedule import Schedule

__all__ = ["free_energy_trace"]


def free_energy_trace(program: Any, sweeps: int, updates: Any = None) -> np.ndarray:
    """F after 1, 2, …, ``sweeps`` sweeps of ``program``'s iterated schedule (each run
    eagerly from the uniform start, with no early stop): ``(sweeps, *batch)``."""
    steps = program.schedule.steps
    out = []
    for k in range(1, sweeps + 1):
        sched = Schedule(steps, max_iter=k, tol=0.0)
        out.append(vmp_free_energy(compile(program.graph, sched).run_eager(updates)))
    return np.stack(out)
