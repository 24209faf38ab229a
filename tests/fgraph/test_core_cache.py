"""fgraph.core.cache: the folder it picks, the switch that turns it off, and JAX's on-disk
cache as a second process sees it (the entries the first process wrote are loaded, not
compiled again), through the library call and through the ``isac`` console script."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from fgraph.core import cache

# A child process: optionally through the isac console script's main() (with a stand-in
# subcommand), smooths a small LGSSM and prints the persistent-cache events JAX recorded.
CHILD = textwrap.dedent("""
    import argparse, json, sys
    import jax.monitoring
    events = []
    jax.monitoring.register_event_listener(lambda name, **kw: events.append(name))
    import numpy as np

    def smooth(args=None):
        from fgraph_models import lgssm
        rng = np.random.default_rng(0)
        lgssm.smooth(rng.standard_normal((3, 1)), np.eye(2), np.ones((1, 2)), np.eye(2),
                     np.eye(1), np.zeros(2), np.eye(2))
        return 0

    if sys.argv[1] == "cli":
        import fgraph_models.isac.cli.main as cli
        parser = argparse.ArgumentParser()
        parser.add_argument("--no-compile-cache", action="store_true")
        sub = parser.add_subparsers(dest="command")
        sub.add_parser("smooth").set_defaults(func=smooth)
        cli.build_parser = lambda: parser
        assert cli.main(["smooth"]) == 0
    else:
        from fgraph.core import enable_persistent_cache
        print(json.dumps({"folder": str(enable_persistent_cache())}))
        smooth()
    print(json.dumps({"hits": events.count("/jax/compilation_cache/cache_hits"),
                      "misses": events.count("/jax/compilation_cache/cache_misses")}))
""")


def _child(mode: str, env: dict[str, str]) -> dict[str, int]:
    out = subprocess.run([sys.executable, "-c", CHILD, mode], env={**os.environ, **env},
                         capture_output=True, text=True, timeout=300, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _entries(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.is_file()] if folder.exists() else []


def test_default_folder(monkeypatch, tmp_path):
    monkeypatch.delenv("FGRAPH_JAX_CACHE", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache.default_cache_dir() == tmp_path / "home" / ".cache" / "fgraph" / "jax"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.default_cache_dir() == tmp_path / "xdg" / "fgraph" / "jax"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/ignored")  # the XDG spec: absolute only
    assert cache.default_cache_dir() == tmp_path / "home" / ".cache" / "fgraph" / "jax"
    monkeypatch.setenv("FGRAPH_JAX_CACHE", str(tmp_path / "mine"))
    assert cache.default_cache_dir() == tmp_path / "mine"
    assert not cache.cache_disabled()


@pytest.mark.parametrize("value", ["off", "OFF", "0", "false", "none"])
def test_off_switch_leaves_jax_alone(monkeypatch, value):
    import jax

    monkeypatch.setenv("FGRAPH_JAX_CACHE", value)
    before = jax.config.jax_compilation_cache_dir
    assert cache.cache_disabled()
    assert cache.enable_persistent_cache() is None
    assert jax.config.jax_compilation_cache_dir == before


def test_unwritable_default_folder_warns(monkeypatch, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("FGRAPH_JAX_CACHE", str(blocker / "jax"))
    with pytest.warns(UserWarning, match="compilation cache off"):
        assert cache.enable_persistent_cache() is None


@pytest.mark.parametrize("mode", ["library", "cli"])
def test_second_process_loads_the_first_ones_entries(tmp_path, mode):
    folder = tmp_path / "jax-cache"
    env = {"FGRAPH_JAX_CACHE": str(folder)}
    cold = _child(mode, env)
    assert cold["hits"] == 0 and cold["misses"] >= 1
    written = _entries(folder)
    assert written, f"no cache entries in {folder}"
    warm = _child(mode, env)
    assert warm["misses"] == 0
    assert warm["hits"] == cold["misses"]  # every program compiled cold is loaded warm
    assert len(_entries(folder)) == len(written)


def test_cli_off_switch_writes_nothing(tmp_path):
    home = tmp_path / "home"
    out = _child("cli", {"FGRAPH_JAX_CACHE": "off", "HOME": str(home),
                         "XDG_CACHE_HOME": str(tmp_path / "xdg")})
    assert out["hits"] == 0 and out["misses"] == 0
    assert not _entries(tmp_path / "xdg") and not _entries(home)
