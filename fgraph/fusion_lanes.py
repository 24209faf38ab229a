"""The lane form of the fused-program interpreter: a generator of :mod:`fgraph.fusion_vm_lanes`.

:mod:`fgraph.fusion_vm` runs a fused program one batch element at a time in scalar code. Its
lane form runs :data:`LANES` elements at once: the workspace is laid out lane-fastest (float
``j`` of lane ``l`` at ``j * LANES + l``), and every statement of an op is written out once per
lane, the lanes' stores after all of their loads. LLVM's SLP vectorizer then packs the
``LANES`` copies of each operation into one SIMD instruction (contiguous loads and stores, no
alias analysis needed across the runtime offsets that defeat its loop vectorizer).

The lane ops are not written by hand: this module *generates* them from the scalar ops of
:mod:`fgraph.fusion_vm` (one source of truth for the algebra) by a small AST transformation,
and writes the result, with the lane interpreter :func:`run`, to ``fusion_vm_lanes.py``
(checked in, so that numba's on-disk cache tracks it like any module; a test checks that it is
up to date). Regenerate after editing an op::

    python3 -m fgraph.fusion_lanes

The transformation needs the scalar ops in a restricted form, which it checks (raising
``ValueError`` naming the function and line): a name is *lane-dependent* when its value derives
from the workspace ``w``; loop bounds, ``if`` tests and call arguments must be lane-independent,
except an ``if`` whose whole body is ``return False`` (a matrix that is not positive definite),
which becomes "if any lane fails". Lane-dependent choices are written as conditional expressions.
"""

from __future__ import annotations

import ast
import copy
import os
import tempfile
from pathlib import Path

from fgraph.fusion_lanes_text import HEADER, RUN, copies

__all__ = ["LANES", "generate", "write"]

#: batch elements per lane block (4 doubles: one AVX2 register per float of the workspace)
LANES = 4

_SOURCE = Path(__file__).with_name("fusion_vm.py")
_TARGET = Path(__file__).with_name("fusion_vm_lanes.py")
_WORKSPACE = "w"


def _loads_w(node: ast.AST) -> bool:
    return isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) \
        and node.value.id == _WORKSPACE


class _Function:
    """One scalar op turned into its lane form."""

    def __init__(self, fn: ast.FunctionDef, lanes: int) -> None:
        self.fn, self.lanes, self.tmp = fn, lanes, 0
        self.dep = self._lane_dependent()

    def fail(self, node: ast.AST, why: str) -> None:
        raise ValueError(f"fusion_vm.{self.fn.name}, line {node.lineno}: {why}")

    # ---- which names carry per-lane values ------------------------------------------------
    def _depends(self, node: ast.AST, dep: set) -> bool:
        return any(_loads_w(n) or (isinstance(n, ast.Name) and n.id in dep)
                   for n in ast.walk(node))

    def _lane_dependent(self) -> set:
        dep: set = set()
        while True:
            before = len(dep)
            for node in ast.walk(self.fn):
                if isinstance(node, ast.Assign):
                    pairs = _pairs(node)
                elif isinstance(node, ast.AugAssign):
                    pairs = [(node.target, node.value)]
                else:
                    continue
                for target, value in pairs:
                    if isinstance(target, ast.Name) and (
                            self._depends(value, dep) or (isinstance(node, ast.AugAssign)
                            and target.id in dep)):
                        dep.add(target.id)
            if len(dep) == before:
                return dep

    # ---- expressions ----------------------------------------------------------------------
    def lane(self, node: ast.expr, lane: int) -> ast.expr:
        """``node`` for one lane: lane-dependent names suffixed, workspace reads re-indexed."""
        dep, lanes = self.dep, self.lanes

        class Rewrite(ast.NodeTransformer):
            def visit_Name(self, n: ast.Name) -> ast.AST:
                return ast.Name(f"{n.id}__{lane}", n.ctx) if n.id in dep else n

            def visit_Subscript(self, n: ast.Subscript) -> ast.AST:
                if not _loads_w(n):
                    return self.generic_visit(n)
                index = self.visit(n.slice)
                flat = ast.BinOp(ast.BinOp(index, ast.Mult(), ast.Constant(lanes)), ast.Add(),
                                 ast.Constant(lane))
                # an unsigned index: numba then adds no negative-index wraparound, so the
                # lanes' addresses are visibly consecutive (which the SLP vectorizer needs)
                return ast.Subscript(n.value, ast.Call(ast.Name("_u", ast.Load()), [flat], []),
                                     n.ctx)

        return Rewrite().visit(_copy(node))

    def independent(self, node: ast.AST, what: str) -> None:
        if self._depends(node, self.dep):
            self.fail(node, f"{what} depends on the workspace (must be the same in every lane)")

    # ---- statements -----------------------------------------------------------------------
    def body(self, stmts: list[ast.stmt]) -> list[ast.stmt]:
        out: list[ast.stmt] = []
        for s in stmts:
            out.extend(self.stmt(s))
        return out or [ast.Pass()]

    def stmt(self, s: ast.stmt) -> list[ast.stmt]:
        lanes = range(self.lanes)
        if isinstance(s, ast.Expr) and isinstance(s.value, ast.Constant):
            return []  # a docstring
        if isinstance(s, ast.Expr):
            self.independent(s.value, "a call's arguments")
            return [s]
        if isinstance(s, ast.AugAssign):
            load = _copy(s.target)
            load.ctx = ast.Load()
            return self.stmt(ast.Assign([s.target], ast.BinOp(load, s.op, s.value),
                                        lineno=s.lineno))
        if isinstance(s, ast.Assign):
            pairs = _pairs(s)
            if not any(self._depends(v, self.dep) or _loads_w(t) or
                       (isinstance(t, ast.Name) and t.id in self.dep) for t, v in pairs):
                return [s]
            # every value of every lane first (loads only), then the assignments
            values, out = [], []
            for target, value in pairs:
                names = []
                for lane in lanes:
                    name = f"_v{self.tmp}__{lane}"
                    out.append(ast.Assign([ast.Name(name, ast.Store())], self.lane(value, lane),
                                          lineno=s.lineno))
                    names.append(name)
                self.tmp += 1
                values.append((target, names))
            for target, names in values:
                if not (_loads_w(target) or isinstance(target, ast.Name)):
                    self.fail(s, "assignment to something other than a name or w[...]")
                for lane, name in zip(lanes, names):
                    out.append(ast.Assign([self.lane(target, lane)], ast.Name(name, ast.Load()),
                                          lineno=s.lineno))
            return out
        if isinstance(s, ast.For):
            self.independent(s.iter, "a loop's range")
            if not isinstance(s.target, ast.Name) or s.target.id in self.dep:
                self.fail(s, "a loop variable that is also a workspace-dependent name")
            if s.orelse:
                self.fail(s, "for ... else")
            return [ast.For(s.target, s.iter, self.body(s.body), [], lineno=s.lineno)]
        if isinstance(s, ast.If):
            if not self._depends(s.test, self.dep):
                return [ast.If(s.test, self.body(s.body), self.body(s.orelse) if s.orelse else [])]
            if s.orelse or len(s.body) != 1 or not _is_return_false(s.body[0]):
                self.fail(s, "a workspace-dependent `if` whose body is not `return False`")
            any_lane = ast.BoolOp(ast.Or(), [self.lane(s.test, lane) for lane in lanes])
            return [ast.If(any_lane, s.body, [])]
        if isinstance(s, ast.Return):
            if s.value is not None:
                self.independent(s.value, "a returned value")
            return [s]
        if isinstance(s, (ast.Continue, ast.Break, ast.Pass)):
            return [s]
        self.fail(s, f"unsupported statement {type(s).__name__}")
        return []

    def generate(self) -> ast.FunctionDef:
        fn = copy.copy(self.fn)
        doc = f"Lane form of :func:`fgraph.fusion_vm.{fn.name}` (generated)."
        fn.body = [ast.Expr(ast.Constant(doc)), *self.body(self.fn.body)]
        return fn


def _split_dispatch(node: ast.FunctionDef) -> list[ast.FunctionDef]:
    """``_dispatch`` with each branch that calls an op (a rule's closed form) turned into a
    function of its own, compiled one by one: numba compiles one function of all the ops in
    lane form many times slower than the ops one by one. The branches that only copy or add
    stay inline (a call costs more than they do)."""
    unpack, chain = node.body[-3], node.body[-2]
    if not (isinstance(unpack, ast.Assign) and isinstance(chain, ast.If)):
        raise ValueError("fusion_vm._dispatch: expected the operand unpacking, then if/elif")
    params = [t.id for t in unpack.targets[0].elts[1:]]
    args = ast.arguments(posonlyargs=[], args=[ast.arg("w")] + [ast.arg(p) for p in params],
                         kwonlyargs=[], kw_defaults=[], defaults=[])
    call = ", ".join(["w", *params])
    fns, branch = [], chain
    while branch is not None:
        if any(isinstance(n, ast.Call) and isinstance(n.func, ast.Name)
               and n.func.id not in _BUILTINS for n in ast.walk(ast.Module(branch.body))):
            code = ast.unparse(branch.test.comparators[0])
            body = list(branch.body)
            if not isinstance(body[-1], ast.Return):
                body.append(ast.Return(ast.Constant(True)))
            fns.append(ast.FunctionDef(f"_op{code}", args, body, [ast.Name("jit", ast.Load())],
                                       None, lineno=branch.lineno))
            branch.body = ast.parse(f"return _op{code}({call})").body
        nxt = branch.orelse
        branch = nxt[0] if len(nxt) == 1 and isinstance(nxt[0], ast.If) else None
    return [*fns, node]


_BUILTINS = {"range", "int", "float", "max", "min"}


class _ReturnAsOk(ast.NodeTransformer):
    """``return v`` → ``ok = v`` and the operand ``out`` → ``out_`` (``out`` is :func:`run`'s
    result matrix)."""

    def visit_Return(self, node: ast.Return) -> ast.Assign:
        self.generic_visit(node)
        return ast.Assign([ast.Name("ok", ast.Store())], node.value, lineno=node.lineno)

    def visit_Name(self, node: ast.Name) -> ast.Name:
        return ast.Name("out_", node.ctx) if node.id == "out" else node


def _inline_dispatch(dispatch: ast.FunctionDef, table: str, indent: int) -> str:
    """The lane ``_dispatch``'s body as statements of :func:`run`'s loop over the ops of
    ``table`` (op ``t``): its operands read from the table, each ``return v`` as ``ok = v``.
    Called as an inlined function, numba wraps the dispatch in reference-count calls on the
    workspace (about 15 ns per op: the branches call the compiled ops); written into the loop,
    it has none."""
    body = [st for st in dispatch.body
            if not (isinstance(st, ast.Expr) and isinstance(st.value, ast.Constant))]
    unpack, chain, last = body
    if not (isinstance(unpack, ast.Assign) and isinstance(chain, ast.If)
            and isinstance(last, ast.Return)):
        raise ValueError("fusion_vm._dispatch: expected the operand unpacking, if/elif and "
                         "`return True`")
    branch = chain
    while branch is not None:  # a return may only end a branch of the chain
        for node in ast.walk(ast.Module(branch.body[:-1])):
            if isinstance(node, ast.Return):
                raise ValueError(f"fusion_vm._dispatch, line {node.lineno}: a return that "
                                 "does not end a branch of the dispatch")
        nxt = branch.orelse
        branch = nxt[0] if len(nxt) == 1 and isinstance(nxt[0], ast.If) else None
        if branch is None and nxt:
            raise ValueError(f"fusion_vm._dispatch, line {nxt[0].lineno}: an else branch")
    targets = _ReturnAsOk().visit(copy.deepcopy(unpack.targets[0]))
    operands = ast.Tuple([ast.parse(f"{table}[t, {k}]", mode="eval").body
                          for k in range(len(targets.elts))], ast.Load())
    stmts = [ast.Assign([targets], operands, lineno=unpack.lineno),
             ast.parse("ok = True").body[0], _ReturnAsOk().visit(copy.deepcopy(chain))]
    src = "\n".join(ast.unparse(ast.fix_missing_locations(st)) for st in stmts)
    return "\n".join(" " * indent + line if line else line for line in src.split("\n"))


def _pairs(node: ast.Assign) -> list[tuple[ast.expr, ast.expr]]:
    """(target, value) pairs of an assignment, tuple assignments split (all values are read
    before any target is written, as Python evaluates them)."""
    if len(node.targets) != 1:
        raise ValueError(f"fusion_vm line {node.lineno}: chained assignment")
    target, value = node.targets[0], node.value
    if isinstance(target, ast.Tuple):
        if not isinstance(value, ast.Tuple) or len(value.elts) != len(target.elts):
            raise ValueError(f"fusion_vm line {node.lineno}: unpacking a non-tuple")
        return list(zip(target.elts, value.elts))
    return [(target, value)]


def _is_return_false(s: ast.stmt) -> bool:
    return isinstance(s, ast.Return) and isinstance(s.value, ast.Constant) \
        and s.value.value is False


def _copy(node: ast.AST) -> ast.AST:
    return ast.parse(ast.unparse(node), mode="eval").body if isinstance(node, ast.expr) \
        else node


def generate(lanes: int = LANES) -> str:
    """The source of :mod:`fgraph.fusion_vm_lanes`: every ``@inline`` function of
    :mod:`fgraph.fusion_vm` in lane form, the module constants it uses, and the lane
    :func:`run`."""
    tree = ast.parse(_SOURCE.read_text())
    parts = [HEADER.format(lanes=lanes)]
    for node in tree.body:
        if isinstance(node, ast.Assign) and all(
                isinstance(t, (ast.Name, ast.Tuple)) for t in node.targets) and \
                ast.unparse(node.targets[0]).lstrip("(").startswith("_") and \
                not ast.unparse(node.targets[0]).startswith("__"):
            parts.append(ast.unparse(node) + "\n")  # private constants (scratch offsets)
    dispatch = None
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and any(
                ast.unparse(d) == "inline" for d in node.decorator_list):
            for fn in _split_dispatch(node) if node.name == "_dispatch" else [node]:
                fn = _Function(fn, lanes).generate()
                if fn.name == "_dispatch":  # written into run's loops (see _inline_dispatch)
                    dispatch = fn
                    continue
                parts.append("\n\n" + ast.unparse(ast.fix_missing_locations(fn)) + "\n")
    if dispatch is None:
        raise ValueError("fusion_vm: no @inline _dispatch")
    parts.append(RUN.format(lanes=lanes, once=_inline_dispatch(dispatch, "once", 8),
                             each=_inline_dispatch(dispatch, "each", 12), **copies(lanes)))
    return "".join(parts)


def write(path: str | os.PathLike = _TARGET, lanes: int = LANES) -> Path:
    """Write :func:`generate`'s source to ``path`` (atomically)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(generate(lanes))
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
    return path


if __name__ == "__main__":
    print(f"wrote {write()}")
