"""The pipeline runner on stand-in stages: keys, skipping, resuming after a kill, publishing.

The stand-in stages honour the stage contracts (file names and JSON shapes of issues 3–5) with
cheap deterministic computations, so these tests exercise the framework itself; the real tiny
pipeline runs in ``test_pipeline_tiny`` when every stage's module is installed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fgraph_models.isac.experiments.executors import LocalExecutor, Shard
from fgraph_models.isac.experiments.pipeline import presets
from fgraph_models.isac.experiments.pipeline.runner import Stage, run_pipeline, stage_keys
from fgraph_models.isac.experiments.pipeline.stages import REPORT_STAGE, raytraced, write_summary

REPO = Path(__file__).resolve().parents[3]


# --------------------------------------------------------------------------- stand-in stages


def standin_run(method: str, seed: int, n_steps: int, horizon: int, sleep: float = 0.0) -> dict:
    """A deterministic stand-in for one closed-loop run: cost terms from a seeded Generator."""
    time.sleep(sleep)
    rng = np.random.default_rng([seed, sum(map(ord, method)), horizon])
    costs = rng.gamma(2.0, 1.0, size=(n_steps, 3))
    return {"J_est": float(costs[:, 0].sum()), "J_ctrl": float(costs[:, 1].sum()),
            "J_sens": float(costs[:, 2].sum()), "efe": float(-rng.random()), "n_steps": n_steps}


def _mean_std(values: list[float]) -> dict:
    return {"mean": float(np.mean(values)), "std": float(np.std(values))}


def standin_table(ctx) -> dict:
    cfg = ctx.config["table"]
    n_steps, horizon = ctx.config["isac"]["n_steps"], ctx.config["isac"]["horizon"]
    shards = [Shard(f"{m}-seed={s}", standin_run,
                    {"method": m, "seed": s, "n_steps": n_steps, "horizon": horizon,
                     "sleep": float(os.environ.get("STANDIN_SLEEP", "0"))})
              for m in cfg["methods"] for s in range(cfg["seeds"])]
    results = ctx.run_shards(shards)
    methods = {}
    for m in cfg["methods"]:
        runs = [results[f"{m}-seed={s}"] for s in range(cfg["seeds"])]
        entry = {k: _mean_std([r[k] for r in runs]) for k in ("J_est", "J_ctrl", "J_sens", "efe")}
        entry["J"] = _mean_std([r["J_est"] + r["J_ctrl"] + r["J_sens"] for r in runs])
        methods[m] = entry
    write_summary(ctx, "table.json", {"methods": methods, "config": {"n_steps": n_steps}})
    return {"seeds": {"closed-loop seeds": list(range(cfg["seeds"]))}}


def standin_horizon(ctx) -> dict:
    cfg = ctx.config["horizon"]
    shards = [Shard(f"{m}-T={h}-seed={s}", standin_run,
                    {"method": m, "seed": s, "n_steps": cfg["n_steps"], "horizon": h})
              for m in cfg["methods"] for h in cfg["horizons"] for s in range(cfg["seeds"])]
    results = ctx.run_shards(shards)
    methods = {m: {"avg_cost": [
        _mean_std([(lambda r: (r["J_est"] + r["J_ctrl"] + r["J_sens"]) / r["n_steps"])(
            results[f"{m}-T={h}-seed={s}"]) for s in range(cfg["seeds"])])
        for h in cfg["horizons"]]} for m in cfg["methods"]}
    write_summary(ctx, "horizon.json", {"horizons": cfg["horizons"], "methods": methods})
    return {}


def standin_file(name: str, payload: dict):
    def run(ctx) -> dict:
        write_summary(ctx, name, {**payload, "upstream": sorted(ctx.inputs)})
        return {}
    return run


def standin_evaluation(ctx) -> dict:
    rng = np.random.default_rng(ctx.config["seed"])
    per_k = {str(k): {"rmse": float(10 / k ** 0.5 + rng.random()), "nll": float(rng.random()),
                      "z2_x": 1.0, "z2_y": 1.1, "coverage_1sigma": 0.68,
                      "coverage_2sigma": 0.95} for k in range(50, 401, 50)}
    write_summary(ctx, "evaluation.json", {"per_k": per_k,
                                           "ckm": {"r2": 0.91, "log_var_rmse": 0.12}})
    return {}


def standin_trajectory(ctx) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(3, 2))
    ax.plot([0, 1], [0, 1])
    fig.savefig(ctx.work_dir / "trajectory.png")
    plt.close(fig)
    return {"seeds": {"trajectory run": ctx.config["trajectory"]["seed"]}}


STANDIN_STAGES = [
    Stage("dataset", standin_file("channels.json", {"n": 1}), sections=("seed", "dataset"),
          outputs=("channels.json",), enabled=raytraced),
    Stage("training", standin_file("models.json", {"ok": 1}), depends=("dataset",),
          sections=("seed", "training"), outputs=("models.json",), enabled=raytraced),
    Stage("evaluation", standin_evaluation, depends=("dataset", "training"),
          sections=("seed", "evaluation"), outputs=("evaluation.json",),
          publish=("evaluation.json",), enabled=raytraced),
    Stage("table", standin_table, depends=("training",), sections=("seed", "isac", "table"),
          outputs=("table.json",), publish=("table.json",)),
    Stage("horizon", standin_horizon, depends=("training",),
          sections=("seed", "isac", "horizon"), outputs=("horizon.json",),
          publish=("horizon.json",)),
    Stage("trajectory", standin_trajectory, depends=("training",),
          sections=("seed", "isac", "trajectory"), outputs=("trajectory.png",),
          publish=("trajectory.png",)),
    REPORT_STAGE,
]
ALL = ["dataset", "training", "evaluation", "table", "horizon", "trajectory", "report"]
FINAL_JSON = ("table.json", "horizon.json", "evaluation.json")


def _run(config, out: Path):
    return run_pipeline(config, out, STANDIN_STAGES, executor=LocalExecutor(1), progress=False)


# --------------------------------------------------------------------------- tests


def test_end_to_end_then_skip_everything(tmp_path: Path) -> None:
    config = presets.preset("tiny")
    first = _run(config, tmp_path)
    assert first.ran == ALL
    for name in ("table.json", "horizon.json", "evaluation.json", "report.md", "report.html",
                 "report_horizon.png", "report_trajectory.png", "pipeline.json"):
        assert (tmp_path / name).is_file(), name
    table = json.loads((tmp_path / "table.json").read_text())
    assert set(table["methods"]) == set(presets.METHODS)
    before = {p: (tmp_path / p).read_bytes() for p in (*FINAL_JSON, "report.html")}
    second = _run(config, tmp_path)
    assert second.skipped == ALL and second.ran == []
    assert {p: (tmp_path / p).read_bytes() for p in before} == before
    (tmp_path / "table.json").unlink()  # a deleted published copy is restored, not recomputed
    third = _run(config, tmp_path)
    assert third.ran == [] and (tmp_path / "table.json").read_bytes() == before["table.json"]


def test_keys_follow_exactly_what_each_stage_reads(tmp_path: Path) -> None:
    config = presets.preset("tiny")
    keys = stage_keys(STANDIN_STAGES, config)
    changed = presets.merge(config, {"table": {"seeds": 3}})
    keys2 = stage_keys(STANDIN_STAGES, changed)
    assert [n for n in ALL if keys[n] != keys2[n]] == ["table", "report"]
    upstream = presets.merge(config, {"training": {"epochs": 2}})
    keys3 = stage_keys(STANDIN_STAGES, upstream)
    assert [n for n in ALL if keys[n] != keys3[n]] == ALL[1:]  # everything after training
    _run(config, tmp_path)
    again = _run(changed, tmp_path)
    assert again.ran == ["table", "report"]
    back = _run(config, tmp_path)  # the old artifacts are still there under their keys
    assert back.ran == []
    table_dir = Path(back.records["table"].work_dir)
    marker = table_dir / "shards" / "stale.npz"
    marker.write_bytes(b"x")
    forced = run_pipeline(config, tmp_path, STANDIN_STAGES, executor=LocalExecutor(1),
                          progress=False, force=["table"])
    assert forced.ran == ["table"] and not marker.exists()  # same content: report stays
    with pytest.raises(ValueError, match=r"force names unknown stages \['tabel'\]"):
        run_pipeline(config, tmp_path, STANDIN_STAGES, progress=False, force=["tabel"])


def test_corrupted_artifact_reruns_its_stage(tmp_path: Path) -> None:
    config = presets.preset("tiny")
    first = _run(config, tmp_path)
    table_dir = Path(first.records["table"].work_dir)
    (table_dir / "table.json").write_text("{}")
    again = _run(config, tmp_path)
    assert again.ran == ["table"]  # same content again, so the report stays current
    assert json.loads((tmp_path / "table.json").read_text())["methods"]


def test_an_unreadable_manifest_is_named_moved_aside_and_its_stage_rerun(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    config = presets.preset("tiny")
    first = _run(config, tmp_path)
    manifest = Path(first.records["horizon"].work_dir) / "MANIFEST.json"
    manifest.write_text(manifest.read_text()[:40])  # truncated
    again = _run(config, tmp_path)
    assert again.ran == ["horizon"]
    assert "manifest" in capsys.readouterr().err
    assert manifest.with_name("MANIFEST.json.corrupt").is_file()


def test_analytic_sensor_disables_learning_stages(tmp_path: Path) -> None:
    config = presets.merge(presets.preset("tiny"), {"sensor": "analytic"})
    result = _run(config, tmp_path)
    assert result.ran == ["table", "horizon", "trajectory", "report"]
    assert "Not run: this configuration uses the analytic sensor" in \
        (tmp_path / "report.md").read_text()


def test_bad_stage_lists_and_configs_are_named(tmp_path: Path) -> None:
    bad = [*STANDIN_STAGES[:3], Stage("x", standin_table, depends=("nope",))]
    with pytest.raises(ValueError, match="depends on unknown stage 'nope'"):
        run_pipeline(presets.preset("tiny"), tmp_path, bad, progress=False)
    cyclic = [Stage("a", standin_table, depends=("b",)), Stage("b", standin_table, depends=("a",))]
    with pytest.raises(ValueError, match="cycle"):
        stage_keys(cyclic, presets.preset("tiny"))
    lazy = [Stage("lazy", lambda ctx: {}, outputs=("missing.json",))]
    with pytest.raises(ValueError, match=r"'lazy' did not write its outputs \['missing.json'\]"):
        run_pipeline(presets.preset("tiny"), tmp_path / "l", lazy, progress=False,
                     executor=LocalExecutor(1))
    with pytest.raises(ValueError, match=r"unknown option table\.sedes"):
        presets.merge(presets.preset("tiny"), {"table": {"sedes": 3}})
    with pytest.raises(ValueError, match=r"table\.methods"):
        presets.merge(presets.preset("tiny"), {"table": {"methods": ["magic"]}})
    with pytest.raises(ValueError, match="'huge' is neither a preset"):
        presets.load("huge")
    with pytest.raises(ValueError, match="does not exist"):
        presets.load(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("seed = [")
    with pytest.raises(ValueError, match=r"bad\.toml is not valid TOML"):
        presets.load(tmp_path / "bad.toml")


def test_config_toml_overrides_a_preset(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text('preset = "tiny"\nseed = 7\n[table]\nseeds = 3\n[isac]\nalpha = 1e-5\n')
    config = presets.load(path)
    assert config["seed"] == 7 and config["table"]["seeds"] == 3
    assert config["isac"]["alpha"] == 1e-5 and config["isac"]["n_steps"] == 4
    assert config["name"] == "tiny+mine"


def _cli(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "fgraph_models.isac.cli.main", "reproduce", "--preset", "tiny",
            "--stages", "tests.models.isac.test_pipeline:STANDIN_STAGES", "--out", str(out),
            "--workers", "1", "--no-progress", *extra]


def test_killed_mid_stage_resumes_to_the_same_result(tmp_path: Path) -> None:
    env = {**os.environ, "STANDIN_SLEEP": "0.25"}
    clean = subprocess.run(_cli(tmp_path / "clean"), cwd=REPO, env=env, capture_output=True,
                           text=True, timeout=120)
    assert clean.returncode == 0, clean.stderr
    killed = tmp_path / "killed"
    proc = subprocess.Popen(_cli(killed), cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    shard_dirs = killed / "stages" / "table"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        done = list(shard_dirs.glob("*/shards/*.npz"))
        if len(done) >= 3:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    survivors = {p: p.stat().st_mtime_ns for p in shard_dirs.glob("*/shards/*.npz")}
    table = presets.preset("tiny")["table"]
    n_shards = len(table["methods"]) * table["seeds"]  # one stand-in shard per method × seed
    assert 3 <= len(survivors) < n_shards  # killed inside the table stage
    assert not (killed / "table.json").exists()
    assert not list(killed.rglob("*.tmp"))  # nothing half-written
    resumed = subprocess.run(_cli(killed), cwd=REPO, env=env, capture_output=True, text=True,
                             timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    assert {p: p.stat().st_mtime_ns for p in survivors} == survivors  # not recomputed
    assert len(list(shard_dirs.glob("*/shards/*.npz"))) == n_shards  # none duplicated or lost
    for name in FINAL_JSON:
        assert (killed / name).read_bytes() == (tmp_path / "clean" / name).read_bytes(), name
    assert "table" in resumed.stdout and "skipped" in resumed.stdout  # dataset etc. skipped


# --------------------------------------------------------------------------- the real pipeline


def _real_stages_available() -> bool:
    import importlib.util

    needed = ("sionna.rt", "torch", "h5py", "fgraph_models.isac.sensors.raytraced",
              "fgraph_models.isac.learning.evaluation", "fgraph_models.isac.learning.training",
              "fgraph_models.isac.experiments.paper")
    try:
        return all(importlib.util.find_spec(m) is not None for m in needed)
    except ModuleNotFoundError:
        return False


def _real_cli(out: Path) -> list[str]:
    # one closed-loop run per table shard: 24 shards on 2 workers, so that a kill sent when the
    # first shard is stored lands inside the stage however fast the shards are
    return [sys.executable, "-m", "fgraph_models.isac.cli.main", "reproduce", "--preset", "tiny",
            "--out", str(out), "--workers", "2", "--no-progress", "--set", "table.shard_runs=1"]


def _children(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (Linux /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _format(stat: dict, digits: int = 2) -> str:
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


@pytest.mark.slow
@pytest.mark.skipif(not _real_stages_available(), reason="needs sionna-rt, torch and h5py")
def test_tiny_reproduce_end_to_end(tmp_path: Path) -> None:
    """`isac reproduce --preset tiny`: ray tracing, training, evaluation, closed loop, report;
    a rerun skips everything; a run killed inside the table stage resumes to the same JSON."""
    import shutil


    clean = tmp_path / "clean"
    first = subprocess.run(_real_cli(clean), cwd=REPO, capture_output=True, text=True,
                           timeout=600)
    assert first.returncode == 0, first.stderr[-3000:]
    for name in ("table.json", "horizon.json", "evaluation.json", "trajectory.png",
                 "report.md", "report.html", "report_horizon.png", "report_trajectory.png"):
        assert (clean / name).is_file() and (clean / name).stat().st_size > 0, name
    config = presets.preset("tiny")
    table = json.loads((clean / "table.json").read_text())
    horizon = json.loads((clean / "horizon.json").read_text())
    evaluation = json.loads((clean / "evaluation.json").read_text())
    assert list(table["methods"]) == config["table"]["methods"]
    assert table["config"]["n_steps"] == config["isac"]["n_steps"]
    assert table["config"]["sensor"] == "raytraced"
    assert horizon["horizons"] == config["horizon"]["horizons"]
    assert sorted(map(int, evaluation["per_k"])) == list(range(50, 401, 50))
    for method in table["methods"].values():
        assert all(np.isfinite(method[k]["mean"]) for k in ("J_est", "J_ctrl", "J_sens", "J"))
        assert method["J_est"]["mean"] > 0  # measured positions are never exact
    # the report is built from these very files
    md = (clean / "report.md").read_text()
    from fgraph_models.isac.experiments.report import SECTIONS

    for section in SECTIONS:
        assert f"## {section}" in md
    for method in table["methods"].values():
        assert _format(method["J_est"]) in md and _format(method["efe"], 3) in md
    for k, metrics in evaluation["per_k"].items():
        assert f"| {k} | {metrics['rmse']:.3f} |" in md
    assert _format(horizon["methods"]["aif"]["avg_cost"][0], 3) in md
    # the k trace: F_loc's error at the reference line's points beside the chosen k
    trajectory = json.loads(next(clean.glob("stages/trajectory/*/trajectory.json")).read_text())
    trace = trajectory["k_trace"]
    points = min(config["trajectory"]["error_points"], config["isac"]["n_steps"])
    assert len(trace["x"]) == len(trace["k"]) == len(trace["rmse"]) == points
    assert all(r > 0 for r in trace["rmse"]) and trace["draws"] == config["trajectory"][
        "error_draws"]
    assert "Spearman correlation of k with the local error" in md
    records = json.loads(next(clean.glob("stages/table/*/records.json")).read_text())["records"]
    assert len(records) == len(config["table"]["methods"]) * config["table"]["seeds"]
    stages_dir = clean / "stages"
    dataset_manifest = json.loads(next(stages_dir.glob("dataset/*/MANIFEST.json")).read_text())
    assert dataset_manifest["summary"]["sizes"] == {"stage1": 16, "stage2": 8, "test": 8}
    # a second run skips every stage and changes nothing
    before = {n: (clean / n).read_bytes() for n in FINAL_JSON}
    second = subprocess.run(_real_cli(clean), cwd=REPO, capture_output=True, text=True,
                            timeout=600)
    assert second.returncode == 0, second.stderr[-3000:]
    assert second.stdout.count("skipped") == 7 and " ran " not in second.stdout
    assert {n: (clean / n).read_bytes() for n in FINAL_JSON} == before
    # kill a run inside the table stage, then resume it: the same final JSON
    shutil.rmtree(stages_dir / "table")
    (clean / "table.json").unlink()
    proc = subprocess.Popen(_real_cli(clean), cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if list((stages_dir / "table").glob("*/shards/*.npz")):
            break
        time.sleep(0.05)
    children = _children(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert not (clean / "table.json").exists(), "the kill came too late"
    assert children, "the table stage runs on a pool of worker processes"
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and any(Path(f"/proc/{c}").exists() for c in children):
        time.sleep(0.1)
    assert not [c for c in children if Path(f"/proc/{c}").exists()], "orphaned pool workers"
    survivors = {p: p.stat().st_mtime_ns for p in (stages_dir / "table").glob("*/shards/*.npz")}
    resumed = subprocess.run(_real_cli(clean), cwd=REPO, capture_output=True, text=True,
                             timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "table       ran" in resumed.stdout and resumed.stdout.count("skipped") == 6
    assert {p: p.stat().st_mtime_ns for p in survivors} == survivors  # kept, not redone
    for name in FINAL_JSON:
        assert (clean / name).read_bytes() == before[name], name


def _sharded_dataset_equals_the_serial_one(tmp_path: Path, executor) -> None:
    """The dataset stage on ``executor`` (chunks as shards) against the serial, in-process
    tiny dataset: same positions, byte-identical CFRs."""
    from fgraph_models.isac.experiments.pipeline.stages import DATASET_STAGE
    from fgraph_models.isac.radio.dataset import load_split, make_tiny_dataset

    config = presets.preset("tiny")
    result = run_pipeline(config, tmp_path / executor.name, [DATASET_STAGE], executor=executor,
                          progress=False)
    work = Path(result.records["dataset"].work_dir)
    assert len(list((work / "chunk_shards").glob("*.npz"))) == 4  # 32 positions / chunks of 8
    serial = make_tiny_dataset(tmp_path / "serial", seed=config["seed"])
    for split in ("stage1", "stage2", "test"):
        a, b = load_split(work, split), load_split(serial, split)
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.cfr, b.cfr)


@pytest.mark.slow
@pytest.mark.skipif(not _real_stages_available(), reason="needs sionna-rt, torch and h5py")
def test_single_threaded_dataset_is_traced_on_the_local_pool_and_equals_the_serial_one(
        tmp_path: Path) -> None:
    """With ``threads = 1`` the local executor's workers trace the chunks side by side (all
    cores, bitwise deterministic): the file equals the serial, in-process dataset."""
    from fgraph_models.isac.experiments.executors import LocalExecutor

    assert presets.preset("tiny")["dataset"]["threads"] == 1
    with LocalExecutor(workers=2) as executor:
        _sharded_dataset_equals_the_serial_one(tmp_path, executor)


@pytest.mark.slow
@pytest.mark.skipif(not _real_stages_available(), reason="needs sionna-rt, torch and h5py")
def test_dataset_chunks_on_dask_equal_the_serial_dataset(tmp_path: Path) -> None:
    """Ray tracing sharded by position chunks on a 2-worker cluster gives the same file."""
    pytest.importorskip("distributed")
    from fgraph_models.isac.experiments.executors import DaskExecutor

    with DaskExecutor(workers=2) as executor:
        _sharded_dataset_equals_the_serial_one(tmp_path, executor)
