"""Shared random generators and hypothesis strategies for message tests.

Plain generators take an explicit ``numpy.random.Generator``; hypothesis strategies draw a
seed and build arrays from it (so shrinking stays cheap and every example is reproducible)::

    from tests.fgraph.strategies import random_spd, moment_gaussians
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from fgraph.gaussian import CanonicalGaussian, MomentGaussian

__all__ = [
    "batch_shapes",
    "canonical_gaussians",
    "dims",
    "moment_gaussians",
    "random_canonical",
    "random_moment",
    "random_psd",
    "random_spd",
    "rngs",
    "seeds",
    "spd_matrices",
]


def random_spd(
    rng: np.random.Generator,
    d: int,
    batch_shape: tuple[int, ...] = (),
    *,
    min_eig: float = 0.1,
    max_eig: float = 10.0,
) -> np.ndarray:
    """Symmetric positive-definite matrices (..., d, d) with eigenvalues in
    ``[min_eig, max_eig]`` (log-uniform) and Haar-random eigenvectors."""
    shape = (*tuple(batch_shape), d, d)
    Q, R = np.linalg.qr(rng.standard_normal(shape))
    Q = Q * np.sign(np.diagonal(R, axis1=-2, axis2=-1))[..., None, :]
    eig = np.exp(rng.uniform(np.log(min_eig), np.log(max_eig), (*tuple(batch_shape), d)))
    M = (Q * eig[..., None, :]) @ np.swapaxes(Q, -1, -2)
    return 0.5 * (M + np.swapaxes(M, -1, -2))


def random_psd(
    rng: np.random.Generator, d: int, rank: int, batch_shape: tuple[int, ...] = ()
) -> np.ndarray:
    """Positive semi-definite matrices (..., d, d) of exactly the given ``rank``
    (``d - rank`` exact zero eigenvalues, up to rounding)."""
    G = rng.standard_normal((*tuple(batch_shape), d, rank))
    M = G @ np.swapaxes(G, -1, -2)
    return 0.5 * (M + np.swapaxes(M, -1, -2))


def random_moment(
    rng: np.random.Generator, d: int, batch_shape: tuple[int, ...] = (), **spd_kwargs
) -> MomentGaussian:
    """A proper Gaussian in moment form with a standard-normal mean."""
    mean = rng.standard_normal((*tuple(batch_shape), d))
    return MomentGaussian(mean, random_spd(rng, d, batch_shape, **spd_kwargs))


def random_canonical(
    rng: np.random.Generator,
    d: int,
    batch_shape: tuple[int, ...] = (),
    *,
    n_null: int = 0,
) -> CanonicalGaussian:
    """A canonical Gaussian; ``n_null`` > 0 gives that many exactly improper directions
    (eta stays in the range of the precision, as for a limit of proper Gaussians)."""
    if n_null:
        prec = random_psd(rng, d, d - n_null, batch_shape)
    else:
        prec = random_spd(rng, d, batch_shape)
    m = rng.standard_normal((*tuple(batch_shape), d))
    return CanonicalGaussian((prec @ m[..., None])[..., 0], prec)


# --------------------------------------------------------------------------- hypothesis

seeds = st.integers(min_value=0, max_value=2**32 - 1)
rngs = seeds.map(np.random.default_rng)
dims = st.integers(min_value=1, max_value=5)
batch_shapes = st.sampled_from([(), (1,), (3,), (2, 3)])


@st.composite
def moment_gaussians(draw, d=dims, batch_shape=batch_shapes) -> MomentGaussian:
    """Proper moment-form Gaussians; ``d``/``batch_shape`` may be values or strategies."""
    d = draw(d) if isinstance(d, st.SearchStrategy) else d
    bs = draw(batch_shape) if isinstance(batch_shape, st.SearchStrategy) else batch_shape
    return random_moment(draw(rngs), d, bs)


@st.composite
def canonical_gaussians(draw, d=dims, batch_shape=batch_shapes, n_null=0) -> CanonicalGaussian:
    """Canonical Gaussians, optionally with ``n_null`` exactly improper directions."""
    d = draw(d) if isinstance(d, st.SearchStrategy) else d
    bs = draw(batch_shape) if isinstance(batch_shape, st.SearchStrategy) else batch_shape
    k = draw(n_null) if isinstance(n_null, st.SearchStrategy) else n_null
    return random_canonical(draw(rngs), d, bs, n_null=min(k, d))


@st.composite
def spd_matrices(draw, d=dims, batch_shape=batch_shapes, min_eig=0.1, max_eig=10.0):
    """Symmetric positive-definite matrices (..., d, d), eigenvalues in [min_eig, max_eig]."""
    d = draw(d) if isinstance(d, st.SearchStrategy) else d
    bs = draw(batch_shape) if isinstance(batch_shape, st.SearchStrategy) else batch_shape
    return random_spd(draw(rngs), d, bs, min_eig=min_eig, max_eig=max_eig)
