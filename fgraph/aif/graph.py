"""Planning on the graph: a pymdp-style model declared as an fgraph factor graph over a
horizon, rolled forward under every policy by the graph's own compiled schedule (batched over
policies), the EFE read from the predicted beliefs, and the decision taken by EFE.

The graph, for factors f, modalities m and steps t = 0..T:

- ``s{f}_0`` with ``prior_s{f}`` (the current belief, a parameter),
- ``u{f}_t`` (t < T), the actions, each with ``policy_u{f}_t``: the policy's action as a
  one-hot table whose leading batch dimension runs over the policies,
- ``B{f}_t``: ``p(s{f}_{t+1} | s{f}_t, u{f}_t)`` (:class:`~fgraph.factors.DiscreteFactor`
  conditional tables with two parents),
- ``o{m}_t`` (t >= 1) with ``A{m}_t``: ``p(o{m}_t | s_1_t, ..., s_F_t)``.

The schedule is the forward pass (prior, actions, transitions, then each likelihood toward
its observation): the beliefs it leaves on ``s{f}_t`` and ``o{m}_t`` are ``q(s_f,t | pi)``
and the factorised predictive ``q(o_m,t | pi)`` pymdp uses. It ends with
:class:`DecideByEFE` on ``u{f}_0``, which the renderer draws as the decision; the planner
(:class:`GraphPlanner`) takes that step itself (EFE over the policies, policy posterior,
first-action marginal) instead of the marginal argmax of a plain ``Decide``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fgraph.aif.arrays import check_model, check_policies
from fgraph.aif.categorical import EFETerms, categorical_efe, check_options
from fgraph.aif.policy import ActionChoice, action_marginals, policy_posterior, select_action
from fgraph.core import compile as compile_core
from fgraph.factors.discrete_factor import DiscreteFactor
from fgraph.graph import FactorGraph
from fgraph.schedule import Decide, Message, Schedule
from fgraph.variables import DiscreteVariable

__all__ = ["DecideByEFE", "GraphPlanner", "planning_graph"]


@dataclass(frozen=True)
class DecideByEFE(Decide):
    """Decide ``variable`` (a first action) by expected free energy over the policies."""

    gamma: float = 16.0

    def __str__(self) -> str:
        return f"decide {self.variable} by EFE"


def _log(x: Any) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    with np.errstate(divide="ignore"):
        return np.log(x)


def planning_graph(A: Any, B: Any, C: Any, D: Any, horizon: int = 1, gamma: float = 16.0,
                   observations: bool = True) -> tuple[FactorGraph, Schedule]:
    """The planning graph over ``horizon`` steps and its forward schedule ending in the EFE
    decision (pymdp conventions for A, B, C, D, checked by name). ``observations=False``
    leaves out the likelihoods and observations (the dynamics the planner compiles)."""
    model = check_model(A, B, C, D)
    F, M = len(model.B), len(model.A)
    g = FactorGraph("planning")
    s = {(f, t): DiscreteVariable(f"s{f}_{t}", tuple(range(n)))
         for f, n in enumerate(model.num_states) for t in range(horizon + 1)}
    u = {(f, t): DiscreteVariable(f"u{f}_{t}", tuple(range(n)))
         for f, n in enumerate(model.num_controls) for t in range(horizon)}
    o = {(m, t): DiscreteVariable(f"o{m}_{t}", tuple(range(n)))
         for m, n in enumerate(model.num_obs) for t in range(1, horizon + 1) if observations}
    g.add(*s.values(), *u.values(), *o.values())
    steps: list[Any] = []
    assert model.D is not None
    for f in range(F):
        g.add(DiscreteFactor(f"prior_s{f}", [s[f, 0]], _log(model.D[f])))
        steps.append(Message(f"prior_s{f}", f"s{f}_0"))
    for t in range(horizon):
        for f in range(F):
            U = model.num_controls[f]
            g.add(DiscreteFactor(f"policy_u{f}_{t}", [u[f, t]], _log(np.eye(U)[0])))
            cpt = np.transpose(model.B[f], (1, 2, 0))  # (s, u, s')
            g.add(DiscreteFactor.conditional(f"B{f}_{t}", s[f, t + 1], [s[f, t], u[f, t]],
                                             _log(cpt)))
            steps += [Message(f"policy_u{f}_{t}", f"u{f}_{t}"),
                      Message(f"B{f}_{t}", f"s{f}_{t + 1}")]
        for m in range(M if observations else 0):
            cpt = np.moveaxis(model.A[m], 0, -1)  # (s_1..s_F, o)
            g.add(DiscreteFactor.conditional(f"A{m}_{t + 1}", o[m, t + 1],
                                             [s[f, t + 1] for f in range(F)], _log(cpt)))
            steps.append(Message(f"A{m}_{t + 1}", f"o{m}_{t + 1}"))
    steps += [DecideByEFE(f"u{f}_0", gamma) for f in range(F)]
    return g.validate(), Schedule(tuple(steps))


class GraphPlanner:
    """EFE planning on the compiled planning graph, batched over policies (and agents).

    ``plan(qs, policies)`` sets the prior to ``qs`` and the policy tables to each policy's
    actions, runs the forward schedule once for the whole batch, reads ``q(s_t | pi)`` and
    ``q(o_t | pi)`` from the result and returns the summed :class:`EFETerms` ``(*agents, P)``,
    ``q(pi)`` and the decision."""

    def __init__(self, A: Any, B: Any, C: Any, D: Any, horizon: int, *, gamma: float = 16.0,
                 info_gain: str = "per_modality", preferences: str = "raw",
                 numerics: str = "exact") -> None:
        check_options(info_gain, preferences, numerics)
        self.model = check_model(A, B, C, D)
        self.horizon, self.gamma = horizon, gamma
        self.options = dict(info_gain=info_gain, preferences=preferences, numerics=numerics)
        self.graph, self.schedule = planning_graph(A, B, C, D, horizon, gamma)
        dynamics, sched = planning_graph(A, B, C, D, horizon, gamma, observations=False)
        forward = Schedule(tuple(st for st in sched if isinstance(st, Message)))
        self.program = compile_core(dynamics, forward.with_partial(list(dynamics.variables)))

    def predict(self, qs: Sequence[Any], policies: Any) -> list[list[Any]]:
        """``q(s_f,t | pi)`` per step t = 1..T per factor f, each ``(P, s_f)``."""
        F, T = len(self.model.B), self.horizon
        pol = check_policies(policies, self.model.num_controls)
        if pol.shape[1] != T:
            raise ValueError(f"policies have {pol.shape[1]} steps, the planning graph {T}")
        updates: dict[str, dict[str, Any]] = {}
        for f in range(F):
            updates[f"prior_s{f}"] = {"log_table": _log(qs[f])}
            U = self.model.num_controls[f]
            for t in range(T):
                updates[f"policy_u{f}_{t}"] = {"log_table": _log(np.eye(U)[pol[:, t, f]])}
        res = self.program.run(updates)
        states = [[jnp.asarray(res.belief(f"s{f}_{t}").probs()) for f in range(F)]
                  for t in range(1, T + 1)]
        return states

    def plan(self, qs: Sequence[Any], policies: Any, mode: str = "deterministic", *,
             alpha: float = 16.0, key: Any | None = None
             ) -> tuple[EFETerms, Any, ActionChoice]:
        """EFE of every policy from the graph's predictions, the posterior and the action."""
        states = self.predict(qs, policies)
        total = None
        for t, q_t in enumerate(states):
            terms = categorical_efe(self.model.A, self.model.C, q_t, t=t, **self.options)
            total = terms if total is None else EFETerms(*(a + b for a, b in zip(total, terms)))
        assert total is not None
        q_pi = policy_posterior(total.efe, self.gamma)
        marg = action_marginals(q_pi, np.asarray(policies).reshape(len(q_pi), self.horizon, -1),
                                self.model.num_controls)
        key = key if key is not None or mode == "deterministic" else jax.random.PRNGKey(0)
        return total, q_pi, select_action(marg, mode, alpha=alpha, key=key)
