"""The lane form of the fused-program interpreter (:mod:`fgraph.fusion_lanes`,
:mod:`fgraph.fusion_vm_lanes`).

The checked-in lane module is what the generator makes of :mod:`fgraph.fusion_vm` today. The
lane interpreter gives the scalar interpreter's results bit for bit (the same operations in the
same order, on SIMD lanes; no reassociation), for every batch size around the lane count (full
and padded blocks), with shared and per-element parameters, so that the engine comparisons of
``test_fusion.py`` carry over. The generator names the function and line of an op outside the
form it can transform.
"""

from __future__ import annotations

import ast
import threading
from pathlib import Path

import numpy as np
import pytest

from fgraph import compile as compile_schedule
from fgraph import fusion, fusion_lanes, fusion_vm_lanes, kernels
from fgraph._numba import slp_vectorization
from fgraph.fusion import FusedProgram
from tests.fgraph.test_fusion import KEEP, _graph, _schedule, _updates

pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason="numba kernels disabled")


def test_the_lane_module_is_generated_from_the_scalar_ops():
    generated = fusion_lanes.generate()
    assert Path(fusion_vm_lanes.__file__).read_text() == generated, \
        "fgraph/fusion_vm_lanes.py is stale: run `python3 -m fgraph.fusion_lanes`"
    assert fusion_vm_lanes.LANES == fusion_lanes.LANES


def _kept(result):
    return [np.asarray(getattr(result.message(f, v), name))
            for f, v in KEEP for name in ("eta", "prec", "mean", "cov", "log_p")
            if hasattr(result.message(f, v), name)]


@pytest.mark.parametrize("n", [4, 5, 7, 8, 9, 13])
@pytest.mark.parametrize("terminal", [1e3, None], ids=["moment_terminal", "improper_terminal"])
@pytest.mark.parametrize("shared_targets", [False, True], ids=["own", "shared"])
def test_lanes_equal_the_scalar_interpreter_bit_for_bit(monkeypatch, n, terminal,
                                                          shared_targets):
    program = compile_schedule(_graph(terminal), _schedule())
    rng = np.random.default_rng(n)
    upd = _updates(rng, (n,), shared_targets)
    fused = FusedProgram(program, upd, keep_messages=KEEP)
    lanes = fused.run(upd)
    monkeypatch.setattr(fusion, "LANES_MIN_BATCH", n + 1)  # the scalar interpreter
    scalar = fused.run(upd)
    for a, b in zip(_kept(lanes), _kept(scalar), strict=True):
        np.testing.assert_array_equal(a, b)
    for j in range(1, 3):
        np.testing.assert_array_equal(lanes.clamp(f"k{j}").index, scalar.clamp(f"k{j}").index)


def _lane_form(source: str) -> str:
    fn = ast.parse(source).body[0]
    return ast.unparse(fusion_lanes._Function(fn, 2).generate())


def test_each_statement_is_written_once_per_lane_loads_before_stores():
    text = _lane_form("def op(w, out, a):\n    w[out] = 2.0 * w[a]\n")
    lines = [ln.strip() for ln in text.splitlines()[2:]]
    assert lines == ["_v0__0 = 2.0 * w[_u(a * 2 + 0)]", "_v0__1 = 2.0 * w[_u(a * 2 + 1)]",
                     "w[_u(out * 2 + 0)] = _v0__0", "w[_u(out * 2 + 1)] = _v0__1"]


def test_a_failing_lane_fails_the_op():
    text = _lane_form("def op(w, a):\n    s = w[a]\n    if not s > 0.0:\n        return False\n"
                      "    return True\n")
    assert "if not s__0 > 0.0 or not s__1 > 0.0:" in text


@pytest.mark.parametrize("source, why", [
    ("def op(w, a):\n    if w[a] > 0.0:\n        w[a] = 1.0\n",
     "line 2: a workspace-dependent `if` whose body is not `return False`"),
    ("def op(w, a):\n    for j in range(int(w[a])):\n        pass\n",
     "line 2: a loop's range depends on the workspace"),
    ("def op(w, a):\n    return w[a]\n", "line 2: a returned value depends on the workspace"),
    ("def op(w, a):\n    q = w[a]\n    for q in range(3):\n        pass\n",
     "line 3: a loop variable that is also a workspace-dependent name"),
])
def test_ops_outside_the_transformable_form_are_named(source, why):
    with pytest.raises(ValueError, match=f"fusion_vm.op, {why}"):
        _lane_form(source)


_DISPATCH = """def _dispatch(w, op):
    code, out, a = op[0], op[1], op[2]
    if code == 0:
        w[out] = w[a]
    elif code == 1:
        return _op1(w, out, a)
    return True
"""


def test_the_dispatch_is_written_into_the_interpreter_loop():
    """The dispatch's body becomes statements of run's loop: operands from the op table, each
    `return v` as `ok = v`, and the operand `out` renamed (run's result matrix is `out`)."""
    src = fusion_lanes._inline_dispatch(ast.parse(_DISPATCH).body[0], "each", 4)
    lines = src.splitlines()
    assert lines[0] == "    code, out_, a = (each[t, 0], each[t, 1], each[t, 2])"
    assert lines[1] == "    ok = True"
    assert "        ok = _op1(w, out_, a)" in lines and "        w[out_] = w[a]" in lines
    assert not any("return" in line for line in lines)
    generated = fusion_lanes.generate()
    run = generated[generated.index("def run("):]
    assert "_dispatch(" not in generated and run.count("ok = True") == 2


@pytest.mark.parametrize("body, why", [
    ("    if code == 0:\n        return True\n        w[out] = w[a]\n    return True\n",
     "line 4: a return that does not end a branch"),
    ("    if code == 0:\n        w[out] = w[a]\n    else:\n        w[out] = 0.0\n"
     "    return True\n", "line 6: an else branch"),
])
def test_a_dispatch_outside_its_form_is_named(body, why):
    source = "def _dispatch(w, op):\n    code, out, a = op[0], op[1], op[2]\n" + body
    with pytest.raises(ValueError, match=f"fusion_vm._dispatch, {why}"):
        fusion_lanes._inline_dispatch(ast.parse(source).body[0], "each", 4)


def test_slp_vectorization_is_restored_after_nested_and_threaded_use():
    from numba.core import config

    before = config.SLP_VECTORIZE
    entered, release = threading.Barrier(2), threading.Event()

    def hold():
        with slp_vectorization():
            entered.wait()
            release.wait()

    worker = threading.Thread(target=hold)
    worker.start()
    with slp_vectorization():
        entered.wait()
        with slp_vectorization():
            assert config.SLP_VECTORIZE == 1
    assert config.SLP_VECTORIZE == 1  # the other thread is still inside
    release.set()
    worker.join()
    assert config.SLP_VECTORIZE == before
