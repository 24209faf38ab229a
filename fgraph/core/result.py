"""What a run of a compiled program returns: beliefs, messages, decisions, convergence.

Everything is handed back in fgraph's public, batch-first containers
(:class:`fgraph.gaussian.MomentGaussian`, :class:`~fgraph.gaussian.CanonicalGaussian`,
:class:`fgraph.categorical.Categorical`, the Evidence clamps), as numpy arrays. An array
shared by the whole batch (e.g. an LGSSM's covariances when the matrices have no batch
dimensions) comes back without batch dimensions and broadcasts against the others.
Gaussian beliefs are in moment form when proper, canonical form otherwise.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from fgraph.categorical import Categorical as PublicCategorical
from fgraph.core import messages as M
from fgraph.core.checks import incomplete_belief
from fgraph.core.messages_vmp import (
    GammaBelief,
    PrecisionMessage,
    WishartBelief,
    to_public_precision,
)
from fgraph.core.missing import PartialPointMass
from fgraph.core.stacking import concat, stack, stack_fields, take
from fgraph.factors.evidence import PointMass as PublicPointMass
from fgraph.factors.evidence import one_hot
from fgraph.gaussian import CanonicalGaussian, MomentGaussian, as_moment
from fgraph.variables import PrecisionVariable

__all__ = ["NotConverged", "Result", "to_public_message"]


class NotConverged(UserWarning):
    """An iterated schedule stopped at ``max_iter`` sweeps before its messages converged."""


def _public_array(a: Any, batch: tuple[int, ...]) -> np.ndarray:
    """Compiled layout ``([n,] *core, b)`` to batch-first ``(*batch, [n,] *core)`` (no batch
    dimensions when ``b == 1`` and the batch is not a single element)."""
    a = np.asarray(a)
    if a.shape[-1] == 1 and int(np.prod(batch)) != 1:
        return a[..., 0]
    a = np.moveaxis(a, -1, 0)
    return a.reshape((*batch, *a.shape[1:])) if batch else a[0]


def to_public_message(var: Any, m: Any, batch: tuple[int, ...]) -> Any:
    """A compiled-layout message (or a stack of them) in fgraph's public containers."""

    def arr(a: Any, core: int) -> np.ndarray:
        return _public_array(a, batch)

    if isinstance(m, M.Moment):
        return MomentGaussian(arr(m.mean, 1), arr(m.cov, 2))
    if isinstance(m, M.Canonical):
        return CanonicalGaussian(arr(m.eta, 1), arr(m.prec, 2))
    if isinstance(m, M.PointMass):
        v = arr(m.value, 1)
        return PublicPointMass(v, np.zeros((v.shape[-1], v.shape[-1])))
    if isinstance(m, PartialPointMass):  # missing entries back as NaN
        v = np.where(arr(m.observed, 1) > 0, arr(m.value, 1), np.nan)
        return PublicPointMass(v, np.zeros((v.shape[-1], v.shape[-1])))
    if isinstance(m, M.OneHot):
        return one_hot(var, arr(m.index, 0))
    if isinstance(m, M.Categorical):
        return PublicCategorical(var.support, arr(m.log_p, 1))
    if isinstance(m, PrecisionMessage):
        return to_public_precision(m, arr)
    raise TypeError(f"unknown message {m!r}")


class Result:
    """What one run produced (see the module docstring)."""

    def __init__(self, program: Any, out: dict[str, Any], meta: dict[str, Any],
                 batch: tuple[int, ...]) -> None:
        self._program = program
        self._out = out
        self._batch = batch
        self.iterations = int(np.asarray(out["iterations"]))
        if program.schedule.iterative:
            self.converged: bool | None = bool(float(np.asarray(out["delta"]))
                                               <= (program.schedule.tol or 0.0))
            if not self.converged and program.schedule.tol is not None \
                    and program.schedule.tol > 0:
                warnings.warn(NotConverged(
                    f"graph '{program.graph.name}': belief propagation stopped after "
                    f"{self.iterations} sweeps without converging (last largest message "
                    f"change {float(np.asarray(out['delta'])):.3g} > tol "
                    f"{program.schedule.tol:g}); try damping"), stacklevel=3)
        else:
            self.converged = None
        self._group_of: dict[str, tuple[int, int]] = {}
        for gi, vs in enumerate(meta["belief_vars"]):
            for i, v in enumerate(vs):
                self._group_of[v] = (gi, i)
        self._refs = meta["refs"]
        self._stacked: dict[int, Any] = {}
        self._public_groups: dict[int, Any] = {}

    @property
    def program(self) -> Any:
        """The compiled program this result came from."""
        return self._program

    def free_energy(self) -> np.ndarray:
        """The free energy of this run's beliefs, one API for both kinds of run.

        A graph with precision variables (Gamma/Wishart, variational message passing) reports
        ``F = −ELBO`` of its mean-field beliefs (:mod:`fgraph.core.free_energy_vmp`); any other
        the Bethe free energy: exactly ``−log Z`` on a tree at the fixed point (the negative
        log evidence when variables are observed), the Bethe approximation on loopy graphs
        (:mod:`fgraph.core.free_energy`). Where it is undefined, a named error says which
        factor (:class:`~fgraph.core.free_energy.FreeEnergyUndefined`)."""
        if any(isinstance(v, PrecisionVariable) for v in self._program.graph.variables.values()):
            from fgraph.core.free_energy_vmp import vmp_free_energy

            return vmp_free_energy(self)
        from fgraph.core.free_energy import bethe_free_energy

        return bethe_free_energy(self)

    # ----- messages ------------------------------------------------------------------------
    def _compiled(self, slot: int) -> Any:
        if slot in self._out["slots"]:
            return self._out["slots"][slot]
        ref = self._refs.get(slot)
        if ref is None:
            return None
        b, j = ref
        import jax

        return jax.tree_util.tree_map(lambda a: np.asarray(a)[j], self._out["blocks"][b])

    def _public(self, slot: int, variable: str) -> Any:
        m = self._compiled(slot)
        return None if m is None else to_public_message(self._program.graph.variable(variable), m,
                                                 self._batch)

    def message(self, factor: str, variable: str) -> Any:
        """The message from ``factor`` to ``variable`` (ValueError if never computed)."""
        s = self._program.message_slots.get((factor, variable))
        m = None if s is None else self._public(s, variable)
        if m is None:
            raise ValueError(f"no message {factor} -> {variable} was computed by this schedule")
        return m

    @property
    def messages(self) -> dict[tuple[str, str], Any]:
        """Every factor→variable message computed (and the Evidence clamps)."""
        out = {}
        for (f, v), s in self._program.message_slots.items():
            m = self._public(s, v)
            if m is not None:
                out[(f, v)] = m
        return out

    def clamp(self, variable: str) -> Any:
        """The clamp on an observed or decided ``variable`` (a point mass or one-hot)."""
        s = self._program.clamp.get(variable)
        if s is None:
            self._program.graph.variable(variable)
            raise ValueError(f"variable '{variable}' is neither observed nor decided")
        return self._public(s, variable)

    @property
    def decisions(self) -> dict[str, Any]:
        """Decided values: the mode vector (Gaussian) or the label (discrete)."""
        out = {}
        for v, s in self._program.decisions:
            c = self._public(s, v)
            out[v] = c.mode() if isinstance(c, PublicCategorical) else c.mean
        return out

    def stacked(self, items: list[tuple[str, str] | str], field: str) -> np.ndarray:
        """Field ``field`` of the messages ``(factor, variable)`` or clamps (a variable name)
        in ``items``, broadcast to one batch and stacked after it: ``(..., len(items), *core)``."""
        return stack_fields([getattr(self.message(*it) if isinstance(it, tuple)
                                     else self.clamp(it), field) for it in items], field)

    # ----- beliefs -------------------------------------------------------------------------
    def _group(self, gi: int) -> tuple[Any, bool]:
        hit = self._stacked.get(gi)
        if hit is None:
            b, mom = self._out["beliefs"][gi]
            proper = mom is not None and all(
                np.isfinite(np.asarray(x)).all() for x in (mom.mean, mom.cov))
            hit = self._stacked[gi] = (mom if proper else b)
        return hit

    def _stacked_public(self, gi: int, var: Any) -> Any:
        hit = self._public_groups.get(gi)
        if hit is None:
            hit = self._public_groups[gi] = self._make_public(gi, var)
        return hit

    def _make_public(self, gi: int, var: Any) -> Any:
        out = to_public_message(var, self._group(gi), self._batch)
        if isinstance(out, MomentGaussian):
            return MomentGaussian(out.mean, _sym(out.cov))
        return out

    def belief(self, variable: str) -> Any:
        """Product of all messages into ``variable`` (its clamp if observed or decided)."""
        var = self._program.graph.variable(variable)
        if variable in self._program.clamp:
            return self.clamp(variable)
        incomplete_belief(self._program, variable)
        hit = self._group_of.get(variable)
        if hit is None:
            raise ValueError(f"no message reached variable '{variable}' in this schedule")
        gi, i = hit
        st = self._stacked_public(gi, var)
        return _take(st, i)

    def stacked_beliefs(self, variables: list[str]) -> Any:
        """The beliefs of ``variables`` stacked along a new last batch axis: a Gaussian with
        mean (..., n, d) and covariance (..., n, d, d), or a categorical (..., n, S).
        Each group of beliefs computed in one vectorised call is sliced, not rebuilt."""
        if not variables:
            raise ValueError("stacked_beliefs: needs at least one variable")
        graph = self._program.graph
        parts, order, singles = [], [], []
        by_group: dict[int, list[tuple[int, int]]] = {}
        for pos, v in enumerate(variables):
            incomplete_belief(self._program, v)
            hit = self._group_of.get(v)
            if hit is None:
                singles.append(pos)
            else:
                by_group.setdefault(hit[0], []).append((pos, hit[1]))
        for gi, items in by_group.items():
            st = self._stacked_public(gi, graph.variable(variables[items[0][0]]))
            idx = [i for _, i in items]
            lo = idx[0]
            sel = slice(lo, lo + len(idx)) if idx == list(range(lo, lo + len(idx))) else \
                np.asarray(idx)
            parts.append(_take(st, sel))
            order.extend(p for p, _ in items)
        if singles:
            parts.append(stack([self.belief(variables[p]) for p in singles]))
            order.extend(singles)
        kinds = {type(p).__name__ for p in parts}
        if len(kinds) > 1:
            parts = [p if isinstance(p, PublicCategorical) else _as_moment_public(p)
                     for p in parts]
        if len(parts) == 1:
            return parts[0]
        out = concat(parts)
        return take(out, np.argsort(np.asarray(order)))


def _sym(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def _as_moment_public(p: Any) -> Any:
    return MomentGaussian(p.mean, p.cov) if isinstance(p, MomentGaussian) else as_moment(p)


def _take(st: Any, i: Any) -> Any:
    """Element(s) ``i`` of a stacked public message (the stack axis precedes the core)."""
    if isinstance(st, PublicCategorical):
        return PublicCategorical(st.support, st.log_p[..., i, :])
    if hasattr(st, "index") and getattr(st, "index", None) is not None:
        return type(st)(st.support, st.log_p[..., i, :], st.index[..., i])
    if isinstance(st, CanonicalGaussian):
        return CanonicalGaussian(st.eta[..., i, :], st.prec[..., i, :, :])
    if isinstance(st, GammaBelief | WishartBelief):
        return st.take(i)
    cls = type(st)
    return cls(st.mean[..., i, :], st.cov[..., i, :, :] if st.cov.ndim >= 3 else st.cov)

