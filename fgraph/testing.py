"""A harness for testing sum-product rules: against closed forms and against brute force.

The unit under test is the rule of the compiled core (:mod:`fgraph.core.rules`) that the
factor's family and the incoming message types select, run eagerly on public messages
(:func:`fgraph.core.single.message`, also ``factor.message``), the same rule source that a
compiled program traces.

- :func:`assert_rule` computes a factor's message toward an edge from given incoming
  messages and compares it with a hand-derived expected message (closed form), with
  tolerances. Messages are compared as the functions they are, up to a constant factor:
  Gaussian moment or canonical parameters, normalised categorical log-weights.
- :func:`check_rule_monte_carlo` checks a rule against the factor's density itself: it
  samples the other edges from their incoming messages and estimates the sum-product
  integral by Monte Carlo, then requires agreement within ``n_se`` standard errors.
  For a discrete target it estimates the normalised message over every label; for a
  Gaussian target it multiplies the message by a proper *probe* density q (default
  N(0, I)) and compares the mean and second moment of q·μ with self-normalised
  importance sampling estimates.
- :func:`check_rule_quadrature` integrates numerically over one scalar Gaussian edge (the
  low-dimensional brute force).
- :func:`check_rule_enumeration` is the exact brute force when every edge is discrete.

Each failure raises ``AssertionError`` naming the factor, the edge, the quantity and the
worst entry.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.special import logsumexp

from fgraph.categorical import Categorical
from fgraph.core.single import message
from fgraph.factors.base import Factor
from fgraph.gaussian import CanonicalGaussian, MomentGaussian, as_canonical, to_canonical, to_moment
from fgraph.variables import DiscreteVariable

__all__ = [
    "assert_close",
    "assert_rule",
    "check_rule_enumeration",
    "check_rule_monte_carlo",
    "check_rule_quadrature",
]


def _compare(what: str, got: Any, expected: Any, rtol: float, atol: float) -> None:
    got = np.asarray(got, dtype=np.float64)
    expected = np.asarray(expected, dtype=np.float64)
    try:
        got, expected = np.broadcast_arrays(got, expected)
    except ValueError:
        raise AssertionError(f"{what}: shape {got.shape} does not match {expected.shape}") from None
    both_inf = np.isinf(got) & np.isinf(expected) & (np.sign(got) == np.sign(expected))
    err = np.where(both_inf, 0.0, np.abs(got - expected))
    tol = atol + rtol * np.where(np.isinf(expected), 0.0, np.abs(expected))
    bad = ~(err <= tol)
    if bad.any():
        i = np.unravel_index(int(np.argmax(np.where(bad, err - tol, -np.inf))), err.shape)
        raise AssertionError(
            f"{what}: max error {float(err[i]):.3g} at index {tuple(int(j) for j in i)} "
            f"(got {float(got[i]):.10g}, expected {float(expected[i]):.10g}; "
            f"rtol={rtol}, atol={atol})"
        )


def assert_close(got: Any, expected: Any, rtol: float = 1e-9, atol: float = 1e-12,
                 what: str = "message") -> None:
    """Assert two messages are equal as functions (up to a constant factor)."""
    if isinstance(expected, Categorical):
        if not isinstance(got, Categorical):
            raise AssertionError(f"{what}: got a {type(got).__name__}, expected a Categorical")
        _compare(f"{what} (normalised log_p)", got.normalized().log_p,
                 expected.normalized().log_p, rtol, atol)
        return
    if isinstance(expected, MomentGaussian):
        if isinstance(got, CanonicalGaussian):
            got = to_moment(got, name=what)
        if not isinstance(got, MomentGaussian):
            raise AssertionError(f"{what}: got a {type(got).__name__}, expected a Gaussian")
        _compare(f"{what} (mean)", got.mean, expected.mean, rtol, atol)
        _compare(f"{what} (cov)", got.cov, expected.cov, rtol, atol)
        return
    if isinstance(expected, CanonicalGaussian):
        if isinstance(got, MomentGaussian):
            got = to_canonical(got, name=what)
        if not isinstance(got, CanonicalGaussian):
            raise AssertionError(f"{what}: got a {type(got).__name__}, expected a Gaussian")
        _compare(f"{what} (eta)", got.eta, expected.eta, rtol, atol)
        _compare(f"{what} (prec)", got.prec, expected.prec, rtol, atol)
        return
    raise AssertionError(f"{what}: cannot compare expected {type(expected).__name__}")


def assert_rule(
    factor: Factor,
    edge: str,
    incoming: Mapping[str, Any],
    expected: Any,
    rtol: float = 1e-9,
    atol: float = 1e-12,
) -> Any:
    """Assert that ``factor``'s rule toward ``edge`` maps ``incoming`` to ``expected``.

    Returns the computed message.
    """
    got = message(factor, edge, incoming)
    assert_close(got, expected, rtol, atol,
                 what=f"factor '{factor.name}' ({factor.family}), rule toward '{edge}'")
    return got


# --------------------------------------------------------------------------- brute force


def _sample(var: Any, msg: Any, n: int, rng: np.random.Generator, where: str) -> np.ndarray:
    if isinstance(var, DiscreteVariable):
        if not isinstance(msg, Categorical) or msg.log_p.ndim != 1:
            raise ValueError(f"{where}: needs an unbatched Categorical message on '{var.name}'")
        return rng.choice(len(var.support), size=n, p=msg.probs())
    g = msg if isinstance(msg, MomentGaussian) else to_moment(msg, name=where)
    if g.mean.ndim != 1 or g.cov.ndim != 2:
        raise ValueError(f"{where}: needs an unbatched Gaussian message on '{var.name}'")
    w, V = np.linalg.eigh(g.cov)
    root = V * np.sqrt(np.clip(w, 0.0, None))
    return g.mean + rng.standard_normal((n, g.mean.shape[-1])) @ root.T


def _others(factor: Factor, edge: str, incoming: Mapping[str, Any], n: int,
            rng: np.random.Generator) -> dict[str, np.ndarray]:
    where = f"brute force for factor '{factor.name}' toward '{edge}'"
    samples = {}
    for var in factor.variables:
        if var.name == edge:
            continue
        if var.name not in incoming:
            raise ValueError(f"{where}: needs an incoming message on '{var.name}'")
        samples[var.name] = _sample(var, incoming[var.name], n, rng, where)
    return samples


def _times_probe(probe: MomentGaussian, msg: Any, what: str) -> MomentGaussian:
    """The probe density times the rule's message, q ∝ probe · μ, in moment form, computed
    here in plain numpy (information adds: Λ_q = P⁻¹ + Λ, η_q = P⁻¹ m + η)."""
    c = as_canonical(msg, name=what)
    P_inv = np.linalg.inv(probe.cov)
    prec = P_inv + c.prec
    cov = np.linalg.inv(prec)
    cov = 0.5 * (cov + cov.T)
    return MomentGaussian(cov @ (P_inv @ probe.mean + c.eta), cov)


def check_rule_monte_carlo(
    factor: Factor,
    edge: str,
    incoming: Mapping[str, Any],
    n_samples: int = 200_000,
    seed: int = 0,
    n_se: float = 5.0,
    probe: MomentGaussian | None = None,
) -> dict[str, float]:
    """Check the rule toward ``edge`` against a Monte Carlo estimate of the sum-product
    integral over the other edges (sampled from their incoming messages, which must be
    proper and unbatched). Raises ``AssertionError`` if an estimate is more than ``n_se``
    standard errors away; returns the largest deviation in standard errors per quantity.
    """
    rng = np.random.default_rng(seed)
    target = factor.roles[factor.role_of(edge)]
    msg = message(factor, edge, {k: v for k, v in incoming.items() if k in factor.edges})
    samples = _others(factor, edge, incoming, n_samples, rng)
    what = f"factor '{factor.name}' ({factor.family}), rule toward '{edge}'"
    if isinstance(target, DiscreteVariable):
        S = len(target.support)
        logf = np.stack([
            factor.log_density({**samples, edge: np.full(n_samples, k)}) for k in range(S)
        ], axis=-1)
        top = logf.max()
        f = np.exp(logf - top)
        est, se = f.mean(0), f.std(0) / np.sqrt(n_samples)
        total = est.sum()
        p_est, p_se = est / total, se / total
        p_rule = msg.probs()
        z = np.abs(p_rule - p_est) / np.maximum(p_se, 1e-300)
        if np.any(z > n_se):
            i = int(np.argmax(z))
            raise AssertionError(
                f"{what}: probability of label {target.support.labels[i]!r} is "
                f"{p_rule[i]:.6g}, Monte Carlo gives {p_est[i]:.6g} ± {p_se[i]:.2g} "
                f"({z[i]:.1f} standard errors > {n_se})"
            )
        return {"probs": float(z.max())}
    d = target.dim
    probe = probe if probe is not None else MomentGaussian(np.zeros(d), np.eye(d))
    x = _sample(target, probe, n_samples, rng, what)
    logw = factor.log_density({**samples, edge: x})
    w = np.exp(logw - logsumexp(logw))
    q = _times_probe(probe, msg, what)
    worst = {}
    for name, vals, exact in (
        ("mean", x, q.mean),
        ("second moment", (x[:, :, None] * x[:, None, :]).reshape(n_samples, -1),
         (q.cov + np.outer(q.mean, q.mean)).ravel()),
    ):
        est = w @ vals
        se = np.sqrt(w**2 @ (vals - est) ** 2)
        z = np.abs(exact - est) / np.maximum(se, 1e-300)
        worst[name] = float(z.max())
        if np.any(z > n_se):
            i = int(np.argmax(z))
            raise AssertionError(
                f"{what}: {name}[{i}] of probe x message is {exact[i]:.6g}, importance "
                f"sampling gives {est[i]:.6g} ± {se[i]:.2g} ({z[i]:.1f} SE > {n_se})"
            )
    return worst


def check_rule_enumeration(
    factor: Factor, edge: str, incoming: Mapping[str, Any], rtol: float = 1e-9,
    atol: float = 1e-12,
) -> None:
    """Exact brute force for all-discrete factors: sum f · Π incoming over every joint
    assignment of the other edges, and compare with the rule toward ``edge``."""
    target = factor.roles[factor.role_of(edge)]
    others = [v for v in factor.variables if v.name != edge]
    if not all(isinstance(v, DiscreteVariable) for v in factor.variables):
        raise ValueError(f"factor '{factor.name}': enumeration needs every edge discrete")
    logs = []
    for k in range(len(target.support)):
        terms = []
        for combo in itertools.product(*(range(len(v.support)) for v in others)):
            values = {v.name: np.asarray(c) for v, c in zip(others, combo)}
            values[edge] = np.asarray(k)
            t = float(factor.log_density(values))
            t += sum(float(incoming[v.name].log_p[c]) for v, c in zip(others, combo))
            terms.append(t)
        logs.append(logsumexp(terms))
    expected = Categorical(target.support, np.asarray(logs))
    assert_rule(factor, edge, {v.name: incoming[v.name] for v in others}, expected, rtol, atol)


def check_rule_quadrature(
    factor: Factor,
    edge: str,
    incoming: Mapping[str, Any],
    points: Any,
    rtol: float = 1e-7,
    atol: float = 1e-9,
) -> None:
    """Brute force by numerical integration over the one other edge, a scalar Gaussian:
    log μ(v) = log ∫ f(v, u) μ_u(u) du at each of ``points`` (values of the target: (n, d)
    for a Gaussian target, support indices for a discrete one), compared with the rule's
    message up to a constant (differences to the first point)."""
    from scipy import integrate

    what = f"factor '{factor.name}' ({factor.family}), rule toward '{edge}'"
    factor.role_of(edge)
    others = [v for v in factor.variables if v.name != edge]
    if len(others) != 1 or isinstance(others[0], DiscreteVariable) or others[0].dim != 1:
        raise ValueError(f"{what}: quadrature needs exactly one other edge, a 1-D Gaussian")
    other = others[0]
    g = incoming[other.name]
    g = g if isinstance(g, MomentGaussian) else to_moment(g, name=what)
    m, sd = float(g.mean[0]), float(np.sqrt(g.cov[0, 0]))
    target = factor.roles[factor.role_of(edge)]
    points = np.asarray(points)
    msg = message(factor, edge, {other.name: incoming[other.name]})

    def integral(v: Any) -> float:
        def integrand(u: float) -> float:
            logf = factor.log_density({edge: v, other.name: np.array([u])})
            return float(np.exp(logf - 0.5 * ((u - m) / sd) ** 2))
        val, _ = integrate.quad(integrand, m - 12 * sd, m + 12 * sd, epsabs=0, epsrel=1e-11,
                                limit=200)
        return val

    numeric = np.log([integral(v) for v in points])
    if isinstance(target, DiscreteVariable):
        closed = np.asarray(msg.log_p)[points.astype(np.intp)]
    else:
        c = msg if isinstance(msg, CanonicalGaussian) else to_canonical(msg, name=what)
        closed = (-0.5 * np.einsum("ni,ij,nj->n", points, c.prec, points) + points @ c.eta)
    _compare(f"{what} (log message relative to the first point, by quadrature)",
             closed - closed[0], numeric - numeric[0], rtol, atol)
