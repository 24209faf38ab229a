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
    with pytest.raises(RuntimeError, match=r"'f' failed 2 times"):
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
    assert info["address"].startswith("tls://127.0.0.1:")  # loopback only, TLS
    assert len(info["workers"]) == 2
    assert all(a.startswith("tls://127.0.0.1:") for a in info["workers"])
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


def _attach_and_run(address: str) -> str:
    """What a process without the cluster's credentials gets when it tries to run code on it."""
    from distributed import Client

    try:
        with Client(address, timeout="5s") as client:
            return f"ran: {client.submit(os.getpid).result(timeout=10)}"
    except Exception as err:
        return f"refused: {type(err).__name__}"


def test_embedded_cluster_refuses_a_client_without_its_credentials(
        dask_executor: DaskExecutor) -> None:
    """Before: an unrelated local process attached to the embedded cluster and ran code on a
    worker. Now the cluster speaks TLS with credentials made for it alone; plain TCP and TLS
    without its certificate both fail, from another process as from this one."""
    import concurrent.futures
    import multiprocessing
    import urllib.request

    address = dask_executor.client.scheduler_info()["address"]
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=context) as other:
        for target in (address, address.replace("tls://", "tcp://")):
            outcome = other.submit(_attach_and_run, target).result(timeout=120)
            assert outcome.startswith("refused"), (target, outcome)
    assert dask_executor.client.submit(sum, [1, 2]).result() == 3  # its own client works
    http = dask_executor.cluster.scheduler.http_server
    port = next(iter(http._sockets.values())).getsockname()
    assert port[0] == "127.0.0.1" and port[1] != 8787
    with pytest.raises(urllib.error.HTTPError, match="404"):  # no dashboard unless asked
        urllib.request.urlopen(f"http://127.0.0.1:{port[1]}/status", timeout=5)


def test_a_corrupt_or_truncated_shard_is_named_moved_aside_and_recomputed(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    store = ShardStore(tmp_path / "store")
    clean = LocalExecutor(1).run(_shards(3), store)
    good = store.path("walk-seed=0").read_bytes()
    store.path("walk-seed=1").write_bytes(b"not a zip file")  # raised BadZipFile before
    store.path("walk-seed=2").write_bytes(good[: len(good) // 2])  # truncated
    again = LocalExecutor(1).run(_shards(3), store)
    _assert_same(clean, again)
    err = capsys.readouterr().err
    for key in ("walk-seed=1", "walk-seed=2"):
        assert f"shard {key!r}" in err and "corrupt" in err
        assert (tmp_path / "store" / f"{key}.npz.corrupt").is_file()  # kept for inspection
    assert store.keys() == sorted(s.key for s in _shards(3))


def flaky_shard(seed: int, n: int, sleep: float = 0.0) -> dict:
    if seed == 1:
        raise ArithmeticError("shard 1 always fails")
    return random_walk_shard(seed, n, sleep)


@pytest.mark.parametrize("workers", [1, 2])
def test_one_failing_shard_keeps_the_others_work(tmp_path: Path, workers: int) -> None:
    """Before: the first shard to fail for good raised at once and the shards still running
    were thrown away. Now every other shard finishes and is stored, then the failure is raised
    naming it, and a rerun computes only what is missing."""
    shards = [Shard(f"s{i}", flaky_shard, {"seed": i, "n": 20, "sleep": 0.2 * (i > 1)})
              for i in range(5)]
    store = ShardStore(tmp_path / "store")
    with pytest.raises(RuntimeError, match=r"1 of 5 shards failed .*'s1'.*shard 1 always fails"):
        LocalExecutor(workers, retries=1).run(shards, store)
    assert store.keys() == ["s0", "s2", "s3", "s4"]


def test_files_get_the_users_umask(tmp_path: Path) -> None:
    """Shards, JSON outputs and figures are created 0666 & ~umask (0644 here), not 0600."""
    from fgraph_models.isac.store import write_text_atomic

    old = os.umask(0o022)
    try:
        ShardStore(tmp_path / "s").save("k", {"x": 1})
        write_text_atomic(tmp_path / "t.json", "{}")
    finally:
        os.umask(old)
    for path in (tmp_path / "s" / "k.npz", tmp_path / "t.json"):
        assert (path.stat().st_mode & 0o777) == 0o644, path
