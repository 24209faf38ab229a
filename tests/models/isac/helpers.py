"""Shared fixtures for the ISAC tests: random beliefs, desired paths and CKM callbacks.

Importable by every ISAC test module as ``from tests.models.isac.helpers import ...``.
"""

from __future__ import annotations

import numpy as np

from fgraph_models.isac.model.config import IsacConfig


def random_spd(rng: np.random.Generator, batch: tuple, dim: int, scale: float = 1.0,
               floor: float = 1e-2) -> np.ndarray:
    """Random symmetric positive-definite matrices ``batch + (dim, dim)``."""
    X = rng.standard_normal((*batch, dim, dim))
    return scale * (X @ np.swapaxes(X, -1, -2) / dim + floor * np.eye(dim))


def random_belief(rng: np.random.Generator, batch: tuple = ()) -> tuple[np.ndarray, np.ndarray]:
    """A random belief q(s) near the reference: mean ``batch + (4,)``, cov ``batch + (4, 4)``."""
    mean = np.concatenate([rng.uniform(-50, 50, (*batch, 1)), rng.normal(0, 2, (*batch, 1)),
                           rng.normal(1, 0.3, (*batch, 1)), rng.normal(0, 0.3, (*batch, 1))],
                          axis=-1)
    cov = random_spd(rng, batch, 4, scale=0.3)
    return mean, cov


def random_desired(rng: np.random.Generator, batch: tuple = (), horizon: int = 10,
                   start=None) -> np.ndarray:
    """A random desired path ``batch + (T, 2)``: a noisy line with random heading and speed."""
    origin = (rng.uniform(-50, 50, (*batch, 1, 2)) if start is None
              else np.broadcast_to(np.asarray(start, float), (*batch, 1, 2)))
    step = rng.normal(0, 0.15, (*batch, 1, 2)) + np.array([0.1, 0.0])
    path = origin + step * np.arange(1, horizon + 1)[:, None]
    return path + rng.normal(0, 0.05, path.shape)


def constant_ckm(var: float = 0.5):
    """A CKM returning the same variance everywhere, scaled by 100/k."""
    def ckm(positions: np.ndarray, k: np.ndarray) -> np.ndarray:
        return np.broadcast_to((var * 100.0 / np.asarray(k, float))[:, None],
                               (len(positions), 2)).copy()
    return ckm


class CountingCkm:
    """A smooth, position- and k-dependent CKM that counts its calls and queries.

    Variance grows towards a 'blocked zone' around (20, 5) and falls with k (more bandwidth);
    the scale makes k* vary over K for beliefs near the reference.
    """

    def __init__(self, scale: float = 1.0):
        self.scale = scale
        self.calls = 0
        self.queries = 0

    def __call__(self, positions: np.ndarray, k: np.ndarray) -> np.ndarray:
        self.calls += 1
        self.queries += len(positions)
        positions = np.asarray(positions, float)
        k = np.asarray(k, float)
        d2 = ((positions - np.array([20.0, 5.0])) ** 2).sum(-1)
        bump = 1.0 + 30.0 * np.exp(-d2 / 200.0)
        base = self.scale * bump * (200.0 / k) ** 2 * 0.05
        return np.stack([base * (1.0 + 0.01 * positions[:, 0] ** 2 / 100.0), 0.7 * base], -1)


def small_config(**changes) -> IsacConfig:
    """The paper's config, with changes."""
    return IsacConfig().replace(**changes) if changes else IsacConfig()


def fixed_k_200_factory():
    """A policy factory importable by path (``tests.models.isac.helpers:fixed_k_200_factory``)."""
    from fgraph_models.isac.model.policies import FixedKPolicy

    return FixedKPolicy(200)


def not_a_policy_factory():
    return object()
