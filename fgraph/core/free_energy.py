"""The Bethe free energy of a run's beliefs (:meth:`fgraph.core.Result.free_energy`).

With factor beliefs ``b_a(x_a) ∝ f_a(x_a) ∏_{i∈a} n_{i→a}(x_i)`` (``n_{i→a}`` the product of
the messages the variable's other factors sent, or its clamp) and variable beliefs ``b_i``,

    F = Σ_a E_{b_a}[log b_a − log f_a] − Σ_i (d_i − 1) E_{b_i}[log b_i],

``d_i`` the number of factors on variable i. On a tree, at the fixed point a complete
schedule reaches, ``F = −log Z`` exactly (Z the normaliser of the product of all factors,
the evidence ``p(observations)`` when Evidence clamps some variables); on a loopy graph it
is the Bethe approximation of ``−log Z``. Discrete graphs: factor tables from each family
(``CategoricalPrior``, ``DiscreteTransition``, ``DiscreteFactor``, discrete ``Evidence`` as
an indicator). Gaussian graphs: ``GaussianPrior`` and ``LinearGaussian`` as quadratic forms
``log f(z) = −½ zᵀJz + hᵀz + c``, observed (Evidence) variables substituted, so F is
−log of the density of the observations. Computed in numpy from the run's parameters and
messages, batch-first.

Undefined cases raise :class:`FreeEnergyUndefined` naming the factor: an improper
(zero-precision) prior, a decided variable (a Decide step's clamp is not evidence), a factor
family without a density here (a collapsed switching mixture), a message never computed.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.special import logsumexp

from fgraph.core.families import adapter
from fgraph.factors.evidence import Evidence
from fgraph.gaussian import CanonicalGaussian, MomentGaussian
from fgraph.variables import DiscreteVariable

__all__ = ["FreeEnergyUndefined", "bethe_free_energy"]


class FreeEnergyUndefined(ValueError):
    """The free energy of this run is not defined (the message names the factor)."""


def _params(result: Any, name: str) -> dict[str, Any]:
    """The batch-first parameter arrays the run used for factor ``name``."""
    program, tree = result.program, result.params_tree
    f = program.graph.factors[name]
    if f.tie is not None:
        return tree["t"][f.tie]
    if f.series is None:
        return tree["f"][name]
    cores = adapter(f).cores
    arrays = tree["s"][f.series[0]]

    def take(a: Any, key: str) -> Any:
        a = np.asarray(a)
        return np.take(a, f.series[1], axis=a.ndim - cores[key] - 1)

    return {k: tuple(take(x, k) for x in v) if isinstance(v, tuple) else take(v, k)
            for k, v in arrays.items()}


def bethe_free_energy(result: Any) -> np.ndarray:
    """``F`` of ``result`` (see the module docstring), an array over the batch (a float
    without batch dimensions)."""
    program = result.program
    g = program.graph
    decided = {v for v, _ in program.decisions}
    if decided:
        raise FreeEnergyUndefined(f"free energy: variables {sorted(decided)} are decided "
                                  "(a decision is not evidence; F is defined for inference "
                                  "schedules)")
    kinds = {isinstance(v, DiscreteVariable) for v in g.variables.values()}
    if len(kinds) > 1:
        raise FreeEnergyUndefined("free energy: graphs that mix discrete and Gaussian "
                                  "variables are not supported")
    if kinds == {True}:
        return _discrete(result)
    return _gaussian(result)


def _incoming(result: Any, factor: str, variable: str) -> list[Any]:
    """The messages into ``variable`` from its factors other than ``factor``."""
    g = result.program.graph
    out = []
    for f in g.neighbors(variable):
        if f == factor or isinstance(g.factors[f], Evidence):
            continue
        try:
            out.append(result.message(f, variable))
        except ValueError:
            raise FreeEnergyUndefined(f"free energy: the message {f} -> {variable} was never "
                                      "computed by this schedule") from None
    return out


# --------------------------------------------------------------------------- discrete


def _log_table(result: Any, f: Any) -> tuple[np.ndarray, list[str]]:
    """``log f`` over its variables (batch-first, ``(..., S_1, …, S_n)``) and their order."""
    p = _params(result, f.name)
    fam = f.family
    if fam == "CategoricalPrior":
        return np.asarray(p["log_p"]), [f.edges[0]]
    if fam == "DiscreteTransition":
        return np.asarray(p["log_table"]), [f.roles["x"].name, f.roles["y"].name]
    if fam == "DiscreteFactor":
        T = np.asarray(p["log_table"])
        return T.reshape((*T.shape[:-1], *f.shape)), list(f.edges)
    if fam == "Evidence":
        S = len(f.variables[0].support)
        idx = np.asarray(p["index"])
        return np.where(np.arange(S) == idx[..., None], 0.0, -np.inf), [f.edges[0]]
    raise FreeEnergyUndefined(f"free energy: factor '{f.name}' ({fam}) has no discrete "
                              "table here")


def _xlogy(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    return np.where(p > 0, p * np.where(p > 0, q, 0.0), 0.0)


def _discrete(result: Any) -> np.ndarray:
    g = result.program.graph
    clamp = {}
    for f in g.factors.values():
        if isinstance(f, Evidence):
            T, _ = _log_table(result, f)
            clamp[f.edges[0]] = T
    F: Any = 0.0
    for f in g.factors.values():
        T, order = _log_table(result, f)
        n = len(order)
        logb = T
        if not isinstance(f, Evidence):
            for k, v in enumerate(order):
                ins = [clamp[v]] if v in clamp else [m.log_p for m in _incoming(result, f.name, v)]
                for lp in ins:
                    lp = np.asarray(lp)
                    shape = [1] * n
                    shape[k] = lp.shape[-1]
                    logb = logb + lp.reshape((*lp.shape[:-1], *shape))
        axes = tuple(range(-n, 0))
        logb = logb - np.expand_dims(logsumexp(logb, axis=axes), axes)
        b = np.exp(logb)
        F = F + np.sum(_xlogy(b, logb) - _xlogy(b, T), axis=axes)
    for v in g.variables:
        d = len(g.neighbors(v))
        if d == 1:
            continue
        if v in clamp:
            continue  # a one-hot belief has zero entropy
        lp = np.asarray(result.belief(v).log_p)
        F = F - (d - 1) * np.sum(_xlogy(np.exp(lp), lp), axis=-1)
    return np.asarray(F)


# --------------------------------------------------------------------------- Gaussian


def _canonical(m: Any) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(m, CanonicalGaussian):
        return np.asarray(m.eta), np.asarray(m.prec)
    if isinstance(m, MomentGaussian):
        prec = np.linalg.inv(np.asarray(m.cov))
        return np.einsum("...ij,...j->...i", prec, np.asarray(m.mean)), prec
    raise FreeEnergyUndefined(f"free energy: message {m!r} is not Gaussian")


def _quadratic(result: Any, f: Any) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """``log f(z) = −½ zᵀJz + hᵀz + c`` over the stacked variables of ``f``."""
    p = _params(result, f.name)
    if f.family == "GaussianPrior":
        m = np.asarray(p["mean"])
        if "cov" in p:
            P = np.asarray(p["cov"])
            J = np.linalg.inv(P)
            sign, logdet = np.linalg.slogdet(2 * np.pi * P)
            logdet_J = -logdet
        else:
            J = np.asarray(p["precision"])
            sign, ld = np.linalg.slogdet(J / (2 * np.pi))
            logdet_J = ld
            if np.any(sign <= 0) or np.any(np.linalg.eigvalsh(J) <= 1e-300):
                raise FreeEnergyUndefined(f"free energy: factor '{f.name}' (GaussianPrior) is "
                                          "an improper prior (singular precision); F is "
                                          "undefined")
        h = np.einsum("...ij,...j->...i", J, m)
        c = -0.5 * np.einsum("...i,...i->...", m, h) + 0.5 * logdet_J
        return [f.edges[0]], J, h, c
    if f.family == "LinearGaussian":
        y = f.roles["y"].name
        xs = [v.name for r, v in f.roles.items() if r != "y"]
        R = np.asarray(p["noise_cov"])
        W = np.linalg.inv(R)
        mats = [np.asarray(A) for A in p["matrices"]]
        dy = R.shape[-1]
        batch = np.broadcast_shapes(R.shape[:-2], *(A.shape[:-2] for A in mats))
        G = np.concatenate([np.broadcast_to(np.eye(dy), (*batch, dy, dy))]
                           + [np.broadcast_to(-A, (*batch, *A.shape[-2:])) for A in mats],
                           axis=-1)
        b = np.asarray(p["offset"]) if p.get("offset") is not None else np.zeros(dy)
        J = np.swapaxes(G, -1, -2) @ W @ G
        h = np.einsum("...ji,...jk,...k->...i", G, W, b)
        c = -0.5 * np.einsum("...i,...ij,...j->...", b, W, b) \
            - 0.5 * np.linalg.slogdet(2 * np.pi * R)[1]
        return [y, *xs], J, h, c
    raise FreeEnergyUndefined(f"free energy: factor '{f.name}' ({f.family}) has no Gaussian "
                              "density here (a switching mixture is not one Gaussian)")


def _entropy(cov: np.ndarray) -> np.ndarray:
    d = cov.shape[-1]
    return 0.5 * (d * np.log(2 * np.pi * np.e) + np.linalg.slogdet(cov)[1])


def _gaussian(result: Any) -> np.ndarray:
    g = result.program.graph
    obs = {}
    for f in g.factors.values():
        if isinstance(f, Evidence):
            obs[f.edges[0]] = np.asarray(_params(result, f.name)["value"])
    F: Any = 0.0
    for f in g.factors.values():
        if isinstance(f, Evidence):
            continue
        names, J, h, c = _quadratic(result, f)
        dims = [g.variables[v].dim for v in names]
        ends = np.cumsum([0, *dims])
        free = [k for k, v in enumerate(names) if v not in obs]
        fi = np.concatenate([np.arange(ends[k], ends[k + 1]) for k in free]) if free else \
            np.zeros(0, int)
        oi = np.setdiff1d(np.arange(ends[-1]), fi)
        if len(oi):
            zo = np.concatenate([np.broadcast_to(obs[names[k]], (*np.shape(obs[names[k]])[:-1],
                                                                 dims[k]))
                                 for k in range(len(names)) if names[k] in obs], axis=-1)
            Joo = J[..., oi[:, None], oi]
            c = c + np.einsum("...i,...i->...", h[..., oi], zo) \
                - 0.5 * np.einsum("...i,...ij,...j->...", zo, Joo, zo)
            if len(fi):
                h = h[..., fi] - np.einsum("...ij,...j->...i", J[..., fi[:, None], oi], zo)
        if not len(fi):
            F = F - c  # every variable observed: −log f(observations)
            continue
        J = J[..., fi[:, None], fi]
        if not len(oi):
            h = h[..., fi]
        Jt, ht = J, h
        start = 0
        for k in free:
            sl = slice(start, start + dims[k])
            start += dims[k]
            for m in _incoming(result, f.name, names[k]):
                eta, prec = _canonical(m)
                shape = np.broadcast_shapes(Jt.shape, (*prec.shape[:-2], *Jt.shape[-2:]))
                pad_J = np.zeros(shape)
                pad_J[..., sl, sl] = prec
                pad_h = np.zeros(shape[:-1])
                pad_h[..., sl] = eta
                Jt, ht = Jt + pad_J, ht + pad_h
        cov = np.linalg.inv(Jt)
        mu = np.einsum("...ij,...j->...i", cov, ht)
        e_logf = (-0.5 * np.einsum("...ij,...ji->...", J, cov)
                  - 0.5 * np.einsum("...i,...ij,...j->...", mu, J, mu)
                  + np.einsum("...i,...i->...", h, mu) + c)
        F = F - _entropy(cov) - e_logf
    for v in g.variables:
        if v in obs:
            continue
        d = sum(1 for f in g.neighbors(v) if not isinstance(g.factors[f], Evidence))
        if d > 1:
            b = result.belief(v)
            if not isinstance(b, MomentGaussian):
                raise FreeEnergyUndefined(f"free energy: the belief of '{v}' is improper")
            F = F + (d - 1) * _entropy(np.asarray(b.cov))
    return np.asarray(F)

