"""A 1-D point mass reaching a goal: the smallest active-inference model, declared in a few lines.

State s = [position, velocity], control u = acceleration, Δt = ``dt``::

    s_{τ+1} = A s_τ + B u_τ + w,   w ~ N(0, Q)           (transition, LinearGaussian)
    y_τ     = C s_τ + v,           v ~ N(0, R_obs)        (observation, LinearGaussian)
    p_u(u_τ) = N(u_τ; 0, R_goal⁻¹)                        (control prior, GaussianPrior)
    p_y(y_τ) = N(y_τ; goal, Q_goal⁻¹)                     (goal prior, GaussianPrior)

as in the paper's eqs. ``eq:prior_u`` and ``eq:prior_y``. Planning is a backward pass (goal
information flows back along the horizon) followed by a forward pass that decides u_τ* =
argmax q(u_τ) and then propagates the state with u_τ clamped: the paper's Sec. III-C
schedule, here :func:`planning_schedule`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from fgraph import (
    Decide,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    Message,
    Schedule,
    backward_schedule,
)
from fgraph.core import Program, compile
from fgraph.validation import check_covariance, check_finite, check_shape

__all__ = ["Plan", "PointMassConfig", "build_graph", "plan", "planning_schedule", "simulate"]


@dataclass(frozen=True)
class PointMassConfig:
    """Dynamics, noise and preferences of the point mass."""

    dt: float = 0.1
    process_std: float = 0.01
    obs_std: float = 0.05
    goal_weight: float = 1.0  # Q_goal (1-D)
    control_weight: float = 0.1  # R_goal (1-D)

    def __post_init__(self) -> None:
        for name in ("dt", "process_std", "obs_std", "goal_weight", "control_weight"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"PointMassConfig: {name} must be finite and > 0, got {value}")

    @property
    def A(self) -> np.ndarray:
        return np.array([[1.0, self.dt], [0.0, 1.0]])

    @property
    def B(self) -> np.ndarray:
        return np.array([[0.5 * self.dt**2], [self.dt]])

    @property
    def C(self) -> np.ndarray:
        return np.array([[1.0, 0.0]])


def build_graph(T: int, config: PointMassConfig = PointMassConfig()) -> FactorGraph:
    """The planning graph over a horizon of T steps (the belief on s0 is set per plan)."""
    c = config
    g = FactorGraph("point_mass")
    s0 = GaussianVariable("s0", 2)
    g.add(GaussianPrior("belief", s0, np.zeros(2), np.eye(2)))

    def time_slice(g: FactorGraph, t: int, s: GaussianVariable) -> GaussianVariable:
        u, s_next = GaussianVariable(f"u{t}", 1), GaussianVariable(f"s{t + 1}", 2)
        y = GaussianVariable(f"y{t + 1}", 1)
        g.add(
            GaussianPrior(f"control{t}", u, [0.0], precision=[[c.control_weight]]),
            LinearGaussian(f"trans{t}", s_next, [s, u], [c.A, c.B], c.process_std**2 * np.eye(2)),
            LinearGaussian(f"obs{t + 1}", y, [s_next], [c.C], [[c.obs_std**2]]),
            GaussianPrior(f"goal{t + 1}", y, [0.0], precision=[[c.goal_weight]]).tied("goal"),
        )
        return s_next

    g.unroll(time_slice, T, s0)
    return g.validate()


def planning_schedule(graph: FactorGraph, T: int) -> Schedule:
    """Backward pass over s_T … s_0, then forward: at each τ the message to u_τ, Decide(u_τ),
    then the message to s_{τ+1} with u_τ clamped."""
    chain = [f"s{t}" for t in range(T + 1)]
    forward: list[Any] = []
    for t in range(T):
        u, s_next = f"u{t}", f"s{t + 1}"
        forward += [Message(f"trans{t}", u), Decide(u), Message(f"trans{t}", s_next)]
    return backward_schedule(graph, chain) + forward


@lru_cache(maxsize=8)
def _program(T: int, config: PointMassConfig) -> Program:
    g = build_graph(T, config)
    return compile(g, planning_schedule(g, T))


@dataclass(frozen=True)
class Plan:
    """Planned controls u (..., T) and the forward-predicted state means (..., T+1, 2)."""

    u: np.ndarray
    predicted: np.ndarray


def plan(mean: Any, cov: Any, goal: Any, T: int = 10,
         config: PointMassConfig = PointMassConfig()) -> Plan:
    """Plan T controls from the belief N(mean, cov) on the state toward position ``goal``.

    ``mean`` (..., 2), ``cov`` (..., 2, 2), ``goal`` (...) broadcast as a batch.
    """
    mean = check_finite(mean, "point_mass.plan: mean")
    check_shape(mean, (..., 2), "point_mass.plan: mean")
    cov = check_covariance(cov, "point_mass.plan: cov")
    check_shape(cov, (..., 2, 2), "point_mass.plan: cov")
    goal = check_finite(goal, "point_mass.plan: goal")
    if isinstance(T, bool) or not isinstance(T, int) or T < 1:
        raise ValueError(f"point_mass.plan: T must be an int >= 1, got {T!r}")
    res = _program(T, config).run({
        "belief": {"mean": mean, "cov": cov},
        "goal": {"mean": goal[..., None]},
    }, check=False)  # validated above
    decisions = res.decisions
    u = np.stack([decisions[f"u{t}"][..., 0] for t in range(T)], axis=-1)
    predicted = np.stack(
        [np.broadcast_to(mean, (*u.shape[:-1], 2))]
        + [res.message(f"trans{t}", f"s{t + 1}").mean for t in range(T)], axis=-2)
    return Plan(u=u, predicted=predicted)


def simulate(steps: int, start: float, goal: float, T: int = 10, seed: int = 0,
             config: PointMassConfig = PointMassConfig()) -> dict[str, np.ndarray]:
    """Closed loop: plan, apply u_0*, move the true point mass, observe it, update the belief
    by a Kalman step; repeat. Returns positions (steps+1,), controls (steps,), beliefs."""
    rng = np.random.default_rng(seed)
    c = config
    Q, R = c.process_std**2 * np.eye(2), np.array([[c.obs_std**2]])
    true = np.array([start, 0.0])
    mean, cov = true.copy(), 1e-4 * np.eye(2)
    positions, controls, means = [true[0]], [], [mean.copy()]
    for _ in range(steps):
        u = plan(mean, cov, goal, T, c).u[0]
        controls.append(u)
        true = c.A @ true + c.B[:, 0] * u + rng.multivariate_normal(np.zeros(2), Q)
        y = c.C @ true + rng.normal(0.0, c.obs_std, 1)
        mean, cov = c.A @ mean + c.B[:, 0] * u, c.A @ cov @ c.A.T + Q  # predict
        S = c.C @ cov @ c.C.T + R
        K = np.linalg.solve(S, c.C @ cov).T
        mean, cov = mean + K @ (y - c.C @ mean), cov - K @ S @ K.T  # eq. kf_update_*
        cov = 0.5 * (cov + cov.T)
        positions.append(true[0])
        means.append(mean.copy())
    return {"position": np.array(positions), "control": np.array(controls),
            "belief_mean": np.array(means)}
