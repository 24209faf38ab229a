"""Cost terms of Sec. II-C and their bookkeeping over closed-loop runs.

Per step, batched over leading dimensions:

- J^ctrl_t = ½ u_tᵀ R_goal u_t (control cost),
- J^est_t = ½ (y_t − y^des_t)ᵀ Q_goal (y_t − y^des_t) on the *measured* y_t (observation cost),
- J^sens_t = ½ α k_t² (sensing-resource cost).

Over a closed-loop run of N steps (u_0 … u_{N−1}, y_1 … y_N, k_1 … k_N, the pairing of
eq. ``objective``) the totals are the sums, J = J^est + J^ctrl + J^sens, and the "average AIF
cost" of Fig. 4 is J / N. The expected free energy of the executed actions is averaged per step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "COST_KEYS",
    "CostLedger",
    "control_cost",
    "estimation_cost",
    "mean_std",
    "sensing_cost",
]

COST_KEYS = ("J_est", "J_ctrl", "J_sens", "J", "efe")


def control_cost(u: np.ndarray, r_goal: np.ndarray) -> np.ndarray:
    """J^ctrl = ½ uᵀ R_goal u for ``u (..., 2)`` → ``(...)``."""
    u = np.asarray(u, dtype=np.float64)
    return 0.5 * np.einsum("...i,ij,...j->...", u, np.asarray(r_goal, dtype=np.float64), u)


def estimation_cost(y: np.ndarray, y_desired: np.ndarray, q_goal: np.ndarray) -> np.ndarray:
    """J^est = ½ (y − y^des)ᵀ Q_goal (y − y^des) for ``y, y_desired (..., 2)`` → ``(...)``."""
    diff = np.asarray(y, dtype=np.float64) - np.asarray(y_desired, dtype=np.float64)
    return 0.5 * np.einsum("...i,ij,...j->...", diff, np.asarray(q_goal, dtype=np.float64), diff)


def sensing_cost(k: np.ndarray, alpha: float) -> np.ndarray:
    """J^sens = ½ α k² for subcarrier counts ``k (...)`` → ``(...)``."""
    k = np.asarray(k, dtype=np.float64)
    return 0.5 * float(alpha) * k**2


def mean_std(values: np.ndarray) -> dict[str, float]:
    """``{"mean", "std"}`` over runs (population std, ``ddof=0``; 0 for a single run)."""
    values = np.asarray(values, dtype=np.float64)
    return {"mean": float(values.mean()), "std": float(values.std())}


@dataclass
class CostLedger:
    """Running totals of the cost terms for ``n_runs`` simultaneous runs."""

    n_runs: int
    J_est: np.ndarray = field(init=False)
    J_ctrl: np.ndarray = field(init=False)
    J_sens: np.ndarray = field(init=False)
    efe_sum: np.ndarray = field(init=False)
    n_steps: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self.J_est = np.zeros(self.n_runs)
        self.J_ctrl = np.zeros(self.n_runs)
        self.J_sens = np.zeros(self.n_runs)
        self.efe_sum = np.zeros(self.n_runs)

    def add_step(
        self,
        u: np.ndarray,
        y: np.ndarray,
        y_desired: np.ndarray,
        k: np.ndarray,
        efe: np.ndarray,
        q_goal: np.ndarray,
        r_goal: np.ndarray,
        alpha: float,
    ) -> None:
        """Book one step: control u_t, then observation y_{t+1} with k_{t+1} against y^des_{t+1}."""
        self.J_ctrl += control_cost(u, r_goal)
        self.J_est += estimation_cost(y, y_desired, q_goal)
        self.J_sens += sensing_cost(k, alpha)
        self.efe_sum += np.asarray(efe, dtype=np.float64)
        self.n_steps += 1

    @property
    def J(self) -> np.ndarray:
        """Total cost per run, J = J^est + J^ctrl + J^sens."""
        return self.J_est + self.J_ctrl + self.J_sens

    @property
    def efe(self) -> np.ndarray:
        """Average EFE per step, per run."""
        return self.efe_sum / max(self.n_steps, 1)

    def per_run(self) -> dict[str, np.ndarray]:
        """``{key: (n_runs,)}`` for every key of :data:`COST_KEYS`."""
        return {"J_est": self.J_est.copy(), "J_ctrl": self.J_ctrl.copy(),
                "J_sens": self.J_sens.copy(), "J": self.J, "efe": self.efe}
