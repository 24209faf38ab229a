"""The configuration schema: every bad value is refused before any stage runs, naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from fgraph_models.isac.cli.main import main
from fgraph_models.isac.experiments.pipeline import presets
from fgraph_models.isac.experiments.pipeline.schema import (
    ConfigError,
    check_int,
    closed_loop_bytes,
)

#: (--set item, text the error must contain): the values issue 21 found failing late or with a
#: traceback, each refused by name.
BAD_SETTINGS = [
    ("isac.alpha=abc", "isac.alpha"),
    ("isac.n_steps=0", "isac.n_steps"),
    ("isac.subcarriers=[]", "isac.subcarriers"),
    ("isac.horizon=1.5", "isac.horizon"),
    ("table.shard_runs=0", "table.shard_runs"),
    ("horizon.shard_runs=-1", "horizon.shard_runs"),
    ("table.seeds=true", "table.seeds"),
    ('trajectory.method="no_such_method"', "trajectory.method"),
    ('table.methods=["aif", "nope"]', "table.methods[1]"),
    ("table.methods=[]", "table.methods"),
    ("horizon.horizons=[1, 0]", "horizon.horizons[1]"),
    ("trajectory.map_k=123", "trajectory.map_k"),
    ("evaluation.map_ks=[]", "evaluation.map_ks"),
    ("dataset.chunk_size=0", "dataset.chunk_size"),
    ('sensor="lidar"', "sensor"),
    ("seed=-1", "seed"),
    ("table.seeds=100000000000", "table stage"),
    ("isac.horizon=1000000000", "table stage"),
]


@pytest.mark.parametrize(("item", "named"), BAD_SETTINGS)
def test_bad_values_are_refused_before_any_stage_runs(tmp_path: Path, item: str, named: str,
                                                      capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run"
    code = main(["reproduce", "--preset", "tiny", "--set", item, "--out", str(out),
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert named in err and "Traceback" not in err
    assert not (out / "stages").exists()  # nothing ran


def test_memory_refusal_shows_the_estimate_and_the_available_memory() -> None:
    config = presets.preset("tiny")
    config["table"]["seeds"] = 10**11
    with pytest.raises(ConfigError, match=r"about .* GiB of memory, more than the .* GiB "
                                          r"available; lower table.seeds"):
        presets.validate(config)
    # the estimate grows with each factor it names
    base = closed_loop_bytes(10, 5, 100, 10, 8)
    assert closed_loop_bytes(20, 5, 100, 10, 8) > base
    assert closed_loop_bytes(10, 5, 200, 10, 8) > base
    assert closed_loop_bytes(10, 5, 100, 20, 8) > base


def test_the_presets_pass_and_check_int_is_strict() -> None:
    for name in presets.PRESETS:
        presets.validate(presets.preset(name))
    assert check_int(3, "x", minimum=1) == 3
    assert check_int(None, "x", none_ok=True) is None
    for bad in (True, 2.0, "3", None):
        with pytest.raises(ConfigError, match="x must be an integer"):
            check_int(bad, "x")


def test_a_config_file_preset_must_be_a_name(tmp_path: Path,
                                             capsys: pytest.CaptureFixture) -> None:
    path = tmp_path / "c.toml"
    path.write_text('preset = ["quick"]\n')
    assert main(["reproduce", "--preset", str(path), "--out", str(tmp_path / "r")]) == 2
    assert "preset" in capsys.readouterr().err


def test_code_named_by_a_config_is_refused_without_allow_plugins(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A ``module:callable`` method is never imported while validating (``os:abort`` would end
    the process); without ``--allow-plugins`` it is refused by name."""
    path = tmp_path / "c.toml"
    path.write_text('preset = "tiny"\nsensor = "analytic"\n[table]\nmethods = ["os:abort"]\n')
    out = tmp_path / "r"
    assert main(["reproduce", "--preset", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "table.methods[0]" in err and "--allow-plugins" in err
    assert not (out / "stages").exists()
    config = presets.load(path, allow_plugins=True)  # allowed, and still not imported
    assert config["table"]["methods"] == ["os:abort"]


@pytest.mark.parametrize("command", [
    ["reproduce", "--preset", "tiny"],
    ["table", "--steps", "2", "--seeds", "1"],
    ["sweep", "--grid", "alpha=1e-6", "--seeds", "1", "--n-steps", "2"],
])
def test_out_must_be_a_writable_folder(tmp_path: Path, command: list[str],
                                       capsys: pytest.CaptureFixture) -> None:
    a_file = tmp_path / "file"
    a_file.write_text("x")
    for out in (a_file, a_file / "below"):
        assert main([*command, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "--out" in err and str(out) in err
    assert a_file.read_text() == "x"


def test_cli_sizes_are_checked_against_memory(tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    assert main(["table", "--seeds", "100000000000", "--out", str(tmp_path / "t")]) == 2
    assert "GiB" in capsys.readouterr().err
    assert main(["table", "--horizon", "1000000000", "--seeds", "1",
                 "--out", str(tmp_path / "t")]) == 2
    assert "GiB" in capsys.readouterr().err
    assert main(["sweep", "--grid", "alpha=1e-6", "--seeds", "100000000000",
                 "--out", str(tmp_path / "s")]) == 2
    assert "GiB" in capsys.readouterr().err
    assert not (tmp_path / "t" / "shards").exists() and not (tmp_path / "s" / "shards").exists()
