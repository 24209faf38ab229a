"""``isac sweep``: tidy output, exact agreement of executors and shard sizes, worker loss."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fgraph_models.isac.experiments.executors import LocalExecutor
from fgraph_models.isac.experiments.sweep import COSTS, SweepSpec, parse_grid, run_sweep
from fgraph_models.isac.model.ckm import make_ckm
from fgraph_models.isac.model.closed_loop import RunSpec, simulate
from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.sensors import make_sensor

REPO = Path(__file__).resolve().parents[3]
METHODS = ["aif", "prior_k_aif_u", "aif_k_greedy_u"]


def _spec(**changes) -> SweepSpec:
    base = dict(grid={"alpha": [1e-6, 1e-4], "horizon": [2, 4]}, methods=METHODS,
                seeds=[0, 1], n_steps=12, shard_runs=3)
    return SweepSpec(**{**base, **changes})


@pytest.fixture(scope="module")
def reference() -> pd.DataFrame:
    return run_sweep(_spec(), LocalExecutor(1))


def test_tidy_table_and_outputs(tmp_path: Path, reference: pd.DataFrame) -> None:
    frame = run_sweep(_spec(), LocalExecutor(1), tmp_path)
    pd.testing.assert_frame_equal(frame, reference, check_exact=True)
    assert list(frame.columns) == ["alpha", "horizon", "seed", "method", "n_steps", *COSTS]
    assert len(frame) == 2 * 2 * 3 * 2  # alpha × horizon × methods × seeds
    assert frame.groupby(["alpha", "horizon", "method"]).size().eq(2).all()
    np.testing.assert_allclose(frame["J"], frame["J_est"] + frame["J_ctrl"] + frame["J_sens"],
                               rtol=1e-12)
    for name in ("sweep.csv", "sweep.parquet", "summary.csv", "tradeoff.png", "sweep.json"):
        assert (tmp_path / name).is_file(), name
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "sweep.parquet"), frame,
                                  check_exact=True)
    from_csv = pd.read_csv(tmp_path / "sweep.csv")
    np.testing.assert_array_equal(from_csv["J"].to_numpy(), frame["J"].to_numpy())
    summary = pd.read_csv(tmp_path / "summary.csv")
    row = summary[(summary.alpha == 1e-4) & (summary.horizon == 4) & (summary.method == "aif")]
    runs = frame[(frame.alpha == 1e-4) & (frame.horizon == 4) & (frame.method == "aif")]
    assert row["J_est_mean"].item() == pytest.approx(runs["J_est"].mean(), rel=1e-12)
    assert row["J_est_std"].item() == pytest.approx(np.std(runs["J_est"]), rel=1e-12)
    # sensing cost J_sens = ½ α Σ k² grows with α for a fixed k: the fixed-k runs prove it
    # exactly; AIF's k falls as α grows, so its J_sens rises less than 100-fold
    aif = summary[(summary.method == "aif") & (summary.horizon == 4)].set_index("alpha")
    assert aif.loc[1e-4, "J_sens_mean"] < 100 * aif.loc[1e-6, "J_sens_mean"]


def test_rows_match_a_direct_simulation(reference: pd.DataFrame) -> None:
    """Independent path: one run simulated alone gives the sweep's row bit for bit."""
    config = IsacConfig(alpha=1e-4)
    direct = simulate([RunSpec(1, "prior_k_aif_u", 4)], config, make_sensor("analytic"),
                      make_ckm("analytic"), n_steps=12).records()[0]
    row = reference[(reference.alpha == 1e-4) & (reference.horizon == 4)
                    & (reference.method == "prior_k_aif_u") & (reference.seed == 1)]
    for key in COSTS:
        assert row[key].item() == direct[key], key


def test_pool_gives_identical_results_and_shard_size_only_rounding(
        reference: pd.DataFrame) -> None:
    pooled = run_sweep(_spec(), LocalExecutor(2))
    pd.testing.assert_frame_equal(pooled, reference, check_exact=True)
    # Re-sharding changes the batch a run steps in; numpy's batched kernels may then round the
    # last bit differently (a property of the closed loop's batching, see the final report).
    single = run_sweep(_spec(shard_runs=1), LocalExecutor(1))
    pd.testing.assert_frame_equal(single, reference, check_exact=False, rtol=1e-12, atol=0)


def test_dask_cluster_matches_local_and_survives_a_killed_worker(
        tmp_path: Path, reference: pd.DataFrame) -> None:
    pytest.importorskip("distributed")
    from fgraph_models.isac.experiments.executors import DaskExecutor

    with DaskExecutor(workers=2) as executor:
        first = run_sweep(_spec(), executor)
        pd.testing.assert_frame_equal(first, reference, check_exact=True)
        pids = list(executor.worker_pids().values())
        shards_dir = tmp_path / "shards"
        killed = []

        def killer() -> None:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not list(shards_dir.glob("*.npz")):
                time.sleep(0.01)
            os.kill(pids[0], signal.SIGKILL)
            killed.append(pids[0])

        thread = threading.Thread(target=killer)
        thread.start()
        slow = _spec(n_steps=20, shard_runs=2)
        second = run_sweep(slow, executor, tmp_path)
        thread.join()
        assert killed
        assert len(list(shards_dir.glob("*.npz"))) == len(slow.shards())  # nothing lost
        pd.testing.assert_frame_equal(second, run_sweep(slow, LocalExecutor(1)),
                                      check_exact=True)


def test_interrupted_sweep_resumes(tmp_path: Path, reference: pd.DataFrame) -> None:
    spec = _spec()
    partial = SweepSpec(**{**spec.__dict__, "grid": {"alpha": [1e-6], "horizon": [2, 4]}})
    run_sweep(partial, LocalExecutor(1), tmp_path)  # the first grid point's shards exist
    have = {p: p.stat().st_mtime_ns for p in (tmp_path / "shards").glob("*.npz")}
    assert have
    frame = run_sweep(spec, LocalExecutor(1), tmp_path)
    assert {p: p.stat().st_mtime_ns for p in have} == have  # reused, not recomputed
    pd.testing.assert_frame_equal(frame, reference, check_exact=True)


def test_grid_parsing_and_errors() -> None:
    grid = parse_grid(["alpha=1e-6,1e-5", "q_goal=[[0.5,0.5],[1,1]]", "sensor.nlos_loss_db=6"])
    assert grid == {"alpha": [1e-6, 1e-5], "q_goal": [[0.5, 0.5], [1, 1]],
                    "sensor.nlos_loss_db": [6]}
    with pytest.raises(ValueError, match="'alpah' is neither an IsacConfig field"):
        parse_grid(["alpah=1"])
    with pytest.raises(ValueError, match="given twice"):
        parse_grid(["alpha=1", "alpha=2"])
    with pytest.raises(ValueError, match="must look like FIELD="):
        parse_grid(["alpha"])
    with pytest.raises(ValueError, match="shard_runs"):
        _spec(shard_runs=0).shards()


def test_list_valued_and_sensor_fields_run(tmp_path: Path) -> None:
    spec = SweepSpec(grid={"q_goal": [[0.5, 0.5], [2.0, 2.0]],
                           "sensor.implementation_loss_db": [35.0, 55.0]},
                     methods=["fixed_k_50"], seeds=[0], n_steps=8)
    frame = run_sweep(spec, LocalExecutor(1), tmp_path)
    assert len(frame) == 4 and frame["q_goal"].iloc[0] == "[0.5, 0.5]"
    noisy = frame[frame["sensor.implementation_loss_db"] == 55.0]["J_est"].to_numpy()
    clean = frame[frame["sensor.implementation_loss_db"] == 35.0]["J_est"].to_numpy()
    assert np.all(noisy > clean)  # 20 dB more loss: 100× the variance, same noise draws


def test_cli_sweep(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "fgraph_models.isac.cli.main", "sweep",
           "--grid", "alpha=1e-6,1e-5",
           "--seeds", "1", "--n-steps", "5", "--methods", "aif", "--workers", "1",
           "--no-progress", "--out", str(tmp_path)]
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert len(pd.read_csv(tmp_path / "sweep.csv")) == 2
    bad = subprocess.run([*cmd[:4], "--grid", "nope=1", "--out", str(tmp_path)], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "'nope' is neither" in bad.stderr


def test_a_grid_over_n_steps_varies_the_run_length(tmp_path: Path) -> None:
    """Before: ``--grid n_steps=5,50 --n-steps 3`` ran both points for 3 steps and wrote two
    identical rows labelled n_steps=3. The grid's n_steps is now the run length; giving it
    twice is refused, and so is a field no result reads."""
    from fgraph_models.isac.cli.main import main

    out = tmp_path / "sweep"
    code = main(["sweep", "--grid", "n_steps=2,4", "--seeds", "1", "--methods", "fixed_k_50",
                 "--workers", "1", "--no-progress", "--out", str(out)])
    assert code == 0
    rows = pd.read_csv(out / "sweep.csv")
    assert sorted(rows["n_steps"]) == [2, 4]
    short, long = (rows[rows["n_steps"] == n].iloc[0] for n in (2, 4))
    assert long["J_sens"] == pytest.approx(2 * short["J_sens"])  # fixed k: J_sens per step
    fixed = main(["sweep", "--grid", "alpha=1e-6", "--set", "n_steps=3", "--seeds", "1",
                  "--methods", "fixed_k_50", "--workers", "1", "--no-progress",
                  "--out", str(tmp_path / "set")])
    assert fixed == 0
    assert list(pd.read_csv(tmp_path / "set" / "sweep.csv")["n_steps"]) == [3]
    for bad in (["--grid", "n_steps=2,4", "--n-steps", "3"],
                ["--grid", "subcarrier_spacing=1e5,2e5"],
                ["--grid", "alpha=1e-6", "--set", "subcarrier_spacing=1e5"],
                ["--grid", "sensor.no_such_field=1"],
                ["--grid", "alpha=abc"]):
        assert main(["sweep", *bad, "--seeds", "1", "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad" / "shards").exists()
