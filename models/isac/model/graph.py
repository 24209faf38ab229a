"""The ISAC generative model declared on fgraph, and its inference and planning schedules.

**Planning graph** (Fig. 3 of the paper), unrolled over the horizon with
:meth:`fgraph.FactorGraph.unroll`; slice j (τ = t + j) adds

- ``u{j}`` (2-D control) with the control goal prior ``prior_u{j}`` (eq. ``prior_u``),
- ``s{j+1}`` (4-D state) and the transition ``transition{j}`` = p(s_{j+1} | s_j, u_j)
  (eq. ``state_transition``, a :class:`~fgraph.LinearGaussian` with inputs s, u),
- ``k{j+1}`` (subcarriers, discrete over K) with the sensing prior ``prior_k{j+1}``
  (eq. ``prior_k``),
- ``y{j+1}`` (2-D observation) with the switching observation ``observation{j+1}`` =
  p(y | s, k) (eq. ``observation``; covariance Σ̂^ckm(k) from the CKM, eq. ``cov_pred``) and the
  observation goal prior ``prior_y{j+1}`` (eq. ``prior_y``).

``s0`` carries the belief ``belief`` = q(s_t) from the inference stage, and ``s{T}`` the
terminal backward belief ``terminal`` = N(0, σ₀² I) (zero precision when ``sigma0_2=None``).

**Inference graph** (Sec. IV-A): ``s_prev`` with the belief, the executed control ``u``
(clamped), ``s`` through the transition, and the measured ``y`` (clamped) through
``observation`` = N(y; C s, Σ̂^loc).

The schedules are built here and compiled by :mod:`fgraph.core` once per (config, T);
:mod:`fgraph_models.isac.model.planning` and :mod:`fgraph_models.isac.model.inference` run
them as jitted JAX functions of each call's arrays.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from fgraph import (
    CategoricalPrior,
    Decide,
    DiscreteVariable,
    Evidence,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    Message,
    Schedule,
    SwitchingGaussianObservation,
)
from fgraph.core import Program
from fgraph.core import compile as compile_schedule
from fgraph_models.isac.model.config import IsacConfig

__all__ = [
    "backward_steps",
    "forward_steps",
    "inference_graph",
    "inference_program",
    "inference_schedule",
    "model_config",
    "planning_graph",
    "planning_program",
    "planning_schedule",
]


def _placeholder_table(config: IsacConfig) -> np.ndarray:
    """Valid CKM variances ``(|K|, 2)`` (the diagonals of Σ̂^ckm(k)) for declaring the graph;
    each run supplies the real ones."""
    return np.ones((len(config.subcarriers), 2))


def planning_graph(config: IsacConfig, horizon: int | None = None) -> FactorGraph:
    """The planning-stage factor graph over s_t … s_{t+T} (Fig. 3), parameters as placeholders.

    The per-call parameters (the belief, the desired positions, the CKM tables) are supplied
    as engine updates by :func:`fgraph_models.isac.model.planning.plan`.
    """
    T = config.horizon if horizon is None else int(horizon)
    A, B, Q, C = config.A(), config.B(), config.Q(), config.C()
    R_goal = config.R_goal()
    Qg_inv = np.linalg.inv(config.Q_goal())  # p_y = N(y^des, Q_goal⁻¹) in moment form (eq. prior_y)
    graph = FactorGraph(f"isac_planning_T{T}")
    s0 = GaussianVariable("s0", 4)
    graph.add(GaussianPrior("belief", s0, np.zeros(4), np.eye(4)))

    def time_slice(g: FactorGraph, j: int, s: GaussianVariable) -> GaussianVariable:
        u = GaussianVariable(f"u{j}", 2)
        s_next = GaussianVariable(f"s{j + 1}", 4)
        k = DiscreteVariable(f"k{j + 1}", config.subcarriers)
        y = GaussianVariable(f"y{j + 1}", 2)
        g.add(
            GaussianPrior(f"prior_u{j}", u, np.zeros(2), precision=R_goal),
            LinearGaussian(f"transition{j}", s_next, [s, u], [A, B], Q),
            CategoricalPrior.gaussian(f"prior_k{j + 1}", k, 0.0, config.alpha),
            SwitchingGaussianObservation(f"observation{j + 1}", y, s_next, k, C,
                                         _placeholder_table(config),
                                         nullspace_variance=config.sigma2, diagonal=True),
            GaussianPrior(f"prior_y{j + 1}", y, np.zeros(2), Qg_inv),
        )
        return s_next

    s_end = graph.unroll(time_slice, T, s0)
    if config.sigma0_2 is None:
        graph.add(GaussianPrior("terminal", s_end, np.zeros(4), precision=np.zeros((4, 4))))
    else:
        graph.add(GaussianPrior("terminal", s_end, np.zeros(4), config.sigma0_2 * np.eye(4)))
    return graph.validate()


def backward_steps(T: int) -> list[Message]:
    """The backward pass, Fig. 3(a), from s_{t+T} down to s_t.

    Per step (τ + 1 = j): ①–④ the goal priors on y_j and k_j, ⑤ the observation message to
    s_j (the k-mixture moment-matched, ``collapse=True``), ⑥ the terminal belief (j = T) or the
    previous ⑩; the engine multiplies ⑤ × ⑥ into ⑦ on its way into the transition; ⑨ the
    control prior; ⑩ the transition's message to s_{j−1} with u integrated out.
    """
    steps: list[Message] = []
    for j in range(T, 0, -1):
        steps += [Message(f"prior_y{j}", f"y{j}"), Message(f"prior_k{j}", f"k{j}"),
                  Message(f"observation{j}", f"s{j}", collapse=True)]
        if j == T:
            steps.append(Message("terminal", f"s{T}"))
        steps += [Message(f"prior_u{j - 1}", f"u{j - 1}"),
                  Message(f"transition{j - 1}", f"s{j - 1}")]
    return steps


def forward_steps(T: int) -> list[Message | Decide]:
    """The forward pass, Fig. 3(b) then (c), for τ = t … t+T−1 (j = τ − t).

    (b) the transition's message to u_j from the forward belief ⑧ on s_j and ⑦ on s_{j+1}
    (message ⑩), times the control prior ⑨: ``Decide(u_j)`` clamps u*_j = m^u_j.
    (c) the prediction to s_{j+1} under u*_j, fused with the backward ④ into ⑤ (eqs.
    ``P_fuse``/``m_fuse``) on its way into the observation factor, whose message ⑧ to k_{j+1}
    is the per-k evidence N(C m^fuse; y^des, V_k); times p_k: ``Decide(k_{j+1})``. Then the
    observation's message to s_{j+1} under k*_{j+1}: with the prediction it forms the forward
    belief q(s_{j+1}) for the next step (our choice where the paper is silent; see
    ``docs/isac/model.md``).
    """
    steps: list[Message | Decide] = [Message("belief", "s0")]
    for j in range(T):
        steps += [Message(f"transition{j}", f"u{j}"), Decide(f"u{j}"),
                  Message(f"transition{j}", f"s{j + 1}"),
                  Message(f"observation{j + 1}", f"k{j + 1}"), Decide(f"k{j + 1}"),
                  Message(f"observation{j + 1}", f"s{j + 1}")]
    return steps


def planning_schedule(T: int) -> Schedule:
    """Backward pass then forward pass (Fig. 3 (a), (b), (c))."""
    return Schedule((*backward_steps(T), *forward_steps(T)))


#: the config fields the planning and inference graphs read (A, B, Q, C, the goal priors, K and
#: the diffuse constants)
MODEL_FIELDS = ("dt", "sigma_w", "q_goal", "r_goal", "alpha", "subcarriers", "sigma2",
                "sigma0_2")


@lru_cache(maxsize=256)
def model_config(config: IsacConfig) -> IsacConfig:
    """``config`` with every field the graphs do not read at its default: the key under which
    compiled programs are cached (configs that differ only in, e.g., ``ckm_at``, ``horizon`` or
    ``n_steps`` share them)."""
    return IsacConfig(**{name: getattr(config, name) for name in MODEL_FIELDS})


def planning_program(config: IsacConfig, horizon: int) -> Program:
    """The planning schedule compiled by :mod:`fgraph.core` on the planning graph, cached per
    (:func:`model_config`, T)."""
    return _planning_program(model_config(config), int(horizon))


@lru_cache(maxsize=64)
def _planning_program(config: IsacConfig, horizon: int) -> Program:
    """The planning schedule compiled by :mod:`fgraph.core` on the planning graph, cached per
    (config, T)."""
    return compile_schedule(planning_graph(config, horizon), planning_schedule(horizon))


def inference_graph(config: IsacConfig) -> FactorGraph:
    """One inference slice: q(s_{t−1}), clamped u_{t−1}, the transition, clamped y_t."""
    A, B, Q, C = config.A(), config.B(), config.Q(), config.C()
    s_prev, s = GaussianVariable("s_prev", 4), GaussianVariable("s", 4)
    u, y = GaussianVariable("u", 2), GaussianVariable("y", 2)
    graph = FactorGraph("isac_inference")
    graph.add(
        GaussianPrior("belief", s_prev, np.zeros(4), np.eye(4)),
        Evidence("control", u, np.zeros(2)),
        LinearGaussian("transition", s, [s_prev, u], [A, B], Q),
        LinearGaussian("observation", y, [s], [C], np.eye(2)),
        Evidence("measurement", y, np.zeros(2)),
    )
    return graph.validate()


def inference_schedule() -> Schedule:
    """Prediction (belief → s_prev, transition → s), then the update (observation → s)."""
    return Schedule((Message("belief", "s_prev"), Message("transition", "s"),
                     Message("observation", "s")))


def inference_program(config: IsacConfig) -> Program:
    """The inference schedule compiled by :mod:`fgraph.core` on the inference graph, cached
    per :func:`model_config`."""
    return _inference_program(model_config(config))


@lru_cache(maxsize=16)
def _inference_program(config: IsacConfig) -> Program:
    return compile_schedule(inference_graph(config), inference_schedule())


def planning_passes(T: int) -> list[tuple[str, Schedule]]:
    """The planning schedule's three parts as Fig. 3 draws them: (a) the backward pass, (b) the
    forward pass for u (the forward belief on s_t, each transition's message to u_j and the
    decision u*_j), (c) the forward pass for k (the prediction to s_{j+1}, the observation's
    message to k_{j+1}, the decision k*_{j+1} and the update of s_{j+1}).

    Together they hold every step of :func:`planning_schedule` exactly once, each part in the
    schedule's order, so :func:`fgraph.render.render` numbers them as the schedule runs them.
    """
    forward = forward_steps(T)
    for_u = [forward[0]] + [s for j in range(T) for s in forward[1 + 6 * j: 3 + 6 * j]]
    for_k = [s for j in range(T) for s in forward[3 + 6 * j: 7 + 6 * j]]
    return [("backward", Schedule(tuple(backward_steps(T)))),
            ("forward for u", Schedule(tuple(for_u))),
            ("forward for k", Schedule(tuple(for_k)))]
