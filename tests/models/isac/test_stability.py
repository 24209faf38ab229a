"""Numerical stability of the inference recursion over 100,000 closed-loop steps."""

import numpy as np
from scipy.linalg import solve_discrete_are

from fgraph_models.isac import IsacConfig, infer
from fgraph_models.isac.model import reference as ref

CFG = IsacConfig()
N_STEPS = 100_000


def _steady_state(Sigma):
    """Posterior covariance of the stationary Kalman filter (discrete algebraic Riccati eq.)."""
    A, Q, C = CFG.A(), CFG.Q(), CFG.C()
    X = solve_discrete_are(A.T, C.T, Q, Sigma)  # the predicted covariance
    return X - X @ C.T @ np.linalg.solve(C @ X @ C.T + Sigma, C @ X)


def test_covariance_stays_spd_without_drift_over_100k_steps():
    rng = np.random.default_rng(0)
    A, B = CFG.A(), CFG.B()
    # three runs in one batch: a very precise sensor, a very poor one, and a switching one
    # whose variance follows a random k sequence over K (variance ∝ (200/k)^2, four decades)
    small, large = 1e-4 * np.eye(2), 1e2 * np.eye(2)
    ks = rng.choice(CFG.K(), size=N_STEPS)
    var_k = 0.05 * (200.0 / ks) ** 2 * np.where(rng.random(N_STEPS) < 0.1, 100.0, 1.0)
    mean = np.tile(CFG.initial_belief()[0], (3, 1))
    cov = np.tile(CFG.initial_belief()[1], (3, 1, 1))
    state = mean.copy()
    ref_m, ref_P = mean[2].copy(), cov[2].copy()
    gain = np.array([[2.0, 0, 3.0, 0], [0, 2.0, 0, 3.0]])
    checkpoints = []
    for t in range(N_STEPS):
        target = np.array([0.0, 0.0, 0.0, 0.0])
        u = -(mean - target) @ gain.T  # a stabilising feedback on the belief (closed loop)
        state = state @ A.T + u @ B.T + CFG.sigma_w * rng.standard_normal((3, 4))
        obs_cov = np.stack([small, large, var_k[t] * np.eye(2)])
        y = state[:, :2] + np.einsum("nde,ne->nd", np.sqrt(obs_cov), rng.standard_normal((3, 2)))
        mean, cov = infer(mean, cov, u, y, obs_cov, CFG)
        if t >= N_STEPS - 200:  # the literal transcription, on the switching run's tail
            if t == N_STEPS - 200:
                ref_m, ref_P = mean[2].copy(), cov[2].copy()
            else:
                ref_m, ref_P = ref.infer_one(ref_m, ref_P, u[2], y[2], obs_cov[2], CFG)
        if t % 1000 == 999:
            assert np.array_equal(cov, np.swapaxes(cov, -1, -2)), t  # exactly symmetric
            assert np.linalg.eigvalsh(cov)[:, 0].min() > 0, t
            checkpoints.append(cov[:2].copy())
    checkpoints = np.stack(checkpoints)
    for run, Sigma in enumerate((small, large)):
        P_inf = _steady_state(Sigma)
        # every checkpoint after the transient equals the Riccati fixed point: no drift
        err = np.abs(checkpoints[5:, run] - P_inf).max() / np.abs(P_inf).max()
        assert err < 1e-9, (run, err)
    # the switching run agrees with the transcription over its last 200 steps
    np.testing.assert_allclose(cov[2], ref_P, rtol=1e-8, atol=1e-14)
    assert np.all(np.isfinite(mean)) and np.abs(state).max() < 1e3
