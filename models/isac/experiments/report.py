"""The run report: ``report.md`` and a self-contained ``report.html`` built from a run's JSON.

Every number in the report is read from the run's own files (``table.json``, ``horizon.json``,
``evaluation.json``, the stage manifests); the only constants are the paper's published values
(Table I and Fig. 4 of ``aif_closed_loop_isac.tex``), shown beside ours. Figures are PNG files
next to ``report.md`` and base64 data URIs inside ``report.html``, so the HTML file can be mailed
or opened from anywhere on its own.
"""

from __future__ import annotations

import base64
import html
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fgraph_models.isac.store import write_bytes_atomic, write_text_atomic

METHOD_LABELS = {
    "aif": "AIF (proposed)",
    "prior_k_aif_u": "Prior-k + AIF-u",
    "aif_k_greedy_u": "AIF-k + Greedy-u (dead-beat)",
    "aif_k_greedy_u_h1": "AIF-k + Greedy-u (one-step, control prior)",
    **{f"fixed_k_{k}": f"Fixed k = {k}" for k in range(50, 401, 50)},
}
COST_KEYS = ("J_est", "J_ctrl", "J_sens", "J", "efe")
COST_LABELS = {"J_est": "J_est", "J_ctrl": "J_ctrl", "J_sens": "J_sens", "J": "J",
               "efe": "Ave. EFE"}
#: Table I of the paper (tab:comparison): N = 1000 steps, T = 10, mean of 10 seeds.
PAPER_TABLE = {
    "aif": {"J_est": 110.01, "J_ctrl": 1.61, "J_sens": 39.05, "J": 150.67, "efe": -1.453},
    "prior_k_aif_u": {"J_est": 206.55, "J_ctrl": 3.70, "J_sens": 32.77, "J": 243.02,
                      "efe": -0.695},
    "aif_k_greedy_u": {"J_est": 82.12, "J_ctrl": 1357.73, "J_sens": 37.97, "J": 1477.82,
                       "efe": -0.079},
}
PAPER_N_STEPS = 1000
#: Methods shown beside another method's paper row: the paper's "greedy-u" is read two ways.
PAPER_ROW_OF = {"aif_k_greedy_u_h1": "aif_k_greedy_u"}
#: Fig. 4 of the paper (fig:horizon): average AIF cost J/N versus planning horizon.
PAPER_HORIZONS = (1, 5, 10, 15, 20)
PAPER_HORIZON = {
    "aif": (1.029, 0.188, 0.151, 0.149, 0.149),
    "prior_k_aif_u": (1.288, 0.315, 0.243, 0.248, 0.236),
    "aif_k_greedy_u": (1.598, 1.554, 1.478, 1.459, 1.463),
}
METHOD_COLORS = {"aif": "#d62728", "prior_k_aif_u": "#1f5fd6", "aif_k_greedy_u": "#222222",
                 "aif_k_greedy_u_h1": "#8c564b", "fixed_k_50": "#2ca02c",
                 "fixed_k_400": "#9467bd"}
#: Report sections, in order (tests check each is present).
SECTIONS = ("Table I", "Planning horizon", "Trajectory", "Localization calibration",
            "Configuration", "Seeds", "Package versions", "Wall time")


# --------------------------------------------------------------------------- document model


@dataclass
class Document:
    """A small document (headings, paragraphs, tables, figures, code) rendered to md and html."""

    title: str
    blocks: list[tuple[str, Any]] = field(default_factory=list)

    def heading(self, text: str) -> None:
        self.blocks.append(("h2", text))

    def para(self, text: str) -> None:
        self.blocks.append(("p", text))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
        self.blocks.append(("table", (list(header), [list(r) for r in rows])))

    def figure(self, path: Path, caption: str) -> None:
        self.blocks.append(("figure", (path, caption)))

    def code(self, text: str) -> None:
        self.blocks.append(("pre", text))

    def markdown(self, base: Path) -> str:
        out = [f"# {self.title}", ""]
        for kind, value in self.blocks:
            if kind == "h2":
                out += [f"## {value}", ""]
            elif kind == "p":
                out += [value, ""]
            elif kind == "table":
                header, rows = value
                out.append("| " + " | ".join(header) + " |")
                out.append("|" + "|".join("---" for _ in header) + "|")
                out += ["| " + " | ".join(r) + " |" for r in rows]
                out.append("")
            elif kind == "figure":
                path, caption = value
                out += [f"![{caption}]({os.path.relpath(path, base)})", "", f"*{caption}*", ""]
            elif kind == "pre":
                out += ["```", value.rstrip(), "```", ""]
        return "\n".join(out)

    def html(self) -> str:
        esc = html.escape
        body = [f"<h1>{esc(self.title)}</h1>"]
        for kind, value in self.blocks:
            if kind == "h2":
                body.append(f"<h2>{esc(value)}</h2>")
            elif kind == "p":
                body.append(f"<p>{esc(value)}</p>")
            elif kind == "table":
                header, rows = value
                head = "".join(f"<th>{esc(h)}</th>" for h in header)
                cells = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>"
                                for r in rows)
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{cells}</tbody></table>")
            elif kind == "figure":
                path, caption = value
                data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
                body.append(f'<figure><img src="data:image/png;base64,{data}" alt="{esc(caption)}">'
                            f"<figcaption>{esc(caption)}</figcaption></figure>")
            elif kind == "pre":
                body.append(f"<pre>{esc(value)}</pre>")
        return _HTML_TEMPLATE.format(title=esc(self.title), body="\n".join(body))


_HTML_TEMPLATE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>{title}</title>
<style>
body {{ font-family: system-ui, sans-serif; max-width: 60rem; margin: 2rem auto; padding: 0 1rem;
       color: #222; line-height: 1.45; }}
table {{ border-collapse: collapse; margin: 0.5rem 0 1.2rem; font-size: 0.92rem; }}
th, td {{ border: 1px solid #ccc; padding: 0.25rem 0.55rem; text-align: right; }}
th:first-child, td:first-child {{ text-align: left; }}
thead {{ background: #f3f3f3; }}
figure {{ margin: 1rem 0; }} img {{ max-width: 100%; }}
figcaption {{ font-size: 0.9rem; color: #555; }}
pre {{ background: #f6f6f6; padding: 0.7rem; overflow-x: auto; font-size: 0.85rem; }}
</style></head>
<body>
{body}
</body></html>
"""


# --------------------------------------------------------------------------- inputs


def read_json(path: str | os.PathLike[str], what: str) -> dict[str, Any]:
    """A JSON file of the run.

    Raises:
        ValueError: the file is missing or not valid JSON, naming it.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{what} file {path} does not exist")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{what} file {path} is not valid JSON: {err}") from err


def _stat(entry: Any, where: str) -> tuple[float, float]:
    if isinstance(entry, Mapping) and "mean" in entry:
        return float(entry["mean"]), float(entry.get("std", float("nan")))
    if isinstance(entry, (int, float)):
        return float(entry), float("nan")
    raise ValueError(f"{where} must be {{'mean', 'std'}} or a number, got {entry!r}")


def _fmt(x: float, digits: int = 2) -> str:
    return "n/a" if x != x else f"{x:.{digits}f}"


def _pm(mean: float, std: float, digits: int = 2) -> str:
    return _fmt(mean, digits) if std != std else f"{_fmt(mean, digits)} ± {_fmt(std, digits)}"


def _label(method: str) -> str:
    return METHOD_LABELS.get(method, method)


# --------------------------------------------------------------------------- sections


def table_section(doc: Document, table: Mapping[str, Any], source: str) -> None:
    """Table I: our costs (mean ± std over seeds) beside the paper's."""
    methods = table.get("methods")
    if not isinstance(methods, Mapping) or not methods:
        raise ValueError(f"{source}: 'methods' must be a non-empty mapping")
    n_steps = table.get("config", {}).get("n_steps")
    doc.heading("Table I")
    doc.para(f"Costs summed over the run's {n_steps if n_steps else '?'} closed-loop steps, mean ± "
             f"std over seeds (from {source}); the paper's Table I (N = {PAPER_N_STEPS}) beside "
             "them. J/N, the per-step cost, is comparable across run lengths.")
    header = ["Method"]
    for key in COST_KEYS:
        header += [f"{COST_LABELS[key]} (ours)", f"{COST_LABELS[key]} (paper)"]
    header += ["J/N (ours)", "J/N (paper)"]
    rows = []
    for method in [*methods, *(m for m in PAPER_TABLE if m not in methods)]:
        entry = methods.get(method)
        paper = PAPER_TABLE.get(PAPER_ROW_OF.get(method, method), {})
        row = [_label(method) + ("" if entry is not None else " (not run)")]
        for key in COST_KEYS:
            digits = 3 if key == "efe" else 2
            row.append(_pm(*_stat(entry.get(key), f"{source}: {method}.{key}"), digits)
                       if entry is not None else "—")
            row.append(_fmt(paper[key], digits) if key in paper else "—")
        if entry is not None and n_steps:
            row.append(_fmt(_stat(entry.get("J"), f"{source}: {method}.J")[0] / n_steps, 4))
        else:
            row.append("—")
        row.append(_fmt(paper["J"] / PAPER_N_STEPS, 4) if paper else "—")
        rows.append(row)
    doc.table(header, rows)


def horizon_figure(horizon: Mapping[str, Any], path: Path, source: str) -> list[list[str]]:
    """Fig. 4: our average cost J/N versus T with the paper's curves (dashed) overlaid.

    Returns the table rows (method, T, ours, paper) the figure shows.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    horizons = [int(h) for h in horizon.get("horizons", [])]
    methods = horizon.get("methods", {})
    if not horizons or not methods:
        raise ValueError(f"{source}: needs non-empty 'horizons' and 'methods'")
    fig, ax = plt.subplots(figsize=(6.4, 3.4), dpi=110)
    rows = []
    for method, entry in methods.items():
        stats = [_stat(e, f"{source}: {method}.avg_cost[{i}]")
                 for i, e in enumerate(entry.get("avg_cost", []))]
        if len(stats) != len(horizons):
            raise ValueError(f"{source}: {method}.avg_cost has {len(stats)} entries for "
                             f"{len(horizons)} horizons")
        color = METHOD_COLORS.get(method, None)
        means = [m for m, _ in stats]
        stds = [0.0 if s != s else s for _, s in stats]
        ax.errorbar(horizons, means, yerr=stds, marker="o", color=color, capsize=3,
                    label=f"{_label(method)} (ours)")
        paper = PAPER_HORIZON.get(method)
        if paper:
            ax.plot(PAPER_HORIZONS, paper, linestyle="--", marker="^", color=color, alpha=0.55,
                    label=f"{_label(method)} (paper)")
        ours = dict(zip(horizons, stats))
        refs = dict(zip(PAPER_HORIZONS, paper)) if paper else {}
        for h in sorted(set(ours) | set(refs)):
            rows.append([_label(method), str(h), _pm(*ours[h], 3) if h in ours else "—",
                         _fmt(refs[h], 3) if h in refs else "—"])
    values = [m for row in rows for m in (_number(row[2]), _number(row[3])) if m and m > 0]
    if values and max(values) / min(values) > 30:
        ax.set_yscale("log")  # methods an order of magnitude apart stay readable
    ax.set_xlabel("Planning horizon length T")
    ax.set_ylabel("Average AIF cost J/N")
    ax.grid(True, linestyle=":", alpha=0.6)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    _save_png(fig, path)
    plt.close(fig)
    return rows


def _number(cell: str) -> float | None:
    try:
        return float(cell.split(" ± ")[0])
    except ValueError:
        return None


def _save_png(fig: Any, path: Path) -> None:
    import io

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    write_bytes_atomic(path, buffer.getvalue())


def calibration_section(doc: Document, evaluation: Mapping[str, Any] | None, source: str) -> None:
    """Per-k localization accuracy and calibration of F_loc, and the CKM's fit."""
    doc.heading("Localization calibration")
    if evaluation is None:
        doc.para("Not run: this configuration uses the analytic sensor and CKM "
                 "(no learned localization model).")
        return
    per_k = evaluation.get("per_k")
    if not isinstance(per_k, Mapping) or not per_k:
        raise ValueError(f"{source}: 'per_k' must be a non-empty mapping")
    doc.para(f"F_loc on the held-out test split (from {source}). A calibrated model has "
             "z² = E[err²/σ²] = 1 per axis, 1σ coverage 0.683 and 2σ coverage 0.954.")
    keys = ("rmse", "nll", "z2_x", "z2_y", "coverage_1sigma", "coverage_2sigma")
    rows = []
    for k in sorted(per_k, key=lambda s: int(s)):
        entry = per_k[k]
        missing = [key for key in keys if key not in entry]
        if missing:
            raise ValueError(f"{source}: per_k[{k}] lacks {missing}")
        rows.append([k] + [_fmt(float(entry[key]), 3) for key in keys])
    doc.table(["k", "RMSE (m)", "NLL", "z²_x", "z²_y", "1σ coverage", "2σ coverage"], rows)
    ckm = evaluation.get("ckm", {})
    if ckm:
        doc.para(f"CKM (F_ckm against F_loc's log-variances): R² = {_fmt(float(ckm['r2']), 3)}, "
                 f"log-variance RMSE = {_fmt(float(ckm['log_var_rmse']), 3)}.")


def k_trace_section(doc: Document, trajectory: Mapping[str, Any], source: str,
                    bins: int = 10) -> None:
    """The recorded run's k counts and its k trace: the chosen k beside F_loc's locally
    measured error along the street, their Spearman correlation, and a table by stretch."""
    counts = trajectory.get("k_counts", {})
    used = ", ".join(f"k = {k}: {n}" for k, n in counts.items() if n)
    doc.para(f"The recorded {trajectory.get('method', '?')} run (seed "
             f"{trajectory.get('seed', '?')}, {trajectory.get('n_steps', '?')} steps, from "
             f"{source}) costs J = {_fmt(float(trajectory.get('J', float('nan'))))} and uses "
             f"{used or 'no k'} (steps per k).")
    trace = trajectory.get("k_trace")
    if not trace:
        doc.para("k trace: not measured (trajectory.error_points = 0).")
        return
    x, k, err = (np.asarray(trace[key], dtype=float) for key in ("x", "k", "rmse"))
    rho = trace.get("spearman")
    doc.para(f"k trace: F_loc's error measured at {len(x)} points of the reference line "
             f"({trace['draws']} noise draws each, k = {trace['error_k']}), beside the k the run "
             f"chose at those steps. Spearman correlation of k with the local error: "
             f"{'undefined (one of them is constant)' if rho is None else f'{rho:+.3f}'}.")
    edges = np.linspace(x.min(), x.max(), min(bins, len(x)) + 1)
    which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    rows = []
    for b in range(len(edges) - 1):
        sel = which == b
        if sel.any():
            rows.append([f"{edges[b]:.1f} … {edges[b + 1]:.1f}", str(int(sel.sum())),
                         _fmt(float(k[sel].mean()), 1), _fmt(float(err[sel].mean()), 3),
                         _fmt(float(err[sel].max()), 3)])
    doc.table(["x (m)", "points", "mean chosen k", "mean local RMSE (m)", "max local RMSE (m)"],
              rows)


def provenance_sections(doc: Document, config: Mapping[str, Any],
                        stages: Mapping[str, Mapping[str, Any]]) -> None:
    """Configuration, seeds, package versions and wall times, from the stage manifests."""
    doc.heading("Configuration")
    doc.para(f"Preset / configuration name: {config.get('name', '?')}; sensor: "
             f"{config.get('sensor', '?')}.")
    doc.code(json.dumps(config, indent=2, sort_keys=True))
    doc.heading("Seeds")
    rows = [["master seed", "pipeline", str(config.get("seed"))]]
    for name, manifest in stages.items():
        for what, value in manifest.get("summary", {}).get("seeds", {}).items():
            rows.append([what, name, json.dumps(value)])
    doc.table(["What", "Stage", "Seed(s)"], rows)
    doc.heading("Package versions")
    versions: dict[str, str] = {}
    for manifest in stages.values():
        versions.update(manifest.get("versions", {}))
    doc.table(["Package", "Version"], [[k, str(v)] for k, v in sorted(versions.items())])
    doc.heading("Wall time")
    rows = []
    total = 0.0
    for name, manifest in stages.items():
        wall = float(manifest.get("wall_s", float("nan")))
        total += wall
        rows.append([name, f"{wall:.1f}", manifest.get("finished_utc", "?"),
                     manifest.get("executor", "?"), manifest.get("key", "?")])
    doc.table(["Stage", "Wall time (s)", "Finished (UTC)", "Executor", "Key"], rows)
    machine = versions.get("machine", "?")
    doc.para(f"End-to-end wall time of the stages above: {total:.1f} s ({total / 60:.1f} min) "
             f"on {machine} ({versions.get('cpu_count', '?')} cores). The report stage itself "
             "takes a few seconds more.")


# --------------------------------------------------------------------------- entry point


def build_report(out_dir: str | os.PathLike[str], *, table_path: Path, horizon_path: Path,
                 trajectory_png: Path | None, evaluation_path: Path | None,
                 config: Mapping[str, Any], stages: Mapping[str, Mapping[str, Any]],
                 trajectory_path: Path | None = None) -> tuple[Path, Path]:
    """Writes ``report.md``, ``report.html`` and the figure PNGs into ``out_dir``.

    Args:
        table_path, horizon_path, evaluation_path: the run's JSON files (``evaluation_path``
            ``None`` with the analytic sensor).
        trajectory_png: the trajectory figure of the trajectory stage (Fig. 2).
        trajectory_path: its ``trajectory.json`` (k counts, the k trace), when present.
        config: the pipeline configuration.
        stages: stage name → its manifest (wall time, versions, key), in pipeline order.

    Returns:
        The paths of ``report.md`` and ``report.html``.

    Raises:
        ValueError: a missing or malformed input file, naming it.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = read_json(table_path, "table")
    horizon = read_json(horizon_path, "horizon")
    evaluation = read_json(evaluation_path, "evaluation") if evaluation_path else None
    doc = Document(f"fgraph run report: {config.get('name', 'run')}")
    doc.para("Active-inference closed-loop ISAC (Pan, Tian, Bennis, Wymeersch). Every number "
             "below is read from this run's JSON files; paper values are the published ones.")
    table_section(doc, table, table_path.name)
    doc.heading("Planning horizon")
    horizon_png = out / "report_horizon.png"
    rows = horizon_figure(horizon, horizon_png, horizon_path.name)
    doc.figure(horizon_png, "Average cost J/N versus planning horizon T (ours: solid with "
                            "±1 std over seeds; paper's Fig. 4: dashed)")
    doc.table(["Method", "T", "J/N (ours)", "J/N (paper)"], rows)
    doc.heading("Trajectory")
    if trajectory_png is None or not Path(trajectory_png).is_file():
        raise ValueError(f"trajectory figure {trajectory_png} does not exist")
    traj_copy = out / "report_trajectory.png"
    write_bytes_atomic(traj_copy, Path(trajectory_png).read_bytes())
    doc.figure(traj_copy, "AIF trajectory coloured by the selected k over the localization "
                          "variance map (paper's Fig. 2); below, where measured, the chosen k "
                          "along the street beside F_loc's local error")
    if trajectory_path is not None:
        k_trace_section(doc, read_json(trajectory_path, "trajectory"), Path(trajectory_path).name)
    calibration_section(doc, evaluation, evaluation_path.name if evaluation_path else "")
    provenance_sections(doc, config, stages)
    md_path, html_path = out / "report.md", out / "report.html"
    write_text_atomic(md_path, doc.markdown(out))
    write_text_atomic(html_path, doc.html())
    return md_path, html_path
