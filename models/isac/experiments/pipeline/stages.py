"""The stages of ``isac reproduce``, dataset to report, each wrapping the code of its own module.

The order is dataset → training → evaluation → table → horizon → trajectory → report.
Each stage wraps the code of its own module (``radio.dataset``, ``learning.training``,
``learning.evaluation``, ``experiments.paper``) and writes fixed file names into its work folder;
the runner (:mod:`fgraph_models.isac.experiments.pipeline.runner`) keys, skips, resumes and
publishes them. Resumption inside a stage comes from the wrapped code (the dataset's committed
chunks, the trainer's checkpoints) or from the executor's shard store (closed-loop batches by seeds
× methods × horizons).

With ``sensor = "analytic"`` the dataset, training and evaluation stages are disabled and the
closed loop uses the analytic CRLB sensor and CKM of issue 3.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fgraph_models.isac.experiments.pipeline.dataset_stage import DATASET_STAGE, dataset_settings
from fgraph_models.isac.experiments.pipeline.runner import Stage, StageContext, read_manifest
from fgraph_models.isac.store import atomic_path, write_json_atomic, write_text_atomic


def raytraced(config: Mapping[str, Any]) -> bool:
    """Whether the configuration uses ray-traced sensing (enables dataset/training/evaluation)."""
    return config.get("sensor") == "raytraced"


# --------------------------------------------------------------------------- settings


def isac_config(config: Mapping[str, Any], **changes: Any) -> Any:
    """The :class:`~fgraph_models.isac.IsacConfig` of the ``isac`` section (with ``changes``)."""
    from fgraph_models.isac.experiments.runs import as_tuples
    from fgraph_models.isac.model.config import IsacConfig

    fields = {k: as_tuples(v) for k, v in config["isac"].items()}
    return IsacConfig(**{**fields, **changes})


def train_config(config: Mapping[str, Any]) -> Any:
    """The :class:`~fgraph_models.isac.learning.training.TrainConfig` of the ``training`` section.

    Its ``seed`` is the pipeline's master seed unless the section sets one, and its K is the
    ``isac`` section's.
    """
    from fgraph_models.isac.learning.training import TrainConfig

    section = dict(config["training"])
    name = section.pop("preset")
    section.setdefault("seed", config["seed"])
    section.setdefault("k_values", tuple(isac_config(config).subcarriers))
    return TrainConfig.preset(name, **section)


def _training_settings(config: Mapping[str, Any]) -> dict[str, Any]:
    import dataclasses

    return dataclasses.asdict(train_config(config))


# --------------------------------------------------------------------------- training


def run_training(ctx: StageContext) -> dict[str, Any]:
    """Trains F_loc and F_ckm (``learning.training.train``), resuming from checkpoints."""
    from fgraph_models.isac.learning.training import train

    config = train_config(ctx.config)
    train(ctx.inputs["dataset"], ctx.work_dir / "models", config)
    ctx.progress(1, 1)
    return {"seeds": {"initialisation, batches and noise": config.seed}}


TRAINING_STAGE = Stage(
    name="training", run=run_training, depends=("dataset",), sections=("seed", "isac",
                                                                       "training"),
    resolve=_training_settings, code=("fgraph_models.isac.learning.training",),
    outputs=("models/config.json", "models/ckm.safetensors"), weight=4.0, enabled=raytraced)


# --------------------------------------------------------------------------- evaluation


def run_evaluation(ctx: StageContext) -> dict[str, Any]:
    """Held-out evaluation of F_loc and F_ckm (``learning.evaluation.evaluate``)."""
    from fgraph_models.isac.learning.evaluation import evaluate

    section = ctx.config["evaluation"]
    evaluate(ctx.inputs["dataset"], ctx.inputs["training"] / "models",
             ctx.work_dir, seed=int(section["seed"]), map_ks=section["map_ks"],
             k_values=isac_config(ctx.config).subcarriers)
    ctx.progress(1, 1)
    return {"seeds": {"test noise draw": int(section["seed"])}}


EVALUATION_STAGE = Stage(
    name="evaluation", run=run_evaluation, depends=("dataset", "training"),
    sections=("isac", "evaluation"), outputs=("evaluation.json", "evaluation.md"),
    code=("fgraph_models.isac.learning.evaluation",),
    publish=("evaluation.json",), weight=0.5, enabled=raytraced)


# --------------------------------------------------------------------------- closed loop


def observation_models(ctx: StageContext) -> tuple[dict[str, Any], dict[str, Any]]:
    """The (sensor, CKM) specs of :func:`~fgraph_models.isac.experiments.runs.closed_loop_shard`
    for this run."""
    subcarriers = list(isac_config(ctx.config).subcarriers)
    if not raytraced(ctx.config):
        return ({"name": "analytic", "kw": {"subcarriers": subcarriers}},
                {"name": "analytic", "kw": {"subcarriers": subcarriers}})
    models = str(ctx.inputs["training"] / "models")
    threads = dataset_settings(ctx.config)["threads"]
    # data_dir: trace with the scene and solver settings the training data was traced with
    return ({"name": "raytraced", "kw": {"models_dir": models, "k_values": subcarriers,
                                         "data_dir": str(ctx.inputs["dataset"]),
                                         "threads": threads}},
            {"factory": "fgraph_models.isac.learning.callbacks:load_ckm",
             "kw": {"models_dir": models, "k_values": subcarriers}})


def _closed_loop(ctx: StageContext, runs: list[list[Any]], n_steps: int,
                 shard_runs: int) -> list[dict[str, Any]]:
    from fgraph_models.isac.experiments.executors import Shard
    from fgraph_models.isac.experiments.pipeline.hashing import config_hash
    from fgraph_models.isac.experiments.runs import closed_loop_shard

    sensor, ckm = observation_models(ctx)
    shards = []
    for c in range(0, len(runs), shard_runs):
        kwargs = {"isac": ctx.config["isac"], "runs": runs[c:c + shard_runs],
                  "n_steps": n_steps, "sensor": sensor, "ckm": ckm}
        shards.append(Shard(f"runs{c:05d}-{config_hash(kwargs, 12)}", closed_loop_shard,
                            kwargs))
    results = ctx.run_shards(shards)
    return [record for shard in shards for record in results[shard.key]["records"]]


def run_table(ctx: StageContext) -> dict[str, Any]:
    """Table I: every method × seed at the configured horizon (``table.json``, ``table.md``)."""
    from fgraph_models.isac.experiments.paper import (
        config_dict,
        summarize_table,
        table_markdown,
    )

    section, config = ctx.config["table"], isac_config(ctx.config)
    seeds = list(range(section["seeds"]))
    runs = [[s, m, config.horizon] for s in seeds for m in section["methods"]]
    records = _closed_loop(ctx, runs, config.n_steps, section["shard_runs"])
    sensor, _ = observation_models(ctx)
    table = summarize_table(records, section["methods"],
                            config_dict(config, seeds=seeds, sensor=sensor["name"]))
    write_summary(ctx, "table.json", table)
    write_summary(ctx, "records.json", {"records": records})  # per run: the variance study's
    write_text_atomic(ctx.work_dir / "table.md", table_markdown(table))
    return {"seeds": {"closed-loop run seeds": seeds}}


def run_horizon(ctx: StageContext) -> dict[str, Any]:
    """Fig. 4: average cost J/N per method and horizon (``horizon.json``, ``horizon.png``)."""
    from fgraph_models.isac.experiments.figures import plot_horizon
    from fgraph_models.isac.experiments.paper import config_dict, summarize_horizon

    section = ctx.config["horizon"]
    config = isac_config(ctx.config, n_steps=section["n_steps"])
    seeds = list(range(section["seeds"]))
    runs = [[s, m, h] for h in section["horizons"] for s in seeds for m in section["methods"]]
    records = _closed_loop(ctx, runs, config.n_steps, section["shard_runs"])
    sensor, _ = observation_models(ctx)
    result = summarize_horizon(records, section["methods"], section["horizons"],
                               config_dict(config, seeds=seeds, sensor=sensor["name"]))
    write_summary(ctx, "horizon.json", result)
    plot_horizon(result, ctx.work_dir / "horizon")
    return {"seeds": {"closed-loop run seeds": seeds}}


def trajectory_shard(isac: Mapping[str, Any], seed: int, method: str,
                     sensor: Mapping[str, Any], ckm: Mapping[str, Any]) -> dict[str, Any]:
    """Shard function: one recorded closed-loop run (true states and selected k)."""
    from fgraph_models.isac.experiments.paper import run_trajectory as record_run
    from fgraph_models.isac.experiments.pipeline.hashing import canonical_json
    from fgraph_models.isac.experiments.runs import as_tuples, build_component
    from fgraph_models.isac.model.config import IsacConfig

    config = IsacConfig(**{k: as_tuples(v) for k, v in isac.items()})
    result = record_run(config, build_component("sensor", canonical_json(sensor)),
                        build_component("ckm", canonical_json(ckm)), seed=int(seed), method=method)
    return {"states": result.states[0], "k": result.k[0], "n_steps": result.n_steps,
            **{key: float(v[0]) for key, v in result.costs.items()}}


def local_error_shard(sensor: Mapping[str, Any], positions: list[list[float]], k: int,
                      draws: int, seed: int) -> dict[str, Any]:
    """Shard function: the sensor's local error at ``positions`` with ``k`` over ``draws``
    noise draws (:func:`fgraph_models.isac.sensors.local_error.local_errors`)."""
    import numpy as np

    from fgraph_models.isac.experiments.pipeline.hashing import canonical_json
    from fgraph_models.isac.experiments.runs import build_component
    from fgraph_models.isac.sensors.local_error import local_errors

    err = local_errors(build_component("sensor", canonical_json(sensor)), np.asarray(positions),
                       int(k), int(draws), np.random.default_rng(int(seed)))
    return {"rmse": err.rmse, "bias": err.bias, "spread": err.spread, "sigma": err.sigma}


def k_trace_points(n_steps: int, points: int) -> Any:
    """The step indices t (1 … N) of the reference line where the k trace measures F_loc:
    ``points`` evenly spaced ones (fewer when N is smaller)."""
    import numpy as np

    return np.unique(np.linspace(1, n_steps, min(int(points), n_steps)).round().astype(int))


def run_trajectory(ctx: StageContext) -> dict[str, Any]:
    """Fig. 2: one recorded AIF run over the variance map at ``map_k`` (``trajectory.png``),
    with the k trace: the chosen k along the street beside F_loc's locally measured error.

    The map is the sensor's own variance map where it has one (analytic), else the CKM's. The
    k trace measures the sensor's error at ``error_points`` points y^des_t of the reference
    line (the same sensor as the run: ray traced once per point, ``error_draws`` noise draws,
    at ``error_k``, default ``map_k``) and pairs it with the k_t the run used at step t; their
    Spearman correlation goes into ``trajectory.json`` and the figure.
    """
    import numpy as np

    from fgraph_models.isac.experiments.executors import Shard
    from fgraph_models.isac.experiments.figures import plot_trajectory
    from fgraph_models.isac.experiments.pipeline.hashing import canonical_json
    from fgraph_models.isac.experiments.runs import build_component

    section, config = ctx.config["trajectory"], isac_config(ctx.config)
    sensor_spec, ckm_spec = observation_models(ctx)
    isac = dict(ctx.config["isac"])
    if section.get("n_steps") is not None:  # Fig. 2 may cover a longer run than the table
        isac["n_steps"] = int(section["n_steps"])
        config = config.replace(n_steps=isac["n_steps"])
    shard = Shard("trajectory", trajectory_shard,
                  {"isac": isac, "seed": int(section["seed"]),
                   "method": section["method"], "sensor": sensor_spec, "ckm": ckm_spec})
    shards = [shard]
    n_points = int(section.get("error_points") or 0)
    error_k = int(section.get("error_k") or section["map_k"])
    steps = k_trace_points(config.n_steps, n_points) if n_points else None
    if steps is not None:  # measured beside the run, on the other worker
        desired = config.desired_positions(config.n_steps)[steps]
        shards.append(Shard("local_error", local_error_shard, {
            "sensor": sensor_spec, "positions": desired.tolist(), "k": error_k,
            "draws": int(section["error_draws"]), "seed": int(section["error_seed"])}))
    results = ctx.run_shards(shards)
    result = results["trajectory"]
    states, k = result["states"], result["k"]
    trace = None
    if steps is not None:
        from fgraph_models.isac.sensors.local_error import rank_correlation

        err = results["local_error"]
        k_at = np.asarray(k)[steps - 1]  # k_t is used at s_t, t = 1 … N
        rho = rank_correlation(k_at, err["rmse"]) if len(steps) >= 3 else None
        trace = {"steps": steps.tolist(), "x": desired[:, 0].tolist(), "k": k_at.tolist(),
                 "error_k": error_k, "draws": int(section["error_draws"]),
                 "rmse": np.asarray(err["rmse"]).tolist(),
                 "bias": np.asarray(err["bias"]).tolist(),
                 "spread": np.asarray(err["spread"]).tolist(),
                 "sigma": np.asarray(err["sigma"]).tolist(), "spearman": rho}
    if sensor_spec.get("name") == "analytic":
        the_map = build_component("sensor", canonical_json(sensor_spec)).variances
        what = "sensor variances"
    else:  # the learned CKM, a callable (positions, k) -> variances
        the_map, what = build_component("ckm", canonical_json(ckm_spec)), "CKM variances"
    plot_trajectory(states, k, the_map, config, ctx.work_dir / "trajectory",
                    map_k=int(section["map_k"]), k_trace=trace)
    counts = {int(v): int((k == v).sum()) for v in config.subcarriers}
    write_summary(ctx, "trajectory.json", {
        "seed": int(section["seed"]), "method": section["method"],
        "n_steps": int(result["n_steps"]), "k_counts": counts,
        **{key: result[key] for key in ("J_est", "J_ctrl", "J_sens", "J", "efe")}, "map": what,
        "k_trace": trace})
    with atomic_path(ctx.work_dir / "trajectory.npz") as tmp, open(tmp, "wb") as handle:
        np.savez(handle, states=states, k=k)
    ctx.progress(1, 1)
    seeds: dict[str, Any] = {"trajectory run seed": int(section["seed"])}
    if trace is not None:
        seeds["k trace noise draws"] = int(section["error_seed"])
    return {"seeds": seeds}


def closed_loop_code(config: Mapping[str, Any]) -> tuple[str, ...]:
    """The modules the closed-loop stages run: the shard functions, the experiments, the
    figures, and the sensor and CKM they look up by name."""
    models = (("fgraph_models.isac.sensors.raytraced", "fgraph_models.isac.learning.callbacks")
              if raytraced(config) else
              ("fgraph_models.isac.sensors.analytic", "fgraph_models.isac.model.ckm"))
    return ("fgraph_models.isac.experiments.runs", "fgraph_models.isac.experiments.paper",
            "fgraph_models.isac.experiments.figures", *models)


def trajectory_code(config: Mapping[str, Any]) -> tuple[str, ...]:
    """The closed-loop modules and the k trace's local-error statistics."""
    return (*closed_loop_code(config), "fgraph_models.isac.sensors.local_error")


_LOOP_SECTIONS = ("seed", "sensor", "isac")
TABLE_STAGE = Stage(
    name="table", run=run_table, depends=("dataset", "training"),
    sections=(*_LOOP_SECTIONS, "table"), outputs=("table.json", "table.md", "records.json"),
    publish=("table.json",), weight=2.0, version=2, code=closed_loop_code)
HORIZON_STAGE = Stage(
    name="horizon", run=run_horizon, depends=("dataset", "training"),
    sections=(*_LOOP_SECTIONS, "horizon"), outputs=("horizon.json", "horizon.png"),
    publish=("horizon.json",), weight=2.0, code=closed_loop_code)
TRAJECTORY_STAGE = Stage(
    name="trajectory", run=run_trajectory, depends=("dataset", "training"),
    sections=(*_LOOP_SECTIONS, "trajectory"),
    outputs=("trajectory.png", "trajectory.json"), publish=("trajectory.png",), weight=0.5,
    version=2, code=trajectory_code)


# --------------------------------------------------------------------------- report


def run_report(ctx: StageContext) -> dict[str, Any]:
    """Builds ``report.md`` / ``report.html`` from the upstream stages' files and manifests."""
    from fgraph_models.isac.experiments.report import build_report

    manifests = {name: read_manifest(path) for name, path in ctx.inputs.items()}
    evaluation = ctx.inputs.get("evaluation")
    trajectory_json = ctx.inputs["trajectory"] / "trajectory.json"  # k counts, the k trace
    md, html = build_report(
        ctx.work_dir,
        table_path=ctx.inputs["table"] / "table.json",
        horizon_path=ctx.inputs["horizon"] / "horizon.json",
        trajectory_png=ctx.inputs["trajectory"] / "trajectory.png",
        trajectory_path=trajectory_json if trajectory_json.is_file() else None,
        evaluation_path=evaluation / "evaluation.json" if evaluation else None,
        config=ctx.config, stages=manifests)
    ctx.progress(1, 1)
    return {"report_md": md.name, "report_html": html.name,
            "total_wall_s_upstream": sum(float(m["wall_s"]) for m in manifests.values())}


REPORT_STAGE = Stage(
    name="report", run=run_report,
    depends=("dataset", "training", "evaluation", "table", "horizon", "trajectory"),
    sections=("name", "seed", "sensor"),
    outputs=("report.md", "report.html", "report_horizon.png", "report_trajectory.png"),
    publish=("report.md", "report.html", "report_horizon.png", "report_trajectory.png"),
    weight=0.2, code=("fgraph_models.isac.experiments.report",))


def write_summary(ctx: StageContext, name: str, obj: Mapping[str, Any]) -> None:
    """Writes a stage's JSON output atomically into its work folder."""
    write_json_atomic(ctx.work_dir / name, obj)


#: The stages of ``isac reproduce``, in order.
STAGES = (DATASET_STAGE, TRAINING_STAGE, EVALUATION_STAGE, TABLE_STAGE, HORIZON_STAGE,
          TRAJECTORY_STAGE, REPORT_STAGE)
