"""A compiled program as a pure JAX function of chosen per-call parameters.

:meth:`fgraph.core.Program.function` (this module's :class:`PureProgram`) is the program
in the form dynamax exposes its filters: a pure function of arrays, with every parameter
that is not chosen closed over as a constant, no validation per call, and no Python work
after tracing. It composes with ``jax.jit``, ``jax.vmap``, ``jax.grad`` and the caller's own
``jax.numpy`` code (a model's read-out of decisions, an objective on the beliefs) inside one
compiled call::

    f = program.function({"prior": ("mean",), "y": ("value",)})
    step = fgraph.core.jit(lambda m0, y: f({"prior": {"mean": m0}, "y": {"value": y}}).beliefs)

**Inputs** are fgraph's public, batch-first arrays ``(*batch, *core)`` (a series
``(*batch, N, *core)``), keyed by factor, tie or series name and then by the family's array
names (:mod:`fgraph.core.families`; e.g. a ``GaussianPrior``'s ``mean`` and ``cov`` or
``precision``, a ``LinearGaussian``'s ``matrices`` and ``noise_cov``, a
``SwitchingGaussianObservation``'s dense ``table (K, dy, dy)``). The batch shape is the
broadcast of the inputs' leading dimensions, static per trace (so ``jax.jit`` compiles once
per batch shape, and under ``jax.vmap`` each element has none).

**Outputs** (:class:`Outputs`) are in the compiled layout of :mod:`fgraph.core.messages`:
static axes first, then one batch axis of size ``B = prod(batch)``, or 1 where a message is
shared by the whole batch (it broadcasts); :func:`fgraph.core.messages.to_public` converts
an array back to batch-first. ``status`` holds, per batch element, the index of the first
step whose message was not finite (``OK`` where none); :meth:`PureProgram.check` raises the
named :class:`~fgraph.core.backend.NonFiniteMessage` outside the traced code.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from fgraph.core.backend import OK, execute, raise_nonfinite
from fgraph.core.families import adapter
from fgraph.core.params import batch_shape_of, compiled_arrays, prepare

__all__ = ["OK", "Outputs", "PureProgram"]


class Outputs(NamedTuple):
    """What one call of a :class:`PureProgram` returns (a pytree; compiled layout)."""

    #: every factor→variable message computed (and the Evidence clamps), by (factor, variable);
    #: the latest one where a schedule sends a message twice
    messages: dict[tuple[str, str], Any]
    #: the clamps of the decided variables (a PointMass or a OneHot), by variable
    decisions: dict[str, Any]
    #: the beliefs of the variables that are neither observed nor decided, by variable:
    #: Gaussian ones in moment form (``Moment``; NaN where a belief is improper, whose
    #: canonical form is the product of the messages), discrete ones as ``Categorical``
    beliefs: dict[str, Any]
    #: the parameters the run used, compiled, by factor, tie or series name
    params: dict[str, dict[str, Any]]
    #: per batch element ``(B,)``: the first non-finite step's index, or :data:`OK`
    status: Any


class PureProgram:
    """``program`` as a pure function of the arrays named in ``params`` (see the module
    docstring): ``params`` maps a factor, tie or series name to the array names a call
    supplies; unknown names raise ``ValueError`` here, not per call."""

    def __init__(self, program: Any, params: Mapping[str, Iterable[str]]) -> None:
        self.program = program
        self._base, _ = prepare(program, None, check=False)  # the declared parameters
        g = program.graph
        self.params: dict[str, tuple[str, ...]] = {}
        self._where: dict[str, tuple[str, Any]] = {}
        for name, keys in params.items():
            if name in program.ties:
                kind, member = "t", program.ties[name][0]
            elif name in program.series:
                kind, member = "s", program.series[name][0]
            elif name in g.factors:
                f = g.factors[name]
                if f.tie is not None or f.series is not None:
                    group = f.tie if f.tie is not None else f.series[0]
                    raise ValueError(f"function: factor '{name}' belongs to tie or series "
                                     f"'{group}'; name '{group}'")
                kind, member = "f", name
            else:
                raise ValueError(f"function: graph '{g.name}' has no factor, tie or series "
                                 f"'{name}'")
            keys = (keys,) if isinstance(keys, str) else tuple(keys)
            known = self._base[kind][name]
            for key in keys:
                if key not in known:
                    raise ValueError(f"function: '{name}' has no array '{key}'; its arrays: "
                                     f"{sorted(known)}")
            self.params[name] = keys
            self._where[name] = (kind, adapter(g.factors[member]))

    def batch_shape(self, values: Mapping[str, Mapping[str, Any]]) -> tuple[int, ...]:
        """The batch shape of a call's ``values`` (the broadcast of their leading dims)."""
        shapes = []
        for name, keys in self.params.items():
            kind, ad = self._where[name]
            arrays = {key: values[name][key] for key in keys}
            shapes.append(batch_shape_of(arrays, ad.cores, 1 if kind == "s" else 0))
        return tuple(np.broadcast_shapes(*shapes)) if shapes else ()

    def __call__(self, values: Mapping[str, Mapping[str, Any]]) -> Outputs:
        """Run the program on ``values`` (traceable: no validation, no host round trip)."""
        missing = [(n, k) for n, keys in self.params.items() for k in keys
                   if n not in values or k not in values[n]]
        if missing:
            raise ValueError(f"function: values lack {missing}")
        tree = {kind: dict(group) for kind, group in self._base.items()}
        for name, keys in self.params.items():
            kind, _ = self._where[name]
            arrays = dict(tree[kind][name])
            for key in keys:
                arrays[key] = _as_array(values[name][key])
            tree[kind][name] = arrays
        batch = self.batch_shape(values)
        out = execute(self.program, batch, tree, jit=True)
        g, program = self.program.graph, self.program

        def take(slot: int) -> Any:
            if slot in out["slots"]:
                return out["slots"][slot]
            b, j = out["refs"][slot]
            return jax.tree_util.tree_map(lambda a: a[j], out["blocks"][b])

        messages = {fv: take(s) for fv, s in program.message_slots.items()
                    if s in out["slots"] or s in out["refs"]}
        decisions = {v: take(s) for v, s in program.decisions}
        beliefs = {}
        for vs, (b, mom) in zip(out["belief_vars"], out["beliefs"]):
            group = b if mom is None else mom
            for i, v in enumerate(vs):
                beliefs[v] = jax.tree_util.tree_map(lambda a, i=i: a[i], group)
        params = {}
        for kind, group in tree.items():
            for name, arrays in group.items():
                member = (name if kind == "f" else program.ties[name][0] if kind == "t"
                          else program.series[name][0])
                params[name] = compiled_arrays(arrays, adapter(g.factors[member]).cores, batch,
                                               series=kind == "s")
        return Outputs(messages, decisions, beliefs, params, out["status"])

    def check(self, status: Any, batch: tuple[int, ...] = ()) -> None:
        """Raise :class:`~fgraph.core.backend.NonFiniteMessage` naming the factor, the edge
        and the batch element (of ``batch``) if ``status`` reports a non-finite message
        (call it on a concrete ``status``, after the traced function returned)."""
        raise_nonfinite(self.program, np.asarray(status), batch)


def _as_array(a: Any) -> Any:
    a = jnp.asarray(a)
    return a.astype(jnp.float64) if jnp.issubdtype(a.dtype, jnp.floating) else a
