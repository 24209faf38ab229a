"""Lowering a compiled schedule's steps to the ops of a fused program (see :mod:`fgraph.fusion`).

A message's layout in the workspace follows its form (moment, canonical, point mass,
categorical, one-hot; :mod:`fgraph.fusion_vm`). Each step is lowered by its rule: the rules with
inputs through :data:`LOWERINGS` (keyed by the rule function; :func:`register_lowering` adds
one), the messages of parameters alone (priors, clamps) as loads into their slots, the engine's
products and ``Decide`` steps by the forms of their inputs. A lowering raises
:class:`FusionError` where it has no op for the forms or dimensions it meets.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from fgraph import engine
from fgraph import fusion_vm as vm
from fgraph.categorical import Categorical
from fgraph.factors import linear_gaussian, switching_observation
from fgraph.factors.evidence import OneHot, PointMass
from fgraph.gaussian import CanonicalGaussian, MomentGaussian
from fgraph.variables import DiscreteVariable

__all__ = ["LOWERINGS", "FusionError", "Layout", "Lowering", "const", "lower_decide",
           "lower_product", "register_lowering"]


class FusionError(ValueError):
    """A schedule step that has no fused lowering (the engine runs such schedules)."""


class Layout:
    """Where one message lives in the workspace, and its form: ``kind`` is ``"moment"``,
    ``"canonical"``, ``"point"``, ``"categorical"`` or ``"one_hot"``."""

    __slots__ = ("dim", "kind", "row", "size", "support")

    def __init__(self, kind: str, dim: int, row: int, support: Any = None) -> None:
        self.kind, self.dim, self.row, self.support = kind, dim, row, support
        self.size = dim + dim * dim if kind in ("moment", "canonical") else (
            1 if kind == "one_hot" else dim)


def _form(msg: Any) -> tuple[str, int, Any]:
    """(kind, dim, support) of a message, as the engine's rules returned it."""
    cls = msg.__class__
    if cls is PointMass:
        return "point", msg.mean.shape[-1], None
    if cls is MomentGaussian:
        return "moment", msg.mean.shape[-1], None
    if cls is CanonicalGaussian:
        return "canonical", msg.eta.shape[-1], None
    if cls is OneHot:
        return "one_hot", len(msg.support), msg.support
    if cls is Categorical:
        return "categorical", len(msg.support), msg.support
    raise FusionError(f"a {cls.__name__} message has no fused layout")


#: the attributes of :func:`_fields` by kind, where they are the message's own arrays
_FIELD_NAMES = {"moment": ("mean", "cov"), "canonical": ("eta", "prec"), "point": ("mean",),
                "categorical": ("log_p",)}


def _fields(kind: str, msg: Any) -> tuple[tuple[np.ndarray, int], ...]:
    """A message's arrays in layout order, with their core ndims."""
    if kind == "moment":
        return (msg.mean, 1), (msg.cov, 2)
    if kind == "canonical":
        return (msg.eta, 1), (msg.prec, 2)
    if kind == "point":
        return ((msg.mean, 1),)
    if kind == "one_hot":
        return ((np.asarray(msg.index, dtype=np.float64), 0),)
    return ((msg.log_p, 1),)


class Lowering:
    """The state of lowering one program: workspace rows, parameters, ops."""

    def __init__(self, program: engine.Program) -> None:
        self.program = program
        self.rows = vm.SCRATCH
        self.layouts: dict[int, Layout] = {}
        #: (getter, core ndim, size, workspace row, row of the value it belongs to)
        self.params: list[tuple[Callable[[list[Any]], np.ndarray], int, int, int, int]] = []
        self.current: Any = None  # the traced output message of the step being lowered
        self._param_rows: dict[tuple, int] = {}
        self.ops: list[list[int]] = []

    def alloc(self, size: int) -> int:
        row, self.rows = self.rows, self.rows + size
        return row

    def layout(self, slot: int) -> Layout:
        return self.layouts[slot]

    def output(self, slot: int) -> Layout:
        """Fresh rows for the current step's output slot, laid out as the traced message of this
        step (``current``). Every write gets its own rows (a slot written twice, as the
        observation's message to x in the backward and the forward pass, has two versions), so
        a value computed once for the whole batch is never overwritten by a per-element one."""
        kind, dim, support = _form(self.current)
        lay = Layout(kind, dim, 0, support)
        lay.row = self.alloc(lay.size)
        self.layouts[slot] = lay
        return lay

    def temp(self, kind: str, dim: int) -> Layout:
        lay = Layout(kind, dim, 0)
        lay.row = self.alloc(lay.size)
        return lay

    def param(self, key: tuple, get: Callable[[list[Any]], np.ndarray], core: int,
              size: int) -> int:
        """The workspace row of a parameter ``get(prepared)`` (core ndim ``core``, ``size``
        floats), loaded once per run (shared) or per element (batched)."""
        row = self._param_rows.get(key)
        if row is None:
            row = self._param_rows[key] = self.alloc(size)
            self.params.append((get, core, size, row, row))
        return row

    def emit(self, name: str, out: int, *args: int) -> None:
        row = [vm.OPS[name], out, *args]
        self.ops.append(row + [0] * (vm.WIDTH - len(row)))

    def as_moment(self, lay: Layout) -> Layout:
        if lay.kind in ("moment", "point"):
            return lay
        if lay.kind == "canonical" and lay.dim == 2:
            out = self.temp("moment", 2)
            self.emit("to_moment2", out.row, lay.row)
            return out
        raise FusionError(f"no fused moment form of a {lay.kind} message of dimension {lay.dim}")


def const(low: Lowering, fi: int, fn: Callable, out: int, msg: Any) -> None:
    """A message of the parameters alone (a prior, a clamp): its arrays are loaded into the
    slot's rows each run."""
    kind, dim, support = _form(msg)
    lay = Layout(kind, dim, 0, support)
    lay.row = low.alloc(lay.size)
    low.layouts[out] = lay
    row = lay.row
    for j, (arr, core) in enumerate(_fields(kind, msg)):
        size = int(np.prod(arr.shape[arr.ndim - core:], dtype=int))
        name = _FIELD_NAMES.get(kind, (None, None))[j]
        if name is not None:  # an attribute of the message, read directly
            def get(prep, fi=fi, fn=fn, name=name, cls=msg.__class__):
                m = fn(prep[fi])
                return getattr(m, name) if m.__class__ is cls else None  # None: another form
        else:
            def get(prep, fi=fi, fn=fn, j=j, kind=kind, cls=msg.__class__):
                m = fn(prep[fi])
                return _fields(kind, m)[j][0] if m.__class__ is cls else None
        get.factor = fi if fi >= 0 else None
        low.params.append((get, core, size, row, lay.row))
        row += size


def _field(fi: int, *path: Any) -> Callable[[list[Any]], np.ndarray]:
    """A getter of ``prep[fi].<path>`` (attribute names; ints index tuples); the common
    paths (one or two attributes, an attribute and an index) without a loop."""
    if len(path) == 1 and isinstance(path[0], str):
        name = path[0]

        def get(prep):
            return getattr(prep[fi], name)
    elif len(path) == 2 and isinstance(path[0], str):
        first, second = path
        if isinstance(second, int):
            def get(prep):
                return getattr(prep[fi], first)[second]
        else:
            def get(prep):
                return getattr(getattr(prep[fi], first), second)
    else:
        def get(prep):
            v = prep[fi]
            for p in path:
                v = v[p] if isinstance(p, int) else getattr(v, p)
            return v
    get.factor = fi
    return get


def _lower_linear_to_input(low: Lowering, fi: int, fn: Callable, ins: list[int],
                           out: int, prep: Any) -> None:
    """:func:`fgraph.factors.linear_gaussian.to_input` of a two-input factor (4-D output;
    inputs of dimensions 4 and 2): the other input's message absorbed, then the pull-back."""
    i = fn.args[0]
    if len(ins) != 2 or len(prep.matrices) != 2:
        raise FusionError("a linear-Gaussian pull-back is fused for two inputs only")
    j = 1 - i
    A_i, A_j = prep.matrices[i], prep.matrices[j]
    dims = (A_i.shape[-2], A_i.shape[-1], A_j.shape[-1])
    if dims not in ((4, 4, 2), (4, 2, 4)):
        raise FusionError(f"a linear-Gaussian pull-back of dimensions {dims} is not fused")
    y, other = low.layout(ins[0]), low.as_moment(low.layout(ins[1]))
    if other.kind == "point":
        raise FusionError("a pull-back with a point-mass input is not fused")
    res = low.output(out)
    if res.kind != "canonical" or y.kind not in ("canonical", "moment"):
        raise FusionError("a pull-back from a non-Gaussian message is not fused")
    Ai = low.param((fi, "A", i), _field(fi, "matrices", i), 2, A_i.size)
    Aj = low.param((fi, "A", j), _field(fi, "matrices", j), 2, A_j.size)
    N = low.param((fi, "noise"), _field(fi, "noise_cov"), 2, dims[0] ** 2)
    b = low.param((fi, "offset"), _field(fi, "offset"), 1, dims[0])
    tag = "".join(map(str, dims))
    form = "c" if y.kind == "canonical" else "m"
    low.emit(f"pull_back_{form}{tag}", res.row, y.row, other.row, Ai, Aj, N, b)


def _lower_linear_to_output(low: Lowering, fi: int, fn: Callable, ins: list[int],
                            out: int, prep: Any) -> None:
    """:func:`fgraph.factors.linear_gaussian.to_output` of a moment 4-D state and a
    point-mass 2-D control (the prediction under u*)."""
    if len(ins) != 2:
        raise FusionError("a linear-Gaussian prediction is fused for two inputs only")
    x, u = low.layout(ins[0]), low.layout(ins[1])
    A, B = prep.matrices
    if (x.kind, u.kind, A.shape[-2:], B.shape[-2:]) != ("moment", "point", (4, 4), (4, 2)):
        raise FusionError("a linear-Gaussian prediction is fused for a moment 4-D input and a "
                          "point-mass 2-D input")
    res = low.output(out)
    rows = (low.param((fi, "A", 0), _field(fi, "matrices", 0), 2, 16),
            low.param((fi, "A", 1), _field(fi, "matrices", 1), 2, 8),
            low.param((fi, "noise"), _field(fi, "noise_cov"), 2, 16),
            low.param((fi, "offset"), _field(fi, "offset"), 1, 4))
    low.emit("push_point", res.row, x.row, u.row, *rows)


def _switching_params(low: Lowering, fi: int, prep: Any) -> tuple[int, int, int]:
    table, core = prep.kernel_table
    if core != 2 or prep.C.shape != (2, 4):
        raise FusionError("the switching observation is fused for diagonal Σₖ, y 2-D, x 4-D")
    K = table.shape[-2]
    return (low.param((fi, "table"), _field(fi, "kernel_table", 0), 2, 2 * K),
            low.param((fi, "C"), _field(fi, "C"), 2, 8),
            low.param((fi, "null"), _field(fi, "null_dense"), 2, 16))


def _lower_switching_to_x(low: Lowering, fi: int, fn: Callable, ins: list[int], out: int,
                          prep: Any) -> None:
    """:func:`fgraph.factors.switching_observation.to_x`, collapsed (message ⑤)."""
    if isinstance(fn, partial) and not fn.keywords.get("collapse", True):
        raise FusionError("the uncollapsed mixture message has no fused layout")
    y, k = low.as_moment(low.layout(ins[0])), low.layout(ins[1])
    table, C, null = _switching_params(low, fi, prep)
    res = low.output(out)
    if y.kind != "moment" or y.dim != 2 or res.kind != "canonical":
        raise FusionError("the switching observation's message to x is fused for a 2-D moment "
                          "message on y")
    K = len(k.support)
    if K >= vm.SCRATCH:  # counts among the operands stay below the first value's row
        raise FusionError(f"a support of {K} labels is too large to fuse (< {vm.SCRATCH})")
    if k.kind == "one_hot":
        low.emit("lift_index", res.row, y.row, k.row, table, C, null, K)
        return
    weights = low.temp("categorical", K)  # run once per call where the message on k is shared
    low.emit("softmax", weights.row, k.row, K)
    low.emit("lift_weights", res.row, y.row, weights.row, table, C, null, K)


def _lower_switching_to_k(low: Lowering, fi: int, fn: Callable, ins: list[int], out: int,
                          prep: Any) -> None:
    """:func:`fgraph.factors.switching_observation.to_k` (the per-k evidence ⑧)."""
    y, x = low.as_moment(low.layout(ins[0])), low.layout(ins[1])
    if x.kind != "moment" or x.dim != 4 or y.kind != "moment" or y.dim != 2:
        raise FusionError("the switching observation's message to k is fused for moment "
                          "messages on x (4-D) and y (2-D)")
    table, C, _ = _switching_params(low, fi, prep)
    res = low.output(out)
    low.emit("evidence", res.row, x.row, y.row, table, C, res.dim)


def lower_product(low: Lowering, ins: list[int], out: int) -> None:
    """The engine's variable→factor product (:func:`fgraph.products.multiply`)."""
    lays = [low.layout(s) for s in ins]
    kinds = [lay.kind for lay in lays]
    res = low.output(out)
    if all(k == "categorical" for k in kinds) or all(k == "canonical" for k in kinds):
        acc = lays[0]
        for j, lay in enumerate(lays[1:], start=1):
            target = res if j == len(lays) - 1 else low.temp(acc.kind, acc.dim)
            low.emit("add", target.row, acc.row, lay.row, acc.size)
            acc = target
        return
    if len(lays) == 2 and sorted(kinds) in (["canonical", "moment"], ["moment", "moment"]):
        mo = lays[0] if kinds[0] == "moment" else lays[1]
        ca = lays[1] if mo is lays[0] else lays[0]
        if ca.kind == "moment":  # a second moment message enters in canonical form
            if ca.dim != 4:
                raise FusionError("a moment × moment product is fused in dimension 4 only")
            conv = low.temp("canonical", 4)
            low.emit("to_canonical4", conv.row, ca.row)
            ca = conv
        if mo.dim not in (2, 4):
            raise FusionError(f"a Gaussian product of dimension {mo.dim} is not fused")
        low.emit(f"fuse{mo.dim}", res.row, mo.row, ca.row)
        return
    raise FusionError(f"a product of {kinds} messages is not fused")


def lower_decide(low: Lowering, var: Any, spec: int, out: int) -> None:
    belief = low.layout(spec)
    res = low.output(out)
    if isinstance(var, DiscreteVariable):
        if belief.kind != "categorical":
            raise FusionError(f"deciding '{var.name}' from a {belief.kind} belief is not fused")
        low.emit("argmax", res.row, belief.row, belief.dim)
    elif belief.kind == "canonical" and belief.dim == 2:
        low.emit("mode_canonical2", res.row, belief.row)
    elif belief.kind in ("moment", "point"):
        low.emit("mode_moment", res.row, belief.row, belief.dim)
    else:
        raise FusionError(f"deciding '{var.name}' from a {belief.kind} belief is not fused")


#: lowerings of rules with inputs, by rule function (a partial's ``func``):
#: ``lower(lowering, factor_index, fn, input_slots, output_slot, prepared)``
LOWERINGS: dict[Callable, Callable] = {
    linear_gaussian.to_input: _lower_linear_to_input,
    linear_gaussian.to_output: _lower_linear_to_output,
    switching_observation.to_x: _lower_switching_to_x,
    switching_observation.to_k: _lower_switching_to_k,
}


def register_lowering(rule: Callable, lower: Callable) -> None:
    """Register the fused lowering of a rule function (see :data:`LOWERINGS`)."""
    LOWERINGS[rule] = lower
