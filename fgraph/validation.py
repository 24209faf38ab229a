"""Shared input checks with errors that name the offending variable, factor or argument.

Every check raises :class:`ValueError` whose message starts with the ``name`` it was given
and says what is wrong and, for batched input, *where* in the batch (the first offending
batch index). Checks return the input as a ``float64`` array so they can be chained::

    cov = check_covariance(cov, "prior on s_0")

They are meant for public constructors; internal fast paths skip them (``check=False``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "PSD_RTOL",
    "SYMMETRY_RTOL",
    "as_float_array",
    "check_covariance",
    "check_finite",
    "check_precision",
    "check_shape",
    "check_symmetric",
]

# Relative tolerances: asymmetry and negative eigenvalues are judged against the matrix's
# largest absolute entry / eigenvalue, so the checks are invariant to the overall scale
# (the paper's sigma^2 = 1e8 diffuse priors pass, a -1e-3 eigenvalue of a unit matrix fails).
SYMMETRY_RTOL = 1e-8
PSD_RTOL = 1e-10


def as_float_array(x: Any, name: str) -> np.ndarray:
    """``x`` as a float64 array; ``ValueError`` naming ``name`` if it cannot be read as one."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot be read as a float64 array ({exc})") from None
    return arr


def _first_batch_index(bad: np.ndarray) -> tuple[int, ...]:
    """Index of the first True entry of a boolean batch mask, as a tuple of ints."""
    return tuple(int(i) for i in np.unravel_index(int(np.argmax(bad)), bad.shape))


def _where(index: tuple[int, ...]) -> str:
    return f" at batch index {index}" if index else ""


def check_finite(x: Any, name: str) -> np.ndarray:
    """Raise ``ValueError`` naming ``name`` if ``x`` holds a NaN or an infinity.

    Returns ``x`` as a float64 array.
    """
    arr = as_float_array(x, name)
    finite = np.isfinite(arr)
    if not finite.all():
        flat = int(np.argmax(~finite.ravel()))
        index = tuple(int(i) for i in np.unravel_index(flat, arr.shape))
        value = arr.ravel()[flat]
        kind = "NaN" if np.isnan(value) else "an infinite value"
        raise ValueError(f"{name}: contains {kind} at index {index}")
    return arr


def _parse_pattern(pattern: str | Sequence[Any]) -> tuple[Any, ...]:
    if isinstance(pattern, str):
        body = pattern.strip()
        if body.startswith("(") and body.endswith(")"):
            body = body[1:-1]
        items: list[Any] = []
        for token in (t.strip() for t in body.split(",")):
            if not token:
                continue
            if token == "...":
                items.append(Ellipsis)
            elif token.lstrip("-").isdigit():
                items.append(int(token))
            else:
                items.append(token)
        return tuple(items)
    return tuple(pattern)


def check_shape(
    x: Any,
    shape_pattern: str | Sequence[Any],
    name: str,
    sizes: dict[str, int] | None = None,
) -> dict[str, int]:
    """Check ``x.shape`` against a pattern such as ``(..., "d", "d")`` or ``"(..., d, d)"``.

    Pattern entries are ``...`` (any number of leading batch dimensions, only first),
    an ``int`` (that exact size) or a ``str`` symbol; a symbol must take the same size
    everywhere it appears, and the size in ``sizes`` if it is given there.

    Returns the symbol sizes bound by the match (merged with ``sizes``), e.g. ``{"d": 4}``.
    """
    pattern = _parse_pattern(shape_pattern)
    shape = np.shape(x)
    bound: dict[str, int] = dict(sizes or {})
    batched = len(pattern) > 0 and pattern[0] is Ellipsis
    core = pattern[1:] if batched else pattern
    if any(p is Ellipsis for p in core):
        raise ValueError(f"check_shape: '...' may only lead the pattern, got {pattern}")
    shown = "(" + ", ".join("..." if p is Ellipsis else str(p) for p in pattern) + ")"
    if len(shape) < len(core) or (not batched and len(shape) != len(core)):
        raise ValueError(
            f"{name}: expected shape {shown}, got {shape} "
            f"({len(shape)} dimensions, need {'at least ' if batched else ''}{len(core)})"
        )
    actual = shape[len(shape) - len(core):]
    for axis, (want, got) in enumerate(zip(core, actual)):
        if isinstance(want, str):
            if want in bound and bound[want] != got:
                raise ValueError(
                    f"{name}: expected shape {shown} with {want}={bound[want]}, got {shape} "
                    f"(axis {axis - len(core)} has size {got})"
                )
            bound[want] = got
        elif int(want) != got:
            raise ValueError(
                f"{name}: expected shape {shown}, got {shape} "
                f"(axis {axis - len(core)} has size {got}, not {want})"
            )
    return bound


def _check_square(arr: np.ndarray, name: str) -> None:
    if arr.ndim < 2 or arr.shape[-1] != arr.shape[-2]:
        raise ValueError(f"{name}: expected a square matrix of shape (..., d, d), got {arr.shape}")


def check_symmetric(mat: Any, name: str, rtol: float = SYMMETRY_RTOL) -> np.ndarray:
    """Raise ``ValueError`` if ``mat`` (..., d, d) is not symmetric within ``rtol``."""
    arr = check_finite(mat, name)
    _check_square(arr, name)
    if arr.shape[-1] == 0:
        return arr
    scale = np.abs(arr).max(axis=(-2, -1))
    asym = np.abs(arr - np.swapaxes(arr, -1, -2)).max(axis=(-2, -1))
    bad = asym > rtol * scale
    if np.any(bad):
        index = _first_batch_index(np.atleast_1d(bad)) if bad.ndim else ()
        raise ValueError(
            f"{name}: not symmetric{_where(index)} "
            f"(max |M - M^T| = {float(np.asarray(asym)[index]):.3g}, "
            f"max |M| = {float(np.asarray(scale)[index]):.3g})"
        )
    return arr


def _check_spd(arr: np.ndarray, name: str, what: str, allow_singular: bool, rtol: float) -> None:
    if arr.shape[-1] == 0:
        return
    eig = np.linalg.eigvalsh(arr)  # ascending, (..., d)
    top = np.maximum(np.abs(eig).max(axis=-1), np.finfo(np.float64).tiny)
    low = eig[..., 0]
    tol = rtol * top
    bad = low < -tol if allow_singular else low <= tol
    if np.any(bad):
        index = _first_batch_index(bad) if bad.ndim else ()
        need = "positive semi-definite" if allow_singular else "positive definite"
        raise ValueError(
            f"{name}: {what} is not {need}{_where(index)} "
            f"(smallest eigenvalue {float(low[index]):.3g}, largest {float(eig[index][-1]):.3g})"
        )


def check_covariance(
    cov: Any,
    name: str,
    allow_singular: bool = True,
    rtol: float = PSD_RTOL,
) -> np.ndarray:
    """Check a covariance (..., d, d): finite, symmetric and positive semi-definite.

    With ``allow_singular=False`` it must be positive definite (smallest eigenvalue above
    ``rtol`` times the largest). Returns ``cov`` as a float64 array.
    """
    arr = check_symmetric(cov, name)
    _check_spd(arr, name, "covariance", allow_singular, rtol)
    return arr


def check_precision(prec: Any, name: str, rtol: float = PSD_RTOL) -> np.ndarray:
    """Check a precision matrix (..., d, d): finite, symmetric, positive semi-definite.

    Zero eigenvalues are allowed: they are exactly improper (diffuse) directions.
    """
    arr = check_symmetric(prec, name)
    _check_spd(arr, name, "precision", True, rtol)
    return arr
