"""The compiled kernels of :mod:`fgraph.kernels` against the numpy paths they replace.

Each rule is run twice on the same random inputs, with the kernels and with
``fgraph.kernels.ENABLED`` switched off (the numpy path), batched and unbatched, including
singular (improper) precisions; the results agree to 1e-12. Bad input still raises the rules'
named errors with the kernels on.
"""

from __future__ import annotations

import numpy as np
import pytest

from fgraph import kernels
from fgraph.categorical import Categorical
from fgraph.factors import linear_gaussian as lg
from fgraph.factors import switching_observation as so
from fgraph.factors.evidence import one_hot
from fgraph.gaussian import CanonicalGaussian, MomentGaussian
from fgraph.products import multiply
from fgraph.variables import DiscreteVariable, GaussianVariable

pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason="numba kernels disabled")


def _spd(rng, batch, d, jitter=0.1):
    X = rng.standard_normal((*batch, d, d))
    return X @ X.swapaxes(-1, -2) + jitter * np.eye(d)


def _psd_singular(rng, batch, d, rank):
    X = rng.standard_normal((*batch, d, rank))
    return X @ X.swapaxes(-1, -2)


def _both(monkeypatch, fn, kernel):
    """fn() with the kernels (checking that ``kernels.<kernel>`` ran), then with the numpy
    path."""
    calls = []
    original = getattr(kernels, kernel)
    with monkeypatch.context() as m:
        m.setattr(kernels, kernel, lambda *a: calls.append(1) or original(*a))
        fast = fn()
    assert calls, f"the rule did not use kernels.{kernel}"
    with monkeypatch.context() as m:
        m.setattr(kernels, "ENABLED", False)
        slow = fn()
    return fast, slow


def _close(a, b, tol=1e-12):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    scale = max(1.0, float(np.abs(b).max()))
    assert np.abs(a - b).max() <= tol * scale


def _close_msg(a, b, tol=1e-12):
    assert type(a) is type(b)
    fields = ("eta", "prec") if isinstance(a, CanonicalGaussian) else ("mean", "cov")
    for f in fields:
        _close(getattr(a, f), getattr(b, f), tol)


#: one agent, small batches (the scalar kernels) and large ones (the lane-blocked kernels of
#: fgraph.kernels_lanes, from MIN_BATCH = 64 elements; 135 is not a multiple of LANES)
BATCHES = [(), (7,), (3, 5), (70,), (9, 15)]


@pytest.mark.parametrize("batch", BATCHES)
@pytest.mark.parametrize("dx", [4, 2])
@pytest.mark.parametrize("d", kernels.DIMS)
@pytest.mark.parametrize("rank", [None, 1])
def test_pull_back_matches_numpy(monkeypatch, batch, dx, d, rank):
    rng = np.random.default_rng(d * 10 + dx + len(batch))
    lam = _spd(rng, batch, d) if rank is None else _psd_singular(rng, batch, d, rank)
    msg = CanonicalGaussian(rng.standard_normal((*batch, d)), lam)
    A = rng.standard_normal((d, dx))
    noise = _spd(rng, (), d)  # shared, as the transition's Q + B R⁻¹ Bᵀ
    for offset in (np.zeros(d), rng.standard_normal((*batch, d))):
        fast, slow = _both(monkeypatch, lambda offset=offset: lg._pull_back_canonical(
            msg, A, np.ascontiguousarray(A.T), offset, noise + 0.0 * lam), "pull_back")
        _close_msg(fast, slow)
        assert np.array_equal(fast.prec, fast.prec.swapaxes(-1, -2))


@pytest.mark.parametrize("batch", BATCHES)
@pytest.mark.parametrize("d", kernels.FUSE_DIMS)
@pytest.mark.parametrize("rank", [None, 1, 0])
def test_fuse_matches_numpy(monkeypatch, batch, d, rank):
    rng = np.random.default_rng(100 + d + len(batch))
    prec = _spd(rng, batch, d) if rank is None else _psd_singular(rng, batch, d, rank)
    mom = MomentGaussian(rng.standard_normal((*batch, d)), _spd(rng, batch, d))
    can = CanonicalGaussian(rng.standard_normal((*batch, d)), prec)
    fast, slow = _both(monkeypatch, lambda: multiply([mom, can]), "fuse")
    _close_msg(fast, slow)
    # closed form: (P⁻¹ + Λ)⁻¹ and (P⁻¹ + Λ)⁻¹ (P⁻¹ m + η)
    info = np.linalg.inv(mom.cov) + prec
    cov = np.linalg.inv(info)
    mean = np.linalg.solve(info, (np.linalg.solve(mom.cov, mom.mean[..., None])[..., 0]
                                  + can.eta)[..., None])[..., 0]
    _close(fast.cov, cov, 1e-10)
    _close(fast.mean, mean, 1e-10)


def test_fuse_keeps_a_shared_covariance_shared(monkeypatch):
    """Means batched, covariances shared: the numpy path runs (the covariance stays shared)."""
    rng = np.random.default_rng(3)
    mom = MomentGaussian(rng.standard_normal((6, 4)), _spd(rng, (), 4))
    can = CanonicalGaussian(rng.standard_normal((6, 4)), _spd(rng, (), 4))
    out = multiply([mom, can])
    assert out.cov.shape == (4, 4) and out.mean.shape == (6, 4)


@pytest.mark.parametrize("batch", BATCHES)
@pytest.mark.parametrize("dy", kernels.DIMS)
def test_affine_matches_numpy(monkeypatch, batch, dy):
    rng = np.random.default_rng(200 + dy + len(batch))
    p = SimpleNs(matrices=(rng.standard_normal((dy, 4)),))
    p.transposed = (np.ascontiguousarray(p.matrices[0].T),)
    g = MomentGaussian(rng.standard_normal((*batch, 4)), _spd(rng, batch, 4))

    def run():
        p.cache = {}
        return lg._pushed(p, 0, g)

    (m1, c1), (m2, c2) = _both(monkeypatch, run, "affine")
    _close(m1, m2)
    _close(c1, c2)
    _close(c1, p.matrices[0] @ g.cov @ p.matrices[0].T)


class SimpleNs:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def _observation(rng, batch, C=None, sigma2=None, K=5):
    from fgraph import SwitchingGaussianObservation
    y, x = GaussianVariable("y", 2), GaussianVariable("x", 4)
    k = DiscreteVariable("k", tuple(range(10, 10 + 10 * K, 10)))
    C = np.hstack([np.eye(2), np.zeros((2, 2))]) if C is None else C
    table = _spd(rng, (*batch, K), 2)
    f = SwitchingGaussianObservation("obs", y, x, k, C, table, nullspace_variance=sigma2)
    return f, k


@pytest.mark.parametrize("batch", BATCHES)
@pytest.mark.parametrize("sigma2", [None, 1e4])
@pytest.mark.parametrize("general_C", [False, True])
def test_observation_to_x_matches_numpy(monkeypatch, batch, sigma2, general_C):
    rng = np.random.default_rng(300 + len(batch))
    C = rng.standard_normal((2, 4)) if general_C else None
    f, k = _observation(rng, batch, C, sigma2)
    p = f.prepared
    gy = MomentGaussian(rng.standard_normal((*batch, 2)), _spd(rng, (), 2))
    weights = Categorical(k.support, rng.standard_normal((*batch, len(k.support))))
    decided = one_hot(k, rng.integers(0, len(k.support), batch))
    for msg_k in (weights, decided):
        p.weights_memo[:] = [None, None]
        fast, slow = _both(monkeypatch, lambda msg_k=msg_k: so.to_x(p, gy, msg_k, collapse=True),
                           "obs_lift2")
        _close_msg(fast, slow)


@pytest.mark.parametrize("batch", [*BATCHES, (64,)])  # (64,): the logarithms in numpy
@pytest.mark.parametrize("general_C", [False, True])
def test_observation_to_k_matches_numpy(monkeypatch, batch, general_C):
    rng = np.random.default_rng(400 + len(batch))
    C = rng.standard_normal((2, 4)) if general_C else None
    f, _ = _observation(rng, batch, C)
    gx = MomentGaussian(rng.standard_normal((*batch, 4)), _spd(rng, batch, 4))
    gy = MomentGaussian(rng.standard_normal((*batch, 2)), _spd(rng, (), 2))
    fast, slow = _both(monkeypatch, lambda: so.to_k(f.prepared, gy, gx),
                           "obs_evidence2")
    _close(fast.log_p, slow.log_p)


def test_observation_bad_covariance_names_the_factor():
    """A Λ that is not positive definite: the kernel reports it and the rule's numpy path
    raises the named error."""
    rng = np.random.default_rng(5)
    f, k = _observation(rng, (3,))
    p = f.prepared
    gy = MomentGaussian(np.zeros((3, 2)), -10.0 * np.eye(2))
    with pytest.raises(ValueError, match="obs"):
        so.to_x(p, gy, Categorical(k.support, np.zeros((3, len(k.support)))), collapse=True)
    gx = MomentGaussian(np.zeros((3, 4)), np.broadcast_to(np.eye(4), (3, 4, 4)).copy())
    with pytest.raises(ValueError, match="obs"):
        so.to_k(p, gy, gx)


def test_flat_layout():
    rng = np.random.default_rng(6)
    a = rng.standard_normal((3, 5, 4, 4))
    batch = kernels.batch_of((a, 2), (np.zeros(4), 1))
    assert batch == (3, 5)
    assert kernels.flat(a, 2, batch).shape == (15, 4, 4)
    assert kernels.flat(np.zeros(4), 1, batch).shape == (1, 4)
    shared = np.broadcast_to(np.arange(4.0), (3, 5, 4))
    assert kernels.flat(shared, 1, batch).shape == (1, 4)  # not copied to the batch
    partial = rng.standard_normal((5, 4))
    assert kernels.batch_of((a, 2), (partial, 1)) == (3, 5)
    out = kernels.flat(partial, 1, (3, 5))
    assert out.shape == (15, 4) and np.array_equal(out[5:10], partial)
    assert kernels.unflat(np.zeros((15, 4)), (3, 5)).shape == (3, 5, 4)
    assert kernels.unflat(np.zeros((1, 4)), ()).shape == (4,)


@pytest.mark.parametrize("batch", BATCHES)
@pytest.mark.parametrize("dx", [4, 2])
@pytest.mark.parametrize("d", kernels.DIMS)
def test_pull_back_moment_matches_numpy(monkeypatch, batch, dx, d):
    rng = np.random.default_rng(500 + d * 10 + dx + len(batch))
    msg = MomentGaussian(rng.standard_normal((*batch, d)), _spd(rng, batch, d))
    A = rng.standard_normal((d, dx))
    noise = _spd(rng, (), d)
    p = SimpleNs(name="f")
    for offset in (np.zeros(d), rng.standard_normal((*batch, d))):
        fast, slow = _both(monkeypatch, lambda offset=offset: lg._pull_back_moment(
            p, msg, A, offset, noise), "pull_back_moment")
        _close_msg(fast, slow)
        assert np.array_equal(fast.prec, fast.prec.swapaxes(-1, -2))


def test_pull_back_moment_not_pd_names_the_factor():
    p = SimpleNs(name="trans")
    msg = MomentGaussian(np.zeros((3, 4)), -np.broadcast_to(np.eye(4), (3, 4, 4)))
    with pytest.raises(ValueError, match="trans"):
        lg._pull_back_moment(p, msg, np.eye(4), np.zeros(4), 0.5 * np.eye(4))


def test_other_dimensions_take_the_numpy_path(monkeypatch):
    """A 3-D y: no kernel is compiled for it; the rule's numpy path gives the message."""
    rng = np.random.default_rng(8)
    msg = CanonicalGaussian(rng.standard_normal((5, 3)), _spd(rng, (5,), 3))
    called = []
    monkeypatch.setattr(kernels, "pull_back", lambda *a: called.append(1))
    out = lg._pull_back_canonical(msg, np.eye(3), np.eye(3), np.zeros(3), _spd(rng, (5,), 3))
    assert not called and out.prec.shape == (5, 3, 3)


def _transition(rng, batch):
    from fgraph import LinearGaussian
    s, u, s2 = GaussianVariable("s", 4), GaussianVariable("u", 2), GaussianVariable("s2", 4)
    f = LinearGaussian("trans", s2, [s, u], [rng.standard_normal((4, 4)),
                                             rng.standard_normal((4, 2))], _spd(rng, (), 4))
    return f


@pytest.mark.parametrize("batch", BATCHES)
def test_transition_to_input_absorbing_matches_numpy(monkeypatch, batch):
    """The control message of the forward pass: the state's moment message absorbed inside
    the pull-back kernel."""
    rng = np.random.default_rng(600 + len(batch))
    f = _transition(rng, batch)
    rule = f.rules()["x2"].fn
    msg_y = CanonicalGaussian(rng.standard_normal((*batch, 4)), _psd_singular(rng, batch, 4, 3))
    msg_s = MomentGaussian(rng.standard_normal((*batch, 4)), _spd(rng, batch, 4))

    def run():
        f.prepared.cache.clear()
        return rule(f.prepared, msg_y, msg_s)

    fast, slow = _both(monkeypatch, run, "pull_back")
    _close_msg(fast, slow)


@pytest.mark.parametrize("batch", BATCHES)
def test_transition_to_output_matches_numpy(monkeypatch, batch):
    rng = np.random.default_rng(700 + len(batch))
    f = _transition(rng, batch)
    rule = f.rules()["y"].fn
    msg_s = MomentGaussian(rng.standard_normal((*batch, 4)), _spd(rng, batch, 4))
    msg_u = MomentGaussian(rng.standard_normal((*batch, 2)), _spd(rng, batch, 2))

    def run():
        f.prepared.cache.clear()
        return rule(f.prepared, msg_s, msg_u)

    fast, slow = _both(monkeypatch, run, "affine")
    _close_msg(fast, slow)


@pytest.mark.parametrize("n", [64, 135, 1000])
@pytest.mark.parametrize("shared", [True, False])
def test_lane_kernels_equal_the_scalar_kernels(n, shared):
    """The lane-blocked kernels run the scalar kernels' arithmetic operation for operation:
    the same numbers, with the model's matrices shared by the batch or batched too."""
    from fgraph import kernels_lanes, kernels_linear
    rng = np.random.default_rng(n + shared)
    m = 1 if shared else n

    def spd(k, d):
        return _spd(rng, (k,), d)

    lam = np.concatenate([_psd_singular(rng, (n // 2,), 4, 2), spd(n - n // 2, 4)])
    eta, offset = rng.standard_normal((n, 4)), rng.standard_normal((m, 4))
    noise, A = spd(m, 4), rng.standard_normal((m, 4, 4))
    B, mj, Pj = rng.standard_normal((m, 4, 2)), rng.standard_normal((n, 4)), spd(n, 4)
    cases = [
        (kernels_lanes.pull_back(lam, eta, noise, offset, A, *kernels_linear._NOTHING),
         kernels_linear._pull_back4(lam, eta, noise, offset, A, *kernels_linear._NOTHING)),
        (kernels_lanes.pull_back(lam, eta, noise, offset, B, A, mj, Pj),
         kernels_linear._pull_back4(lam, eta, noise, offset, B, A, mj, Pj)),
        (kernels_lanes.fuse(mj, Pj, eta, lam), kernels_linear._fuse4(mj, Pj, eta, lam)),
        (kernels_lanes.affine(A, mj, Pj, offset, noise),
         kernels_linear._affine4(A, mj, Pj, offset, noise)),
    ]
    for lane, scalar in cases:
        for a, b in zip(lane, scalar):
            assert a.shape == b.shape
            _close(a, b, 1e-14)
    assert kernels_lanes.pull_back(lam, eta, noise, offset, B, *kernels_linear._NOTHING) is None
