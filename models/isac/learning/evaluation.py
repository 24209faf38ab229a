"""Held-out evaluation of ``F_loc`` and ``F_ckm`` on the ``test`` split (``isac evaluate``).

For every k in K, on the test split with one fresh noise draw (seeded):

* ``rmse``: the 2-D position RMSE, ``sqrt(mean ||l − l̂||²)`` in m;
* ``nll``: the mean Gaussian negative log-likelihood per sample of the error under
  ``N(0, diag(σ_x², σ_y²))``, in nats, including the ``log 2π`` terms
  (``½ Σ_d (log 2π σ_d² + e_d² / σ_d²)``; the training loss ``L_var`` of Sec. IV-C drops them);
* ``z2_x``, ``z2_y``: the mean of ``e_d² / σ_d²`` per axis (1 when calibrated);
* ``coverage_1sigma``, ``coverage_2sigma``: the fraction of per-axis errors with
  ``|e_d| ≤ σ_d`` (``2σ_d``), both axes pooled (0.683 and 0.954 for a calibrated Gaussian).

The CKM is scored against F_loc's own log-variances at the test positions (eq. ``loss_ckm``'s
target), pooled over k and both axes: ``log_var_rmse`` and ``r2 = 1 − SS_res / SS_tot``.
Outputs: ``evaluation.json`` (exactly the shape of :func:`evaluate`'s result), ``evaluation.md``
(a markdown table) and ``variance_map_k{k}.png`` (the CKM's predicted position variance
``σ_x² + σ_y²`` over the street, with the test positions coloured by F_loc's).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fgraph_models.isac.learning.callbacks import load_ckm, load_localizer
from fgraph_models.isac.learning.checkpoints import save_json
from fgraph_models.isac.learning.noise import add_noise
from fgraph_models.isac.radio.dataset import load_split, noise_variance
from fgraph_models.isac.store import write_bytes_atomic

METRICS = ("rmse", "nll", "z2_x", "z2_y", "coverage_1sigma", "coverage_2sigma")


def localization_metrics(err: np.ndarray, var: np.ndarray) -> dict[str, float]:
    """The per-k metrics of the module docstring from errors and variances ``(n, 2)``."""
    err, var = np.asarray(err, dtype=np.float64), np.asarray(var, dtype=np.float64)
    if err.shape != var.shape or err.ndim != 2 or err.shape[1] != 2:
        raise ValueError(f"err and var must both have shape (n, 2), got {err.shape}, {var.shape}")
    if np.any(~(var > 0)):
        raise ValueError("var must be positive everywhere")
    z2 = err**2 / var
    return {
        "rmse": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
        "nll": float(np.mean(0.5 * np.sum(np.log(2 * np.pi * var) + z2, axis=1))),
        "z2_x": float(np.mean(z2[:, 0])),
        "z2_y": float(np.mean(z2[:, 1])),
        "coverage_1sigma": float(np.mean(z2 <= 1.0)),
        "coverage_2sigma": float(np.mean(z2 <= 4.0)),
    }


def regression_scores(pred: np.ndarray, target: np.ndarray) -> dict[str, float]:
    """``r2`` and ``log_var_rmse`` of predicted against target log-variances (pooled)."""
    pred, target = np.ravel(pred), np.ravel(target)
    ss_res = float(np.sum((pred - target) ** 2))
    ss_tot = float(np.sum((target - target.mean()) ** 2))
    return {"r2": 1.0 - ss_res / ss_tot if ss_tot > 0 else float("nan"),
            "log_var_rmse": float(np.sqrt(ss_res / pred.size))}


def evaluate(data_dir: Path | str, models_dir: Path | str, out_dir: Path | str,
             seed: int = 1234, map_ks: Sequence[int] = (50, 200, 400),
             k_values: Sequence[int] | None = None) -> dict[str, Any]:
    """Evaluate on ``data_dir``'s test split; write JSON, markdown and maps to ``out_dir``."""
    out = Path(out_dir)
    loc = load_localizer(models_dir, k_values)
    ckm = load_ckm(models_dir, k_values)
    test = load_split(data_dir, "test")
    noise_var = noise_variance(data_dir)
    rng = np.random.default_rng(seed)
    per_k: dict[str, dict[str, float]] = {}
    lv_loc, lv_ckm, var_by_k = [], [], {}
    for k in loc.k_values.tolist():
        ks = np.full(len(test), k)
        pos, var = loc.predict(add_noise(test.cfr, noise_var, rng), ks)
        per_k[str(k)] = localization_metrics(pos - test.positions, var)
        lv_loc.append(np.log(var))
        lv_ckm.append(ckm.log_variances(test.positions, ks))
        var_by_k[k] = var
    result = {"per_k": per_k, "ckm": regression_scores(np.stack(lv_ckm), np.stack(lv_loc))}
    out.mkdir(parents=True, exist_ok=True)
    save_json(out / "evaluation.json", result, sort_keys=False)  # k in increasing order
    write_bytes_atomic(out / "evaluation.md", summary_markdown(result, len(test)).encode())
    for k in map_ks:
        if int(k) not in var_by_k:
            raise ValueError(f"map_ks: k={k} is not in the trained K = {loc.k_values.tolist()}")
        variance_map(ckm, test.positions, var_by_k[int(k)], int(k), out / f"variance_map_k{k}.png")
    return result


def summary_markdown(result: dict[str, Any], n_test: int) -> str:
    """The markdown table of ``evaluation.md``."""
    lines = [f"# Held-out evaluation ({n_test} test positions)", "",
             "| k | RMSE (m) | NLL (nats) | z²_x | z²_y | 1σ cov. | 2σ cov. |",
             "|---|---|---|---|---|---|---|"]
    for k, m in result["per_k"].items():
        lines.append(f"| {k} | {m['rmse']:.3f} | {m['nll']:.3f} | {m['z2_x']:.2f} | "
                     f"{m['z2_y']:.2f} | {m['coverage_1sigma']:.3f} | "
                     f"{m['coverage_2sigma']:.3f} |")
    c = result["ckm"]
    lines += ["", f"CKM vs F_loc log-variance: R² = {c['r2']:.3f}, "
              f"RMSE = {c['log_var_rmse']:.3f} (natural log)", ""]
    return "\n".join(lines)


def variance_map(ckm, positions: np.ndarray, loc_var: np.ndarray, k: int, path: Path,
                 resolution: float = 0.5) -> None:
    """PNG: the CKM's ``σ_x² + σ_y²`` (log colour scale) over the street for one k."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    lo, hi = positions.min(axis=0), positions.max(axis=0)
    gx = np.arange(lo[0], hi[0] + resolution, resolution)
    gy = np.arange(lo[1], hi[1] + resolution, resolution)
    xx, yy = np.meshgrid(gx, gy)
    grid = np.column_stack([xx.ravel(), yy.ravel()])
    total = ckm(grid, np.full(len(grid), k)).sum(axis=1).reshape(xx.shape)
    loc_total = loc_var.sum(axis=1)
    norm = LogNorm(vmin=min(total.min(), loc_total.min()), vmax=max(total.max(), loc_total.max()))
    fig, ax = plt.subplots(figsize=(10, 3.6), constrained_layout=True)
    mesh = ax.pcolormesh(gx, gy, total, norm=norm, cmap="viridis", shading="auto")
    ax.scatter(positions[:, 0], positions[:, 1], c=loc_total, norm=norm, cmap="viridis", s=9,
               edgecolors="white", linewidths=0.3)
    ax.set(xlabel="x (m)", ylabel="y (m)", aspect="equal",
           title=f"CKM position variance σ_x²+σ_y² (m²), k = {k}; dots: F_loc on test channels")
    fig.colorbar(mesh, ax=ax, label="m²")
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    write_bytes_atomic(path, buffer.getvalue())
