"""Fused programs: a compiled schedule run as one compiled pass over the batch (numba).

:meth:`fgraph.engine.Program.run` calls one Python rule per step. For a small message (a 4-D
state) a step's Python (the rule's dispatch, the checks, wrapping the result) costs more than
its algebra, and for a large batch each step streams every message of the batch through
memory. :class:`FusedProgram` lowers the same steps, in the same order, to ops of a small
compiled interpreter (:mod:`fgraph.fusion_vm`): the whole schedule then runs in one call,
element by element of the batch, with every message of an element in one workspace that stays
in cache. The messages are the same sum-product messages (the ops are the rules' closed forms;
tested against the engine's run to 1e-12).

Lowering needs each message's form (moment, canonical, point mass, categorical, one-hot), which
the rules choose from their inputs' forms: :class:`FusedProgram` runs the engine once on
example parameters to see them, then lowers each step by its rule (the registry
:data:`LOWERINGS`, extensible with :func:`register_lowering`). A step with no lowering raises
:class:`FusionError` naming it; callers keep the engine for such schedules. A run whose
parameters do not fit the lowered layout (another form or size), or whose ops meet a matrix that
is not positive definite, returns ``None``; the caller re-runs the engine, which computes the
result or raises the rules' named errors.

Only the messages named in ``keep`` (and the decisions) are copied out of the workspace; a
:class:`FusedResult` answers :meth:`~FusedResult.message` for those and for parameter-only
messages (priors, evidence), and :meth:`~FusedResult.clamp` for the decisions.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from functools import partial
from typing import Any

import numpy as np

from fgraph import engine
from fgraph import fusion_vm as vm
from fgraph.categorical import Categorical
from fgraph.factors import linear_gaussian, switching_observation
from fgraph.factors.evidence import OneHot, PointMass, one_hot, point_mass_of
from fgraph.gaussian import CanonicalGaussian, MomentGaussian
from fgraph.result import stack_fields
from fgraph.variables import DiscreteVariable

__all__ = ["LOWERINGS", "FusedProgram", "FusedResult", "FusionError", "register_lowering"]


class FusionError(ValueError):
    """A schedule step that has no fused lowering (the engine runs such schedules)."""


# --------------------------------------------------------------------------- layouts


class _Layout:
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


# --------------------------------------------------------------------------- lowering


class _Lowering:
    """The state of lowering one program: workspace rows, parameters, ops."""

    def __init__(self, program: engine.Program, msgs: list[Any]) -> None:
        self.program = program
        self.msgs = msgs
        self.rows = vm.SCRATCH
        self.layouts: dict[int, _Layout] = {}
        self.params: list[tuple[Callable[[list[Any]], np.ndarray], int, int, int]] = []
        self._param_rows: dict[tuple, int] = {}
        self.ops: list[list[int]] = []

    def alloc(self, size: int) -> int:
        row, self.rows = self.rows, self.rows + size
        return row

    def layout(self, slot: int) -> _Layout:
        return self.layouts[slot]

    def output(self, slot: int) -> _Layout:
        """The layout of a step's output slot, from the traced message (rows allocated once)."""
        lay = self.layouts.get(slot)
        kind, dim, support = _form(self.msgs[slot])
        if lay is None:
            lay = _Layout(kind, dim, 0, support)
            lay.row = self.alloc(lay.size)
            self.layouts[slot] = lay
        elif (lay.kind, lay.dim) != (kind, dim):
            raise FusionError(f"message slot {slot} changes form ({lay.kind} → {kind})")
        return lay

    def temp(self, kind: str, dim: int) -> _Layout:
        lay = _Layout(kind, dim, 0)
        lay.row = self.alloc(lay.size)
        return lay

    def param(self, key: tuple, get: Callable[[list[Any]], np.ndarray], core: int,
              size: int) -> int:
        """The workspace row of a parameter ``get(prepared)`` (core ndim ``core``, ``size``
        floats), loaded once per run (shared) or per element (batched)."""
        row = self._param_rows.get(key)
        if row is None:
            row = self._param_rows[key] = self.alloc(size)
            self.params.append((get, core, size, row))
        return row

    def emit(self, name: str, out: int, *args: int) -> None:
        row = [vm.OPS[name], out, *args]
        self.ops.append(row + [0] * (vm.WIDTH - len(row)))

    def as_moment(self, lay: _Layout) -> _Layout:
        if lay.kind in ("moment", "point"):
            return lay
        if lay.kind == "canonical" and lay.dim == 2:
            out = self.temp("moment", 2)
            self.emit("to_moment2", out.row, lay.row)
            return out
        raise FusionError(f"no fused moment form of a {lay.kind} message of dimension {lay.dim}")


def _const(low: _Lowering, fi: int, fn: Callable, out: int, msg: Any) -> None:
    """A message of the parameters alone (a prior, a clamp): its arrays are loaded into the
    slot's rows each run."""
    kind, dim, support = _form(msg)
    lay = _Layout(kind, dim, 0, support)
    lay.row = low.alloc(lay.size)
    low.layouts[out] = lay
    row = lay.row
    for j, (arr, core) in enumerate(_fields(kind, msg)):
        size = int(np.prod(arr.shape[arr.ndim - core:], dtype=int))

        def get(prep, fi=fi, fn=fn, j=j, kind=kind, cls=msg.__class__):
            m = fn(prep[fi])
            return _fields(kind, m)[j][0] if m.__class__ is cls else None  # None: another form
        get.factor = fi if fi >= 0 else None
        low.params.append((get, core, size, row))
        row += size


def _field(fi: int, *path: Any) -> Callable[[list[Any]], np.ndarray]:
    """A getter of ``prep[fi].<path>`` (attribute names; ints index tuples)."""
    def get(prep):
        v = prep[fi]
        for p in path:
            v = v[p] if isinstance(p, int) else getattr(v, p)
        return v
    get.factor = fi
    return get


def _lower_linear_to_input(low: _Lowering, fi: int, fn: Callable, ins: list[int],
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


def _lower_linear_to_output(low: _Lowering, fi: int, fn: Callable, ins: list[int],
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


def _switching_params(low: _Lowering, fi: int, prep: Any) -> tuple[int, int, int]:
    table, core = prep.kernel_table
    if core != 2 or prep.C.shape != (2, 4):
        raise FusionError("the switching observation is fused for diagonal Σₖ, y 2-D, x 4-D")
    K = table.shape[-2]
    return (low.param((fi, "table"), _field(fi, "kernel_table", 0), 2, 2 * K),
            low.param((fi, "C"), _field(fi, "C"), 2, 8),
            low.param((fi, "null"), _field(fi, "null_dense"), 2, 16))


def _lower_switching_to_x(low: _Lowering, fi: int, fn: Callable, ins: list[int], out: int,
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
    if K > vm.SCRATCH:
        raise FusionError(f"a support of {K} labels exceeds the fused scratch ({vm.SCRATCH})")
    low.emit("lift_index" if k.kind == "one_hot" else "lift_weights", res.row, y.row, k.row,
             table, C, null, K)


def _lower_switching_to_k(low: _Lowering, fi: int, fn: Callable, ins: list[int], out: int,
                          prep: Any) -> None:
    """:func:`fgraph.factors.switching_observation.to_k` (the per-k evidence ⑧)."""
    y, x = low.as_moment(low.layout(ins[0])), low.layout(ins[1])
    if x.kind != "moment" or x.dim != 4 or y.kind != "moment" or y.dim != 2:
        raise FusionError("the switching observation's message to k is fused for moment "
                          "messages on x (4-D) and y (2-D)")
    table, C, _ = _switching_params(low, fi, prep)
    res = low.output(out)
    low.emit("evidence", res.row, x.row, y.row, table, C, res.dim)


def _lower_product(low: _Lowering, ins: list[int], out: int) -> None:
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


def _lower_decide(low: _Lowering, var: Any, spec: int, out: int) -> None:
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


def _trace(program: engine.Program, updates: Mapping | None) -> tuple[list[Any], list[Any]]:
    """The engine's run on ``updates`` with every message kept (no product released)."""
    prep = program.prepared(updates, check=True)
    prep.append(None)
    msgs: list[Any] = [None] * program.n_slots
    for s, m in program._consts:
        msgs[s] = m
    for s, fi in program._evidence:
        msgs[s] = prep[fi].message
    engine._execute([(*st[:5], ()) for st in program.steps], msgs, prep)
    return msgs, prep


# --------------------------------------------------------------------------- the program


class FusedProgram:
    """A :class:`~fgraph.engine.Program` lowered to one compiled pass (see the module).

    ``example`` are engine updates whose messages have the forms later runs will have (the
    forms are fixed by the lowering); ``keep_messages`` the (factor, variable) messages and
    ``keep_clamps`` the decided variables (default: all decisions) that :meth:`run` returns.
    Raises :class:`FusionError` naming the first step that has no lowering.
    """

    def __init__(self, program: engine.Program, example: Mapping | None = None,
                 keep_messages: Iterable[tuple[str, str]] = (),
                 keep_clamps: Iterable[str] | None = None) -> None:
        if program.schedule.iterative:
            raise FusionError(f"graph '{program.graph.name}': an iterated schedule is not fused")
        self.program = program
        msgs, prep = _trace(program, example)
        low = _Lowering(program, msgs)
        self._static: dict[int, tuple[int, Callable]] = {}  # slot -> (factor, rule) of consts
        for s, m in program._consts:
            _const(low, -1, lambda _p, m=m: m, s, m)
        for s, fi in program._evidence:
            _const(low, fi, _clamp_message, s, msgs[s])
            self._static[s] = (fi, _clamp_message)
        names = program.factor_names
        for i, (fn, fi, specs, out, arity, _free) in enumerate(program.steps):
            try:
                if fi == -1:
                    if fn is engine._product_pair or fn is engine._product_step:
                        _lower_product(low, list(specs), out)
                    else:  # a Decide step: partial(_decide_step, var)
                        _lower_decide(low, fn.args[0], specs[0], out)
                    continue
                if arity == 0:
                    _const(low, fi, fn, out, msgs[out])
                    self._static[out] = (fi, fn)
                    continue
                base = fn.func if isinstance(fn, partial) else fn
                lower = LOWERINGS.get(base)
                if lower is None:
                    raise FusionError(f"rule {getattr(base, '__qualname__', base)!r} has no "
                                      "fused lowering")
                lower(low, fi, fn, list(specs), out, prep[fi])
            except FusionError as err:
                what = (f"factor '{names[fi]}'" if fi >= 0 else "a product or decision")
                raise FusionError(f"graph '{program.graph.name}', step {i} ({what}): {err}"
                                  ) from None
        self.size = low.rows
        self.ops = np.array(low.ops, dtype=np.int64).reshape(-1, vm.WIDTH)
        self._layouts = low.layouts
        self._build_template(low.params, prep)
        keep = [program.slot_of[(f, v)] for f, v in keep_messages]
        clamps = [v for v, _ in program.decisions] if keep_clamps is None else list(keep_clamps)
        keep += [program.final_clamp[v] for v in clamps]
        rows, col, self._columns = [], 0, {}
        for s in dict.fromkeys(keep):
            if s in self._static:
                continue
            lay = low.layouts[s]
            rows.append((lay.row, col, lay.size))
            self._columns[s] = (col, lay)
            col += lay.size
        self._keep = np.array(rows, dtype=np.int64).reshape(-1, 3)
        self._width = col
        self._gathers: dict[tuple, Any] = {}

    def _build_template(self, params: list, prep: list) -> None:
        """The workspace with every parameter that was shared in ``prep`` in place, and the
        parameters grouped by factor: a run reloads only the factors whose prepared
        parameters changed (updated ones), and of those only the arrays that changed."""
        self._template = np.zeros(self.size)
        self._template_prep = list(prep)
        self._template_arrays: list[Any] = []
        groups: dict[int, list] = {}
        for p, (get, core, size, row) in enumerate(params):
            fi = getattr(get, "factor", None)
            a = get(prep)
            if a.ndim == core and a.size == size:
                self._template[row:row + size] = np.asarray(a, np.float64).reshape(-1)
                self._template_arrays.append(a)
            else:
                self._template_arrays.append(None)
            groups.setdefault(fi, []).append((get, core, size, row, p))
        self._groups = list(groups.items())

    def _gather(self, items: list, field: str) -> tuple[np.ndarray, tuple] | bool:
        """The columns of ``out`` holding ``field`` of the kept ``items`` (``False`` if some
        item is not kept), cached."""
        prog, cols, core = self.program, [], None
        for it in items:
            s = prog.slot_of.get(it) if isinstance(it, tuple) else prog.final_clamp.get(it)
            hit = self._columns.get(s)
            if hit is None:
                self._gathers[(tuple(items), field)] = False
                return False
            col, lay = hit
            d = lay.dim
            if field in ("mean", "eta", "log_p") and lay.kind != "one_hot":
                span, shape = (col, col + d), (d,)
            elif field in ("cov", "prec") and lay.kind in ("moment", "canonical"):
                span, shape = (col + d, col + d + d * d), (d, d)
            elif field == "index" and lay.kind == "one_hot":
                span, shape = (col, col + 1), ()
            else:
                raise ValueError(f"a {lay.kind} message has no field '{field}'")
            if core not in (None, shape):
                raise ValueError(f"stacked: items of different shapes for '{field}'")
            core = shape
            cols.extend(range(*span))
        out = (np.array(cols, dtype=np.intp), core)
        self._gathers[(tuple(items), field)] = out
        return out

    def run(self, updates: Mapping | None = None) -> FusedResult | None:
        """Run on ``updates`` (engine updates, already validated); ``None`` where the parameters
        do not fit the lowered layout or an op met a matrix that is not positive definite (run
        the engine then)."""
        prep = self.program.prepared(updates, check=False)
        prep.append(None)
        shared, batched, batch = [], [], None
        tprep, tarr = self._template_prep, self._template_arrays
        for fi, params in self._groups:
            if fi is not None and prep[fi] is tprep[fi]:
                continue  # the same prepared parameters as in the template
            for get, core, size, row, p in params:
                a = get(prep)
                if a is tarr[p]:
                    continue
                if a is None:
                    return None
                nd = a.ndim - core
                if nd == 0:
                    if a.size != size:
                        return None
                    shared.append((a, row))
                    continue
                lead = a.shape[:nd]
                if batch is None:
                    batch = lead
                elif lead != batch:
                    try:
                        batch = np.broadcast_shapes(batch, lead)
                    except ValueError:
                        return None
                if a.size // max(1, int(np.prod(lead, dtype=int))) != size:
                    return None
                batched.append((a, row, core))
        n = 1 if batch is None else int(np.prod(batch, dtype=int))
        sh_vec, sh_loads = _pack_shared(shared)
        b_mat, b_loads = _pack_batched(batched, batch, n)
        out = np.empty((n, self._width))
        bad, _ = vm.run(self.ops, self._template, sh_vec, sh_loads, b_mat, b_loads, self._keep,
                        out)
        if bad >= 0:
            return None
        return FusedResult(self, prep, out, () if batch is None else tuple(batch))


def _clamp_message(p: Any) -> Any:
    return p.message


def _pack_shared(shared: list) -> tuple[np.ndarray, np.ndarray]:
    if not shared:
        return np.zeros(0), np.zeros((0, 3), dtype=np.int64)
    vec = np.concatenate([a.reshape(-1) for a, _ in shared]).astype(np.float64, copy=False)
    loads = np.empty((len(shared), 3), dtype=np.int64)
    src = 0
    for t, (a, row) in enumerate(shared):
        loads[t] = src, row, a.size
        src += a.size
    return vec, loads


def _pack_batched(batched: list, batch: tuple | None, n: int
                  ) -> tuple[np.ndarray | None, np.ndarray]:
    if not batched:
        return np.zeros((n, 0)), np.zeros((0, 3), dtype=np.int64)
    cols, loads, src = [], np.empty((len(batched), 3), dtype=np.int64), 0
    for t, (a, row, core) in enumerate(batched):
        core_shape = a.shape[a.ndim - core:]
        if a.shape[:a.ndim - core] != batch:
            a = np.broadcast_to(a, (*batch, *core_shape))
        flat = a.reshape(n, -1)
        cols.append(flat)
        loads[t] = src, row, flat.shape[1]
        src += flat.shape[1]
    return np.concatenate(cols, axis=1).astype(np.float64, copy=False), loads


class FusedResult:
    """The messages a fused run kept (see :class:`FusedProgram`), as the engine's
    :class:`~fgraph.Result` returns them: :meth:`message` and :meth:`clamp`."""

    def __init__(self, fused: FusedProgram, prep: list, out: np.ndarray, batch: tuple) -> None:
        self._fused, self._prep, self._out, self.batch = fused, prep, out, batch

    def _slot(self, s: int, what: str, variable: str) -> Any:
        static = self._fused._static.get(s)
        if static is not None:
            fi, fn = static
            return fn(self._prep[fi])
        hit = self._fused._columns.get(s)
        if hit is None:
            raise ValueError(f"{what} was not kept by the fused program (pass it in keep_*)")
        col, lay = hit
        block = self._out[:, col:col + lay.size]
        b, d = self.batch, lay.dim
        if lay.kind == "one_hot":
            var = self._fused.program.graph.variable(variable)
            return one_hot(var, block[:, 0].astype(np.intp).reshape(b))
        vec = block[:, :d].reshape(*b, d)
        if lay.kind == "point":
            return point_mass_of(vec)
        if lay.kind == "categorical":
            return Categorical(lay.support, vec)
        mat = block[:, d:].reshape(*b, d, d)
        return MomentGaussian(vec, mat) if lay.kind == "moment" else CanonicalGaussian(vec, mat)

    def stacked(self, items: list[tuple[str, str] | str], field: str) -> np.ndarray:
        """:meth:`fgraph.Result.stacked`: one gather from the kept columns when every item was
        kept (the general path otherwise)."""
        key = (tuple(items), field)
        idx = self._fused._gathers.get(key)
        if idx is None:
            idx = self._fused._gather(items, field)
        if idx is False:
            return stack_fields([getattr(self.message(*it) if isinstance(it, tuple)
                                         else self.clamp(it), field) for it in items], field)
        cols, core = idx
        block = self._out[:, cols].reshape(*self.batch, len(items), *core)
        return block.astype(np.intp) if field == "index" else block

    def message(self, factor: str, variable: str) -> Any:
        """The message ``factor`` → ``variable``."""
        s = self._fused.program.slot_of.get((factor, variable))
        if s is None:
            raise ValueError(f"no message {factor} -> {variable} was computed by this schedule")
        return self._slot(s, f"message {factor} -> {variable}", variable)

    def clamp(self, variable: str) -> Any:
        """The clamp left on ``variable`` (its decision, or its evidence)."""
        s = self._fused.program.final_clamp.get(variable)
        if s is None:
            raise ValueError(f"variable '{variable}' is not clamped by this schedule")
        return self._slot(s, f"clamp of '{variable}'", variable)
