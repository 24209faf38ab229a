"""Figures of the paper's experiments: Fig. 2 (trajectory over the variance map), Fig. 4.

Both write a PNG and a PDF next to each other (``<stem>.png``, ``<stem>.pdf``), atomically.
Matplotlib runs on the non-interactive Agg backend.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import BoundaryNorm, LogNorm
from matplotlib.patches import Rectangle

from fgraph_models.isac.experiments.paper import PAPER_FIG4
from fgraph_models.isac.store import atomic_path

__all__ = ["METHOD_LABELS", "plot_horizon", "plot_k_trace", "plot_trajectory", "save_figure"]

METHOD_LABELS = {
    "aif": "AIF (proposed)",
    "prior_k_aif_u": "Prior-k + AIF-u",
    "aif_k_greedy_u": "AIF-k + Greedy-u (dead-beat)",
    "aif_k_greedy_u_h1": "AIF-k + Greedy-u (one-step)",
    **{f"fixed_k_{k}": f"Fixed k = {k} + AIF-u" for k in range(50, 401, 50)},
}
_STYLES = {
    "aif": dict(color="tab:red", marker="^"),
    "prior_k_aif_u": dict(color="tab:blue", marker="o"),
    "aif_k_greedy_u": dict(color="black", marker="*"),
    "aif_k_greedy_u_h1": dict(color="tab:brown", marker="x"),
    "fixed_k_50": dict(color="tab:green", marker="s"),
    "fixed_k_400": dict(color="tab:purple", marker="D"),
}


def save_figure(fig: Any, stem: str | os.PathLike) -> list[Path]:
    """Save ``fig`` as ``stem.png`` and ``stem.pdf`` (atomically, :mod:`fgraph_models.isac.store`);
    close it."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "pdf"):
        target = stem.with_name(f"{stem.name}.{ext}")
        with atomic_path(target) as tmp:
            fig.savefig(tmp, format=ext, dpi=150, bbox_inches="tight")
        paths.append(target)
    plt.close(fig)
    return paths


def plot_horizon(horizon: dict[str, Any], stem: str | os.PathLike,
                 paper: bool = True) -> list[Path]:
    """Fig. 4: average cost J/N (mean ± std over seeds) versus planning horizon, per method.

    ``horizon`` is the dict of :func:`fgraph_models.isac.experiments.paper.run_horizon`. With
    ``paper`` the paper's three curves are drawn thin and dashed for comparison.
    """
    hs = np.array(horizon["horizons"])
    fig, ax = plt.subplots(figsize=(6.0, 3.2))
    for m, vals in horizon["methods"].items():
        mean = np.array([v["mean"] for v in vals["avg_cost"]])
        std = np.array([v["std"] for v in vals["avg_cost"]])
        style = _STYLES.get(m, {})
        ax.errorbar(hs, mean, yerr=std, capsize=3, lw=1.5, label=METHOD_LABELS.get(m, m), **style)
        if paper and m in PAPER_FIG4:
            ax.plot(PAPER_FIG4["horizons"], PAPER_FIG4[m], ls="--", lw=0.8, alpha=0.6,
                    color=style.get("color", "gray"), label=f"{METHOD_LABELS.get(m, m)} (paper)")
    ax.set_xticks(hs)
    ax.set_xlabel("Planning horizon length T")
    ax.set_ylabel("Average AIF cost J / N")
    ax.set_yscale("log")
    ax.grid(True, which="both", ls=":", alpha=0.5)
    ax.legend(fontsize=7, ncol=2)
    return save_figure(fig, stem)


def plot_trajectory(
    states: np.ndarray, k: np.ndarray, variance_map: Callable | Any, config: Any,
    stem: str | os.PathLike, map_k: int = 200, scene: Any = None,
    extent: tuple[float, float, float, float] = (-60.0, 60.0, -12.0, 14.0),
    resolution: float = 0.5, k_trace: Mapping[str, Any] | None = None,
) -> list[Path]:
    """Fig. 2: the true trajectory coloured by the selected k over the variance map at ``map_k``.

    ``states (N+1, 4)`` are s_0 … s_N and ``k (N,)`` the counts k_1 … k_N used at s_1 … s_N.
    ``variance_map`` is a CKM ``(positions (n, 2), k (n,)) -> (n, 2)`` or an object with such a
    ``variances`` method (e.g. the analytic sensor); the map shows ½(σ_x² + σ_y²) on a log
    colour scale. ``scene`` supplies the buildings, drawn grey, and the BS (a triangle); by
    default the ``model`` of ``variance_map`` if it has one, else the analytic street canyon.

    ``k_trace`` (the trajectory stage's: ``x``, ``k``, ``rmse``, ``error_k``, ``spearman``)
    adds a panel below: the chosen k along the street beside the locally measured error.
    """
    from fgraph_models.isac.sensors.analytic import AnalyticSensorModel

    if scene is None:
        scene = getattr(variance_map, "model", None) or AnalyticSensorModel()
    if hasattr(variance_map, "variances"):
        variance_map = variance_map.variances
    x0, x1, y0, y1 = extent
    xs = np.arange(x0, x1 + resolution / 2, resolution)
    ys = np.arange(y0, y1 + resolution / 2, resolution)
    ys = ys[np.abs(ys - scene.bs_position[1]) >= scene.min_array_offset]  # off the array line
    X, Y = np.meshgrid(xs, ys)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    var = np.asarray(variance_map(pts, np.full(len(pts), int(map_k))))
    var = var.mean(axis=1).reshape(X.shape)

    if k_trace is None:
        fig, ax = plt.subplots(figsize=(10.0, 3.8))
    else:
        fig, (ax, trace_ax) = plt.subplots(2, 1, figsize=(10.0, 7.0), gridspec_kw={
            "height_ratios": [3.8, 2.0], "hspace": 0.55})
    mesh = ax.pcolormesh(X, Y, var, shading="auto", cmap="viridis",
                         norm=LogNorm(vmin=var.min(), vmax=var.max()), rasterized=True)
    fig.colorbar(mesh, ax=ax, pad=0.01, fraction=0.03).set_label(
        f"½(σx² + σy²) at k = {map_k} [m²]", fontsize=8)
    for bx0, by0, bx1, by1, _h in scene.buildings:
        ax.add_patch(Rectangle((bx0, by0), bx1 - bx0, by1 - by0, color="0.75", zorder=2))
    ax.plot(*scene.bs_position[:2], "w^", ms=9, mec="k", zorder=4, label="BS")
    support = np.asarray(config.subcarriers)
    bounds = np.concatenate([[support[0] - 25], (support[:-1] + support[1:]) / 2,
                             [support[-1] + 25]])
    norm = BoundaryNorm(bounds, plt.get_cmap("plasma").N)
    sc = ax.scatter(states[1:, 0], states[1:, 1], c=k, cmap="plasma", norm=norm, s=4, zorder=3)
    fig.colorbar(sc, ax=ax, orientation="horizontal", pad=0.18, fraction=0.06, aspect=60,
                 ticks=support).set_label("selected k", fontsize=8)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper right", fontsize=7)
    if k_trace is not None:
        plot_k_trace(trace_ax, k_trace, support, (x0, x1))
    return save_figure(fig, stem)


def plot_k_trace(ax: Any, trace: Mapping[str, Any], support: np.ndarray,
                 xlim: tuple[float, float]) -> None:
    """The chosen k (steps, left axis) and the local error RMSE (right axis) along x."""
    x, k, err = (np.asarray(trace[key], dtype=float) for key in ("x", "k", "rmse"))
    ax.step(x, k, where="mid", color="tab:purple", lw=1.2, label="chosen k")
    ax.set_yticks(support)
    ax.set_ylim(support[0] - 25, support[-1] + 25)
    ax.set_ylabel("chosen k", fontsize=8)
    ax.set_xlabel("x [m] (reference line)")
    ax.set_xlim(*xlim)
    twin = ax.twinx()
    twin.plot(x, err, color="tab:orange", lw=1.0, label=f"F_loc RMSE at k = {trace['error_k']}")
    twin.set_ylabel("local RMSE [m]", fontsize=8)
    rho = trace.get("spearman")
    text = "undefined (one of them constant)" if rho is None else f"{rho:+.2f}"
    ax.text(0.01, 0.95, f"Spearman ρ(chosen k, local error) = {text}", transform=ax.transAxes,
            va="top", fontsize=8, bbox=dict(facecolor="white", alpha=0.8, lw=0))
    lines = ax.get_legend_handles_labels()
    other = twin.get_legend_handles_labels()
    ax.legend(lines[0] + other[0], lines[1] + other[1], loc="upper right", fontsize=7)
    ax.grid(True, ls=":", alpha=0.5)
