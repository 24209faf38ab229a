"""Range-and-bearing tracking of a constant-velocity target from one base station.

Model (state ``x = (px, py, vx, vy)``, base station ``s``, step ``dt``)::

    x_0 ~ N(m0, P0)
    x_{t+1} = F x_t + q_t,            q_t ~ N(0, Q)   (constant velocity)
    y_t = h(x_t) + r_t,               r_t ~ N(0, R),  h(x) = (‖p − s‖, atan2(py − sy, px − sx))

declared with :class:`fgraph.factors.nonlinear.Nonlinear` observation factors (bearing
wrapped into (−π, π]) and run on :mod:`fgraph.core`: :func:`filter` (extended, unscented or
cubature Kalman filter, the forward schedule), :func:`smooth` (the forward–backward
schedule) and :func:`iterated_smooth` (forward–backward sweeps repeated with re-linearisation
at the smoothed marginals: the iterated extended smoother for ``method="linearize"``, whose
fixed point is the MAP trajectory). Leading batch dimensions on ``y`` run many targets;
``eager=True`` runs the same rules without ``jax.jit`` (no compile time: small problems).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import jax.numpy as jnp
import numpy as np

from fgraph import (
    Evidence,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    Schedule,
    forward_backward_schedule,
    forward_schedule,
)
from fgraph.core import Program, compile
from fgraph.factors.nonlinear import Nonlinear

__all__ = ["BASE_STATION", "build_graph", "cv_model", "filter", "iterated_smooth",
           "range_bearing", "simulate", "smooth"]

#: the ISAC scene's base station (x, y) in metres
BASE_STATION = (-32.0, 12.0)


def range_bearing(x: Any, station: tuple[float, float] = BASE_STATION) -> Any:
    """``(‖p − s‖, atan2(py − sy, px − sx))`` of a state ``x = (px, py, vx, vy)``."""
    dx, dy = x[0] - station[0], x[1] - station[1]
    return jnp.stack([jnp.sqrt(dx * dx + dy * dy), jnp.arctan2(dy, dx)])


def cv_model(dt: float = 0.1, q: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """``(F, Q)`` of the constant-velocity model (white acceleration of spectral density q)."""
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    G = np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]]) * q
    Q = np.zeros((4, 4))
    Q[np.ix_([0, 2], [0, 2])] = G
    Q[np.ix_([1, 3], [1, 3])] = G
    return F, Q


def simulate(N: int, rng: np.random.Generator, x0: Any = (0.0, 0.0, 6.0, 0.5),
             dt: float = 0.1, q: float = 0.5, R: Any = None,
             batch: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """``(states (*batch, N, 4), observations (*batch, N, 2))`` of the model (``R``: the
    observation noise covariance, default ``diag(0.5², 0.02²)``: 0.5 m, 0.02 rad)."""
    R = np.diag([0.5 ** 2, 0.02 ** 2]) if R is None else R
    F, Q = cv_model(dt, q)
    x = np.broadcast_to(np.asarray(x0, float), (*batch, 4)).copy()
    Lq, Lr = np.linalg.cholesky(Q), np.linalg.cholesky(np.asarray(R))
    xs, ys = [], []
    for _ in range(N):
        xs.append(x)
        dxs, dys = x[..., 0] - BASE_STATION[0], x[..., 1] - BASE_STATION[1]
        h = np.stack([np.hypot(dxs, dys), np.arctan2(dys, dxs)], -1)
        ys.append(h + rng.standard_normal((*batch, 2)) @ Lr.T)
        x = x @ F.T + rng.standard_normal((*batch, 4)) @ Lq.T
    return np.stack(xs, -2), np.stack(ys, -2)


def build_graph(N: int, method: str = "linearize", alpha: float = 1e-3, beta: float = 2.0,
                kappa: float = 0.0) -> FactorGraph:
    """The N-step chain: ``x{t}``, observed ``y{t}`` (series ``y``), factors ``prior``,
    ``trans{t}`` (tied ``trans``), ``obs{t}`` (tied ``obs``, Nonlinear with ``method``)."""
    g = FactorGraph("range_bearing")
    F, Q = cv_model()

    def time_slice(g: FactorGraph, t: int, x_prev: GaussianVariable | None) -> GaussianVariable:
        x = GaussianVariable(f"x{t}", 4)
        if x_prev is None:
            g.add(GaussianPrior("prior", x, np.zeros(4), np.eye(4), check=False))
        else:
            g.add(LinearGaussian(f"trans{t - 1}", x, [x_prev], [F], Q, check=False)
                  .tied("trans"))
        y = GaussianVariable(f"y{t}", 2)
        g.add(Nonlinear(f"obs{t}", y, [x], range_bearing, np.eye(2), method, alpha=alpha,
                        beta=beta, kappa=kappa, wrap=[1], check=False).tied("obs"))
        g.add(Evidence(f"y{t}=", y, np.zeros(2), check=False).in_series("y", t))
        return x

    g.unroll(time_slice, N)
    return g.validate()


@lru_cache(maxsize=16)
def _program(N: int, method: str, alpha: float, beta: float, kappa: float, kind: str,
             max_iter: int, tol: float) -> Program:
    g = build_graph(N, method, alpha, beta, kappa)
    chain = [f"x{t}" for t in range(N)]
    if kind == "filter":
        sched = forward_schedule(g, chain)
    elif kind == "smooth":
        sched = forward_backward_schedule(g, chain)
    else:
        sched = Schedule(forward_backward_schedule(g, chain).steps, max_iter=max_iter, tol=tol)
    return compile(g, sched)


def _run(kind: str, y: Any, m0: Any, P0: Any, R: Any, dt: float, q: float, method: str,
         alpha: float, beta: float, kappa: float, max_iter: int = 1, tol: float = 0.0,
         eager: bool = False) -> tuple[np.ndarray, np.ndarray, Any]:
    y = np.asarray(y, float)
    N = y.shape[-2]
    prog = _program(N, method, float(alpha), float(beta), float(kappa), kind, max_iter, tol)
    F, Q = cv_model(dt, q)
    updates: dict[str, dict[str, Any]] = {"prior": {"mean": m0, "cov": P0},
                                          "obs": {"noise_cov": R}, "y": {"value": y}}
    if N > 1:
        updates["trans"] = {"matrices": (F,), "noise_cov": Q}
    res = prog.run_eager(updates) if eager else prog.run(updates)
    b = res.stacked_beliefs([f"x{t}" for t in range(N)])
    return b.mean, b.cov, res


def filter(y: Any, m0: Any, P0: Any, R: Any, dt: float = 0.1, q: float = 0.5,
           method: str = "linearize", alpha: float = 1e-3, beta: float = 2.0,
           kappa: float = 0.0, eager: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Filtered means ``(..., N, 4)`` and covariances: the EKF / UKF / CKF."""
    return _run("filter", y, m0, P0, R, dt, q, method, alpha, beta, kappa, eager=eager)[:2]


def smooth(y: Any, m0: Any, P0: Any, R: Any, dt: float = 0.1, q: float = 0.5,
           method: str = "linearize", alpha: float = 1e-3, beta: float = 2.0,
           kappa: float = 0.0, eager: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed means and covariances (one forward–backward pass: EKS / URTS / CRTS)."""
    return _run("smooth", y, m0, P0, R, dt, q, method, alpha, beta, kappa, eager=eager)[:2]


def iterated_smooth(y: Any, m0: Any, P0: Any, R: Any, dt: float = 0.1, q: float = 0.5,
                    method: str = "linearize", max_iter: int = 50, tol: float = 1e-10,
                    alpha: float = 1e-3, beta: float = 2.0, kappa: float = 0.0,
                    eager: bool = False) -> tuple[np.ndarray, np.ndarray, int]:
    """Iterated smoother: ``(means, covariances, sweeps)``; for "linearize" the iterated
    extended smoother (Gauss–Newton, the MAP trajectory at its fixed point)."""
    m, P, res = _run("iterate", y, m0, P0, R, dt, q, method, alpha, beta, kappa,
                     max_iter, tol, eager)
    return m, P, res.iterations
