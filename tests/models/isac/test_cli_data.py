"""``isac dataset``: registered with the dispatcher, writes the requested splits, bad options."""

from __future__ import annotations

import numpy as np
import pytest

from fgraph_models.isac.cli.main import build_parser, main


def test_dataset_subcommand_is_registered():
    parser = build_parser()
    args = parser.parse_args(["dataset", "--out", "x", "--positions", "30", "--seed", "4",
                              "--preset", "tiny", "--samples-per-src", "2000"])
    assert (args.out, args.positions, args.seed, args.preset, args.samples_per_src) == (
        "x", 30, 4, "tiny", 2000)
    assert callable(args.func)
    with pytest.raises(SystemExit):
        parser.parse_args(["dataset", "--out", "x", "--preset", "enormous"])


@pytest.mark.slow
def test_dataset_command_writes_scaled_splits(tmp_path, capsys):
    pytest.importorskip("sionna.rt")
    from fgraph_models.isac.radio.dataset import load_split, read_metadata

    out = tmp_path / "data"
    rc = main(["dataset", "--out", str(out), "--preset", "tiny", "--positions", "8",
               "--seed", "2", "--samples-per-src", "2000", "--chunk-size", "5",
               "--no-progress"])
    assert rc == 0
    assert "channels.h5" in capsys.readouterr().out
    meta = read_metadata(out)
    assert meta["split_sizes"] == {"stage1": 4, "stage2": 2, "test": 2}
    assert meta["seed"] == 2 and meta["scene_samples_per_src"] == 2000
    assert meta["chunk_size"] == 5
    data = load_split(out, "stage1")
    assert data.cfr.shape == (4, 16, 400) and np.isfinite(data.cfr.view(np.float32)).all()


def test_bad_options_are_refused(tmp_path):
    with pytest.raises(ValueError, match="--positions must be at least 3"):
        main(["dataset", "--out", str(tmp_path), "--positions", "2"])
    with pytest.raises(SystemExit, match="--samples-per-src"):
        main(["dataset", "--out", str(tmp_path), "--samples-per-src", "0"])
