"""A linear-Gaussian state-space model, declared on fgraph and solved by schedules.

Model (the convention of issue 2)::

    x_0 ~ N(m0, P0)
    y_t = C x_t + r_t,                 r_t ~ N(0, R),   t = 0 … N−1
    x_{t+1} = A x_t + B u_t + q_t,     q_t ~ N(0, Q),   t = 0 … N−2

so the filter's first output is already conditioned on y_0. :func:`filter` runs the forward
schedule (a Kalman filter, the paper's eqs. ``eq:kf_update_cov``/``eq:kf_update_mean``),
:func:`smooth` the forward–backward schedule (Rauch–Tung–Striebel) on the declared chain.

Leading batch dimensions on ``y`` (and ``u``) run many chains at once. The matrices and the
prior covariance are shared across that batch, so the covariance recursion is computed once
and the returned covariances carry no batch dimensions (they broadcast against the means);
batch dimensions on A, C, Q, R, P0 are allowed too and then appear in the covariances.
The chain is compiled by :mod:`fgraph.core` (one ``lax.scan`` per pass over the tied
slices, jitted); programs are cached per chain structure and shapes, so repeated calls only
re-run them.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from fgraph import (
    Evidence,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    forward_backward_schedule,
    forward_schedule,
)
from fgraph.core import Program, compile
from fgraph.validation import check_covariance, check_finite, check_shape

__all__ = ["build_graph", "filter", "smooth"]


def build_graph(N: int, d: int, dy: int, du: int | None = None,
                missing: str = "refuse") -> FactorGraph:
    """Declare the N-step chain: variables ``x{t}``, ``y{t}`` (observed) and ``u{t}``
    (observed controls, if ``du``); factors ``prior``, ``obs{t}`` (tied as ``obs``),
    ``trans{t}`` (tied as ``trans``) and the Evidence factors ``y{t}=`` / ``u{t}=`` (the
    parameter series ``y`` and ``u``; ``missing="skip"``: NaN entries of y are missing).
    Parameters are placeholders (set per run), so they are declared without validation
    (``check=False``)."""
    g = FactorGraph("lgssm")
    eye, zero = np.eye(d), np.zeros(d)

    def time_slice(g: FactorGraph, t: int, x_prev: GaussianVariable | None) -> GaussianVariable:
        x = GaussianVariable(f"x{t}", d)
        if x_prev is None:
            g.add(GaussianPrior("prior", x, zero, eye, check=False))
        else:
            inputs, mats = [x_prev], [eye]
            if du is not None:
                u = GaussianVariable(f"u{t - 1}", du)
                g.add(Evidence(f"u{t - 1}=", u, np.zeros(du), check=False).in_series("u", t - 1))
                inputs.append(u)
                mats.append(np.zeros((d, du)))
            g.add(LinearGaussian(f"trans{t - 1}", x, inputs, mats, eye, check=False).tied("trans"))
        y = GaussianVariable(f"y{t}", dy)
        g.add(LinearGaussian(f"obs{t}", y, [x], [np.zeros((dy, d))], np.eye(dy), check=False)
              .tied("obs"))
        g.add(Evidence(f"y{t}=", y, np.zeros(dy), check=False, missing=missing)
              .in_series("y", t))
        return x

    g.unroll(time_slice, N)
    return g.validate()


@lru_cache(maxsize=16)
def _program(N: int, d: int, dy: int, du: int | None, smoothing: bool,
             missing: str = "refuse") -> Program:
    g = build_graph(N, d, dy, du, missing)
    chain = [f"x{t}" for t in range(N)]
    sched = forward_backward_schedule(g, chain) if smoothing else forward_schedule(g, chain)
    return compile(g, sched)


def _checked(y, A, C, Q, R, m0, P0, B, u, missing: str = "refuse") -> tuple[Any, ...]:
    if missing not in ("refuse", "skip"):
        raise ValueError(f"lgssm: missing must be 'refuse' or 'skip', got {missing!r}")
    if missing == "skip":  # NaN entries are missing observations
        y = np.asarray(y, dtype=np.float64)
        if np.isinf(y).any():
            raise ValueError("lgssm: y contains inf")
    else:
        y = check_finite(y, "lgssm: y")
    sizes = check_shape(y, (..., "N", "dy"), "lgssm: y (..., N, dy)")
    A = check_finite(A, "lgssm: A")
    sizes = check_shape(A, (..., "d", "d"), "lgssm: A (d, d)", sizes)
    C = check_finite(C, "lgssm: C")
    sizes = check_shape(C, (..., "dy", "d"), "lgssm: C (dy, d)", sizes)
    Q = check_covariance(Q, "lgssm: Q")
    check_shape(Q, (..., "d", "d"), "lgssm: Q (d, d)", sizes)
    R = check_covariance(R, "lgssm: R", allow_singular=False)
    check_shape(R, (..., "dy", "dy"), "lgssm: R (dy, dy)", sizes)
    m0 = check_finite(m0, "lgssm: m0")
    check_shape(m0, (..., "d"), "lgssm: m0 (d,)", sizes)
    P0 = check_covariance(P0, "lgssm: P0", allow_singular=False)
    check_shape(P0, (..., "d", "d"), "lgssm: P0 (d, d)", sizes)
    if (B is None) != (u is None):
        raise ValueError("lgssm: give both B and u, or neither")
    if B is not None:
        B = check_finite(B, "lgssm: B")
        sizes = check_shape(B, (..., "d", "du"), "lgssm: B (d, du)", sizes)
        u = check_finite(u, "lgssm: u")
        n_u = u.shape[-2] if u.ndim >= 2 else -1
        if n_u not in (sizes["N"] - 1, sizes["N"]):
            raise ValueError(
                f"lgssm: u must have shape (..., N-1, du) or (..., N, du) with N={sizes['N']}, "
                f"got {u.shape}"
            )
        check_shape(u, (..., n_u, "du"), "lgssm: u", sizes)
    return y, A, C, Q, R, m0, P0, B, u, sizes


def _run(smoothing: bool, y, A, C, Q, R, m0, P0, B, u,
         missing: str = "refuse") -> tuple[np.ndarray, np.ndarray]:
    y, A, C, Q, R, m0, P0, B, u, sizes = _checked(y, A, C, Q, R, m0, P0, B, u, missing)
    N, d, dy = sizes["N"], sizes["d"], sizes["dy"]
    du = sizes.get("du")
    prog = _program(N, d, dy, du, smoothing, missing)
    updates: dict[str, dict[str, Any]] = {
        "prior": {"mean": m0, "cov": P0},
        "obs": {"matrices": (C,), "noise_cov": R},
    }
    if N > 1:
        updates["trans"] = {"matrices": (A,) if B is None else (A, B), "noise_cov": Q}
    updates["y"] = {"value": y}
    if B is not None and N > 1:
        updates["u"] = {"value": u[..., :N - 1, :]}
    res = prog.run(updates, check=False)
    belief = res.stacked_beliefs([f"x{t}" for t in range(N)])
    return belief.mean, belief.cov


def filter(
    y: Any, A: Any, C: Any, Q: Any, R: Any, m0: Any, P0: Any, B: Any = None, u: Any = None,
    missing: str = "refuse",
) -> tuple[np.ndarray, np.ndarray]:
    """Kalman filter by the forward schedule: p(x_t | y_0..y_t) for t = 0 … N−1.

    Returns means (..., N, d) and covariances (N, d, d) (with batch dimensions only if the
    parameters carry them; they broadcast against the means). ``missing="skip"``: NaN
    entries of ``y`` are missing; a step conditions on its observed components only (a
    fully missing step is a pure prediction); covariances then vary per batch element.
    """
    return _run(False, y, A, C, Q, R, m0, P0, B, u, missing)


def smooth(
    y: Any, A: Any, C: Any, Q: Any, R: Any, m0: Any, P0: Any, B: Any = None, u: Any = None,
    missing: str = "refuse",
) -> tuple[np.ndarray, np.ndarray]:
    """RTS smoother by the forward–backward schedule: p(x_t | y_0..y_{N−1}).

    Same shapes and ``missing`` as :func:`filter`.
    """
    return _run(True, y, A, C, Q, R, m0, P0, B, u, missing)
