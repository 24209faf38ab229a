"""Fused programs (:mod:`fgraph.fusion`) against the engine's run of the same schedule.

The graph is a two-step planning model declared here (a 4-D state with a 2-D control through
a linear-Gaussian transition, a switching 2-D observation with diagonal covariances, Gaussian
and categorical goal priors): backward pass, then a forward pass with decisions. Every kept
message agrees with the engine's to 1e-12 (relative to its scale) and every decision is
identical, batched and unbatched, for a moment and an improper (zero-precision) terminal
prior. Schedules without a lowering raise a named error; runs whose parameters do not fit the
lowered layout, or that meet a matrix that is not positive definite, return ``None``.
"""

from __future__ import annotations

import numpy as np
import pytest

from fgraph import (
    CategoricalPrior,
    Decide,
    DiscreteVariable,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    Message,
    Schedule,
    SwitchingGaussianObservation,
    forward_backward_schedule,
    kernels,
)
from fgraph import compile as compile_schedule
from fgraph import fusion_vm as vm
from fgraph.fusion import FusedProgram, FusionError, live_ops
from fgraph_models import hmm

pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason="numba kernels disabled")

T = 2
K = (1, 2, 3)
DT = 0.1
A = np.block([[np.eye(2), DT * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
B = np.vstack([0.5 * DT**2 * np.eye(2), DT * np.eye(2)])
C = np.hstack([np.eye(2), np.zeros((2, 2))])


def _graph(terminal_variance: float | None) -> FactorGraph:
    g = FactorGraph("fusion_test")
    s0 = GaussianVariable("s0", 4)
    g.add(GaussianPrior("belief", s0, np.zeros(4), np.eye(4)))

    def step(g, j, s):
        u, s1 = GaussianVariable(f"u{j}", 2), GaussianVariable(f"s{j + 1}", 4)
        k, y = DiscreteVariable(f"k{j + 1}", K), GaussianVariable(f"y{j + 1}", 2)
        g.add(GaussianPrior(f"prior_u{j}", u, np.zeros(2), precision=0.1 * np.eye(2)),
              LinearGaussian(f"transition{j}", s1, [s, u], [A, B], 1e-4 * np.eye(4)),
              CategoricalPrior(f"prior_k{j + 1}", k, np.log([0.5, 0.3, 0.2])),
              SwitchingGaussianObservation(f"observation{j + 1}", y, s1, k, C, np.ones((3, 2)),
                                           nullspace_variance=1e4, diagonal=True),
              GaussianPrior(f"prior_y{j + 1}", y, np.zeros(2), 2.0 * np.eye(2)))
        return s1

    end = g.unroll(step, T, s0)
    if terminal_variance is None:
        g.add(GaussianPrior("terminal", end, np.zeros(4), precision=np.zeros((4, 4))))
    else:
        g.add(GaussianPrior("terminal", end, np.zeros(4), terminal_variance * np.eye(4)))
    return g.validate()


def _schedule() -> Schedule:
    steps: list = []
    for j in range(T, 0, -1):
        steps += [Message(f"prior_y{j}", f"y{j}"), Message(f"prior_k{j}", f"k{j}"),
                  Message(f"observation{j}", f"s{j}", collapse=True)]
        if j == T:
            steps.append(Message("terminal", f"s{T}"))
        steps += [Message(f"prior_u{j - 1}", f"u{j - 1}"),
                  Message(f"transition{j - 1}", f"s{j - 1}")]
    steps.append(Message("belief", "s0"))
    for j in range(T):
        steps += [Message(f"transition{j}", f"u{j}"), Decide(f"u{j}"),
                  Message(f"transition{j}", f"s{j + 1}"),
                  Message(f"observation{j + 1}", f"k{j + 1}"), Decide(f"k{j + 1}"),
                  Message(f"observation{j + 1}", f"s{j + 1}")]
    return Schedule(tuple(steps))


KEEP = [(f"transition{j}", f"u{j}") for j in range(T)] + \
    [(f"observation{j}", f"k{j}") for j in range(1, T + 1)] + \
    [(f"transition{j}", f"s{j + 1}") for j in range(T)] + [("transition0", "s0")]


def _updates(rng, batch=(), shared_targets=False):
    """Engine updates: the belief, and the targets and covariance tables of every step."""
    X = rng.standard_normal((*batch, 4, 4))
    upd = {"belief": {"mean": rng.normal(0, 2, (*batch, 4)),
                      "cov": 0.2 * X @ X.swapaxes(-1, -2) + 0.05 * np.eye(4)}}
    tb = () if shared_targets else batch  # shared targets: their covariance tables too
    for j in range(1, T + 1):
        upd[f"observation{j}"] = {"covariance": rng.uniform(0.05, 3.0, (*tb, len(K), 2))}
        upd[f"prior_y{j}"] = {"mean": rng.normal(0, 3, (*tb, 2))}
    return upd


def _fields(m):
    for name in ("eta", "prec", "mean", "cov", "log_p"):
        if hasattr(m, name):
            yield name, getattr(m, name)


def _assert_same(fused, engine, keep=KEEP):
    for f, v in keep:
        a, b = fused.message(f, v), engine.message(f, v)
        assert type(a) is type(b), (f, v)
        for (name, x), (_, y) in zip(_fields(a), _fields(b)):
            y = np.broadcast_to(y, x.shape)
            scale = max(1.0, float(np.abs(y).max()))
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-12 * scale, err_msg=f"{f}->{v} {name}")
    for j in range(T):
        np.testing.assert_allclose(fused.clamp(f"u{j}").mean,
                                   np.broadcast_to(engine.clamp(f"u{j}").mean,
                                                   fused.clamp(f"u{j}").mean.shape),
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(fused.clamp(f"k{j + 1}").index,
                                      engine.clamp(f"k{j + 1}").index)


@pytest.mark.parametrize("terminal", [1e3, None], ids=["moment_terminal", "improper_terminal"])
@pytest.mark.parametrize("batch", [(), (3,), (5,), (2, 3), (9,)],
                         ids=["one", "batch3", "batch5", "batch2x3", "batch9"])
def test_fused_run_equals_the_engine(terminal, batch):
    program = compile_schedule(_graph(terminal), _schedule())
    rng = np.random.default_rng(3)
    fused = FusedProgram(program, _updates(rng, batch), keep_messages=KEEP)
    for _ in range(2):  # a second run on new parameters reuses the lowered program
        upd = _updates(rng, batch)
        result = fused.run(upd)
        assert result is not None and result.batch == batch
        _assert_same(result, program.run(upd))


def test_shared_parameters_broadcast_against_batched_ones():
    program = compile_schedule(_graph(1e3), _schedule())
    rng = np.random.default_rng(4)
    fused = FusedProgram(program, _updates(rng), keep_messages=KEEP)  # lowered unbatched
    upd = _updates(rng, (4,), shared_targets=True)
    _assert_same(fused.run(upd), program.run(upd))


def test_ops_reading_only_shared_values_run_once():
    program = compile_schedule(_graph(1e3), _schedule())
    rng = np.random.default_rng(10)
    fused = FusedProgram(program, _updates(rng), keep_messages=KEEP)
    counts = {}
    for case, upd in (("one", _updates(rng)), ("shared_targets", _updates(rng, (4,), True)),
                      ("own_targets", _updates(rng, (4,)))):
        fused._splits.clear()
        _assert_same(fused.run(upd), program.run(upd))
        (once, each), = fused._splits.values()
        counts[case] = (len(once), len(each))
    n_ops = len(fused.ops)
    assert counts["one"] == (n_ops, 0)  # nothing varies: every op runs once
    # shared targets: the backward pass (before the belief enters) is computed once
    assert counts["shared_targets"][0] >= 2 * T > counts["own_targets"][0]
    assert all(sum(c) == n_ops for c in counts.values())


def test_stacked_equals_the_engine_results():
    program = compile_schedule(_graph(None), _schedule())
    rng = np.random.default_rng(5)
    upd = _updates(rng, (3,))
    fused = FusedProgram(program, upd, keep_messages=KEEP).run(upd)
    engine = program.run(upd)
    items = [(f"transition{j}", f"u{j}") for j in range(T)]
    for field in ("eta", "prec"):
        np.testing.assert_allclose(fused.stacked(items, field), engine.stacked(items, field),
                                   rtol=1e-12, atol=1e-12)
    assert fused.stacked(items, "prec").shape == (3, T, 2, 2)
    ks = [f"k{j}" for j in range(1, T + 1)]
    np.testing.assert_array_equal(fused.stacked(ks, "index"), engine.stacked(ks, "index"))
    # a static message (a prior) is not copied out, but answered from the parameters
    priors = [(f"prior_u{j}", f"u{j}") for j in range(T)]
    np.testing.assert_array_equal(fused.stacked(priors, "cov"), engine.stacked(priors, "cov"))


def test_columns_of_the_table_hold_the_stacked_fields():
    program = compile_schedule(_graph(None), _schedule())
    rng = np.random.default_rng(15)
    upd = _updates(rng, (2, 3))
    fused = FusedProgram(program, upd, keep_messages=KEEP).run(upd)
    table = fused.table
    assert table.shape[0] == 6 and not table.flags.writeable
    items = [(f"transition{j}", f"u{j}") for j in range(T)]
    for field, core in (("eta", (2,)), ("prec", (2, 2))):
        cols = fused.columns(items, field)
        assert cols.shape == (T, int(np.prod(core)))
        np.testing.assert_array_equal(table[:, cols].reshape(2, 3, T, *core),
                                      fused.stacked(items, field))
    ks = [f"k{j}" for j in range(1, T + 1)]
    np.testing.assert_array_equal(table[:, fused.columns(ks, "index")[:, 0]].astype(np.intp)
                                  .reshape(2, 3, T), fused.stacked(ks, "index"))
    # a static message (a prior) has no column; neither has an unkept one
    assert fused.columns([(f"prior_u{j}", f"u{j}") for j in range(T)], "cov") is None
    assert fused.columns([("observation1", "s1")], "mean") is None
    with pytest.raises(ValueError, match="was not kept"):
        fused.message("observation1", "s1")


def test_unkept_messages_are_named():
    program = compile_schedule(_graph(1e3), _schedule())
    rng = np.random.default_rng(6)
    upd = _updates(rng)
    result = FusedProgram(program, upd).run(upd)  # the decisions only
    with pytest.raises(ValueError, match="transition0 -> u0 was not kept"):
        result.message("transition0", "u0")
    with pytest.raises(ValueError, match="no message prior_y1 -> s1"):
        result.message("prior_y1", "s1")
    assert result.clamp("u0").mean.shape == (2,)


def test_unknown_kept_messages_and_clamps_are_named():
    program = compile_schedule(_graph(1e3), _schedule())
    upd = _updates(np.random.default_rng(9))
    with pytest.raises(ValueError, match="computes no message prior_u0 -> s0"):
        FusedProgram(program, upd, keep_messages=[("prior_u0", "s0")])
    with pytest.raises(ValueError, match="variable 's1' is neither observed nor decided"):
        FusedProgram(program, upd, keep_clamps=["s1"])


def test_a_parameter_of_another_form_returns_none():
    program = compile_schedule(_graph(1e3), _schedule())
    rng = np.random.default_rng(7)
    fused = FusedProgram(program, _updates(rng), keep_messages=KEEP)
    upd = _updates(rng)
    upd["belief"] = {"mean": np.zeros(4), "cov": None,  # improper: a canonical message
                     "precision": np.diag([1.0, 1.0, 0.0, 0.0])}
    assert fused.run(upd) is None


def test_a_matrix_that_is_not_positive_definite_returns_none():
    program = compile_schedule(_graph(1e3), _schedule())
    rng = np.random.default_rng(8)
    fused = FusedProgram(program, _updates(rng), keep_messages=KEEP)
    upd = _updates(rng, (3,))
    upd["observation2"]["covariance"][1, :, 0] = -50.0  # Λ = P_y + Σ_k not PD (unchecked)
    assert fused.run(upd) is None


@pytest.mark.parametrize("bad", [0, 5])
def test_a_matrix_that_is_not_positive_definite_in_one_lane_returns_none(bad):
    program = compile_schedule(_graph(1e3), _schedule())
    rng = np.random.default_rng(12)
    fused = FusedProgram(program, _updates(rng), keep_messages=KEEP)
    upd = _updates(rng, (6,))  # two lane blocks, the second padded
    upd["observation2"]["covariance"][bad, :, 0] = -50.0
    assert fused.run(upd) is None


def test_a_shared_matrix_that_is_not_positive_definite_returns_none():
    program = compile_schedule(_graph(1e3), _schedule())
    rng = np.random.default_rng(11)
    fused = FusedProgram(program, _updates(rng), keep_messages=KEEP)
    upd = _updates(rng)
    upd["observation1"]["covariance"][:, 0] = -50.0  # fails in an op run once for the batch
    assert fused.run(upd) is None


def test_a_schedule_without_a_lowering_is_named():
    graph = hmm.build_graph(4, 3)  # on the older engine, which FusedProgram lowers
    program = compile_schedule(graph,
                               forward_backward_schedule(graph, [f"z{t}" for t in range(4)]))
    with pytest.raises(FusionError,
                       match=r"graph 'hmm', step 3 \(factor 'trans0'\): rule 'to_y' has no fused"):
        FusedProgram(program)


def test_an_iterated_schedule_is_refused():
    from fgraph.schedule import flooding_schedule
    graph = _graph(1e3)
    program = compile_schedule(graph, flooding_schedule(graph, max_iter=2))
    with pytest.raises(FusionError, match="iterated schedule"):
        FusedProgram(program)


def test_ops_whose_results_nothing_needs_are_dropped():
    # a hand-made table: op 1 reads op 0's output; op 2's output is neither read nor kept
    s = vm.SCRATCH
    ops = np.array([[vm.OPS["add"], s + 10, s, s + 2, 2, 0, 0, 0],
                    [vm.OPS["add"], s + 20, s + 10, s + 2, 2, 0, 0, 0],
                    [vm.OPS["add"], s + 30, s, s + 2, 2, 0, 0, 0]], dtype=np.int64)
    np.testing.assert_array_equal(live_ops(ops, {s + 20}), ops[:2])
    np.testing.assert_array_equal(live_ops(ops, {s + 30}), ops[2:])
    assert live_ops(ops, set()).shape == (0, vm.WIDTH)


def test_a_program_keeping_fewer_messages_runs_fewer_ops():
    program = compile_schedule(_graph(1e3), _schedule())
    rng = np.random.default_rng(12)
    upd = _updates(rng, (5,))
    every = FusedProgram(program, upd, keep_messages=KEEP)
    fewer = FusedProgram(program, upd, keep_messages=KEEP[:1], keep_clamps=[])
    assert len(fewer.ops) < len(every.ops)
    _assert_same(every.run(upd), program.run(upd))
    a, b = fewer.run(upd).message(*KEEP[0]), program.run(upd).message(*KEEP[0])
    for (name, x), (_, y) in zip(_fields(a), _fields(b), strict=True):
        np.testing.assert_allclose(x, np.broadcast_to(y, x.shape), rtol=0, atol=1e-12,
                                   err_msg=name)


@pytest.mark.parametrize("batch", [(), (5,)], ids=["one", "batch5"])
def test_a_callers_array_rewritten_in_place_is_read_again(batch):
    # the first run's arrays are the template's; a later run passes the same array objects
    # with new values written into them: the run must read the new values
    program = compile_schedule(_graph(1e3), _schedule())
    rng = np.random.default_rng(13)
    upd = _updates(rng, batch)
    fused = FusedProgram(program, upd, keep_messages=KEEP)
    _assert_same(fused.run(upd), program.run(upd))
    new = _updates(rng, batch)
    for name, params in upd.items():
        for key, value in params.items():
            value[...] = new[name][key]
    _assert_same(fused.run(upd), program.run(upd))
