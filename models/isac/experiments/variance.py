"""``isac variance``: how far the closed loop's verdict moves with the trained model and the seed.

The study trains ``R`` F_loc / F_ckm pairs on one shared dataset, each with its own training
seed (network initialisation, batch order and training noise: ``training.seed``), and runs
Table I's closed loop for every pair over the same ``S`` closed-loop seeds at N steps. Its
spread is then reported by source, per method, from the ``R × S`` matrix of run costs
``J[r, s]``:

- **closed-loop seed** (within one model): ``sd_seed = sqrt(mean_r var_s J[r, s])``, the
  pooled sample standard deviation over seeds of the same model;
- **training seed** (between models): ``sd_models`` = the sample standard deviation over r of
  the per-model means ``mean_s J[r, s]``; that still holds ``sd_seed² / S`` of seed noise, so
  ``sd_training = sqrt(max(0, sd_models² − sd_seed² / S))`` estimates the part the trained
  model alone causes (the one-way random-effects estimate);
- the **verdict** per model: AIF's mean J against the best fixed allocation's (the fixed k with
  the lowest mean J for that model), as a relative gap, and the number of seeds on which AIF's J
  is lower than that fixed k's on the same seed.

Everything runs through the pipeline runner (:mod:`fgraph_models.isac.experiments.pipeline`)
into ``OUT/stages/`` with the stages of ``isac reproduce`` (dataset, training, evaluation,
table): content-keyed, atomic, skipped when current, resumed when interrupted (the dataset's
chunks, training checkpoints, closed-loop shards). The training seed equal to the preset's
master seed gives the very model ``isac reproduce`` trains, so a study run into a
``reproduce`` folder reuses it. A time budget (``--budget-min``) is checked before each stage
starts: past it the study stops cleanly, writes what it has (marked incomplete), and the same
command carries on later. Outputs: ``OUT/variance.json`` and ``OUT/variance.md`` (the run
folder's published ``table.json`` and ``pipeline.json`` are those of the last model run).
The command line is :mod:`fgraph_models.isac.cli.variance`.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fgraph_models.isac.experiments.executors import Executor
from fgraph_models.isac.store import write_json_atomic, write_text_atomic

__all__ = ["DEFAULT_METHODS", "VarianceStudy", "run_variance", "study_config",
           "summarize_variance", "variance_markdown"]

#: AIF, prior-k + AIF-u and every fixed allocation (the verdict is read against these).
DEFAULT_METHODS = ("aif", "prior_k_aif_u", *(f"fixed_k_{k}" for k in range(50, 401, 50)))
COSTS = ("J", "J_est", "J_ctrl", "J_sens")


class VarianceStudy:
    """The study's size: training seeds, closed-loop seeds, run length, methods, shard size."""

    def __init__(self, training_seeds: Sequence[int], seeds: int, n_steps: int,
                 methods: Sequence[str] = DEFAULT_METHODS, shard_runs: int = 25) -> None:
        self.training_seeds = [int(s) for s in training_seeds]
        self.seeds, self.n_steps, self.shard_runs = int(seeds), int(n_steps), int(shard_runs)
        self.methods = list(methods)
        if len(self.training_seeds) < 2 or len(set(self.training_seeds)) != len(
                self.training_seeds) or min(self.training_seeds) < 0:
            raise ValueError(f"training seeds must be at least 2 distinct non-negative integers "
                             f"(a spread needs two models), got {self.training_seeds}")
        if self.seeds < 2:
            raise ValueError(f"--seeds must be at least 2 (a spread needs two), got {seeds}")
        if self.n_steps < 1:
            raise ValueError(f"--n-steps must be at least 1, got {n_steps}")
        if self.shard_runs < 1:
            raise ValueError(f"--shard-runs must be at least 1, got {shard_runs}")
        if "aif" not in self.methods or not any(m.startswith("fixed_k_") for m in self.methods):
            raise ValueError(f"--methods {self.methods} must hold aif and at least one "
                             "fixed_k_<k> (the verdict compares them)")


def study_config(base: Mapping[str, Any], study: VarianceStudy,
                 training_seed: int) -> dict[str, Any]:
    """The pipeline configuration of one trained model of the study (validated)."""
    from fgraph_models.isac.experiments.pipeline import presets

    if base.get("sensor") != "raytraced":
        raise ValueError("the variance study needs sensor = 'raytraced' (trained models)")
    return presets.merge(base, {
        "training": {"seed": int(training_seed)},
        "isac": {"n_steps": study.n_steps},
        "table": {"seeds": study.seeds, "methods": study.methods,
                  "shard_runs": study.shard_runs},
    }, source="variance study")


def _stages() -> list[Any]:
    from fgraph_models.isac.experiments.pipeline.stages import (
        DATASET_STAGE,
        EVALUATION_STAGE,
        TABLE_STAGE,
        TRAINING_STAGE,
    )

    return [DATASET_STAGE, TRAINING_STAGE, EVALUATION_STAGE, TABLE_STAGE]


def run_variance(base: Mapping[str, Any], out: str | Path, study: VarianceStudy, *,
                 executor: Executor, budget_s: float | None = None,
                 progress: bool = True) -> dict[str, Any]:
    """Runs (or resumes) the study into ``out``; writes and returns its summary.

    Stops before a stage once ``budget_s`` seconds have passed; the summary then covers the
    models whose tables are complete and says ``"complete": false``.
    """
    from fgraph_models.isac.experiments.pipeline.runner import run_pipeline
    from fgraph_models.isac.experiments.report import read_json

    out = Path(out)
    configs = {r: study_config(base, study, r) for r in study.training_seeds}
    stages = _stages()
    started = time.perf_counter()
    done: dict[int, dict[str, Any]] = {}
    stopped = None
    units = [(r, i) for r in study.training_seeds for i in range(1, len(stages) + 1)]
    for n, (r, i) in enumerate(units):
        elapsed = time.perf_counter() - started
        if budget_s is not None and elapsed > budget_s:
            stopped = (f"time budget of {budget_s / 60:.0f} min reached after "
                       f"{elapsed / 60:.1f} min, before stage {stages[i - 1].name!r} of "
                       f"training seed {r}; run the same command again to carry on")
            break
        if progress:
            print(f"variance [{n + 1}/{len(units)}]: training seed {r}, stage "
                  f"{stages[i - 1].name} ({elapsed / 60:.1f} min so far)", file=sys.stderr,
                  flush=True)
        result = run_pipeline(configs[r], out, stages[:i], executor=executor,
                              progress=progress)
        if i == len(stages):
            work = {name: Path(rec.work_dir) for name, rec in result.records.items()}
            done[r] = {
                "records": read_json(work["table"] / "records.json", "records")["records"],
                "evaluation": read_json(work["evaluation"] / "evaluation.json", "evaluation"),
                "keys": {name: rec.key for name, rec in result.records.items()},
            }
    summary = summarize_variance(done, study)
    summary["complete"] = stopped is None
    summary["stopped"] = stopped
    summary["wall_s_this_invocation"] = time.perf_counter() - started
    summary["preset"] = base.get("name")
    write_json_atomic(out / "variance.json", summary)
    write_text_atomic(out / "variance.md", variance_markdown(summary))
    return summary


def _sd(values: np.ndarray) -> float:
    return float(np.std(values, ddof=1)) if len(values) > 1 else float("nan")


def _none_if_nan(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def summarize_variance(models: Mapping[int, Mapping[str, Any]],
                       study: VarianceStudy) -> dict[str, Any]:
    """The study's summary from each model's per-run records (see the module docstring).

    Raises:
        ValueError: a model lacks the records of a (method, seed) the study asks for.
    """
    seeds = list(range(study.seeds))
    ids = sorted(models)
    matrices: dict[str, dict[str, np.ndarray]] = {}
    for m in study.methods:
        matrices[m] = {}
        for cost in COSTS:
            mat = np.full((len(ids), len(seeds)), np.nan)
            for a, r in enumerate(ids):
                by_seed = {rec["seed"]: rec for rec in models[r]["records"]
                           if rec["method"] == m}
                missing = [s for s in seeds if s not in by_seed]
                if missing:
                    raise ValueError(f"variance: training seed {r} has no {m!r} runs for "
                                     f"closed-loop seeds {missing}")
                mat[a] = [by_seed[s][cost] for s in seeds]
            matrices[m][cost] = mat
    methods_out: dict[str, Any] = {}
    for m, costs in matrices.items():
        entry = {}
        for cost, mat in costs.items():
            if not len(ids):
                continue
            means = mat.mean(axis=1)
            sd_seed = (math.sqrt(float(np.mean(mat.var(axis=1, ddof=1))))
                       if mat.shape[1] > 1 else float("nan"))
            sd_models = _sd(means)
            component = (math.sqrt(max(0.0, sd_models ** 2 - sd_seed ** 2 / mat.shape[1]))
                         if math.isfinite(sd_models) else float("nan"))
            entry[cost] = {
                "mean": float(mat.mean()), "sd_all_runs": _none_if_nan(_sd(mat.ravel())),
                "sd_closed_loop_seed": _none_if_nan(sd_seed),
                "sd_between_model_means": _none_if_nan(sd_models),
                "sd_training_seed": _none_if_nan(component),
                "per_model": {str(r): {"mean": float(mat[a].mean()),
                                       "sd_seed": _none_if_nan(_sd(mat[a])),
                                       "runs": [float(v) for v in mat[a]]}
                              for a, r in enumerate(ids)},
            }
        methods_out[m] = entry
    verdicts = {}
    fixed = [m for m in study.methods if m.startswith("fixed_k_")]
    for a, r in enumerate(ids):
        aif = matrices["aif"]["J"][a]
        best = min(fixed, key=lambda m: matrices[m]["J"][a].mean())
        ref = matrices[best]["J"][a]
        verdict = {"best_fixed": best, "aif_J": float(aif.mean()),
                   "best_fixed_J": float(ref.mean()),
                   "gap_rel": float((aif.mean() - ref.mean()) / ref.mean()),
                   "aif_lower_on_seeds": int((aif < ref).sum()), "seeds": len(seeds)}
        if "prior_k_aif_u" in matrices:
            prior = matrices["prior_k_aif_u"]["J_est"][a].mean()
            verdict["J_est_reduction_vs_prior_k"] = float(
                1 - matrices["aif"]["J_est"][a].mean() / prior)
        per_k = models[r]["evaluation"].get("per_k", {})
        verdict["floc_rmse_m"] = {k: float(v["rmse"]) for k, v in per_k.items()}
        verdict["stage_keys"] = dict(models[r].get("keys", {}))
        verdicts[str(r)] = verdict
    gaps = np.array([v["gap_rel"] for v in verdicts.values()])
    return {
        "training_seeds": ids, "requested_training_seeds": study.training_seeds,
        "closed_loop_seeds": seeds, "n_steps": study.n_steps, "methods": methods_out,
        "verdicts": verdicts,
        "gap_rel": {"mean": float(gaps.mean()) if len(gaps) else None,
                    "sd_between_models": _none_if_nan(_sd(gaps)) if len(gaps) else None,
                    "min": float(gaps.min()) if len(gaps) else None,
                    "max": float(gaps.max()) if len(gaps) else None},
    }


def _f(x: Any, digits: int = 2) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) \
        else f"{x:.{digits}f}"


def variance_markdown(summary: Mapping[str, Any]) -> str:
    """The study's summary as markdown (every number read from ``summary``)."""
    from fgraph_models.isac.experiments.report import METHOD_LABELS

    ids = summary["training_seeds"]
    lines = ["# Variance study: training seeds × closed-loop seeds", ""]
    if not summary.get("complete", True):
        lines += [f"**Incomplete**: {summary.get('stopped')}.", ""]
    lines += [f"{len(ids)} trained F_loc/CKM pairs (training seeds {ids}), "
              f"{len(summary['closed_loop_seeds'])} closed-loop seeds each "
              f"({summary['closed_loop_seeds']}), N = {summary['n_steps']} steps. "
              "Standard deviations are sample ones (ddof = 1).", ""]
    if not ids:
        return "\n".join(lines) + "\n"
    lines += ["## Spread by source (J)", "",
              "| Method | mean J | sd over all runs | sd closed-loop seed (within a model) | "
              "sd of model means | sd training seed (estimated) |",
              "|---|---|---|---|---|---|"]
    for m, entry in summary["methods"].items():
        j = entry["J"]
        lines.append(f"| {METHOD_LABELS.get(m, m)} | {_f(j['mean'])} | {_f(j['sd_all_runs'])} | "
                     f"{_f(j['sd_closed_loop_seed'])} | {_f(j['sd_between_model_means'])} | "
                     f"{_f(j['sd_training_seed'])} |")
    lines += ["", "## J per trained model (mean ± sd over closed-loop seeds)", "",
              "| Method | " + " | ".join(f"training seed {r}" for r in ids) + " |",
              "|---|" + "---|" * len(ids)]
    for m, entry in summary["methods"].items():
        cells = [f"{_f(entry['J']['per_model'][str(r)]['mean'])} ± "
                 f"{_f(entry['J']['per_model'][str(r)]['sd_seed'])}" for r in ids]
        lines.append(f"| {METHOD_LABELS.get(m, m)} | " + " | ".join(cells) + " |")
    lines += ["", "## Verdict per trained model", "",
              "| Training seed | best fixed k | its J | AIF's J | AIF − best fixed (rel.) | "
              "AIF lower on seeds | J_est reduction vs prior-k | F_loc RMSE k=200 / 400 (m) |",
              "|---|---|---|---|---|---|---|---|"]
    for r in ids:
        v = summary["verdicts"][str(r)]
        rmse = v.get("floc_rmse_m", {})
        lines.append(
            f"| {r} | {v['best_fixed'].removeprefix('fixed_k_')} | {_f(v['best_fixed_J'])} | "
            f"{_f(v['aif_J'])} | {100 * v['gap_rel']:+.1f} % | "
            f"{v['aif_lower_on_seeds']} of {v['seeds']} | "
            f"{_f(100 * v['J_est_reduction_vs_prior_k'], 1) + ' %' if 'J_est_reduction_vs_prior_k' in v else '—'} | "  # noqa: E501
            f"{_f(rmse.get('200'), 3)} / {_f(rmse.get('400'), 3)} |")
    g = summary["gap_rel"]
    lines += ["", f"AIF's relative gap to the best fixed allocation over the models: mean "
              f"{_f(100 * g['mean'], 1)} %, sd {_f(None if g['sd_between_models'] is None else 100 * g['sd_between_models'], 1)} %, "  # noqa: E501
              f"from {_f(100 * g['min'], 1)} % to {_f(100 * g['max'], 1)} %.", ""]
    return "\n".join(lines) + "\n"
