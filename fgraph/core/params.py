"""A compiled program's parameters: the declared arrays of every factor, tie and series, the
per-run updates validated and applied (:func:`prepare`), their batch shape, and their
conversion to the compiled layout (static dimensions first, the batch last) that
:mod:`fgraph.core.backend` runs on."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from fgraph.core.families import adapter
from fgraph.core.messages import series_to_compiled, to_compiled

if TYPE_CHECKING:
    from fgraph.core.program import Program

__all__ = ["batch_shape", "batch_shape_of", "compiled_arrays", "compiled_params", "prepare"]


def _defaults(program: Program) -> dict[str, dict[str, Any]]:
    cache = getattr(program, "_default_arrays", None)
    if cache is not None:
        return cache
    g = program.graph
    tree: dict[str, dict[str, Any]] = {"f": {}, "t": {}, "s": {}}
    for name, f in g.factors.items():
        if f.tie is None and f.series is None:
            tree["f"][name] = adapter(f).arrays(f, f.params)
    for tie, members in program.ties.items():
        f = g.factors[members[0]]
        tree["t"][tie] = adapter(f).arrays(f, f.params)
    for series, members in program.series.items():
        ad = adapter(g.factors[members[0]])
        parts = [ad.arrays(g.factors[m], g.factors[m].params) for m in members]
        tree["s"][series] = _stack_series(parts, ad.cores, series)
    program._default_arrays = tree
    return tree


def _stack_series(parts: list[dict[str, Any]], cores: dict[str, int], series: str) -> dict:
    out: dict[str, Any] = {}
    for key in parts[0]:
        vals = [p[key] for p in parts]
        if isinstance(vals[0], tuple):
            out[key] = tuple(_stack_one([v[i] for v in vals], cores[key])
                             for i in range(len(vals[0])))
        else:
            out[key] = _stack_one(vals, cores[key])
    return out


def _stack_one(vals: list[np.ndarray], core: int) -> np.ndarray:
    shape = np.broadcast_shapes(*(v.shape for v in vals))
    vals = [np.broadcast_to(v, shape) for v in vals]
    return np.stack(vals, axis=len(shape) - core)


def prepare(program: Program, updates: Mapping[str, Mapping[str, Any]] | None,
            check: bool = True) -> tuple[dict[str, dict[str, Any]], tuple[int, ...]]:
    """The parameter tree the compiled function takes, and the batch shape: the declared
    parameters with ``updates`` (by factor, tie or series name) validated and applied."""
    base = _defaults(program)
    tree = {k: dict(v) for k, v in base.items()}
    g = program.graph
    for name, upd in (updates or {}).items():
        if name in program.ties:
            f = g.factors[program.ties[name][0]]
            slot = ("t", name)
        elif name in program.series:
            f = g.factors[program.series[name][0]]
            slot = ("s", name)
        elif name in g.factors:
            f = g.factors[name]
            if f.tie is not None or f.series is not None:
                group = f.tie if f.tie is not None else f.series[0]
                raise ValueError(f"updates: factor '{name}' belongs to tie or series "
                                 f"'{group}'; update '{group}'")
            slot = ("f", name)
        else:
            raise ValueError(f"updates: graph '{g.name}' has no factor, tie or series "
                             f"'{name}'")
        if check:
            f.with_params(True, **upd)  # named errors before anything runs
        merged = {**f.params, **upd}
        needed = set(_array_keys(f, merged)) & set(f.params)  # not arrays derived from them
        if slot[0] == "s" and not set(upd) >= needed:
            missing = sorted(needed - set(upd))
            raise ValueError(f"updates: series '{name}' needs every parameter at once; "
                             f"missing {missing}")
        tree[slot[0]][slot[1]] = adapter(f).arrays(f, merged)
    return tree, batch_shape(program, tree)


def _array_keys(f: Any, params: Mapping[str, Any]) -> list[str]:
    return list(adapter(f).arrays(f, params))


def batch_shape_of(arrays: dict[str, Any], cores: dict[str, int],
                    extra: int) -> tuple[int, ...]:
    """The broadcast batch shape of one factor's arrays (``extra``: a series axis)."""
    shapes = [np.shape(a)[:np.ndim(a) - cores[key] - extra]
              for key, val in arrays.items()
              for a in (val if isinstance(val, tuple) else (val,))]
    return tuple(np.broadcast_shapes(*shapes)) if shapes else ()


def batch_shape(program: Program, tree: dict[str, dict[str, Any]]) -> tuple[int, ...]:
    """The broadcast batch shape of a whole parameter tree (named errors where it does not)."""
    shapes = []
    g = program.graph
    for kind, group in tree.items():
        for name, arrays in group.items():
            member = (name if kind == "f" else program.ties[name][0] if kind == "t"
                      else program.series[name][0])
            try:
                shapes.append(batch_shape_of(arrays, adapter(g.factors[member]).cores,
                                              1 if kind == "s" else 0))
            except ValueError:
                raise ValueError(f"factor or group '{name}': its parameters' batch shapes "
                                 "do not broadcast") from None
    try:
        return tuple(np.broadcast_shapes(*shapes)) if shapes else ()
    except ValueError:
        raise ValueError(f"graph '{g.name}': the parameters' batch shapes {sorted(set(shapes))} "
                         "do not broadcast") from None


def compiled_params(program: Program, tree: dict[str, dict[str, Any]],
                    batch: tuple[int, ...]) -> dict[str, dict[str, Any]]:
    """Every factor's, tie's and series' arrays of ``tree`` in the compiled layout."""
    g = program.graph
    out: dict[str, dict[str, Any]] = {"f": {}, "t": {}, "s": {}}
    for kind, group in tree.items():
        for name, arrays in group.items():
            member = (name if kind == "f" else program.ties[name][0] if kind == "t"
                      else program.series[name][0])
            out[kind][name] = compiled_arrays(arrays, adapter(g.factors[member]).cores, batch,
                                              series=kind == "s")
    return out


def compiled_arrays(arrays: dict[str, Any], cores: dict[str, int], batch: tuple[int, ...],
                    series: bool = False) -> dict[str, Any]:
    """One factor's public arrays in the compiled layout (a series: ``(N, *core, B)``)."""
    to = series_to_compiled if series else to_compiled
    return {key: (tuple(to(a, cores[key], batch) for a in val) if isinstance(val, tuple)
                  else to(val, cores[key], batch)) for key, val in arrays.items()}
