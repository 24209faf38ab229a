"""Linear-Gaussian conditional p(y | x1..xn) = N(y; Σᵢ Aᵢ xᵢ + b, Σ).

With inputs (s, u) and matrices (A, B) this is the transition ``eq:state_transition``; with one
input and matrix C it is the observation ``eq:observation`` at a fixed covariance.

Rules (incoming messages on the *other* edges are Gaussians; inputs must be proper):

- toward an input xᵢ: the other inputs' messages N(mⱼ, Pⱼ) are integrated into the offset and
  the noise, b' = b + Σⱼ Aⱼ mⱼ and Σ' = Σ + Σⱼ Aⱼ Pⱼ Aⱼᵀ, then the message on y is pulled back
  through N(y; Aᵢ xᵢ + b', Σ') (:func:`fgraph.gaussian.affine_backward`, canonical form, exact
  for zero-precision directions of the message on y). This is the paper's backward recursion
  ``S_τ = P_tot + Q + B R_goal⁻¹ Bᵀ`` of Sec. IV-B when xᵢ = s and u carries its prior.
- toward the output y: N(Σᵢ Aᵢ mᵢ + b, Σ + Σᵢ Aᵢ Pᵢ Aᵢᵀ) (:func:`fgraph.gaussian.affine`),
  the prediction step of Sec. IV-A.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from types import SimpleNamespace
from typing import Any

import numpy as np

from fgraph import kernels
from fgraph.factors._fast import eye, inv_nonsingular, is_zeros, mm, mv, sym, zero_matrix
from fgraph.factors._fast import zeros as _zero_offset  # rules skip it by identity (is_zeros)
from fgraph.factors.base import Factor, Rule
from fgraph.factors.evidence import PointMass
from fgraph.gaussian import CanonicalGaussian, MomentGaussian, as_moment, logpdf, to_moment
from fgraph.linalg import cholesky, sandwich
from fgraph.validation import check_covariance, check_finite, check_shape
from fgraph.variables import GaussianVariable

__all__ = ["LinearGaussian"]


def _pushed(p: SimpleNamespace, j: int, g: MomentGaussian) -> tuple[Any, Any]:
    """(Aⱼ m, sym(Aⱼ P Aⱼᵀ)) of input j's moment message (``None`` covariance for a point mass),
    remembered for the last message: the rule toward another input and the rule toward the
    output read the same message on input j (one product step of the compiled program: the
    forward belief q(s_τ) that both the control message and the prediction integrate)."""
    key = ("pushed", j)
    memo = p.cache.get(key)
    if memo is not None and memo[0] is g:
        return memo[1], memo[2]
    A = p.matrices[j]
    if isinstance(g, PointMass):
        mean, cov = mv(A, g.mean), None
    elif kernels.ENABLED and A.shape[-2] in kernels.DIMS and (batch := kernels.kernel_batch(
            ((A, 2), (g.cov, 2)), ((g.mean, 1),))) is not None:
        mean, cov = _pushed_kernel(A, g, batch)  # one compiled pass: A m and sym(A P Aᵀ)
    elif A.ndim == 2 and g.cov.ndim > 2:  # one GEMM over the batch, exactly symmetric
        mean = mv(A, g.mean)
        cov = sandwich(A, g.cov)
    elif A.ndim == 2:
        mean = mv(A, g.mean)
        cov = sym(mm(mm(A, g.cov), p.transposed[j]))
    else:
        mean = mv(A, g.mean)
        cov = sym(A @ g.cov @ A.swapaxes(-1, -2))
    p.cache[key] = (g, mean, cov)
    return mean, cov


def _pushed_kernel(A: np.ndarray, g: MomentGaussian, batch: tuple[int, ...]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(A m, sym(A P Aᵀ)) by :func:`fgraph.kernels.affine` (zero offset and noise)."""
    dy = A.shape[-2]
    mean, cov = kernels.affine(kernels.flat(A, 2, batch), kernels.flat(g.mean, 1, batch),
                               kernels.flat(g.cov, 2, batch),
                               kernels.flat(_zero_offset(dy), 1, batch),
                               kernels.flat(zero_matrix(dy), 2, batch))
    return kernels.unflat(mean, batch), kernels.unflat(cov, batch)


def _absorb(p: SimpleNamespace, msgs: Sequence[Any], skip: int) -> tuple[Any, Any]:
    """Offset and noise after integrating every input except ``skip`` (moment messages)."""
    offset, noise = p.offset, p.noise_cov
    for j, msg in enumerate(msgs):
        if j == skip:
            continue
        shift, cov = _pushed(p, j, as_moment(msg))
        offset = shift if is_zeros(offset) else offset + shift
        if cov is not None:
            noise = noise + cov
    return offset, noise


def to_output(p: SimpleNamespace, *inputs: Any) -> MomentGaussian | CanonicalGaussian:
    """Message to y: the inputs pushed forward through the map (moment form),
    N(Σᵢ Aᵢ mᵢ + b, Σ + Σᵢ Aᵢ Pᵢ Aᵢᵀ); canonical form if the first input is improper."""
    offset, noise = _absorb(p, inputs, skip=0) if len(inputs) > 1 else (p.offset, p.noise_cov)
    g = inputs[0]
    if isinstance(g, CanonicalGaussian):
        try:
            g = to_moment(g)
        except ValueError:  # an improper input (e.g. loopy BP's uniform start)
            return _push_forward_canonical(p, g, p.matrices[0], offset, noise)
    A = p.matrices[0]
    if (kernels.ENABLED and g.__class__ is MomentGaussian and A.shape[-2] in kernels.DIMS
            and (args := kernels.inputs(((A, 2), (g.cov, 2), (noise, 2)),
                                        ((g.mean, 1), (offset, 1)))) is not None):
        batch, (A_, P_, noise_, m_, b_) = args  # one compiled pass: A m + b', A P Aᵀ + Σ'
        mean, cov = kernels.affine(A_, m_, P_, b_, noise_)
        return MomentGaussian(kernels.unflat(mean, batch), kernels.unflat(cov, batch))
    mean, cov = _pushed(p, 0, g)
    if not is_zeros(offset):
        mean = mean + offset
    return MomentGaussian(mean, noise if cov is None else cov + noise)


def _push_forward_canonical(
    p: SimpleNamespace, g: CanonicalGaussian, A: Any, offset: Any, noise: Any
) -> CanonicalGaussian:
    """∫ N(y; A x + b, Σ) exp(−½ xᵀΛx + ηᵀx) dx for an improper x message, in canonical form:
    with J = Λ + Aᵀ Σ⁻¹ A (must be positive definite), precision Σ⁻¹ − Σ⁻¹ A J⁻¹ Aᵀ Σ⁻¹ and
    information Σ⁻¹ b + Σ⁻¹ A J⁻¹ (η − Aᵀ Σ⁻¹ b). Zero for a diffuse x and invertible A."""
    S_inv_L = inv_nonsingular(cholesky(noise, f"factor '{p.name}': noise_cov"))
    S_inv = S_inv_L.swapaxes(-1, -2) @ S_inv_L
    At = A.swapaxes(-1, -2)
    At_S = At @ S_inv
    J = g.prec + At_S @ A
    J_inv_L = inv_nonsingular(cholesky(
        J, f"factor '{p.name}'", "precision of the input given the output",
        hint="; the input message is improper along a direction the map A does not see"))
    J_inv = J_inv_L.swapaxes(-1, -2) @ J_inv_L
    S_b = mv(S_inv, offset)
    K = At_S.swapaxes(-1, -2) @ J_inv  # Σ⁻¹ A J⁻¹
    prec = sym(S_inv - K @ At_S)
    return CanonicalGaussian(S_b + mv(K, g.eta - mv(At, S_b)), prec)


def to_input(i: int, p: SimpleNamespace, msg_y: Any, *others: Any) -> CanonicalGaussian:
    """Message to input ``i``: the others absorbed, then y pulled back (canonical form)."""
    A = p.matrices[i]
    if others:
        if (kernels.ENABLED and len(others) == 1 and msg_y.__class__ is CanonicalGaussian
                and others[0].__class__ is MomentGaussian):
            out = _pull_back_absorbing(p, i, msg_y, others[0])
            if out is not None:
                return out
        offset, noise = _absorbed(p, i, others)
    else:
        offset, noise = p.offset, p.noise_cov
        if isinstance(msg_y, PointMass):
            return _pull_back_point(p, msg_y, A)
    if isinstance(msg_y, MomentGaussian):
        return _pull_back_moment(p, msg_y, A, offset, noise)
    return _pull_back_canonical(msg_y, A, p.transposed[i], offset, noise)


def _pull_back_absorbing(p: SimpleNamespace, i: int, msg_y: CanonicalGaussian,
                         other: MomentGaussian) -> CanonicalGaussian | None:
    """:func:`to_input` for two inputs, the other's moment message integrated inside the
    pull-back kernel (one compiled pass: Σ' = Σ + Aⱼ Pⱼ Aⱼᵀ, b' = b + Aⱼ mⱼ, then the pull-back
    of :func:`_pull_back_canonical`); ``None`` where the numpy path applies (another
    dimension, a covariance shared by a batch of means, or a static other message, which
    :func:`_absorbed` absorbs once for every run)."""
    key = ("other", i)
    if p.cache.get(key) is other:  # passed again: a static message, absorbed once by numpy
        return None
    p.cache[key] = other
    j = 1 - i
    lam, eta, Aj = msg_y.prec, msg_y.eta, p.matrices[j]
    noise, offset = p.noise_cov, p.offset
    if lam.shape[-1] not in kernels.DIMS:
        return None
    args = kernels.inputs(((lam, 2), (noise, 2), (Aj, 2), (other.cov, 2), (p.matrices[i], 2)),
                          ((eta, 1), (offset, 1), (other.mean, 1)))
    if args is None:
        return None
    batch, (lam_, noise_, Aj_, Pj_, A_, eta_, b_, mj_) = args
    e, prec = kernels.pull_back(lam_, eta_, noise_, b_, A_, (Aj_, mj_, Pj_))
    return CanonicalGaussian(kernels.unflat(e, batch), kernels.unflat(prec, batch))


def _absorbed(p: SimpleNamespace, i: int, others: tuple[Any, ...]) -> tuple[Any, Any]:
    """:func:`_absorb` for the rule toward input ``i``, remembered for the last ``others``:
    a message that every run passes again (a static prior on the other input, the control
    prior of the paper's backward pass: Σ' = Q + B R_goal⁻¹ Bᵀ) is absorbed once."""
    key = ("absorb", i)
    memo = p.cache.get(key)
    if memo is not None and len(memo[0]) == len(others) and all(
            a is b for a, b in zip(memo[0], others)):
        return memo[1], memo[2]
    offset, noise = _absorb(p, [*others[:i], None, *others[i:]], skip=i)
    p.cache[key] = (others, offset, noise)
    return offset, noise


def _pull_back_point(p: SimpleNamespace, msg_y: PointMass, A: Any) -> CanonicalGaussian:
    """An observed y through a single input: N(y; A x + b, Σ) as a function of x, with the
    x-independent kernel (G = L⁻¹ A, Aᵀ Σ⁻¹ A = Gᵀ G, Σ = L Lᵀ) cached per parameter set."""
    kernel = p.cache.get("point")
    if kernel is None:
        L = cholesky(p.noise_cov, f"factor '{p.name}': noise_cov")
        L_inv = inv_nonsingular(L)
        G = L_inv @ A
        Gt = G.swapaxes(-1, -2)
        kernel = p.cache["point"] = (Gt @ L_inv, sym(Gt @ G))  # Aᵀ Σ⁻¹ and Aᵀ Σ⁻¹ A
    At_Sinv, prec = kernel
    resid = msg_y.mean if is_zeros(p.offset) else (
        msg_y.mean - p.offset)
    return CanonicalGaussian(mv(At_Sinv, resid), prec)


def _pull_back_canonical(
    msg_y: CanonicalGaussian, A: Any, At: Any, offset: Any, noise: Any
) -> CanonicalGaussian:
    """:func:`fgraph.gaussian.affine_backward` with one inverse of M = I + Λ_y Σ (eigenvalues
    ≥ 1, so exact for zero-precision directions): W = M⁻¹ Λ_y, e = M⁻¹ (η_y − Λ_y b),
    precision Aᵀ W A, information Aᵀ e. The inverse keeps a batch-shared Λ_y shared."""
    lam = msg_y.prec
    if kernels.ENABLED and lam.shape[-1] in kernels.DIMS and (args := kernels.inputs(
            ((lam, 2), (noise, 2), (A, 2)), ((msg_y.eta, 1), (offset, 1)))) is not None:
        # one compiled pass (the precision exactly symmetric)
        batch, (lam_, noise_, A_, eta_, b_) = args
        e, prec = kernels.pull_back(lam_, eta_, noise_, b_, A_)
        return CanonicalGaussian(kernels.unflat(e, batch), kernels.unflat(prec, batch))
    M_inv = inv_nonsingular(eye(lam.shape[-1]) + mm(lam, noise))
    eta = msg_y.eta
    if not is_zeros(offset):
        eta = eta - mv(lam, offset)
    # Aᵀ W A is symmetric in exact arithmetic (W = Λ (I + Σ Λ)⁻¹); the asymmetry from rounding
    # does not grow along a chain and beliefs are symmetrised, so it is not re-symmetrised.
    if A.ndim == 2 and M_inv.ndim == 2:  # one matrix: Z = Aᵀ M⁻¹, then Z Λ A and Z η
        Z = At.dot(M_inv)
        return CanonicalGaussian(mv(Z, eta), Z.dot(lam).dot(A))
    e = mv(M_inv, eta)
    return CanonicalGaussian(mm(e, A) if A.ndim == 2 else mv(At, e),
                             mm(mm(At, mm(M_inv, lam)), A))


def _pull_back_moment(
    p: SimpleNamespace, msg_y: MomentGaussian, A: Any, offset: Any, noise: Any
) -> CanonicalGaussian:
    """N(A x + b; m_y, P_y + Σ) as a function of x, for a moment message on y (possibly a
    point mass, P_y = 0, as for an observed y): precision Aᵀ V⁻¹ A, information Aᵀ V⁻¹ (m_y − b).
    """
    if kernels.ENABLED and msg_y.cov.shape[-1] in kernels.DIMS and (
            args := kernels.inputs(((msg_y.cov, 2), (noise, 2), (A, 2)),
                                   ((msg_y.mean, 1), (offset, 1)))) is not None:
        batch, (P_, noise_, A_, m_, b_) = args
        eta, prec, bad = kernels.pull_back_moment(m_, P_, noise_, b_, A_)
        if bad < 0:  # else: the numpy path below names the factor whose V is not PD
            return CanonicalGaussian(kernels.unflat(eta, batch), kernels.unflat(prec, batch))
    V = msg_y.cov + noise
    L = cholesky(V, f"factor '{p.name}': covariance of y given the inputs")
    L_inv = inv_nonsingular(L)
    G = L_inv @ A
    Gt = G.swapaxes(-1, -2)
    white = L_inv @ (msg_y.mean - offset)[..., None]
    return CanonicalGaussian((Gt @ white)[..., 0], sym(Gt @ G))


def _transposed(mats: Sequence[np.ndarray]) -> tuple[np.ndarray, ...]:
    """Aᵢᵀ of every matrix, contiguous (precomputed once per parameter set)."""
    return tuple(np.ascontiguousarray(A.swapaxes(-1, -2)) for A in mats)


class LinearGaussian(Factor):
    """p(y | x1..xn) = N(y; Σᵢ Aᵢ xᵢ + b, Σ) with edges ``y``, ``x1`` … ``xn``."""

    family = "LinearGaussian"

    def __init__(
        self,
        name: str,
        y: GaussianVariable,
        inputs: Sequence[GaussianVariable],
        matrices: Sequence[Any],
        noise_cov: Any,
        offset: Any = None,
        *,
        check: bool = True,
    ) -> None:
        inputs = list(inputs)
        if not inputs:
            raise ValueError(f"factor '{name}': needs at least one input variable")
        for v in (y, *inputs):
            if not isinstance(v, GaussianVariable):
                raise ValueError(f"factor '{name}': {v!r} is not a GaussianVariable")
        roles = {"y": y, **{f"x{i + 1}": v for i, v in enumerate(inputs)}}
        super().__init__(
            name, roles, check=check, matrices=tuple(matrices), noise_cov=noise_cov,
            offset=offset,
        )

    @property
    def inputs(self) -> tuple[GaussianVariable, ...]:
        return tuple(v for r, v in self.roles.items() if r != "y")

    def rules(self) -> dict[str, Rule]:
        n = len(self.roles) - 1
        xs = tuple(f"x{i + 1}" for i in range(n))
        rules = {"y": Rule(to_output, xs)}
        for i in range(n):
            rules[xs[i]] = Rule(partial(to_input, i), ("y", *xs[:i], *xs[i + 1:]))
        return rules

    def prepare(self, params: dict[str, Any], check: bool = True) -> SimpleNamespace:
        where = f"factor '{self.name}'"
        y = self.roles["y"]
        inputs = self.inputs
        matrices = params["matrices"]
        if not check:
            offset = params["offset"]
            mats = tuple(np.asarray(A, dtype=np.float64) for A in matrices)
            return SimpleNamespace(
                name=self.name, cache={}, matrices=mats, transposed=_transposed(mats),
                noise_cov=np.asarray(params["noise_cov"], dtype=np.float64),
                offset=_zero_offset(y.dim) if offset is None else np.asarray(offset, np.float64),
            )
        if len(matrices) != len(inputs):
            raise ValueError(
                f"{where}: {len(matrices)} matrices for {len(inputs)} inputs "
                f"{[v.name for v in inputs]}"
            )
        mats = []
        for i, (A, x) in enumerate(zip(matrices, inputs)):
            A = check_finite(A, f"{where}: matrix A{i + 1}")
            check_shape(
                A, (..., y.dim, x.dim),
                f"{where}: matrix A{i + 1} mapping '{x.name}' (dim {x.dim}) "
                f"to '{y.name}' (dim {y.dim})",
            )
            mats.append(A)
        noise = check_covariance(params["noise_cov"], f"{where}: noise_cov")
        check_shape(noise, (..., y.dim, y.dim), f"{where}: noise_cov (variable '{y.name}')")
        offset = params["offset"]
        offset = _zero_offset(y.dim) if offset is None else check_finite(offset, f"{where}: offset")
        check_shape(offset, (..., y.dim), f"{where}: offset (variable '{y.name}')")
        return SimpleNamespace(
            name=self.name, cache={}, matrices=tuple(mats), transposed=_transposed(mats),
            noise_cov=noise, offset=offset,
        )

    def log_density(self, values: dict[str, Any]) -> np.ndarray:
        v = self._values(values)
        p = self.prepared
        mean = p.offset
        for i, A in enumerate(p.matrices):
            mean = mean + (A @ np.asarray(v[f"x{i + 1}"], np.float64)[..., None])[..., 0]
        return logpdf(MomentGaussian(mean, p.noise_cov), np.asarray(v["y"], np.float64))
