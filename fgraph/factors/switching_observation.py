"""Switching Gaussian observation p(y | x, k) = N(y; C x, Σ(k)), Σ from a callback.

The covariance for every candidate k comes from one call of a callback (a learned or analytic
model, e.g. the CKM of ``eq:cov_pred``) or from a table ``(..., K, dy, dy)``. The callback is
called once per parameter preparation with the whole support's labels, ``covariance(labels)``,
and must return ``(..., K, dy, dy)``; leading batch dimensions are the batch of the graph.

Rules (the paper's Sec. IV-B):

- toward x (backward message ⑤, eq. ``eq:obs_msg_sum``): Σₖ wₖ ∫ N(y; Cx, Σₖ) μ_y(y) dy
  = Σₖ wₖ N(Cx; m_y, Λₖ), Λₖ = P_y + Σₖ, with wₖ the normalised message on k. As a function of
  x each component depends on x only through z = Cx, so the mixture is moment-matched *in
  z-space* (mean m̄, covariance Λ̄ = Σₖ wₖ (Λₖ + (mₖ − m̄)(mₖ − m̄)ᵀ)) and lifted back:
  precision Cᵀ Λ̄⁻¹ C, information Cᵀ Λ̄⁻¹ m̄, exactly zero on the nullspace of C. With
  ``nullspace_variance=σ²`` the paper's diffuse σ² (mean 0) is placed on that nullspace, which
  for C = [I 0] gives exactly N(s; [y_des; 0], diag(Λ̄, σ² I)).
- toward k (forward message ⑧): log N(C m_x; m_y, P_y + Σₖ + C P_x Cᵀ) for every k.
- toward y: Σₖ wₖ N(y; C m_x, Σₖ + C P_x Cᵀ), collapsed by moment matching unless
  ``collapse=False``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from fgraph import kernels
from fgraph.categorical import Categorical
from fgraph.factors._fast import mm, mv, sym
from fgraph.factors._small import evidence2, spd_inverse2
from fgraph.factors.base import Factor, Rule
from fgraph.factors.evidence import OneHot
from fgraph.gaussian import CanonicalGaussian, MomentGaussian, as_moment, logpdf
from fgraph.linalg import _raise_not_pd, sandwich, spd_inverse, spd_solve, symmetrize
from fgraph.mixture import GaussianMixture
from fgraph.mixture import logpdf as mixture_logpdf
from fgraph.validation import check_covariance, check_finite, check_shape
from fgraph.variables import DiscreteVariable, GaussianVariable

__all__ = ["PulledBackMixture", "SwitchingGaussianObservation"]


@dataclass(frozen=True)
class PulledBackMixture:
    """The exact (uncollapsed) message to x: μ(x) = Σₖ wₖ N(C x; mₖ, Λₖ), up to a constant.

    ``mixture`` is the z-space mixture (z = C x); ``C`` maps x to z.
    """

    mixture: GaussianMixture
    C: np.ndarray

    def log_value(self, x: np.ndarray) -> np.ndarray:
        """log μ(x) for x (..., dx), normalised so that the z-space mixture is a density."""
        z = (self.C @ np.asarray(x, dtype=np.float64)[..., None])[..., 0]
        return mixture_logpdf(self.mixture, z)


def _lift(p: SimpleNamespace, mean: np.ndarray, lam: np.ndarray) -> CanonicalGaussian:
    """N(Cx; m, Λ) as a function of x, in canonical form (+ σ⁻² on the nullspace of C):
    precision Cᵀ Λ⁻¹ C and information Cᵀ Λ⁻¹ m (the inverse in closed form for dy = 2)."""
    what = "collapsed observation-space covariance"
    if p.dy == 2 and lam.ndim == 2 and mean.ndim == 1 and p.exact_lift:
        return _lift_one(p, mean, lam, what)
    if p.dy == 2:
        lam_inv = spd_inverse2(lam, p.where, what)
    else:
        lam_inv = spd_inverse(lam, p.where, what)
    C = p.C
    lam_inv_C = mm(lam_inv, C)  # (..., dy, dx)
    prec = mm(lam_inv_C.swapaxes(-1, -2), C)  # Cᵀ Λ⁻¹ C (Λ⁻¹ is exactly symmetric)
    if not p.exact_lift:
        prec = sym(prec)
    if p.null_prec is not None:
        prec += p.null_prec
    # information Cᵀ Λ⁻¹ m = (Λ⁻¹ C)ᵀ m (Λ⁻¹ symmetric)
    eta = mean.dot(lam_inv_C) if lam_inv_C.ndim == 2 else np.einsum(
        "...a,...ai->...i", mean, lam_inv_C)
    return CanonicalGaussian(eta, prec)


def _lift_one(p: SimpleNamespace, mean: np.ndarray, lam: np.ndarray,
              what: str) -> CanonicalGaussian:
    """:func:`_lift` for one 2 × 2 Λ and a C that selects coordinates (column i of C is the
    unit vector e_{r(i)} or zero), on Python floats: (Cᵀ Λ⁻¹ C)_ij = (Λ⁻¹)_{r(i) r(j)} and
    (Cᵀ Λ⁻¹ m)_i = (Λ⁻¹ m)_{r(i)}, plus the nullspace precision."""
    (a, _), (b, d) = lam.tolist()
    det = a * d - b * b
    if not (0.0 < a < math.inf and 0.0 < det < math.inf):  # False for NaN
        _raise_not_pd(lam, p.where, what, "")
    r = 1.0 / det
    inv = ((d * r, -b * r), (-b * r, a * r))
    m0, m1 = mean.tolist()
    v = (inv[0][0] * m0 + inv[0][1] * m1, inv[1][0] * m0 + inv[1][1] * m1)
    prec = [row[:] for row in p.null_rows]
    eta = [0.0] * len(prec)
    for i, ri in p.col_rows:
        eta[i] = v[ri]
        row, inv_r = prec[i], inv[ri]
        for j, rj in p.col_rows:
            row[j] += inv_r[rj]
    return CanonicalGaussian(np.array(eta), np.array(prec))


def _weights(p: SimpleNamespace, msg_k: Categorical) -> np.ndarray:
    """The normalised message on k as probabilities (..., K) (a −inf weight is an exact 0);
    the last result is kept, so a message that every run passes again (the static goal prior
    p_k of the backward pass) is exponentiated once."""
    log_p = msg_k.log_p
    memo = p.weights_memo
    if memo[0] is log_p:
        return memo[1]
    w = np.exp(log_p - log_p.max(axis=-1, keepdims=True))
    w /= w.sum(axis=-1, keepdims=True)
    memo[0], memo[1] = log_p, w
    return w


def _mix_table(p: SimpleNamespace, msg_k: Categorical) -> np.ndarray:
    """Σₖ wₖ Σₖ (..., dy, dy) for the normalised message on k; under a decided k (one-hot)
    the component itself."""
    table = p.table
    if msg_k.__class__ is OneHot:
        index = msg_k.index
        if table.ndim == 3 or index.ndim == 0:
            return table[..., index, :, :] if table.ndim > 3 else table[index]
        if table.shape[:-3] == index.shape:  # one table and one decided k per batch element
            K, d = table.shape[-3], table.shape[-1]
            flat = table.reshape(-1, K, d, d)
            return flat[np.arange(flat.shape[0]), index.reshape(-1)].reshape(*index.shape, d, d)
    w = _weights(p, msg_k)
    if table.ndim == 3:  # a shared table: one GEMM over the batch of weights
        K, d = table.shape[0], table.shape[-1]
        return w.dot(table.reshape(K, d * d)).reshape(*w.shape[:-1], d, d)
    return np.einsum("...k,...kde->...de", w, table)


def to_x(p: SimpleNamespace, msg_y: Any, msg_k: Categorical, collapse: bool = True) -> Any:
    """Backward message ⑤: the k-mixture collapsed in observation space, lifted by Cᵀ…C."""
    gy = as_moment(msg_y)
    if collapse and p.dy == 2 and kernels.ENABLED:
        out = _to_x_kernel(p, gy, msg_k)
        if out is not None:
            return out
    if collapse:
        # Every component has the same mean (the message on y), so the moment-matched mixture
        # is N(m_y, P_y + Σₖ wₖ Σₖ): the spread term of the collapse vanishes exactly.
        return _lift(p, gy.mean, gy.cov + _mix_table(p, msg_k))
    log_w = msg_k.normalized().log_p
    lam = gy.cov[..., None, :, :] + p.table
    batch = np.broadcast_shapes(lam.shape[:-3], gy.mean.shape[:-1], log_w.shape[:-1])
    lam = np.broadcast_to(lam, (*batch, *lam.shape[-3:]))
    mean = np.broadcast_to(gy.mean[..., None, :], lam.shape[:-1])
    mix = GaussianMixture(np.broadcast_to(log_w, lam.shape[:-2]), mean, lam)
    return PulledBackMixture(mix, p.C)


_NO_INDEX = np.empty(0, dtype=np.intp)
_NO_WEIGHTS = np.zeros((1, 1))


def _to_x_kernel(p: SimpleNamespace, gy: MomentGaussian, msg_k: Categorical
                 ) -> CanonicalGaussian | None:
    """The collapsed message ⑤ by :func:`fgraph.kernels.obs_lift2` (one compiled pass: the
    mixed table, the closed-form 2 × 2 inverse and the lift by C); ``None`` where some Λ is
    not positive definite (the numpy path then raises the named error) or where the
    precision's batch is smaller than the message's (the numpy path keeps it shared)."""
    flat, (table, core) = kernels.flat, p.kernel_table
    if msg_k.__class__ is OneHot:
        index = msg_k.index
        batch = kernels.kernel_batch(((gy.cov, 2), (table, core), (index, 0)),
                                     ((gy.mean, 1),))
        if batch is None:
            return None
        index = index.reshape(-1) if index.shape == batch else np.ascontiguousarray(
            np.broadcast_to(index, batch).reshape(-1))
        w = _NO_WEIGHTS
    else:
        args = kernels.inputs(((gy.cov, 2), (table, core), (_weights(p, msg_k), 1)),
                              ((gy.mean, 1),))
        if args is None:
            return None
        batch, (cov_y, table, w, mean_y) = args
        eta, prec, bad = kernels.obs_lift2(mean_y, cov_y, table, w, _NO_INDEX, p.C,
                                           p.null_dense)
        return None if bad >= 0 else CanonicalGaussian(kernels.unflat(eta, batch),
                                                       kernels.unflat(prec, batch))
    eta, prec, bad = kernels.obs_lift2(flat(gy.mean, 1, batch), flat(gy.cov, 2, batch),
                                       flat(table, core, batch), w, index, p.C, p.null_dense)
    if bad >= 0:
        return None
    return CanonicalGaussian(kernels.unflat(eta, batch), kernels.unflat(prec, batch))


def to_k(p: SimpleNamespace, msg_y: Any, msg_x: Any) -> Categorical:
    """Forward message ⑧: per-k evidence log N(C m_x; m_y, P_y + Σₖ + C P_x Cᵀ), the 2 × 2
    algebra in closed form (vectorised over K and the batch) for dy = 2."""
    gx, gy = as_moment(msg_x), as_moment(msg_y)
    if p.dy == 2 and kernels.ENABLED:
        batch, (mx, Px, my, Py, table) = kernels.inputs(
            ((gx.mean, 1), (gx.cov, 2), (gy.mean, 1), (gy.cov, 2), p.kernel_table))
        log_p, bad = kernels.obs_evidence2(mx, Px, my, Py, table, p.C)
        if bad < 0:
            return Categorical(p.support, kernels.unflat(log_p, batch))
    Ct = p.Ct
    diff = mm(gx.mean, Ct) - gy.mean
    P = gx.cov
    S = gy.cov + (sandwich(p.C, P) if P.ndim > 2 else mm(mm(P, Ct).swapaxes(-1, -2), Ct))
    name, what = p.where, "per-k evidence covariance"
    if p.dy == 2:
        return Categorical(p.support, evidence2(S, p.table, diff, name, what))
    V = S[..., None, :, :] + p.table
    diff = np.broadcast_to(diff[..., None, :], V.shape[:-1])
    sol, logdet = spd_solve(V, diff[..., None], name, what, logdet=True)
    log_p = -0.5 * ((diff * sol[..., 0]).sum(-1) + logdet + diff.shape[-1] * np.log(2.0 * np.pi))
    return Categorical(p.support, log_p)


def to_y(p: SimpleNamespace, msg_x: Any, msg_k: Categorical, collapse: bool = True) -> Any:
    """Message to y: Σₖ wₖ N(y; C m_x, Σₖ + C P_x Cᵀ), collapsed unless asked not to."""
    gx = as_moment(msg_x)
    C = p.C
    mean = mv(C, gx.mean)
    base = mm(mm(C, gx.cov), C.T) if C.ndim == 2 else C @ gx.cov @ np.swapaxes(C, -1, -2)
    if collapse:
        # the components share their mean C m_x: the collapse is N(C m_x, C P_x Cᵀ + Σ wₖ Σₖ)
        cov = base + _mix_table(p, msg_k)
        return MomentGaussian(mean, symmetrize(cov))
    log_w = msg_k.normalized().log_p
    cov = base[..., None, :, :] + p.table
    batch = np.broadcast_shapes(cov.shape[:-3], mean.shape[:-1], log_w.shape[:-1])
    cov = np.broadcast_to(cov, (*batch, *cov.shape[-3:]))
    means = np.broadcast_to(mean[..., None, :], cov.shape[:-1])
    return GaussianMixture(np.broadcast_to(log_w, cov.shape[:-2]), means, cov)


class _Params(SimpleNamespace):
    """Prepared parameters. ``table`` is the dense table ``(..., K, dy, dy)``; with diagonal
    Σₖ it is formed from ``diag (..., K, dy)`` on first use (the numpy paths), while the
    kernels read ``kernel_table`` (the diagonals, or the dense table) as it is."""

    def __getattr__(self, name: str) -> Any:
        diag = self.__dict__.get("diag")
        if name != "table" or diag is None:
            raise AttributeError(name)
        dy = diag.shape[-1]
        dense = np.zeros((*diag.shape, dy))
        dense[..., np.arange(dy), np.arange(dy)] = diag
        self.table = dense
        return dense


def _tables(table: np.ndarray, diagonal: bool) -> dict[str, Any]:
    """The table fields of the prepared parameters (see :class:`_Params`)."""
    if diagonal:
        return {"diag": table, "kernel_table": (table, 2)}
    return {"table": table, "diag": None, "kernel_table": (table, 3)}


class SwitchingGaussianObservation(Factor):
    """p(y | x, k) = N(y; C x, Σ(k)) with edges ``y``, ``x``, ``k``.

    ``covariance`` is a callable ``labels (K,) -> (..., K, dy, dy)`` or a table of that shape.
    ``nullspace_variance`` (σ² > 0) puts the paper's diffuse prior on the nullspace of C in
    the message to x; ``None`` keeps it exactly improper (zero precision). ``diagonal=True``
    declares diagonal Σₖ: ``covariance`` then holds (or returns) their diagonals
    ``(..., K, dy)`` (e.g. a CKM's (σ_x², σ_y²)), which the compiled rules read as they are
    (half the memory of the dense table, which the numpy paths form on first use).
    """

    family = "SwitchingGaussianObservation"

    def __init__(
        self,
        name: str,
        y: GaussianVariable,
        x: GaussianVariable,
        k: DiscreteVariable,
        C: Any,
        covariance: Callable[[np.ndarray], Any] | Any,
        nullspace_variance: float | None = None,
        *,
        diagonal: bool = False,
        check: bool = True,
    ) -> None:
        if not isinstance(y, GaussianVariable) or not isinstance(x, GaussianVariable):
            raise ValueError(f"factor '{name}': y and x must be GaussianVariables")
        if not isinstance(k, DiscreteVariable):
            raise ValueError(f"factor '{name}': k must be a DiscreteVariable, got {k!r}")
        super().__init__(
            name, {"y": y, "x": x, "k": k}, check=check,
            C=C, covariance=covariance, nullspace_variance=nullspace_variance,
            diagonal=bool(diagonal),
        )

    def rules(self) -> dict[str, Rule]:
        return {
            "x": Rule(to_x, ("y", "k"), ("collapse",)),
            "k": Rule(to_k, ("y", "x")),
            "y": Rule(to_y, ("x", "k"), ("collapse",)),
        }

    def prepare(self, params: dict[str, Any], check: bool = True) -> SimpleNamespace:
        base = getattr(self, "prepared", None)
        if (not check and base is not None and not callable(params["covariance"])
                and params["C"] is self.params["C"]
                and params["nullspace_variance"] == self.params["nullspace_variance"]
                and params["diagonal"] == self.params["diagonal"]):
            # a new table only, validated by the caller: reuse C and the nullspace precision
            fields = {**vars(base), "weights_memo": base.weights_memo}
            fields.pop("table", None)  # a dense table formed from the previous diagonals
            fields.update(_tables(np.asarray(params["covariance"], np.float64),
                                  params["diagonal"]))
            return _Params(**fields)
        where = f"factor '{self.name}'"
        y, x, k = self.roles["y"], self.roles["x"], self.roles["k"]
        if not check:  # the caller validated C, the table and the variance
            C = np.asarray(params["C"], dtype=np.float64)
            cov = params["covariance"]
            table = cov(np.asarray(k.support.labels)) if callable(cov) else cov
            return self._namespace(C, np.asarray(table, np.float64), params)
        C = check_finite(params["C"], f"{where}: C")
        check_shape(C, (y.dim, x.dim), f"{where}: C mapping '{x.name}' to '{y.name}'")
        cov = params["covariance"]
        labels = np.asarray(k.support.labels)
        table = cov(labels) if callable(cov) else cov
        what = f"{where}: covariance callback output" if callable(cov) else f"{where}: covariance"
        if params["diagonal"]:
            table = check_finite(table, f"{what} (diagonals)")
            check_shape(table, (..., len(labels), y.dim),
                        f"{what} (diagonals; K={len(labels)} labels of '{k.name}', dy={y.dim})")
            if np.any(table < 0):
                raise ValueError(f"{what}: negative variances on the diagonal "
                                 f"(min {table.min():.3g})")
        else:
            table = check_covariance(table, what)
            check_shape(table, (..., len(labels), y.dim, y.dim),
                        f"{what} (K={len(labels)} labels of '{k.name}', dy={y.dim})")
        s2 = params["nullspace_variance"]
        if s2 is not None and not (np.isfinite(float(s2)) and float(s2) > 0):
            raise ValueError(f"{where}: nullspace_variance must be finite and > 0, got {s2}")
        return self._namespace(C, table, params)

    def _namespace(self, C: np.ndarray, table: np.ndarray, params: dict[str, Any]
                   ) -> SimpleNamespace:
        """The prepared parameters, with what the rules derive from C alone precomputed:
        Cᵀ, the nullspace precision, and whether Cᵀ Λ C is exact (C selects coordinates)."""
        nonzero = C != 0
        exact = bool(np.all((C == 0) | (C == 1)) and np.all(nonzero.sum(axis=0) <= 1))
        null_prec = self._null_prec(C, params)
        dx = C.shape[-1]
        col_rows = tuple((i, int(np.argmax(nonzero[:, i]))) for i in range(dx)
                         if exact and nonzero[:, i].any())
        C = kernels.plain(C)  # the kernels' array type (contiguous, writeable float64)
        return _Params(name=self.name, where=f"factor '{self.name}'", C=C,
                       Ct=np.ascontiguousarray(C.T), dy=C.shape[0],
                       support=self.roles["k"].support,
                       null_prec=null_prec, exact_lift=exact and C.ndim == 2,
                       col_rows=col_rows, weights_memo=[None, None],
                       null_dense=(np.zeros((dx, dx)) if null_prec is None
                                   else kernels.plain(null_prec)),
                       null_rows=(np.zeros((dx, dx)) if null_prec is None
                                  else null_prec).tolist(),
                       **_tables(table, params["diagonal"]))

    def _null_prec(self, C: np.ndarray, params: dict[str, Any]) -> np.ndarray | None:
        """σ⁻² (I − C⁺C): the diffuse prior's precision on the nullspace of C (or None)."""
        s2 = params["nullspace_variance"]
        if s2 is None:
            return None
        return symmetrize((np.eye(C.shape[-1]) - np.linalg.pinv(C) @ C) / float(s2))

    def log_density(self, values: dict[str, Any]) -> np.ndarray:
        v = self._values(values)
        p = self.prepared
        x = np.asarray(v["x"], np.float64)
        k = np.asarray(v["k"], dtype=np.intp)
        cov = np.take(p.table, k, axis=-3)
        return logpdf(MomentGaussian((p.C @ x[..., None])[..., 0], cov), np.asarray(v["y"]))
