"""One rule of the compiled core on public messages, eagerly: ``message(factor, to, incoming)``.

The unit under test of :mod:`fgraph.testing` (and ``factor.message``): the factor's declared
parameters and the incoming public, batch-first messages are put in the compiled layout,
the rule that :mod:`fgraph.core.rules` dispatches for their types runs once without
``jax.jit``, and the result comes back as a public message. The same rule source is what a
compiled program traces.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from fgraph.categorical import Categorical as PublicCategorical
from fgraph.core import messages as M
from fgraph.core.families import adapter
from fgraph.core.params import batch_shape_of, compiled_arrays
from fgraph.core.result import to_public_message
from fgraph.core.rules import lookup
from fgraph.factors.base import Factor
from fgraph.factors.evidence import OneHot as PublicOneHot
from fgraph.factors.evidence import PointMass as PublicPointMass
from fgraph.gaussian import CanonicalGaussian, MomentGaussian

__all__ = ["message", "to_compiled_message"]


def _public_batch(m: Any) -> tuple[int, ...]:
    if isinstance(m, PublicOneHot):
        return np.shape(m.index)
    if isinstance(m, PublicCategorical):
        return np.shape(m.log_p)[:-1]
    if isinstance(m, CanonicalGaussian):
        return np.broadcast_shapes(m.eta.shape[:-1], m.prec.shape[:-2])
    return np.broadcast_shapes(m.mean.shape[:-1], m.cov.shape[:-2])


def to_compiled_message(m: Any, batch: tuple[int, ...]) -> Any:
    """A public message in the compiled layout (batch broadcast to ``batch``)."""
    if isinstance(m, PublicPointMass):
        return M.PointMass(M.to_compiled(m.mean, 1, batch))
    if isinstance(m, PublicOneHot):
        return M.OneHot(M.to_compiled(np.asarray(m.index, np.int32), 0, batch), len(m.support))
    if isinstance(m, PublicCategorical):
        return M.categorical_from_log(M.to_compiled(m.log_p, 1, batch))
    if isinstance(m, CanonicalGaussian):
        return M.Canonical(M.to_compiled(m.eta, 1, batch), M.to_compiled(m.prec, 2, batch))
    if isinstance(m, MomentGaussian):
        return M.Moment(M.to_compiled(m.mean, 1, batch), M.to_compiled(m.cov, 2, batch))
    raise ValueError(f"no compiled form for a {type(m).__name__} message")


def message(factor: Factor, to: str, incoming: Mapping[str, Any] | None = None) -> Any:
    """The compiled core's message from ``factor`` toward variable ``to``, eagerly."""
    incoming = dict(incoming or {})
    needed = factor.inputs_for(to)
    missing = [v for v in needed if v not in incoming]
    if missing:
        raise ValueError(f"factor '{factor.name}': the rule toward '{to}' needs incoming "
                         f"messages from {list(needed)}; missing {missing}")
    ad = adapter(factor)
    arrays = ad.arrays(factor, factor.params)
    batch = np.broadcast_shapes(batch_shape_of(arrays, ad.cores, 0),
                                *(_public_batch(incoming[v]) for v in needed))
    p = compiled_arrays(arrays, ad.cores, batch)
    msgs = tuple(to_compiled_message(incoming[v], batch) for v in needed)
    role = factor.role_of(to)
    fn = lookup(factor.family, ad.role(factor, role), msgs,
                f"factor '{factor.name}' ({factor.family}) -> '{to}'")
    out = fn(p, *msgs, **ad.static(factor, role))
    return to_public_message(factor.roles[role], out, tuple(batch))
