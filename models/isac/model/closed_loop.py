"""Batched closed-loop simulator (Secs. II and IV, the loop of Fig. 1).

Many runs, each a ``RunSpec(seed, method, horizon)``, step together. At each t = 0 … N−1:

1. **plan** — one ``plan`` call per horizon group, on the beliefs q(s_t) of all its runs, with
   the desired window y^des_{t+1 … t+T} (Sec. IV-B);
2. **act** — each method's policy (``fgraph_models.isac.model.policies``) turns its rows of the
plan into
   (u_t, k_{t+1});
3. **move** — the true state s_{t+1} = A s_t + B u_t + w_t, w_t ~ N(0, Q) (eq.
   ``state_transition``);
4. **sense** — one sensor call for all runs: (y_{t+1}, Σ^loc_{t+1}) at the true positions with
   k_{t+1} (eq. ``loc_model``);
5. **infer** — the Kalman update q(s_{t+1}) (eqs. ``kf_update_cov``, ``kf_update_mean``);
6. **book** — J^ctrl_t, J^est_{t+1} (on the *measured* y_{t+1}), J^sens_{t+1} and the EFE of
   the executed actions (``fgraph_models.isac.model.costs``).

The loop starts from ``config.initial_state`` (true) and ``config.initial_belief()`` (q(s_0),
no measurement at t = 0). Randomness is per run: three ``numpy`` streams seeded by
``(seed, 0)`` (process noise), ``(seed, 1)`` (sensor, passed as
:class:`~fgraph_models.isac.sensors.RowStreams`) and ``(seed, 2)`` (policy draws). A run's numbers
therefore depend only on its own spec, the config, the sensor and the CKM: the same seed gives
the same numbers, methods with the same seed share their random streams, and a run gives the
same result in any batch (shards merge exactly).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.model.costs import CostLedger
from fgraph_models.isac.model.efe import efe_steps
from fgraph_models.isac.model.inference import infer
from fgraph_models.isac.model.policies import PlanRows, make_policy
from fgraph_models.isac.sensors import RowStreams, Sensor

__all__ = ["RunSpec", "SimulationResult", "run_streams", "simulate"]

STREAM_PROCESS, STREAM_SENSOR, STREAM_POLICY = 0, 1, 2


@dataclass(frozen=True, order=True)
class RunSpec:
    """One closed-loop run: its seed, method key and planning horizon."""

    seed: int
    method: str
    horizon: int


@dataclass
class SimulationResult:
    """Per-run totals (``costs[key] (n_runs,)``) and, if recorded, the trajectories."""

    runs: list[RunSpec]
    n_steps: int
    costs: dict[str, np.ndarray]
    states: np.ndarray | None = None  # true s_0 … s_N, (n_runs, N+1, 4)
    beliefs: np.ndarray | None = None  # belief means m̂_0 … m̂_N, (n_runs, N+1, 4)
    observations: np.ndarray | None = None  # y_1 … y_N, (n_runs, N, 2)
    k: np.ndarray | None = None  # k_1 … k_N, (n_runs, N)
    u: np.ndarray | None = None  # u_0 … u_{N-1}, (n_runs, N, 2)
    extras: dict[str, Any] = field(default_factory=dict)

    def records(self) -> list[dict[str, Any]]:
        """One JSON-ready dict per run: its spec and its cost totals."""
        out = []
        for i, run in enumerate(self.runs):
            rec: dict[str, Any] = {"seed": run.seed, "method": run.method,
                                   "horizon": run.horizon, "n_steps": self.n_steps}
            rec.update({key: float(vals[i]) for key, vals in self.costs.items()})
            out.append(rec)
        return out


def run_streams(seed: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """The (process, sensor, policy) generators of a run with ``seed``."""
    if int(seed) != seed or seed < 0:
        raise ValueError(f"run seed must be a non-negative integer, got {seed!r}")
    return tuple(np.random.default_rng([int(seed), s])  # type: ignore[return-value]
                 for s in (STREAM_PROCESS, STREAM_SENSOR, STREAM_POLICY))


def _check_runs(runs: Sequence[RunSpec]) -> list[RunSpec]:
    runs = [r if isinstance(r, RunSpec) else RunSpec(*r) for r in runs]
    if not runs:
        raise ValueError("simulate: runs is empty")
    for r in runs:
        make_policy(r.method)  # raises for an unknown method
        if int(r.horizon) != r.horizon or r.horizon < 1:
            raise ValueError(f"simulate: run {r}: horizon must be a positive integer")
    return runs


def _default_planner() -> Callable[..., Any]:
    from fgraph_models.isac.model.planning import plan

    return plan


def simulate(
    runs: Sequence[RunSpec],
    config: IsacConfig,
    sensor: Sensor,
    ckm: Callable[[np.ndarray, np.ndarray], np.ndarray],
    *,
    n_steps: int | None = None,
    planner: Callable[..., Any] | None = None,
    record: bool = False,
    progress: bool | str = False,
) -> SimulationResult:
    """Run all ``runs`` together for ``n_steps`` (default ``config.n_steps``) closed-loop steps.

    ``planner`` defaults to ``fgraph_models.isac.plan``; ``record`` keeps the trajectories;
    ``progress`` shows a tqdm bar (a string is its description).
    """
    runs = _check_runs(runs)
    N = config.n_steps if n_steps is None else int(n_steps)
    if N < 1:
        raise ValueError(f"simulate: n_steps must be >= 1, got {n_steps}")
    planner = planner or _default_planner()
    n = len(runs)
    A, B = config.A(), config.B()
    q_goal, r_goal = config.Q_goal(), config.R_goal()

    streams = [run_streams(r.seed) for r in runs]
    process = RowStreams([s[0] for s in streams])
    sensing = RowStreams([s[1] for s in streams])
    policy_rng = [s[2] for s in streams]

    horizons = sorted({r.horizon for r in runs})
    horizon_rows = {T: np.array([i for i, r in enumerate(runs) if r.horizon == T])
                    for T in horizons}
    horizon_cfg = {T: config.replace(horizon=T) for T in horizons}
    policies = {r.method: make_policy(r.method) for r in runs}
    # per horizon group: (method, rows in the group's plan, rows in the batch, policy streams)
    by_horizon: dict[int, list] = {T: [] for T in horizons}
    for T in horizons:
        methods_in_group = np.array([runs[i].method for i in horizon_rows[T]])
        for m in policies:
            local = np.flatnonzero(methods_in_group == m)
            if len(local):
                rows = horizon_rows[T][local]
                by_horizon[T].append((m, local, rows, RowStreams([policy_rng[i] for i in rows])))

    state = np.tile(np.array(config.initial_state), (n, 1))
    mean0, cov0 = config.initial_belief()
    mean, cov = np.tile(mean0, (n, 1)), np.tile(cov0, (n, 1, 1))
    ledger = CostLedger(n)
    desired_all = config.desired_positions(N)  # y^des_0 … y^des_N
    if record:
        rec_states, rec_beliefs = [state.copy()], [mean.copy()]
        rec_y, rec_k, rec_u = [], [], []

    bar = tqdm(range(N), desc=progress if isinstance(progress, str) else "closed loop",
               disable=not progress, leave=False)
    K = config.K()
    for t in bar:
        u = np.empty((n, 2))
        k = np.empty(n, dtype=np.int64)
        efe = np.empty(n)
        for T in horizons:
            rows = horizon_rows[T]
            window = config.desired_window(t, T)
            plan = planner(mean[rows], cov[rows], window, ckm, horizon_cfg[T])
            redo_local, redo_u, redo_log_q = [], [], []
            for m, local, global_rows, streams_m in by_horizon[T]:
                view = PlanRows(u=plan.u[local], k=plan.k[local], log_q_k=plan.log_q_k[local])
                decision = policies[m].decide(
                    view, mean[global_rows], np.broadcast_to(window[0], (len(local), 2)),
                    streams_m, config)
                u[global_rows], k[global_rows] = decision.u, decision.k
                if decision.follows_plan:
                    efe[global_rows] = plan.efe[local]
                else:
                    redo_local.append(local)
                    redo_u.append(decision.u)
                    redo_log_q.append(decision.log_q_k)
            if redo_local:  # one EFE evaluation for all baselines of this horizon group
                local = np.concatenate(redo_local)
                efe[rows[local]] = _efe_of_actions(
                    plan, local, np.concatenate(redo_u), np.concatenate(redo_log_q),
                    mean[rows[local]], cov[rows[local]], window, horizon_cfg[T])
        if not np.all(np.isin(k, K)):
            raise ValueError(f"simulate: a policy chose k outside K = {config.subcarriers}")
        noise = config.sigma_w * process.standard_normal((n, 4))
        state = state @ A.T + u @ B.T + noise
        y, obs_cov = sensor.measure(state[:, :2], k, sensing)
        mean, cov = infer(mean, cov, u, y, obs_cov, config)
        ledger.add_step(u, y, desired_all[t + 1], k, efe, q_goal, r_goal, config.alpha)
        if record:
            rec_states.append(state.copy())
            rec_beliefs.append(mean.copy())
            rec_y.append(y)
            rec_k.append(k.copy())
            rec_u.append(u.copy())

    result = SimulationResult(runs=runs, n_steps=N, costs=ledger.per_run())
    if record:
        result.states = np.stack(rec_states, axis=1)
        result.beliefs = np.stack(rec_beliefs, axis=1)
        result.observations = np.stack(rec_y, axis=1)
        result.k = np.stack(rec_k, axis=1)
        result.u = np.stack(rec_u, axis=1)
    return result


def _efe_of_actions(plan, local, u_first, log_q_k_first, mean, cov, window, config) -> np.ndarray:
    """EFE G_t of executed first-step factors (rows ``local`` of ``plan``); later steps planned."""
    u_mean = plan.u_horizon[local].copy()
    u_mean[:, 0] = u_first
    log_q_k = plan.log_q_k_horizon[local].copy()
    log_q_k[:, 0] = log_q_k_first
    desired = np.broadcast_to(window, (len(local), *window.shape))
    with np.errstate(invalid="ignore"):  # 0·(−inf) of a one-hot q(k), masked inside efe_steps
        steps = efe_steps(mean, cov, u_mean, plan.u_cov[local], log_q_k, desired,
                          plan.ckm_var[local], config)
    return steps.sum(axis=-1)
