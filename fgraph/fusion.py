"""Fused programs: a compiled schedule run as one compiled pass over the batch (numba).

:meth:`fgraph.engine.Program.run` calls one Python rule per step. For a small message (a 4-D
state) a step's Python (the rule's dispatch, the checks, wrapping the result) costs more than
its algebra, and for a large batch each step streams every message of the batch through
memory. :class:`FusedProgram` lowers the same steps, in the same order, to ops of a small
compiled interpreter (:mod:`fgraph.fusion_vm`): the whole schedule then runs in one call,
element by element of the batch, with every message of an element in one workspace that stays
in cache. The messages are the same sum-product messages (the ops are the rules' closed forms;
tested against the engine's run to 1e-12). Batches of :data:`LANES_MIN_BATCH` elements or more
run on the interpreter's lane form (:mod:`fgraph.fusion_vm_lanes`, generated from the scalar
ops by :mod:`fgraph.fusion_lanes`): four elements per pass of the ops, in SIMD registers, with
the scalar interpreter's results bit for bit.

Lowering needs each message's form (moment, canonical, point mass, categorical, one-hot), which
the rules choose from their inputs' forms: :class:`FusedProgram` runs the engine once on
example parameters to see them, then lowers each step by its rule (the registry
:data:`LOWERINGS`, extensible with :func:`register_lowering`). A step with no lowering raises
:class:`FusionError` naming it; callers keep the engine for such schedules. A run whose
parameters do not fit the lowered layout (another form or size), or whose ops meet a matrix that
is not positive definite, returns ``None``; the caller re-runs the engine, which computes the
result or raises the rules' named errors.

Only the messages named in ``keep`` (and the decisions) are copied out of the workspace, and
the ops whose results none of them needs are dropped (:func:`live_ops`: a matrix that is not
positive definite in a message nobody reads then goes unreported); a
:class:`FusedResult` answers :meth:`~FusedResult.message` for those and for parameter-only
messages (priors, evidence), and :meth:`~FusedResult.clamp` for the decisions.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from functools import partial
from typing import Any

import numpy as np

from fgraph import engine
from fgraph import fusion_vm as vm
from fgraph import fusion_vm_lanes as vm_lanes
from fgraph._numba import slp_vectorization
from fgraph.categorical import Categorical
from fgraph.factors.evidence import one_hot, point_mass_of
from fgraph.fusion_lowering import (
    LOWERINGS,
    FusionError,
    Lowering,
    const,
    lower_decide,
    lower_product,
    register_lowering,
)
from fgraph.fusion_pack import pack_batched, pack_shared
from fgraph.gaussian import CanonicalGaussian, MomentGaussian
from fgraph.result import stack_fields

__all__ = ["LOWERINGS", "FusedProgram", "FusedResult", "FusionError", "register_lowering"]


def _trace(program: engine.Program, updates: Mapping | None
           ) -> tuple[list[Any], list[Any], list[Any]]:
    """The engine's run on ``updates``: the initial messages (priors' clamps, constants), each
    step's output message, and the prepared parameters."""
    prep = program.prepared(updates, check=True)
    prep.append(None)
    msgs: list[Any] = [None] * program.n_slots
    for s, m in program._consts:
        msgs[s] = m
    for s, fi in program._evidence:
        msgs[s] = prep[fi].message
    initial = list(msgs)
    outs = []
    for step in program.steps:
        engine._execute([(*step[:5], ())], msgs, prep)
        outs.append(msgs[step[3]])
    return initial, outs, prep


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
        msgs, outs, prep = _trace(program, example)  # validated (check=True)
        # the template from the prepared parameters as later runs prepare them (check=False:
        # the same values; factors then reuse their own static arrays, which runs recognise)
        template_prep = program.prepared(example, check=False)
        template_prep.append(None)
        low = Lowering(program)
        self._static: dict[int, tuple[int, Callable]] = {}  # slot -> (factor, rule) of consts
        for s, m in program._consts:
            const(low, -1, lambda _p, m=m: m, s, m)
        for s, fi in program._evidence:
            const(low, fi, _clamp_message, s, msgs[s])
            self._static[s] = (fi, _clamp_message)
        names = program.factor_names
        for i, (fn, fi, specs, out, arity, _free) in enumerate(program.steps):
            low.current = outs[i]
            try:
                if fi == -1:
                    if fn is engine._product_pair or fn is engine._product_step:
                        lower_product(low, list(specs), out)
                    else:  # a Decide step: partial(_decide_step, var)
                        lower_decide(low, fn.args[0], specs[0], out)
                    continue
                if arity == 0:
                    const(low, fi, fn, out, outs[i])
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
        self._build_template(low.params, template_prep)
        keep = []
        for f, v in keep_messages:
            if (f, v) not in program.slot_of:
                raise ValueError(f"keep_messages: the schedule of graph '{program.graph.name}' "
                                 f"computes no message {f} -> {v}")
            keep.append(program.slot_of[(f, v)])
        clamps = [v for v, _ in program.decisions] if keep_clamps is None else list(keep_clamps)
        for v in clamps:
            if v not in program.final_clamp:
                raise ValueError(f"keep_clamps: variable '{v}' is neither observed nor decided "
                                 f"in graph '{program.graph.name}'")
            keep.append(program.final_clamp[v])
        rows, col, self._columns = [], 0, {}
        for s in dict.fromkeys(keep):
            if s in self._static:
                continue
            lay = low.layouts[s]
            rows.append((lay.row, col, lay.size))
            self._columns[s] = (col, lay)
            col += lay.size
        self._keep = np.array(rows, dtype=np.int64).reshape(-1, 3)
        self.ops = live_ops(self.ops, {row for row, _, _ in rows})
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
        for p, (get, core, size, row, value) in enumerate(params):
            fi = getattr(get, "factor", None)
            a = get(prep)
            if a.ndim == core and a.size == size:
                self._template[row:row + size] = np.asarray(a, np.float64).reshape(-1)
                self._template_arrays.append(a)
            else:
                self._template_arrays.append(None)
            groups.setdefault(fi, []).append((get, core, size, row, value, p))
        self._groups = list(groups.items())
        self._splits: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    def _split(self, batched_values: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        """The ops cut into those that read only shared values (parameters loaded once, or
        results of such ops: run once per call, for the whole batch) and the rest (run per
        element), for a run whose parameters of ``batched_values`` (their values' rows) carry
        the batch. Every operand of an op is the first row of a value or a count below
        :data:`fgraph.fusion_vm.SCRATCH`, and every op writes fresh rows, so this is exact."""
        split = self._splits.get(batched_values)
        if split is None:
            varying, once, each = set(batched_values), [], []
            for op in self.ops:
                if any(int(x) in varying for x in op[2:]):
                    varying.add(int(op[1]))
                    each.append(op)
                else:
                    once.append(op)
            split = self._splits[batched_values] = (
                np.array(once, dtype=np.int64).reshape(-1, vm.WIDTH),
                np.array(each, dtype=np.int64).reshape(-1, vm.WIDTH))
        return split

    def _gather(self, items: list, field: str) -> tuple[np.ndarray, tuple] | bool:
        """The columns of ``out`` holding ``field`` of the kept ``items`` (``False`` if some
        item is not kept), cached."""
        cached = self._gathers.get((tuple(items), field))
        if cached is not None:
            return cached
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
        shared, batched, values, batch = [], [], [], None
        tprep, tarr = self._template_prep, self._template_arrays
        given = _given(updates)
        for fi, params in self._groups:
            if fi is not None and prep[fi] is tprep[fi]:
                continue  # the same prepared parameters as in the template
            for get, core, size, row, value, p in params:
                a = get(prep)
                if a is tarr[p] and id(a) not in given:
                    continue  # a factor's own array, in the template (a caller's array may
                    # be the template's object with new values written into it)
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
                if a.size // max(1, math.prod(lead)) != size:
                    return None
                batched.append((a, row, core))
                values.append(value)
        n = 1 if batch is None else math.prod(batch)
        sh_vec, sh_loads = pack_shared(shared)
        b_mat, b_loads = pack_batched(batched, batch, n)
        once, each = self._split(tuple(sorted(set(values))))
        out = np.empty((n, self._width))
        args = (once, each, self._template, sh_vec, sh_loads, b_mat, b_loads, self._keep, out)
        if n >= LANES_MIN_BATCH:
            with slp_vectorization():
                bad, _ = vm_lanes.run(*args)
        else:
            bad, _ = vm.run(*args)
        if bad >= 0:
            return None
        return FusedResult(self, prep, out, () if batch is None else tuple(batch))


#: the smallest batch that runs on the lane form of the interpreter
#: (:mod:`fgraph.fusion_vm_lanes`, :data:`~fgraph.fusion_vm_lanes.LANES` elements per pass);
#: smaller batches run the scalar one (:mod:`fgraph.fusion_vm`)
LANES_MIN_BATCH = vm_lanes.LANES


def _given(updates: Mapping | None) -> set[int]:
    """The ids of the values the caller passed in ``updates``."""
    return {id(v) for upd in updates.values() for v in upd.values()} if updates else set()


def live_ops(ops: np.ndarray, kept: set[int]) -> np.ndarray:
    """``ops`` without the ops whose result nothing needs: neither kept (``kept``, the first
    rows of the kept messages) nor read by a later op that is needed. Every operand of an op is
    the first row of a value or a count, and every op writes fresh rows (see
    :meth:`FusedProgram._split`), so the kept messages are unchanged; a schedule's last
    messages that the caller does not keep are not computed."""
    live, needed = set(kept), []
    for op in ops[::-1]:
        if int(op[1]) in live:
            needed.append(op)
            live.update(int(x) for x in op[2:])
    return np.array(needed[::-1], dtype=np.int64).reshape(-1, vm.WIDTH)


def _clamp_message(p: Any) -> Any:
    return p.message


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

    @property
    def table(self) -> np.ndarray:
        """The kept messages of every batch element, ``(n, width)`` (read-only view): row i
        is element i of the batch in C order; :meth:`columns` says where a field lies."""
        view = self._out.view()
        view.flags.writeable = False
        return view

    def columns(self, items: list[tuple[str, str] | str], field: str) -> np.ndarray | None:
        """The columns of :attr:`table` that hold ``field`` of ``items`` (messages
        ``(factor, variable)`` or clamps ``variable``), ``(len(items), *field shape)`` flattened
        to ``(len(items), size)``: ``table[:, columns]`` is :meth:`stacked`'s block. ``None``
        where some item was not kept (or is static). For compiled read-outs that gather and
        combine kept messages in one pass."""
        idx = self._fused._gather(items, field)
        if idx is False:
            return None
        return idx[0].reshape(len(items), -1)

    def stacked(self, items: list[tuple[str, str] | str], field: str) -> np.ndarray:
        """:meth:`fgraph.Result.stacked`: one gather from the kept columns when every item was
        kept (the general path otherwise)."""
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
