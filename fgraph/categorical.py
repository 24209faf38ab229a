"""Categorical messages over a labelled finite support, in log space.

A :class:`Support` is an ordered tuple of distinct labels (ints such as the paper's
``K = (50, 100, ..., 400)`` subcarrier counts, or strings). A :class:`Categorical` holds
unnormalised log-weights ``log_p`` (..., S) over it; ``-inf`` is an exact zero; the most
probable label is :meth:`Categorical.mode`. These are the public containers programs return
and rules are tested on; products of messages are :mod:`fgraph.core.products`'.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "Categorical",
    "Support",
    "categorical",
    "gaussian_on_support",
    "logsumexp",
    "uniform",
]


def logsumexp(a, axis: int = -1, keepdims: bool = False) -> np.ndarray:
    """``log sum exp(a)`` along ``axis``, stable; ``-inf`` entries are exact zeros (an all
    ``-inf`` slice gives ``-inf``). A lean numpy version: scipy's costs ~100 µs per call."""
    a = np.asarray(a, dtype=np.float64)
    top = a.max(axis=axis, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.exp(a - top).sum(axis=axis, keepdims=True)) + top
    return out if keepdims else np.squeeze(out, axis=axis)


class Support:
    """Ordered, labelled finite support. Labels must be distinct and hashable."""

    __slots__ = ("_index", "_labels", "_values")

    def __init__(self, labels: Iterable[Any]):
        labels = tuple(x.item() if isinstance(x, np.generic) else x for x in labels)
        if not labels:
            raise ValueError("Support: needs at least one label")
        index: dict[Any, int] = {}
        for i, label in enumerate(labels):
            if label in index:
                raise ValueError(f"Support: label {label!r} appears more than once in {labels}")
            index[label] = i
        self._labels = labels
        self._index = index
        numeric = all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in labels
        )
        self._values = np.asarray(labels, dtype=np.float64) if numeric else None

    @property
    def labels(self) -> tuple[Any, ...]:
        return self._labels

    @property
    def values(self) -> np.ndarray:
        """Numeric labels as a float64 array (ValueError for non-numeric labels)."""
        if self._values is None:
            raise ValueError(f"Support {self._labels}: labels are not numeric")
        return self._values

    @property
    def is_numeric(self) -> bool:
        return self._values is not None

    def __len__(self) -> int:
        return len(self._labels)

    def __iter__(self):
        return iter(self._labels)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Support) and (
            other is self or other._labels == self._labels
        )

    def __hash__(self) -> int:
        return hash(self._labels)

    def __repr__(self) -> str:
        return f"Support({list(self._labels)!r})"

    def index_of(self, labels: Any, name: str = "variable") -> np.ndarray:
        """Positions of ``labels`` (a label or an array-like of labels) as an int array of
        the same shape. Unknown labels raise ``ValueError`` naming ``name`` and listing the
        valid labels."""
        if isinstance(labels, (str, bytes)) or np.ndim(labels) == 0:
            label = labels.item() if isinstance(labels, np.generic) else labels
            try:
                return np.asarray(self._index[label], dtype=np.intp)
            except (KeyError, TypeError):
                self._unknown(name, [label])
        if self._values is not None:
            num = np.asarray(labels)
            if num.dtype.kind in "iuf":  # vectorised lookup for numeric labels
                order = np.argsort(self._values, kind="stable")
                sorted_values = self._values[order]
                pos = np.clip(np.searchsorted(sorted_values, num), 0, len(order) - 1)
                found = sorted_values[pos] == num
                if found.all():
                    return order[pos].astype(np.intp)
                self._unknown(name, [x.item() for x in np.atleast_1d(num[~found])])
        arr = np.asarray(labels, dtype=object)
        flat = [x.item() if isinstance(x, np.generic) else x for x in arr.ravel()]
        out = np.empty(len(flat), dtype=np.intp)
        missing = []
        for i, label in enumerate(flat):
            try:
                out[i] = self._index[label]
            except (KeyError, TypeError):
                missing.append(label)
        if missing:
            self._unknown(name, missing)
        return out.reshape(arr.shape)

    def _unknown(self, name: str, missing: Sequence[Any]) -> None:
        shown = ", ".join(repr(x) for x in dict.fromkeys(map(_hashable, missing)))
        raise ValueError(
            f"{name}: unknown label(s) {shown}; valid labels are {list(self._labels)}"
        )


def _hashable(x: Any) -> Any:
    try:
        hash(x)
    except TypeError:
        return repr(x)
    return x


@dataclass(frozen=True, eq=False, slots=True)
class Categorical:
    """Unnormalised categorical message: ``p(k) ∝ exp(log_p[..., index(k)])``."""

    support: Support
    log_p: np.ndarray

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.log_p.shape[:-1]

    def log_normalizer(self) -> np.ndarray:
        """``log sum_k exp(log_p[k])`` -> (...)."""
        return logsumexp(self.log_p, axis=-1)

    def normalized(self) -> Categorical:
        """The same message with ``logsumexp(log_p) = 0`` (NaN for an all-zero message,
        e.g. the product of messages with disjoint supports)."""
        return Categorical(self.support, self.log_p - self.log_normalizer()[..., None])

    def probs(self) -> np.ndarray:
        """Normalised probabilities (..., S)."""
        return np.exp(self.normalized().log_p)

    def mode_index(self) -> np.ndarray:
        """Index of the most probable label (first one on ties) -> int array (...)."""
        return np.argmax(self.log_p, axis=-1)

    def mode(self) -> np.ndarray:
        """Most probable label(s) -> array (...) of labels (e.g. ``k*``)."""
        labels = self.support.values if self.support.is_numeric else np.asarray(
            self.support.labels, dtype=object
        )
        out = labels[self.mode_index()]
        if self.support.is_numeric and all(isinstance(x, int) for x in self.support.labels):
            out = out.astype(np.int64)
        return out

    def entropy(self) -> np.ndarray:
        """Shannon entropy in nats of the normalised message -> (...); ``0 log 0 = 0``."""
        log_q = self.normalized().log_p
        q = np.exp(log_q)
        return -np.sum(q * np.where(q > 0.0, log_q, 0.0), axis=-1)


def categorical(support: Support | Iterable[Any], log_p, *, name: str = "message") -> Categorical:
    """Validated :class:`Categorical`: ``log_p`` (..., S) with ``S = len(support)``, no NaN
    or ``+inf``, and at least one finite entry per batch element."""
    if not isinstance(support, Support):
        support = Support(support)
    try:
        log_p = np.asarray(log_p, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} (log_p): cannot be read as a float64 array ({exc})") from None
    if log_p.ndim == 0 or log_p.shape[-1] != len(support):
        raise ValueError(
            f"{name} (log_p): expected shape (..., {len(support)}) for a support of "
            f"{len(support)} labels, got {log_p.shape}"
        )
    if np.isnan(log_p).any():
        index = tuple(int(i) for i in np.argwhere(np.isnan(log_p))[0])
        raise ValueError(f"{name} (log_p): contains NaN at index {index}")
    if np.isposinf(log_p).any():
        index = tuple(int(i) for i in np.argwhere(np.isposinf(log_p))[0])
        raise ValueError(f"{name} (log_p): contains +inf at index {index}")
    dead = np.all(np.isneginf(log_p), axis=-1)
    if np.any(dead):
        index = tuple(int(i) for i in np.argwhere(np.atleast_1d(dead))[0]) if dead.ndim else ()
        at = f" at batch index {index}" if index else ""
        raise ValueError(f"{name} (log_p): every label has zero probability (all -inf){at}")
    return Categorical(support, log_p)


def uniform(support: Support, batch_shape: tuple[int, ...] = ()) -> Categorical:
    """The uniform (uninformative) message: all log weights zero."""
    return Categorical(support, np.zeros((*tuple(batch_shape), len(support))))


def gaussian_on_support(support: Support, mean=0.0, precision=1.0) -> Categorical:
    """``p(k) ∝ N(k; mean, precision^{-1})`` restricted to a numeric support, normalised
    (eq. ``prior_k``: ``mean = 0``, ``precision = alpha``). ``mean`` and ``precision``
    broadcast as batch (...) -> log_p (..., S)."""
    if not support.is_numeric:
        raise ValueError(f"gaussian_on_support: support {support} has non-numeric labels")
    mean = np.asarray(mean, np.float64)[..., None]
    precision = np.asarray(precision, np.float64)[..., None]
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(precision))):
        raise ValueError("gaussian_on_support: mean and precision must be finite")
    if np.any(precision < 0):
        raise ValueError("gaussian_on_support: precision must be >= 0")
    log_p = -0.5 * precision * (support.values - mean) ** 2
    return Categorical(support, log_p - logsumexp(log_p, axis=-1, keepdims=True))
