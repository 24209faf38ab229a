"""Executors for sharded work: a local process pool (default) and Dask (``dask.distributed``).

Work is a list of :class:`Shard` objects, each a top-level (picklable) function with keyword
arguments and a unique key. Shard functions must be deterministic in their arguments (seeds are
arguments), so any executor gives exactly the same results. Results are dicts of numpy arrays
and JSON values.

Completed shards are persisted in a :class:`ShardStore` as soon as they arrive, each written
atomically (:mod:`fgraph_models.isac.store`). A rerun loads them instead of computing them
again, so an interrupted run resumes with nothing lost and nothing done twice. A shard whose
worker dies (or whose function raises) is retried up to ``retries`` times:

- ``LocalExecutor``: a dead worker breaks the process pool; the pool is rebuilt and every shard
  not yet persisted is resubmitted.
- ``DaskExecutor``: the scheduler reschedules the tasks of a dead worker (its nanny restarts
  it); results are gathered one by one as they complete, so a completed shard is never lost.
  With no scheduler address an embedded ``LocalCluster`` starts, listening on 127.0.0.1 only.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

# Re-exported: shards and their store are part of this module's API.
from fgraph_models.isac.experiments.shards import (
    CorruptShardError,
    NullStore,
    Result,
    Shard,
    ShardStore,
    check_unique_keys,
)
from fgraph_models.isac.system_deps import SystemDependencyError, system_hint

Progress = Callable[[int, int], None]

SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def _call(fn: Callable[..., Result], kwargs: Mapping[str, Any]) -> Result:
    return fn(**kwargs)


def _exit_with_parent(parent: int, interval: float = 1.0) -> None:
    """Pool-worker initialiser: end this worker when the process that started it is gone.

    A ``SIGKILL``-ed parent cannot shut its pool down; without this its workers would linger.
    """
    import threading

    def watch() -> None:
        while True:
            time.sleep(interval)
            if os.getppid() != parent:
                os._exit(0)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


@contextlib.contextmanager
def _env(values: Mapping[str, str]) -> Iterator[None]:
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class Executor:
    """Runs shards, persisting each completed one; subclasses implement :meth:`_execute`."""

    retries: int = 2
    name: str = "executor"

    def run(self, shards: Sequence[Shard], store: ShardStore | None = None,
            progress: Progress | None = None) -> dict[str, Result]:
        """Results of all ``shards`` by key, computing only those not already in ``store``.

        ``progress(done, total)`` is called once at the start and after every completed shard.

        A stored result that cannot be read back is moved aside (named on stderr) and
        recomputed. A shard that fails for good does not stop the others: every shard that
        can finish is computed and stored first, then the failures are raised together.

        Raises:
            ValueError: duplicate shard keys.
            RuntimeError: shards still failing after ``retries`` retries (naming each).
        """
        check_unique_keys(shards)
        store = store if store is not None else NullStore()
        results: dict[str, Result] = {}
        todo = []
        for shard in shards:
            if store.has(shard.key):
                try:
                    results[shard.key] = store.load(shard.key)
                    continue
                except CorruptShardError as err:
                    store.set_aside(shard.key, str(err))
            todo.append(shard)
        total = len(shards)
        if progress:
            progress(len(results), total)

        def completed(key: str, result: Result) -> None:
            store.save(key, result)
            results[key] = result
            if progress:
                progress(len(results), total)

        failures: dict[str, BaseException] = {}
        if todo:
            self._execute(todo, completed, failures)
        if failures:
            hints = {system_hint(err) for err in failures.values()} - {""}
            if hints:  # the same missing package behind them: say that, in one line
                raise SystemDependencyError(
                    f"{len(failures)} of {total} shards failed{sorted(hints)[0]}") \
                    from next(iter(failures.values()))
            names = "; ".join(f"{key!r} {err}" for key, err in failures.items())
            raise RuntimeError(f"{len(failures)} of {total} shards failed after "
                               f"{self.retries} retries ({names}); the {len(results)} that "
                               "finished are stored, a rerun computes only the rest") \
                from next(iter(failures.values()))
        return {shard.key: results[shard.key] for shard in shards}

    def _execute(self, shards: list[Shard], completed: Callable[[str, Result], None],
                 failures: dict[str, BaseException]) -> None:
        """Runs ``shards``, calling ``completed`` for each result and recording in
        ``failures`` each shard that still fails after the retries."""
        raise NotImplementedError

    def close(self) -> None:
        """Releases workers (a no-op where there are none)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LocalExecutor(Executor):
    """A process pool on this machine (``workers`` processes; ``1`` runs in-process).

    Worker processes are started with ``spawn`` and single-threaded BLAS, so that ``workers``
    processes use ``workers`` cores. The pool lives until :meth:`close` (or the end of a
    ``with`` block), so consecutive runs reuse warm workers.
    """

    name = "local"

    def __init__(self, workers: int | None = None, retries: int = 2,
                 mp_context: str = "spawn") -> None:
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self.workers = workers or os.cpu_count() or 1
        self.retries = retries
        self.mp_context = mp_context
        self._executor: cf.ProcessPoolExecutor | None = None

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    def _execute(self, shards: list[Shard], completed: Callable[[str, Result], None],
                 failures: dict[str, BaseException]) -> None:
        attempts = dict.fromkeys((s.key for s in shards), 0)
        pending = list(shards)
        if self.workers == 1:
            for shard in pending:
                while True:
                    try:
                        result = _call(shard.fn, shard.kwargs)
                        break
                    except Exception as err:
                        if not self._count_failure(shard, attempts, err, failures):
                            result = None
                            break
                if result is not None:
                    completed(shard.key, result)
            return
        while pending:
            pending = self._on_pool(pending, attempts, completed, failures)

    def _pool(self) -> cf.ProcessPoolExecutor:
        """The worker pool, started on first use and kept across runs (workers keep their
        caches, e.g. a loaded scene) until :meth:`close` or until a worker dies."""
        if self._executor is None:
            context = multiprocessing.get_context(self.mp_context)
            with _env(SINGLE_THREAD_ENV):
                self._executor = cf.ProcessPoolExecutor(
                    max_workers=self.workers, mp_context=context,
                    initializer=_exit_with_parent, initargs=(os.getpid(),))
                # spawn the workers now, while the environment holds the thread limits
                for future in [self._executor.submit(os.getpid) for _ in range(self.workers)]:
                    future.result()
        return self._executor

    def _on_pool(self, pending: list[Shard], attempts: dict[str, int],
                 completed: Callable[[str, Result], None],
                 failures: dict[str, BaseException]) -> list[Shard]:
        """Runs ``pending``; returns the shards to run again on a new pool after a crash."""
        again: list[Shard] = []
        pool = self._pool()
        futures = {pool.submit(_call, s.fn, dict(s.kwargs)): s for s in pending}
        broken = False
        while futures:
            done, _ = cf.wait(futures, return_when=cf.FIRST_COMPLETED)
            for future in done:
                shard = futures.pop(future)
                try:
                    result = future.result()
                except cf.process.BrokenProcessPool as err:
                    broken = True
                    if self._count_failure(shard, attempts, err, failures):
                        again.append(shard)
                    continue
                except Exception as err:
                    if not self._count_failure(shard, attempts, err, failures):
                        continue
                    if broken:
                        again.append(shard)
                    else:
                        futures[pool.submit(_call, shard.fn, dict(shard.kwargs))] = shard
                    continue
                completed(shard.key, result)
        if broken:
            self.close()
        return again

    def _count_failure(self, shard: Shard, attempts: dict[str, int], err: BaseException,
                       failures: dict[str, BaseException]) -> bool:
        """Counts a failed attempt; ``True`` if the shard may be tried again, else it is
        recorded in ``failures`` (with the cause named where one is known)."""
        attempts[shard.key] += 1
        if attempts[shard.key] <= self.retries:
            return True
        failures[shard.key] = RuntimeError(
            f"failed {attempts[shard.key]} times (last: {err!r}){system_hint(err)}")
        return False


class DaskExecutor(Executor):
    """Shards as ``dask.distributed`` tasks.

    Args:
        scheduler: address of a running scheduler (``tcp://host:8786`` or ``tls://host:8786``);
            ``None`` starts an embedded ``LocalCluster`` of ``workers`` single-threaded worker
            processes listening on 127.0.0.1 only.
        workers: size of the embedded cluster (ignored with ``scheduler``).
        dashboard: serve the embedded cluster's dashboard on 127.0.0.1 (off by default).
        retries: task retries on an exception; tasks of dead workers are rescheduled by the
            scheduler (up to ``distributed.scheduler.allowed-failures`` times).
        security: a ``distributed.security.Security`` (TLS) for a shared cluster.

    The embedded cluster listens on 127.0.0.1 only and speaks TLS with credentials made for
    it alone (``security=True``: a temporary CA and certificates held in memory), so another
    local process cannot attach to it or run code on its workers.
    """

    name = "dask"

    def __init__(self, scheduler: str | None = None, workers: int = 2, retries: int = 2,
                 security: Any = None, dashboard: bool = False) -> None:
        from distributed import Client, LocalCluster

        self.retries = retries
        self.cluster = None
        if scheduler is None:
            try:
                import cryptography  # noqa: F401  (LocalCluster(security=True) needs it)
            except ModuleNotFoundError as err:
                raise RuntimeError(
                    "the embedded Dask cluster needs the 'cryptography' package for its "
                    "temporary TLS credentials: pip install 'fgraph[scale]'") from err
            self.cluster = LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                protocol="tls", security=True,
                dashboard_address="127.0.0.1:0" if dashboard else None,
                # without the dashboard the scheduler still answers /health and /metrics:
                # on a free loopback port, not the fixed 8787
                scheduler_kwargs={} if dashboard else {"dashboard_address": "127.0.0.1:0"},
                env=dict(SINGLE_THREAD_ENV), silence_logs=40)
            self.client = Client(self.cluster)
        else:
            self.client = Client(scheduler, security=security, timeout="30s")

    def worker_pids(self) -> dict[str, int]:
        """Worker address → process id (handy for killing one in tests)."""
        return self.client.run(os.getpid)

    def _execute(self, shards: list[Shard], completed: Callable[[str, Result], None],
                 failures: dict[str, BaseException]) -> None:
        from distributed import as_completed

        token = f"{os.getpid()}-{time.time_ns()}"
        futures = {
            self.client.submit(_call, s.fn, dict(s.kwargs), key=f"{s.key}-{token}",
                               pure=False, retries=self.retries): s
            for s in shards
        }
        for future in as_completed(futures):
            shard = futures[future]
            try:
                result = future.result()
            except Exception as err:
                failures[shard.key] = RuntimeError(f"failed on the Dask cluster: {err!r}"
                                                   f"{system_hint(err)}")
                continue
            completed(shard.key, result)
            future.release()

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_executor(kind: str = "local", *, workers: int | None = None,
                  scheduler: str | None = None, security: Any = None,
                  retries: int = 2, dashboard: bool = False) -> Executor:
    """``local`` (process pool) or ``dask`` (``scheduler`` address, or an embedded cluster).

    Raises:
        ValueError: an unknown ``kind``, or a scheduler address given to the local executor.
    """
    if kind == "local":
        if scheduler is not None:
            raise ValueError("--scheduler needs --executor dask")
        return LocalExecutor(workers=workers, retries=retries)
    if kind == "dask":
        return DaskExecutor(scheduler=scheduler, workers=workers or 2, retries=retries,
                            security=security, dashboard=dashboard)
    raise ValueError(f"executor {kind!r} is unknown; choose 'local' or 'dask'")


def tls_security(ca_file: str, cert: str, key: str) -> Any:
    """A ``distributed.security.Security`` for a TLS-secured cluster (files must exist).

    Raises:
        ValueError: a missing certificate or key file, naming it.
    """
    from distributed.security import Security

    for label, path in (("--tls-ca-file", ca_file), ("--tls-cert", cert), ("--tls-key", key)):
        if not Path(path).is_file():
            raise ValueError(f"{label} {path} does not exist")
    return Security(tls_ca_file=ca_file, tls_client_cert=cert, tls_client_key=key,
                    require_encryption=True)
