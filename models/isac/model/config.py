"""`IsacConfig`: the paper's parameters in one typed, hashable dataclass.

Every field is named after the paper's symbol and cites the equation that uses it
(labels of ``aif_closed_loop_isac.tex``). The config is frozen and hashable, so compiled
schedules can be cached per ``(config, horizon)``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["CKM_AT_CHOICES", "IsacConfig"]

CKM_AT_CHOICES = ("desired", "predicted")


def _matrix2(value: Sequence, name: str) -> tuple[tuple[float, float], tuple[float, float]]:
    """A 2x2 symmetric positive-definite matrix from its diagonal ``(2,)`` or itself ``(2, 2)``."""
    arr = np.asarray(value, dtype=float)
    if arr.shape == (2,):
        arr = np.diag(arr)
    if arr.shape != (2, 2):
        raise ValueError(f"IsacConfig.{name} must be a diagonal (2,) or a (2, 2) matrix, "
                         f"got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or not np.allclose(arr, arr.T):
        raise ValueError(f"IsacConfig.{name} must be finite and symmetric, got {arr.tolist()}")
    if np.linalg.eigvalsh(arr).min() <= 0:
        raise ValueError(f"IsacConfig.{name} must be positive definite, got {arr.tolist()}")
    return (float(arr[0, 0]), float(arr[0, 1])), (float(arr[1, 0]), float(arr[1, 1]))


@dataclass(frozen=True)
class IsacConfig:
    """Parameters of the AIF closed-loop ISAC agent (paper Secs. II–IV, defaults of Sec. V).

    Attributes
    ----------
    horizon:
        Planning horizon T (eq. ``objective``: the sum over τ = t … t+T−1).
    dt:
        Sampling interval Δt in s, in A and B of eq. ``state_transition``.
    sigma_w:
        Process-noise standard deviation, Q = σ_w² I₄ (eq. ``state_transition``).
    q_goal:
        Observation goal weight Q_goal (J^est, eq. ``prior_y``: p_y = N(y_des, Q_goal⁻¹)).
        Given as a diagonal ``(2,)`` or a ``(2, 2)`` matrix; stored as a 2x2 tuple.
    r_goal:
        Control goal weight R_goal (J^ctrl, eq. ``prior_u``: p_u = N(0, R_goal⁻¹)).
    alpha:
        Sensing-cost weight α_goal (J^sens, eq. ``prior_k``: p_k ∝ N(k; 0, α⁻¹) on K).
    subcarriers:
        The candidate subcarrier counts K (Sec. II-B), in increasing order.
    subcarrier_spacing:
        B_sc in Hz (bandwidth k·B_sc, Sec. II-B).
    sigma2:
        σ², the diffuse prior on the velocity block of the observation message ⑤
        (eq. ``obs_msg_sum`` and below, Σ̄_k = diag(Λ_k, σ² I₂)). The paper only says σ² ≫ 1;
        the default 1e6 is our choice. ``None`` is the exact improper limit (zero precision).
    sigma0_2:
        σ₀², the terminal backward belief P^bw_{t+T} = σ₀² I₄ (end of Sec. IV-B-1).
        Default 1e6 (our choice for "≫ 1"); ``None`` is the exact improper limit.
    ckm_at:
        Where the planning stage queries the CKM (eq. ``cov_pred``): ``"desired"`` (the paper:
        Σ̂^ckm(k_τ) at the desired positions) or ``"predicted"`` (an option beyond the paper: the
        forward pass queries the CKM at its predicted positions C ŝ^pred_{τ+1}; the backward pass,
        which runs before any prediction exists, still uses the desired positions).
    n_steps:
        N, the number of closed-loop steps (Sec. V).
    ref_start, ref_end, ref_speed:
        The reference line (−50, 0) → (50, 0) m traversed at 1 m/s (Sec. V). Past its end the
        desired position holds at ``ref_end``.
    initial_state:
        True initial state s₀ = [l_x, l_y, v_x, v_y] of the closed loop. Not given in the paper;
        the default starts on the reference at the reference velocity.
    initial_belief_mean, initial_belief_cov:
        The agent's initial belief q(s₀) = N(mean, cov). Not given in the paper; the default is
        centred on ``initial_state`` with variances (1 m², 1 m², 0.1 m²/s², 0.1 m²/s²).
        ``initial_belief_cov`` is a diagonal ``(4,)`` or a ``(4, 4)`` matrix.
    """

    horizon: int = 10
    dt: float = 0.1
    sigma_w: float = 0.01
    q_goal: tuple = (0.5, 0.5)
    r_goal: tuple = (0.1, 0.1)
    alpha: float = 1e-6
    subcarriers: tuple[int, ...] = (50, 100, 150, 200, 250, 300, 350, 400)
    subcarrier_spacing: float = 250e3
    sigma2: float | None = 1e6
    sigma0_2: float | None = 1e6
    ckm_at: str = "desired"
    n_steps: int = 1000
    ref_start: tuple[float, float] = (-50.0, 0.0)
    ref_end: tuple[float, float] = (50.0, 0.0)
    ref_speed: float = 1.0
    initial_state: tuple[float, float, float, float] = (-50.0, 0.0, 1.0, 0.0)
    initial_belief_mean: tuple[float, float, float, float] = (-50.0, 0.0, 1.0, 0.0)
    initial_belief_cov: tuple = field(default=(1.0, 1.0, 0.1, 0.1))

    def __post_init__(self) -> None:
        def put(name, value):
            object.__setattr__(self, name, value)

        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"IsacConfig.horizon must be a positive integer, got {self.horizon}")
        put("horizon", int(self.horizon))
        if int(self.n_steps) != self.n_steps or self.n_steps < 1:
            raise ValueError(f"IsacConfig.n_steps must be a positive integer, got {self.n_steps}")
        put("n_steps", int(self.n_steps))
        for name in ("dt", "sigma_w", "ref_speed", "subcarrier_spacing"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"IsacConfig.{name} must be finite and > 0, got {value}")
            put(name, value)
        alpha = float(self.alpha)
        if not math.isfinite(alpha) or alpha < 0:
            raise ValueError(f"IsacConfig.alpha must be finite and >= 0, got {alpha}")
        put("alpha", alpha)
        for name in ("sigma2", "sigma0_2"):
            value = getattr(self, name)
            if value is not None:
                value = float(value)
                if not math.isfinite(value) or value <= 0:
                    raise ValueError(f"IsacConfig.{name} must be finite and > 0 or None "
                                     f"(exact improper limit), got {value}")
                put(name, value)
        put("q_goal", _matrix2(self.q_goal, "q_goal"))
        put("r_goal", _matrix2(self.r_goal, "r_goal"))
        ks = tuple(int(k) for k in self.subcarriers)
        if (len(ks) == 0 or any(k != float(v) for k, v in zip(ks, self.subcarriers))
                or any(k <= 0 for k in ks) or list(ks) != sorted(set(ks))):
            raise ValueError("IsacConfig.subcarriers must be distinct positive integers in "
                             f"increasing order, got {self.subcarriers}")
        put("subcarriers", ks)
        if self.ckm_at not in CKM_AT_CHOICES:
            raise ValueError(f"IsacConfig.ckm_at must be one of {CKM_AT_CHOICES}, "
                             f"got {self.ckm_at!r}")
        for name in ("ref_start", "ref_end"):
            put(name, self._vector(name, 2))
        for name in ("initial_state", "initial_belief_mean"):
            put(name, self._vector(name, 4))
        cov = np.asarray(self.initial_belief_cov, dtype=float)
        if cov.shape == (4,):
            cov = np.diag(cov)
        if (cov.shape != (4, 4) or not np.all(np.isfinite(cov)) or not np.allclose(cov, cov.T)
                or np.linalg.eigvalsh(cov).min() <= 0):
            raise ValueError("IsacConfig.initial_belief_cov must be a positive diagonal (4,) or a "
                             "symmetric positive-definite (4, 4) matrix, "
                             f"got {self.initial_belief_cov}")
        put("initial_belief_cov", tuple(tuple(float(v) for v in row) for row in cov))

    def _vector(self, name: str, dim: int) -> tuple[float, ...]:
        arr = np.asarray(getattr(self, name), dtype=float)
        if arr.shape != (dim,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"IsacConfig.{name} must be {dim} finite numbers, "
                             f"got {getattr(self, name)}")
        return tuple(float(v) for v in arr)

    def replace(self, **changes) -> IsacConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # ---- model matrices (eq. state_transition, eq. observation) ----------------------------
    def A(self) -> np.ndarray:
        """State matrix A = [[I₂, Δt I₂], [0, I₂]] of eq. ``state_transition``."""
        eye = np.eye(2)
        return np.block([[eye, self.dt * eye], [np.zeros((2, 2)), eye]])

    def B(self) -> np.ndarray:
        """Control matrix B = [½Δt² I₂; Δt I₂] of eq. ``state_transition``."""
        eye = np.eye(2)
        return np.vstack([0.5 * self.dt**2 * eye, self.dt * eye])

    def Q(self) -> np.ndarray:
        """Process-noise covariance Q = σ_w² I₄ of eq. ``state_transition``."""
        return self.sigma_w**2 * np.eye(4)

    def C(self) -> np.ndarray:
        """Observation matrix C = [I₂, 0₂ₓ₂] of eq. ``observation``."""
        return np.hstack([np.eye(2), np.zeros((2, 2))])

    def Q_goal(self) -> np.ndarray:
        """Q_goal as a (2, 2) array (eq. ``prior_y``)."""
        return np.array(self.q_goal)

    def R_goal(self) -> np.ndarray:
        """R_goal as a (2, 2) array (eq. ``prior_u``)."""
        return np.array(self.r_goal)

    def K(self) -> np.ndarray:
        """The subcarrier support K as an int array ``(|K|,)``."""
        return np.array(self.subcarriers, dtype=np.int64)

    def log_prior_k(self) -> np.ndarray:
        """Normalised log p_k(k) on K: p_k ∝ exp(−½ α k²) (eq. ``prior_k``); w_k = exp(this)."""
        k = self.K().astype(float)
        logits = -0.5 * self.alpha * k**2
        return logits - np.logaddexp.reduce(logits)

    def initial_belief(self) -> tuple[np.ndarray, np.ndarray]:
        """The agent's initial belief q(s₀) as ``(mean (4,), cov (4, 4))``."""
        return np.array(self.initial_belief_mean), np.array(self.initial_belief_cov)

    # ---- the reference trajectory (Sec. V) -------------------------------------------------
    def desired_position(self, t) -> np.ndarray:
        """Desired position y^des_t at integer time index(es) ``t`` (any shape) → ``(..., 2)``.

        The reference starts at ``ref_start`` at t = 0 and moves at ``ref_speed`` towards
        ``ref_end``; from the time it arrives (t = N = 1000 with the defaults) it holds there.
        """
        t = np.asarray(t)
        if not np.issubdtype(t.dtype, np.integer):
            if not np.all(np.isfinite(t)) or np.any(t != np.round(t)):
                raise ValueError(f"desired_position: t must be integer time indices, got {t}")
            t = t.astype(np.int64)
        if np.any(t < 0):
            raise ValueError("desired_position: t must be >= 0")
        start, end = np.array(self.ref_start), np.array(self.ref_end)
        length = float(np.linalg.norm(end - start))
        direction = (end - start) / length if length > 0 else np.zeros(2)
        travelled = np.minimum(t * self.dt * self.ref_speed, length)
        return start + travelled[..., None] * direction

    def desired_positions(self, n_steps: int | None = None) -> np.ndarray:
        """Desired positions for t = 0 … n_steps, shape ``(n_steps + 1, 2)`` (default N)."""
        n = self.n_steps if n_steps is None else int(n_steps)
        if n < 0:
            raise ValueError(f"desired_positions: n_steps must be >= 0, got {n_steps}")
        return self.desired_position(np.arange(n + 1))

    def desired_window(self, t, horizon: int | None = None) -> np.ndarray:
        """The planner's ``desired`` at time(s) ``t``: y^des_{t+1 … t+T}, ``(..., T, 2)``."""
        T = self.horizon if horizon is None else int(horizon)
        t = np.asarray(t)
        return self.desired_position(t[..., None] + np.arange(1, T + 1))
