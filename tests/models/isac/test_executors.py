"""Executors: local process pool and Dask give identical results, persist shards, retry."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from fgraph_models.isac.experiments.executors import (
    DaskExecutor,
    LocalExecutor,
    Shard,
    ShardStore,
    make_executor,
)
from fgraph_models.isac.store import write_json_atomic


def random_walk_shard(seed: int, n: int, sleep: float = 0.0) -> dict:
    """A deterministic shard: statistics of a seeded random walk."""
    time.sleep(sleep)
    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.standard_normal(n))
    return {"seed": seed, "mean": float(walk.mean()), "walk": walk, "tag": f"s{seed}"}


def die_once_shard(seed: int, n: int, marker: str) -> dict:
    """Kills its own worker process the first time it runs (a worker lost mid-shard)."""
    path = Path(marker)
    if not path.exists():
        path.write_text("killed")
        os.kill(os.getpid(), signal.SIGKILL)
    return random_walk_shard(seed, n)


def fail_shard(seed: int) -> dict:
    raise ArithmeticError(f"always fails {seed}")


def _shards(n_shards: int = 6, sleep: float = 0.0) -> list[Shard]:
    return [Shard(f"walk-seed={s}", random_walk_shard, {"seed": s, "n": 50, "sleep": sleep})
            for s in range(n_shards)]


def _assert_same(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for key in a:
        assert a[key]["mean"] == b[key]["mean"]
        assert a[key]["tag"] == b[key]["tag"]
        np.testing.assert_array_equal(a[key]["walk"], b[key]["walk"])


def test_store_roundtrip_is_exact_and_atomic(tmp_path: Path) -> None:
    store = ShardStore(tmp_path / "shards")
    result = random_walk_shard(3, 20)
    result["nested"] = {"x": [1.0 / 3.0, np.float64(2.5)], "nan": float("nan")}
    store.save("a", result)
    back = store.load("a")
    assert back["mean"] == result["mean"]
    assert back["nested"]["x"] == [1.0 / 3.0, 2.5]
    assert np.isnan(back["nested"]["nan"])
    np.testing.assert_array_equal(back["walk"], result["walk"])
    assert [p.name for p in (tmp_path / "shards").iterdir()] == ["a.npz"]  # no temp file left
    (tmp_path / "shards" / "b.npz").write_bytes(b"garbage")
    with pytest.raises(ValueError, match=r"b\.npz is corrupt"):
        store.load("b")


def test_bad_input_is_named(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="shard key 'a/b'"):
        Shard("a/b", random_walk_shard)
    with pytest.raises(ValueError, match="appears twice"):
        LocalExecutor(1).run([Shard("x", random_walk_shard, {"seed": 0, "n": 2})] * 2)
    with pytest.raises(ValueError, match="executor 'spark'"):
        make_executor("spark")
    with pytest.raises(ValueError, match="--scheduler needs --executor dask"):
        make_executor("local", scheduler="tcp://127.0.0.1:1")
    with pytest.raises(RuntimeError, match="shard 'f' failed 2 times"):
        LocalExecutor(1, retries=1).run([Shard("f", fail_shard, {"seed": 1})])
    write_json_atomic(tmp_path / "x.json", {"a": np.float64(1.5)})
    assert (tmp_path / "x.json").read_text().strip() == '{\n  "a": 1.5\n}'


def test_local_pool_matches_serial_and_resumes(tmp_path: Path) -> None:
    serial = LocalExecutor(1).run(_shards())
    store = ShardStore(tmp_path / "store")
    first = LocalExecutor(1).run(_shards()[:3], store)  # an "interrupted" run: half the shards
    assert store.keys() == sorted(first)
    mtimes = {k: store.path(k).stat().st_mtime_ns for k in store.keys()}
    calls = []
    pooled = LocalExecutor(2).run(_shards(), store, progress=lambda d, t: calls.append((d, t)))
    _assert_same(serial, pooled)
    assert calls[0] == (3, 6) and calls[-1] == (6, 6)  # resumed: 3 loaded, 3 computed
    assert {k: store.path(k).stat().st_mtime_ns for k in mtimes} == mtimes  # not recomputed


def test_local_pool_retries_a_killed_worker(tmp_path: Path) -> None:
    shards = _shards(4)
    shards[1] = Shard("walk-seed=1", die_once_shard,
                      {"seed": 1, "n": 50, "marker": str(tmp_path / "marker")})
    store = ShardStore(tmp_path / "store")
    out = LocalExecutor(2).run(shards, store)
    assert (tmp_path / "marker").exists()  # the worker really died once
    _assert_same(LocalExecutor(1).run(_shards(4)), out)
    assert store.keys() == sorted(s.key for s in shards)


@pytest.fixture(scope="module")
def dask_executor():
    pytest.importorskip("distributed")
    executor = DaskExecutor(workers=2)
    yield executor
    executor.close()


def test_dask_matches_local_exactly(dask_executor: DaskExecutor, tmp_path: Path) -> None:
    info = dask_executor.client.scheduler_info()
    assert info["address"].startswith("tcp://127.0.0.1:")  # loopback only
    assert len(info["workers"]) == 2
    assert all(a.startswith("tcp://127.0.0.1:") for a in info["workers"])
    dashboard = dask_executor.cluster.scheduler.http_server.address
    assert dashboard == "127.0.0.1"
    local = LocalExecutor(2).run(_shards(8))
    dask = dask_executor.run(_shards(8), ShardStore(tmp_path / "store"))
    _assert_same(local, dask)


def test_dask_survives_killed_workers(dask_executor: DaskExecutor, tmp_path: Path) -> None:
    """One worker dies inside a shard, another is killed from outside mid-sweep."""
    shards = _shards(10, sleep=0.3)
    shards[2] = Shard("walk-seed=2", die_once_shard,
                      {"seed": 2, "n": 50, "marker": str(tmp_path / "marker")})
    store = ShardStore(tmp_path / "store")
    killed = []

    def progress(done: int, total: int) -> None:
        if done == 3 and not killed:
            pid = next(iter(dask_executor.worker_pids().values()))
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    out = dask_executor.run(shards, store, progress=progress)
    assert killed and (tmp_path / "marker").exists()
    assert store.keys() == sorted(s.key for s in shards)  # nothing lost
    _assert_same(LocalExecutor(1).run(_shards(10)), out)
