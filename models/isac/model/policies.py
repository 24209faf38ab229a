"""Pluggable closed-loop policies: the AIF agent and the paper's baselines (Sec. V).

Every policy turns the AIF plan of its runs (one batched ``plan`` call per horizon group) into
the executed actions ``(u_t, k_{t+1})``, batched over runs. It also states its own variational
factors for the first planning step, so the closed loop can evaluate the EFE of the actions it
really executes (``fgraph_models.isac.model.efe.efe_steps`` with the first step's q(u_t), q(k_{t+1})
replaced; the later steps keep the plan's):

=================  ==========================================  ===============================
key                u_t                                         k_{t+1}
=================  ==========================================  ===============================
aif                u*_t = m^u_t (the plan)                     k*_{t+1} = argmax q(k_{t+1})
prior_k_aif_u      u*_t                                        k ~ p_k (eq. ``prior_k``)
aif_k_greedy_u     argmin_u ‖C(A m̂_t + B u) − y^des_{t+1}‖     k*_{t+1}
fixed_k_50         u*_t                                        50
fixed_k_400        u*_t                                        400
aif_k_greedy_u_h1  u*_t of a horizon-1 plan (one-step cost      k*_{t+1}
                   with the control prior)
=================  ==========================================  ===============================

``fixed_k_<k>`` exists for every k in K (:data:`FIXED_K_PREFIX`).

Two greedy controls stand beside each other. ``aif_k_greedy_u`` is the paper's sentence taken
literally: the greedy control drives the *predicted next-step position* of the current belief
mean onto the next desired position, ignoring the control cost. C B = ½Δt² I₂ is invertible, so the
minimiser is unique and the residual is zero: u = (C B)⁻¹ (y^des_{t+1} − C A m̂_t)
(a dead-beat position controller; it leaves the velocity free).

``aif_k_greedy_u_h1`` is the greedy minimisation of the one-step cost *with* the control prior:
its u_t is the first control of a plan over horizon 1 (the goal priors on y_{t+1} and u_t
only, eq. ``q_u``), its k_{t+1} the long-horizon plan's. A policy states this with the
attribute ``u_horizon = 1``: the closed loop then plans its rows a second time at that horizon
and passes that plan's u (and the long plan's k and q(k)) in ``PlanRows``.

q(u_t) of every policy is N(u_t, P^u_t) (the plan's spread centred on the executed control);
q(k_{t+1}) is the plan's posterior for ``aif`` and ``aif_k_greedy_u``, the prior p_k for
``prior_k_aif_u`` (it samples from it) and one-hot for the fixed-k policies.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from fgraph_models.isac.model.config import IsacConfig

__all__ = [
    "FIXED_K_PREFIX",
    "GREEDY_U_H1",
    "METHODS",
    "PAPER_METHODS",
    "AifPolicy",
    "Decision",
    "FixedKPolicy",
    "GreedyUPolicy",
    "OneStepGreedyUPolicy",
    "PlanRows",
    "Policy",
    "PriorKPolicy",
    "greedy_control",
    "make_policy",
    "method_problem",
    "plugin_methods",
    "register_policy",
]

#: Entry-point group of installed method plugins: ``name = "package.module:factory"``.
ENTRY_POINT_GROUP = "fgraph_models.isac.methods"

METHODS = ("aif", "prior_k_aif_u", "aif_k_greedy_u", "fixed_k_50", "fixed_k_400")
PAPER_METHODS = ("aif", "prior_k_aif_u", "aif_k_greedy_u")
#: The one-step greedy control with the control prior (u from a horizon-1 plan).
GREEDY_U_H1 = "aif_k_greedy_u_h1"
#: ``fixed_k_<k>``: AIF-u with k held at one value of K.
FIXED_K_PREFIX = "fixed_k_"


@dataclass(frozen=True)
class PlanRows:
    """The first-step quantities of a batched plan for ``n`` runs (rows of ``Plan``)."""

    u: np.ndarray  # u*_t, (n, 2)
    k: np.ndarray  # k*_{t+1}, (n,)
    log_q_k: np.ndarray  # log q(k_{t+1}), (n, |K|)


@dataclass(frozen=True)
class Decision:
    """The executed actions and the policy's first-step variational factors."""

    u: np.ndarray  # u_t, (n, 2)
    k: np.ndarray  # k_{t+1}, (n,), labels from K
    log_q_k: np.ndarray  # the policy's log q(k_{t+1}), (n, |K|)
    follows_plan: bool  # True if (u, q(k)) are the plan's own (its EFE needs no recomputation)


class Policy(Protocol):
    """Maps the plan of its runs to the executed actions."""

    key: str

    def decide(
        self, plan: PlanRows, mean: np.ndarray, desired_next: np.ndarray, rng: Any,
        config: IsacConfig,
    ) -> Decision:
        """Actions for ``n`` runs: ``plan`` rows, belief means ``(n, 4)``, y^des_{t+1} ``(n, 2)``,
        ``rng`` with one stream per run (``RowStreams``)."""
        ...


def greedy_control(mean: np.ndarray, desired_next: np.ndarray, config: IsacConfig) -> np.ndarray:
    """u = argmin_u ‖C(A m + B u) − y^des‖ for ``mean (..., 4)``, ``desired_next (..., 2)``."""
    A, B, C = config.A(), config.B(), config.C()
    CB = C @ B
    residual = np.asarray(desired_next, float) - np.asarray(mean, float) @ (C @ A).T
    flat = residual.reshape(-1, 2)
    return np.linalg.solve(CB, flat.T).T.reshape(residual.shape)


def _one_hot_log(k: np.ndarray, config: IsacConfig) -> np.ndarray:
    idx = np.searchsorted(config.K(), k)
    out = np.full((len(k), len(config.K())), -np.inf)
    out[np.arange(len(k)), idx] = 0.0
    return out


class AifPolicy:
    """The proposed agent: both actions from the plan."""

    key = "aif"

    def decide(self, plan, mean, desired_next, rng, config):
        return Decision(plan.u, plan.k, plan.log_q_k, follows_plan=True)


class PriorKPolicy:
    """prior-k + AIF-u: u from the plan, k drawn from p_k (eq. ``prior_k``) each step."""

    key = "prior_k_aif_u"

    def decide(self, plan, mean, desired_next, rng, config):
        log_pk = config.log_prior_k()
        cdf = np.cumsum(np.exp(log_pk))
        draws = rng.random((plan.u.shape[0],))
        idx = np.minimum(np.searchsorted(cdf, draws * cdf[-1], side="right"), len(cdf) - 1)
        log_q = np.broadcast_to(log_pk, plan.log_q_k.shape).copy()
        return Decision(plan.u, config.K()[idx], log_q, follows_plan=False)


class GreedyUPolicy:
    """AIF-k + greedy-u: k from the plan, u from :func:`greedy_control`."""

    key = "aif_k_greedy_u"

    def decide(self, plan, mean, desired_next, rng, config):
        u = greedy_control(mean, desired_next, config)
        return Decision(u, plan.k, plan.log_q_k, follows_plan=False)


class OneStepGreedyUPolicy:
    """AIF-k + one-step greedy-u: u from a horizon-1 plan, k from the run's own plan.

    ``u_horizon`` makes the closed loop fill ``plan.u`` from a plan at that horizon (on the
    same beliefs and desired window); ``plan.k`` and ``plan.log_q_k`` stay the run's.
    """

    key = GREEDY_U_H1
    u_horizon = 1

    def decide(self, plan, mean, desired_next, rng, config):
        return Decision(plan.u, plan.k, plan.log_q_k, follows_plan=False)


class FixedKPolicy:
    """AIF-u with a fixed subcarrier count (a reference beyond the paper)."""

    def __init__(self, k: int) -> None:
        self.k = int(k)
        self.key = f"fixed_k_{self.k}"

    def decide(self, plan, mean, desired_next, rng, config):
        if self.k not in config.subcarriers:
            raise ValueError(f"{self.key}: k = {self.k} is outside K = {config.subcarriers}")
        k = np.full(plan.u.shape[0], self.k, dtype=np.int64)
        return Decision(plan.u, k, _one_hot_log(k, config), follows_plan=False)


_REGISTERED: dict[str, Callable[[], Policy]] = {}


def register_policy(key: str, factory: Callable[[], Policy]) -> None:
    """Make ``make_policy(key)`` return ``factory()`` (in this process).

    For runs on worker processes (sharded tables, sweeps, Dask) name the factory by its import
    path instead, ``"package.module:factory"``: every process can import it.
    """
    if not isinstance(key, str) or not key or ":" in key:
        raise ValueError(f"register_policy: key must be a non-empty string without ':', got "
                         f"{key!r}")
    if key in METHODS or key == GREEDY_U_H1 or key.startswith(FIXED_K_PREFIX):
        raise ValueError(f"register_policy: {key!r} is a built-in method key")
    if not callable(factory):
        raise ValueError(f"register_policy: factory for {key!r} is not callable")
    _REGISTERED[key] = factory


def plugin_methods() -> dict[str, Any]:
    """Installed method plugins: entry point name → entry point (group
    :data:`ENTRY_POINT_GROUP`); listing them imports nothing."""
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def method_problem(key: Any, *, allow_plugins: bool = False) -> str | None:
    """Why ``key`` cannot name a method here, or ``None`` if it can; imports nothing.

    Known keys are :data:`METHODS`, :data:`GREEDY_U_H1`, ``fixed_k_<k>``, keys given to
    :func:`register_policy` and installed plugins (:func:`plugin_methods`). A
    ``"package.module:factory"`` key would import and run code named by the configuration, so
    it is refused unless ``allow_plugins`` (the ``--allow-plugins`` option).
    """
    if not isinstance(key, str) or not key:
        return f"a method key must be a non-empty string, got {key!r}"
    if key in METHODS or key == GREEDY_U_H1 or key in _REGISTERED or key in plugin_methods():
        return None
    if key.startswith("fixed_k_") and key[len("fixed_k_"):].isdigit():
        return None
    if ":" in key:
        if allow_plugins:
            return None
        return (f"method {key!r} names code to import and run; pass --allow-plugins to allow "
                "it (a configuration never imports a module otherwise)")
    plugins = sorted(plugin_methods())
    return (f"unknown method {key!r}; known: {', '.join(METHODS)}, {GREEDY_U_H1}, fixed_k_<k>"
            + (f", installed plugins {plugins}" if plugins else "")
            + (f", registered {sorted(_REGISTERED)}" if _REGISTERED else ""))


def make_policy(key: str) -> Policy:
    """The policy for a method key: one of :data:`METHODS`, :data:`GREEDY_U_H1`,
    ``fixed_k_<k>`` for any k in K, a key given to :func:`register_policy`, an installed plugin
    (entry point group :data:`ENTRY_POINT_GROUP`), or ``"package.module:factory"`` (the factory
    is imported and called with no arguments; it must return an object with ``decide``).
    Configurations are checked with :func:`method_problem` first, which refuses the last form
    without ``--allow-plugins``."""
    if key == "aif":
        return AifPolicy()
    if key == "prior_k_aif_u":
        return PriorKPolicy()
    if key == "aif_k_greedy_u":
        return GreedyUPolicy()
    if key == GREEDY_U_H1:
        return OneStepGreedyUPolicy()
    if key.startswith("fixed_k_") and key[len("fixed_k_"):].isdigit():
        return FixedKPolicy(int(key[len("fixed_k_"):]))
    if key in _REGISTERED:
        return _checked(key, _REGISTERED[key]())
    plugins = plugin_methods()
    if key in plugins:
        return _checked(key, plugins[key].load()())
    if ":" in key:
        module, _, name = key.partition(":")
        try:
            factory = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError) as err:
            raise ValueError(f"method {key!r}: cannot import {name!r} from {module!r} ({err})"
                             ) from None
        return _checked(key, factory())
    raise ValueError(f"unknown method {key!r}; known: {', '.join(METHODS)}, {GREEDY_U_H1}, "
                     f"fixed_k_<k>, "
                     f"registered {sorted(_REGISTERED)} or 'package.module:factory'")


def _checked(key: str, policy: Any) -> Policy:
    if not callable(getattr(policy, "decide", None)):
        raise ValueError(f"method {key!r}: its factory returned {policy!r}, which has no "
                         "decide(plan, mean, desired_next, rng, config) method")
    return policy
