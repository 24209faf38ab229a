"""``isac table | horizon | trajectory | render`` on a few steps: files and exact JSON shapes."""

import json

import numpy as np
import pytest

from fgraph_models.isac.cli.main import main
from fgraph_models.isac.model.costs import COST_KEYS
from fgraph_models.isac.model.policies import METHODS


def test_table_command(tmp_path, capsys):
    out = tmp_path / "t"
    assert main(["table", "--sensor", "analytic", "--seeds", "2", "--steps", "3", "--horizon",
                 "2", "--out", str(out), "--no-progress"]) == 0
    table = json.loads((out / "table.json").read_text())
    assert set(table) == {"methods", "config"}
    assert list(table["methods"]) == list(METHODS)
    for vals in table["methods"].values():
        assert set(vals) == set(COST_KEYS)
        assert all(set(v) == {"mean", "std"} for v in vals.values())
    assert table["config"]["n_steps"] == 3 and table["config"]["horizon"] == 2
    assert table["config"]["seeds"] == [0, 1] and table["config"]["sensor"] == "analytic"
    assert "| aif |" in (out / "table.md").read_text()
    assert "wrote" in capsys.readouterr().out


def test_table_seed_base_and_methods(tmp_path):
    out = tmp_path / "t"
    assert main(["table", "--seeds", "1", "--seed-base", "5", "--steps", "2", "--horizon", "1",
                 "--methods", "aif,fixed_k_50", "--out", str(out), "--no-progress"]) == 0
    table = json.loads((out / "table.json").read_text())
    assert list(table["methods"]) == ["aif", "fixed_k_50"]
    assert table["config"]["seeds"] == [5]
    assert table["methods"]["fixed_k_50"]["J_sens"]["mean"] == pytest.approx(2 * 0.5e-6 * 2500)


def test_horizon_command(tmp_path):
    out = tmp_path / "h"
    assert main(["horizon", "--sensor", "analytic", "--horizons", "1,3", "--seeds", "2",
                 "--steps", "3", "--methods", "aif,prior_k_aif_u", "--out", str(out),
                 "--no-progress"]) == 0
    res = json.loads((out / "horizon.json").read_text())
    assert res["horizons"] == [1, 3]
    assert set(res["methods"]) == {"aif", "prior_k_aif_u"}
    for vals in res["methods"].values():
        assert set(vals) == {"avg_cost"} and len(vals["avg_cost"]) == 2
        assert all(set(v) == {"mean", "std"} for v in vals["avg_cost"])
    assert (out / "horizon.png").stat().st_size > 0 and (out / "horizon.pdf").stat().st_size > 0


def test_trajectory_command(tmp_path):
    out = tmp_path / "tr"
    assert main(["trajectory", "--sensor", "analytic", "--steps", "5", "--out", str(out),
                 "--no-progress"]) == 0
    for name in ("trajectory.png", "trajectory.pdf", "trajectory.npz", "trajectory.json"):
        assert (out / name).stat().st_size > 0
    data = np.load(out / "trajectory.npz")
    assert data["states"].shape == (6, 4) and data["k"].shape == (5,)
    summary = json.loads((out / "trajectory.json").read_text())
    assert sum(summary["k_counts"].values()) == 5


def test_render_command(tmp_path):
    pytest.importorskip("fgraph_models.isac.model.agent")
    out = tmp_path / "planning.svg"
    assert main(["render", "--stage", "planning", "--horizon", "3", "--out", str(out)]) == 0
    assert "<svg" in out.read_text()


@pytest.mark.parametrize(
    ("argv", "match"),
    [(["horizon", "--horizons", "1,x"], "--horizons"),
     (["table", "--seeds", "0"], "--seeds"),
     (["table", "--methods", "aif,nope"], "unknown method"),
     (["table", "--sensor", "nosuch"], "unknown sensor"),
     (["table", "--sensor-opt", "diagonal"], "KEY=VALUE"),
     (["trajectory", "--map-k", "75"], "--map-k"),
     (["table", "--sensor", "raytraced"], "--models DIR")],
)
def test_bad_arguments_give_a_named_error(tmp_path, capsys, argv, match):
    assert main([*argv, "--steps", "1", "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    assert match in capsys.readouterr().err


def test_same_command_same_numbers(tmp_path):
    argv = ["table", "--seeds", "2", "--steps", "3", "--horizon", "2", "--methods",
            "aif,prior_k_aif_u", "--no-progress", "--out"]
    assert main([*argv, str(tmp_path / "a")]) == 0
    assert main([*argv, str(tmp_path / "b")]) == 0
    a = json.loads((tmp_path / "a" / "table.json").read_text())
    b = json.loads((tmp_path / "b" / "table.json").read_text())
    assert a == b


def test_table_with_raytraced_sensing_and_learned_models(tmp_path):
    """``isac table --sensor raytraced --models DIR --data DIR``: Sionna RT at every step, the
    trained F_loc as the sensor and the learned CKM in the planner, on two steps."""
    pytest.importorskip("torch")
    pytest.importorskip("sionna.rt")
    from fgraph_models.isac.radio.dataset import make_tiny_dataset
    from tests.models.isac.learned_fixtures import tiny_models

    models = tiny_models()
    data = make_tiny_dataset(tmp_path / "data", sizes={"stage1": 1, "stage2": 1, "test": 1},
                             samples_per_src=3000)
    out = tmp_path / "table"
    assert main(["table", "--sensor", "raytraced", "--models", str(models), "--data",
                 str(data.parent), "--steps", "2", "--seeds", "1", "--methods", "aif,fixed_k_50",
                 "--no-progress", "--out", str(out)]) == 0
    table = json.loads((out / "table.json").read_text())
    assert set(table["methods"]) == {"aif", "fixed_k_50"}
    for costs in table["methods"].values():
        assert all(np.isfinite(costs[key]["mean"]) for key in (*COST_KEYS, "efe"))



@pytest.mark.parametrize("flag, on", [([], True), (["--no-compile-cache"], False)])
def test_the_script_caches_compiled_programs_unless_told_not_to(tmp_path, monkeypatch, flag, on):
    import fgraph.core

    calls = []
    monkeypatch.setattr(fgraph.core, "enable_persistent_cache", lambda: calls.append(1))
    out = tmp_path / "planning.svg"
    assert main([*flag, "render", "--stage", "planning", "--horizon", "1", "--out",
                 str(out)]) == 0
    assert calls == ([1] if on else [])


def test_the_default_allocator_flag_is_gone():
    with pytest.raises(SystemExit):
        main(["--default-allocator", "render", "--stage", "planning", "--horizon", "1"])


def test_a_missing_dot_is_named_in_one_line(tmp_path):
    """Graphviz's ``dot`` not on PATH: one line naming the package and the set-up command."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "PATH": str(tmp_path)}  # nothing to execute there
    proc = subprocess.run([sys.executable, "-m", "fgraph_models.isac.cli.main", "render",
                           "--out", str(tmp_path / "g.svg")], env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert "graphviz" in last and "bash scripts/setup.sh" in last
