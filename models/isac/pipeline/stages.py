"""The stages of ``isac reproduce``: dataset → training → evaluation → table → horizon →
trajectory → report.

Each stage wraps the code of its own module (``models.isac.dataset``, ``training``,
``evaluation``, ``experiments``) and writes fixed file names into its work folder; the runner
(:mod:`models.isac.pipeline.runner`) keys, skips, resumes and publishes them. Resumption inside a
stage comes from the wrapped code (the dataset's committed chunks, the trainer's checkpoints)
or from the executor's shard store (closed-loop batches by seeds × methods × horizons).

With ``sensor = "analytic"`` the dataset, training and evaluation stages are disabled and the
closed loop uses the analytic CRLB sensor and CKM of issue 3.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from models.isac.executors import atomic_write_json
from models.isac.pipeline.runner import Stage, StageContext, read_manifest

#: Files the run folder holds under fixed names once the pipeline has finished.
PUBLISHED = ("table.json", "horizon.json", "evaluation.json", "trajectory.png", "report.md",
             "report.html", "report_horizon.png", "report_trajectory.png")


def raytraced(config: Mapping[str, Any]) -> bool:
    """Whether the configuration uses ray-traced sensing (enables dataset/training/evaluation)."""
    return config.get("sensor") == "raytraced"


def _require(module: str, what: str) -> Any:
    import importlib

    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as err:
        if err.name == module:
            raise ValueError(f"stage {what!r} needs {module}, which this installation lacks") \
                from err
        raise


# --------------------------------------------------------------------------- report


def run_report(ctx: StageContext) -> dict[str, Any]:
    """Builds ``report.md`` / ``report.html`` from the upstream stages' files and manifests."""
    from models.isac.report import build_report

    manifests = {name: read_manifest(path) for name, path in ctx.inputs.items()}
    evaluation = ctx.inputs.get("evaluation")
    md, html = build_report(
        ctx.work_dir,
        table_path=ctx.inputs["table"] / "table.json",
        horizon_path=ctx.inputs["horizon"] / "horizon.json",
        trajectory_png=ctx.inputs["trajectory"] / "trajectory.png",
        evaluation_path=evaluation / "evaluation.json" if evaluation else None,
        config=ctx.config, stages=manifests)
    ctx.progress(1, 1)
    return {"report_md": md.name, "report_html": html.name,
            "total_wall_s_upstream": sum(float(m["wall_s"]) for m in manifests.values())}


REPORT_STAGE = Stage(
    name="report", run=run_report,
    depends=("dataset", "training", "evaluation", "table", "horizon", "trajectory"),
    sections=("name",),
    outputs=("report.md", "report.html", "report_horizon.png", "report_trajectory.png"),
    publish=("report.md", "report.html", "report_horizon.png", "report_trajectory.png"),
    weight=0.2)


def write_summary(ctx: StageContext, name: str, obj: Mapping[str, Any]) -> None:
    """Writes a stage's JSON output atomically into its work folder."""
    atomic_write_json(ctx.work_dir / name, obj)


def load_json(path: Path) -> Any:
    return json.loads(Path(path).read_text())
