"""``plan`` against the independent numpy transcription (``fgraph_models.isac.model.reference``)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fgraph_models.isac import IsacConfig, plan
from fgraph_models.isac.model import reference as ref
from tests.models.isac.helpers import CountingCkm, random_belief, random_desired

CFG = IsacConfig()


def _rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("ckm_at", ["desired", "predicted"])
def test_plan_matches_reference(seed, ckm_at):
    rng = np.random.default_rng(seed)
    cfg = CFG.replace(ckm_at=ckm_at)
    mean, cov = random_belief(rng)
    desired = random_desired(rng, start=mean[:2])
    ckm = CountingCkm(scale=rng.uniform(0.2, 5.0))
    got = plan(mean, cov, desired, ckm, cfg)
    assert ckm.calls == (1 if ckm_at == "desired" else 2)  # all T × |K| queries in one call
    want = ref.plan_looped(mean, cov, desired, ckm, cfg)
    assert _rel(got.u, want["u"]) < 1e-9
    assert got.k == want["k"]
    np.testing.assert_allclose(got.log_q_k, want["log_q_k"], rtol=0, atol=1e-9)
    # the whole horizon too (same decisions, so the same forward path)
    assert np.array_equal(got.k_horizon, want["k_horizon"])
    assert _rel(got.u_horizon, want["u_horizon"]) < 1e-8
    for key in ("m_tot", "P_tot", "m_bw", "P_bw"):
        assert _rel(getattr(got, key), want[key]) < 1e-8, key
    for key in ("forward_mean", "forward_cov", "fuse_mean", "fuse_cov", "u_cov", "ckm_var"):
        assert _rel(getattr(got, key), want[key]) < 1e-8, key


def test_k_varies_with_the_ckm():
    """The oracle comparison is only meaningful if k* is not constant: check both ends of K."""
    rng = np.random.default_rng(1)
    mean, cov = random_belief(rng)
    desired = random_desired(rng, start=mean[:2])
    ks = {int(plan(mean, cov, desired, CountingCkm(scale=s), CFG).k) for s in (1e-4, 1e-2, 30.0)}
    assert min(ks) == 50 and max(ks) == 400


def test_batched_equals_looped_and_broadcast_desired():
    rng = np.random.default_rng(7)
    mean, cov = random_belief(rng, (3, 4))
    desired = random_desired(rng, (3, 4))
    ckm = CountingCkm()
    got = plan(mean, cov, desired, ckm, CFG)
    assert ckm.calls == 1 and ckm.queries == 3 * 4 * 10 * 8
    assert got.u.shape == (3, 4, 2) and got.k.shape == (3, 4) and got.log_q_k.shape == (3, 4, 8)
    assert got.efe.shape == (3, 4) and got.P_bw.shape == (3, 4, 11, 4, 4)
    want = ref.plan_looped(mean, cov, desired, ckm, CFG)
    np.testing.assert_allclose(got.u, want["u"], rtol=1e-9, atol=1e-12)
    assert np.array_equal(got.k, want["k"])
    single = plan(mean[1, 2], cov[1, 2], desired[1, 2], ckm, CFG)
    np.testing.assert_allclose(single.u, got.u[1, 2], rtol=1e-12, atol=1e-14)
    # one desired window shared by every agent: the backward pass runs once
    shared = plan(mean, cov, desired[0, 0], ckm, CFG)
    tiled = plan(mean, cov, np.broadcast_to(desired[0, 0], (3, 4, 10, 2)), ckm, CFG)
    np.testing.assert_allclose(shared.u, tiled.u, rtol=1e-12, atol=1e-14)
    batched_ref = ref.plan_batched(mean, cov, desired, ckm, CFG)
    np.testing.assert_allclose(batched_ref["u"], want["u"], rtol=1e-9, atol=1e-12)
    assert np.array_equal(batched_ref["k_horizon"], want["k_horizon"])


@pytest.mark.parametrize("which", ["both", "sigma2", "sigma0_2"])
def test_each_exact_limit_is_the_limit_of_its_constant(which):
    rng = np.random.default_rng(7)
    mean, cov = random_belief(rng)
    desired = random_desired(rng, start=mean[:2])
    ckm = CountingCkm()
    names = ["sigma2", "sigma0_2"] if which == "both" else [which]
    exact = plan(mean, cov, desired, ckm, CFG.replace(**dict.fromkeys(names)))
    errors = []
    for big in (1e4, 1e6, 1e8):
        finite = plan(mean, cov, desired, ckm, CFG.replace(**dict.fromkeys(names, big)))
        errors.append(np.abs(finite.u_horizon - exact.u_horizon).max())
    assert errors[1] < errors[0] / 10 and errors[2] < errors[1] / 10 and errors[2] < 1e-6


@pytest.mark.parametrize("seed", range(3))
def test_exact_limit_is_the_limit_of_growing_constants(seed):
    rng = np.random.default_rng(100 + seed)
    mean, cov = random_belief(rng)
    desired = random_desired(rng, start=mean[:2])
    ckm = CountingCkm()
    exact = plan(mean, cov, desired, ckm, CFG.replace(sigma2=None, sigma0_2=None))
    errors = []
    for big in (1e4, 1e6, 1e8):
        finite = plan(mean, cov, desired, ckm, CFG.replace(sigma2=big, sigma0_2=big))
        errors.append(np.abs(finite.u_horizon - exact.u_horizon).max())
        assert np.array_equal(finite.k_horizon, exact.k_horizon) or big < 1e6
    # the error shrinks like 1/σ² (two decades per step, allow one)
    assert errors[1] < errors[0] / 10 and errors[2] < errors[1] / 10
    assert errors[2] < 1e-6
    # the terminal message and its image one step back (precision of rank 2) are improper
    assert np.all(np.isnan(exact.P_bw[..., -2:, :, :])) and np.all(np.isnan(exact.P_tot[-1]))
    assert np.all(np.isfinite(exact.P_bw[..., :-2, :, :]))
    assert np.all(np.isfinite(exact.P_tot[:-1]))


def _valid_args(rng):
    mean, cov = random_belief(rng)
    return mean, cov, random_desired(rng, start=mean[:2])


@pytest.mark.parametrize("bad, match", [
    (lambda p, k: np.full((len(p), 2), np.nan), "ckm returned NaN"),
    (lambda p, k: -np.ones((len(p), 2)), "ckm returned non-positive"),
    (lambda p, k: np.ones((len(p), 3)), "ckm returned variances of shape"),
    (lambda p, k: np.ones(len(p)), "ckm returned variances of shape"),
])
def test_bad_ckm_is_named(bad, match):
    mean, cov, desired = _valid_args(np.random.default_rng(0))
    with pytest.raises(ValueError, match=match):
        plan(mean, cov, desired, bad, CFG)


def test_bad_beliefs_are_named():
    mean, cov, desired = _valid_args(np.random.default_rng(0))
    ckm = CountingCkm()
    with pytest.raises(ValueError, match="belief mean"):
        plan(mean[:3], cov, desired, ckm, CFG)
    with pytest.raises(ValueError, match="belief cov"):
        plan(mean, cov[:3, :3], desired, ckm, CFG)
    with pytest.raises(ValueError, match="belief cov is not positive semi-definite"):
        plan(mean, cov - 5 * np.eye(4), desired, ckm, CFG)
    with pytest.raises(ValueError, match="belief cov is not symmetric"):
        plan(mean, cov + np.triu(np.ones((4, 4)), 1), desired, ckm, CFG)
    with pytest.raises(ValueError, match="belief cov contains NaN"):
        plan(mean, np.full((4, 4), np.nan), desired, ckm, CFG)
    with pytest.raises(ValueError, match="desired"):
        plan(mean, cov, desired[:, :1], ckm, CFG)
    with pytest.raises(ValueError, match="desired batch"):
        plan(np.stack([mean] * 3), np.stack([cov] * 3), np.stack([desired] * 2), ckm, CFG)


def _joint_gaussian_u(mean, cov, desired, lam_obs, config, clamp_u=()):
    """Brute force: the exact marginal mean of every u_j in the joint Gaussian of the planning
    model — q(s_t), the transitions, p_u, a Gaussian observation message per step
    N([y^des; 0]; s_j, diag(Λ_j, σ² I)) and the terminal prior — built as one precision matrix
    over (s_0, u_0, s_1, …, s_T) and solved directly. ``clamp_u`` fixes u_0 … u_{m-1}."""
    A, B, Q = config.A(), config.B(), config.Q()
    R = config.R_goal()
    T = len(desired)
    n = 4 * (T + 1) + 2 * T

    def s_idx(j):
        return slice(6 * j, 6 * j + 4)

    def u_idx(j):
        return slice(6 * j + 4, 6 * j + 6)

    J, h = np.zeros((n, n)), np.zeros(n)

    def add(rows, M, b, prec):
        # a factor N(b; M x_rows, prec⁻¹): adds Mᵀ prec M and Mᵀ prec b
        J[np.ix_(rows, rows)] += M.T @ prec @ M
        h[rows] += M.T @ prec @ b

    P_inv = np.linalg.inv(cov)
    add(np.r_[s_idx(0)], np.eye(4), mean, P_inv)
    Q_inv = np.linalg.inv(Q)
    for j in range(T):
        rows = np.r_[np.arange(n)[s_idx(j)], np.arange(n)[u_idx(j)], np.arange(n)[s_idx(j + 1)]]
        add(rows, np.hstack([A, B, -np.eye(4)]), np.zeros(4), Q_inv)  # s' − A s − B u ~ N(0, Q)
        add(np.arange(n)[u_idx(j)], np.eye(2), np.zeros(2), R)
        obs_prec = np.zeros((4, 4))
        obs_prec[:2, :2] = np.linalg.inv(lam_obs[j])
        obs_prec[2:, 2:] = np.eye(2) / config.sigma2
        add(np.arange(n)[s_idx(j + 1)], np.eye(4), np.r_[desired[j], 0.0, 0.0], obs_prec)
    add(np.arange(n)[s_idx(T)], np.eye(4), np.zeros(4), np.eye(4) / config.sigma0_2)
    free = np.ones(n, bool)
    x_fixed = np.zeros(n)
    for j, u in enumerate(clamp_u):
        free[u_idx(j)] = False
        x_fixed[u_idx(j)] = u
    h_c = h[free] - J[np.ix_(free, ~free)] @ x_fixed[~free]
    x = np.linalg.solve(J[np.ix_(free, free)], h_c)
    full = x_fixed.copy()
    full[free] = x
    return np.stack([full[u_idx(j)] for j in range(T)])


@pytest.mark.parametrize("seed", range(3))
def test_controls_are_exact_marginals_of_the_joint_gaussian(seed):
    """u*_t is the exact marginal mean of u_t in the whole horizon's joint Gaussian (with the
    moment-matched observation messages); u*_{t+1} is the same after clamping u*_t and using
    the observation message under k*_{t+1} (the documented forward propagation)."""
    rng = np.random.default_rng(200 + seed)
    mean, cov = random_belief(rng)
    desired = random_desired(rng, start=mean[:2], horizon=5)
    cfg = CFG.replace(horizon=5, sigma2=1e3, sigma0_2=1e3)
    ckm = CountingCkm(scale=rng.uniform(0.5, 3.0))
    p = plan(mean, cov, desired, ckm, cfg)
    w = np.exp(cfg.log_prior_k())
    Qg_inv = np.linalg.inv(cfg.Q_goal())
    lam_bar = Qg_inv + np.einsum("k,tkd,de->tde", w, p.ckm_var, np.eye(2))
    u_joint = _joint_gaussian_u(mean, cov, desired, lam_bar, cfg)
    # relative to the vector's size: the joint solve's conditioning (~1e7) limits the oracle
    assert _rel(p.u, u_joint[0]) < 1e-9
    # step 1: u_0 clamped at u*_0 and the message at s_1 under the decided k*_1
    idx = np.searchsorted(cfg.K(), p.k_horizon[0])
    lam_1 = lam_bar.copy()
    lam_1[0] = Qg_inv + np.diag(p.ckm_var[0, idx])
    u_joint_1 = _joint_gaussian_u(mean, cov, desired, lam_1, cfg, clamp_u=[p.u])
    assert _rel(p.u_horizon[1], u_joint_1[1]) < 1e-8


def test_schedules_are_compiled_once_per_config_and_horizon():
    from fgraph_models.isac.model.graph import planning_program, planning_schedule

    a, b = planning_program(CFG, 10), planning_program(CFG.replace(), 10)
    assert a is b and planning_program(CFG, 5) is not a
    steps = planning_schedule(3).steps
    assert [str(s) for s in steps[:6]] == ["prior_y3 -> y3", "prior_k3 -> k3",
                                          "observation3 -> s3", "terminal -> s3",
                                          "prior_u2 -> u2", "transition2 -> s2"]
    assert [str(s) for s in steps[-6:]] == ["transition2 -> u2", "decide u2",
                                           "transition2 -> s3", "observation3 -> k3",
                                           "decide k3", "observation3 -> s3"]


def test_point_mass_belief_is_allowed():
    """A PSD (here zero) belief covariance is valid: the state is known exactly."""
    mean = np.array([-10.0, 1.0, 1.0, 0.0])
    desired = CFG.desired_window(400)
    got = plan(mean, np.zeros((4, 4)), desired, CountingCkm(), CFG)
    want = ref.plan_looped(mean, np.zeros((4, 4)), desired, CountingCkm(), CFG)
    assert _rel(got.u, want["u"]) < 1e-9 and got.k == want["k"]


@pytest.mark.parametrize("changes", [
    {"dt": 0.2, "sigma_w": 0.05, "alpha": 1e-5, "subcarriers": (100, 200, 300)},
    {"q_goal": [[1.0, 0.3], [0.3, 0.8]], "r_goal": [[0.5, -0.1], [-0.1, 0.05]]},
    {"sigma2": 50.0, "sigma0_2": 20.0, "alpha": 0.0},
])
def test_plan_matches_reference_on_other_configs(changes):
    rng = np.random.default_rng(42)
    cfg = CFG.replace(horizon=4, **changes)
    mean, cov = random_belief(rng, (3,))
    desired = random_desired(rng, (3,), horizon=4)
    ckm = CountingCkm(scale=1.5)
    got = plan(mean, cov, desired, ckm, cfg)
    want = ref.plan_looped(mean, cov, desired, ckm, cfg)
    assert _rel(got.u_horizon, want["u_horizon"]) < 1e-9
    assert np.array_equal(got.k_horizon, want["k_horizon"])
    np.testing.assert_allclose(got.log_q_k_horizon, want["log_q_k_horizon"], atol=1e-9)


@settings(max_examples=8, deadline=None)
@given(st.lists(st.integers(1, 3), min_size=0, max_size=2), st.booleans(), st.integers(0, 10**6))
def test_any_batch_shape_equals_the_single_agent_plans(batch, share_window, seed):
    """Property: a batched plan equals the single-agent plans, for any leading dims and with
    the desired window shared or per agent."""
    rng = np.random.default_rng(seed)
    batch = tuple(batch)
    cfg = CFG.replace(horizon=3)
    mean, cov = random_belief(rng, batch)
    desired = random_desired(rng, () if share_window else batch, horizon=3)
    ckm = CountingCkm()
    got = plan(mean, cov, desired, ckm, cfg)
    assert got.u.shape == (*batch, 2) and got.k.shape == batch and got.efe.shape == batch
    for idx in np.ndindex(*batch):
        d = desired if share_window else desired[idx]
        one = plan(mean[idx], cov[idx], d, ckm, cfg)
        np.testing.assert_allclose(got.u[idx], one.u, rtol=1e-11, atol=1e-14)
        assert got.k[idx] == one.k
        np.testing.assert_allclose(got.efe[idx], one.efe, rtol=1e-11)


@pytest.mark.parametrize("n_agents", [64, 300])
def test_large_batches_match_the_looped_reference(n_agents):
    """Past the batch size where the structure-of-arrays kernels switch on (>= 32-48 agents),
    every agent's plan still equals the independent single-agent transcription."""
    rng = np.random.default_rng(n_agents)
    mean, cov = random_belief(rng, (n_agents,))
    desired = random_desired(rng, (n_agents,), start=mean[..., None, :2])
    ckm = CountingCkm(scale=1.7)
    got = plan(mean, cov, desired, ckm, CFG)
    want = ref.plan_looped(mean, cov, desired, ckm, CFG)
    for i in range(n_agents):
        assert np.abs(got.u[i] - want["u"][i]).max() <= 1e-9 * np.abs(want["u"][i]).max() + 1e-12
    assert np.array_equal(got.k, want["k"])
    np.testing.assert_allclose(got.log_q_k, want["log_q_k"], rtol=0, atol=1e-9)
    assert len(set(want["k"].tolist())) > 1  # the comparison covers more than one decision


@pytest.mark.parametrize("shape", [(0, 2), (1, 2), (37, 2)])
def test_repeat_rows_equals_numpy_repeat(shape):
    from fgraph_models.isac.model.planning import _repeat_rows

    rows = np.random.default_rng(1).standard_normal(shape)
    for source in (rows, np.asfortranarray(rows), rows[::-1]):
        out = _repeat_rows(source, 8)
        assert out.flags.writeable and out.flags.c_contiguous
        np.testing.assert_array_equal(out, np.repeat(source, 8, axis=0))


@pytest.mark.parametrize("batch", [(), (70,)])
def test_a_plan_is_not_changed_by_the_next_one(batch):
    """Nothing a plan returns aliases memory that a later plan writes: a second plan leaves
    the first one's arrays as they were."""
    rng = np.random.default_rng(41)
    cfg = IsacConfig()
    mean, cov = random_belief(rng, batch)
    first = plan(mean, cov, random_desired(rng, batch), CountingCkm(), cfg)
    names = ("u", "k", "log_q_k", "efe", "efe_steps", "u_horizon", "u_cov", "k_horizon",
             "log_q_k_horizon", "ckm_var")
    before = {name: np.array(getattr(first, name), copy=True) for name in names}
    mean2, cov2 = random_belief(rng, batch)
    plan(mean2, cov2, random_desired(rng, batch), CountingCkm(scale=3.0), cfg)
    for name in names:
        np.testing.assert_array_equal(getattr(first, name), before[name], err_msg=name)
    assert np.all(np.isfinite(first.forward_mean))  # the inspection quantities too


@pytest.mark.parametrize("batch", [(), (70,)])
def test_arrays_rewritten_in_place_plan_as_fresh_ones(batch):
    """A caller that keeps its belief and desired arrays and writes each step's values into
    them (a closed loop's buffers) gets the plan of the new values: no compiled program takes
    a caller's array for one it has already read because it is the same object."""
    rng = np.random.default_rng(43)
    cfg = IsacConfig(sigma2=2e3)
    mean, cov = random_belief(rng, batch)
    desired = random_desired(rng, batch)
    plan(mean, cov, desired, CountingCkm(), cfg)
    for _ in range(2):
        new_mean, new_cov = random_belief(rng, batch)
        mean[...], cov[...], desired[...] = new_mean, new_cov, random_desired(rng, batch)
        reused = plan(mean, cov, desired, CountingCkm(), cfg)
        fresh = plan(mean.copy(), cov.copy(), desired.copy(), CountingCkm(), cfg)
        for name in ("u", "k", "log_q_k", "efe", "u_horizon", "u_cov", "k_horizon"):
            np.testing.assert_array_equal(getattr(reused, name), getattr(fresh, name),
                                          err_msg=name)


def test_plan_is_a_plain_value_and_its_efe_is_that_of_its_actions():
    """Every field of a Plan is an array computed in the call (no callables, no engine re-run:
    it pickles and compares by value), and the EFE traced in the call equals ``efe_steps`` of
    the plan's own q(u), q(k) (the public, validated entry point)."""
    import dataclasses
    import pickle

    from fgraph_models.isac import efe_steps

    rng = np.random.default_rng(3)
    mean, cov = random_belief(rng, (3,))
    desired = random_desired(rng, (3,))
    p = plan(mean, cov, desired, CountingCkm(), CFG)
    for f in dataclasses.fields(p):
        assert isinstance(getattr(p, f.name), np.ndarray), f.name
    q = pickle.loads(pickle.dumps(p))
    np.testing.assert_array_equal(q.tot_eta, p.tot_eta)
    got = efe_steps(mean, cov, p.u_horizon, p.u_cov, p.log_q_k_horizon, desired, p.ckm_var, CFG)
    np.testing.assert_allclose(p.efe_steps, got, rtol=1e-12)
    np.testing.assert_allclose(p.efe, got.sum(-1), rtol=1e-12)
