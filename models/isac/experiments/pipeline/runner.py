"""The pipeline runner: content-keyed stage artifacts, skipping, resuming, one progress bar.

Each :class:`Stage` reads some sections of the pipeline configuration and the outputs of the
stages it depends on. Its **key** is the hash of exactly that: its name and version, those
configuration sections, the fingerprint of the code it runs (the source of the stage's own
module and of the modules named in ``Stage.code`` with everything they import, see
:mod:`fgraph_models.isac.experiments.fingerprint`) and the keys of its upstream stages (so a
change anywhere upstream invalidates everything downstream, and nothing else). Its outputs live in
``RUN/stages/NAME/KEY/``, and a ``MANIFEST.json`` written last (atomically) marks the stage
complete. A rerun

- **skips** a stage whose manifest exists with the same key and whose outputs are intact;
- **resumes** a stage without a manifest in the same folder: the stage keeps its partial work
  there (completed shards in a :class:`~fgraph_models.isac.experiments.executors.ShardStore`, the
  dataset writer's committed chunks, the trainer's checkpoints) and carries on from it;
- **recomputes** a stage whose code changed: its key is new, so nothing of the old folder is
  reused, and a line on stderr names the folder of the earlier (finished or interrupted) run
  with the same settings and says that its code changed;
- treats a manifest that cannot be read as missing (named on stderr, moved aside).

Outputs named in ``Stage.publish`` are copied (atomically) into ``RUN/`` under fixed names
(``table.json``, ``horizon.json``, ``evaluation.json``, ``report.md`` ...). ``RUN/pipeline.json``
records what ran, what was skipped, the keys and the wall times.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from fgraph_models.isac.experiments.executors import Executor, LocalExecutor, ShardStore
from fgraph_models.isac.experiments.fingerprint import code_fingerprint, file_fingerprint
from fgraph_models.isac.experiments.pipeline.hashing import config_hash, file_sha256
from fgraph_models.isac.store import atomic_path, set_aside, write_json_atomic

MANIFEST = "MANIFEST.json"
#: Written when a stage starts (its key, settings hash and code fingerprint), so that a later
#: run can tell that an interrupted stage's code has changed since.
STARTED = "STARTED.json"
VERSIONED_PACKAGES = ("numpy", "scipy", "torch", "sionna-rt", "mitsuba", "drjit", "h5py",
                      "dask", "distributed", "pandas", "matplotlib", "fgraph")


@dataclass
class StageContext:
    """What a stage function sees.

    Attributes:
        name: the stage's name.
        config: the full pipeline configuration (read only the sections the stage declares).
        work_dir: the stage's own folder, ``RUN/stages/NAME/KEY/``; partial work kept here
            survives an interruption.
        inputs: upstream stage name → its (complete) work folder.
        run_dir: the run folder ``RUN``.
        executor: where sharded work runs.
        key: the stage's key.
    """

    name: str
    config: Mapping[str, Any]
    work_dir: Path
    inputs: dict[str, Path]
    run_dir: Path
    executor: Executor
    key: str
    _progress: Callable[[float], None] = field(repr=False, default=lambda fraction: None)

    def progress(self, done: float, total: float) -> None:
        """Reports the stage's progress (``done`` of ``total`` units) to the pipeline's bar."""
        self._progress(min(max(done / total, 0.0), 1.0) if total else 1.0)

    def shard_store(self, name: str = "shards") -> ShardStore:
        """A shard store inside the work folder (resumes across interruptions)."""
        return ShardStore(self.work_dir / name)

    def run_shards(self, shards: Sequence[Any], name: str = "shards") -> dict[str, Any]:
        """Runs ``shards`` on the pipeline's executor, persisted in :meth:`shard_store`."""
        return self.executor.run(shards, self.shard_store(name), progress=self.progress)


@dataclass(frozen=True)
class Stage:
    """One pipeline stage.

    Attributes:
        name: unique name (also the folder name).
        run: ``run(ctx) -> summary`` writes its outputs into ``ctx.work_dir``; the returned
            JSON-able mapping is kept in the manifest.
        depends: upstream stages (those disabled by the configuration are left out).
        sections: the configuration keys it reads (part of its key).
        outputs: files it must leave in ``work_dir`` (checked before the manifest is written).
        publish: outputs copied into the run folder under the same names.
        version: part of its key (the code is fingerprinted, see ``code``; bump it for a change
            the source does not show, such as a new version of the data it reads).
        code: the modules whose source (with everything they import) the stage's results
            depend on, or ``code(config)`` giving them; the source of the module defining
            ``run`` always counts. Name the modules chosen by name at run time (a sensor).
        weight: its share of the pipeline's progress bar.
        enabled: ``enabled(config)``; a disabled stage is neither run nor reported.
        resolve: ``resolve(config)`` → the fully resolved settings the stage runs with (preset
            defaults filled in by the wrapped module); hashed instead of the raw sections, so
            that a changed default upstream changes the key too.
    """

    name: str
    run: Callable[[StageContext], Mapping[str, Any] | None]
    depends: tuple[str, ...] = ()
    sections: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    publish: tuple[str, ...] = ()
    version: int = 1
    weight: float = 1.0
    enabled: Callable[[Mapping[str, Any]], bool] = field(default=lambda config: True)
    resolve: Callable[[Mapping[str, Any]], Mapping[str, Any]] | None = None
    code: Sequence[str] | Callable[[Mapping[str, Any]], Sequence[str]] = ()

    def code_fingerprint(self, config: Mapping[str, Any]) -> str:
        """The fingerprint of the code this stage runs under ``config``."""
        modules = self.code(config) if callable(self.code) else self.code
        return code_fingerprint(modules) + file_fingerprint(self.run.__module__)

    def settings(self, config: Mapping[str, Any]) -> dict[str, Any]:
        """What the stage's key hashes: its sections, resolved when it has ``resolve``."""
        missing = [s for s in self.sections if s not in config]
        if missing:
            raise ValueError(f"stage {self.name!r} reads configuration {missing} that is absent")
        if self.resolve is not None:
            return dict(self.resolve(config))
        return {s: config[s] for s in self.sections}

    def __post_init__(self) -> None:
        missing = [p for p in self.publish if p not in self.outputs]
        if missing:
            raise ValueError(f"stage {self.name!r} publishes {missing} which are not outputs")


@dataclass
class StageRecord:
    name: str
    key: str
    status: str  # "ran" or "skipped"
    wall_s: float
    work_dir: str


@dataclass
class PipelineResult:
    run_dir: Path
    records: dict[str, StageRecord]

    @property
    def ran(self) -> list[str]:
        return [n for n, r in self.records.items() if r.status == "ran"]

    @property
    def skipped(self) -> list[str]:
        return [n for n, r in self.records.items() if r.status == "skipped"]


def package_versions() -> dict[str, str]:
    """Python, platform, CPU and the versions of the packages results depend on."""
    out = {"python": sys.version.split()[0], "platform": platform.platform(),
           "machine": _cpu_name(), "cpu_count": str(os.cpu_count())}
    for name in VERSIONED_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def order_stages(stages: Sequence[Stage], config: Mapping[str, Any]) -> list[Stage]:
    """The enabled stages in dependency order.

    Raises:
        ValueError: a duplicate name, an unknown dependency, or a cycle.
    """
    by_name: dict[str, Stage] = {}
    for stage in stages:
        if stage.name in by_name:
            raise ValueError(f"stage {stage.name!r} is declared twice")
        by_name[stage.name] = stage
    for stage in stages:
        for dep in stage.depends:
            if dep not in by_name:
                raise ValueError(f"stage {stage.name!r} depends on unknown stage {dep!r}")
    ordered: list[Stage] = []
    state: dict[str, int] = {}

    def visit(name: str, chain: tuple[str, ...]) -> None:
        if state.get(name) == 2:
            return
        if state.get(name) == 1:
            raise ValueError(f"stage dependencies form a cycle: {' -> '.join((*chain, name))}")
        state[name] = 1
        for dep in by_name[name].depends:
            visit(dep, (*chain, name))
        state[name] = 2
        ordered.append(by_name[name])

    for stage in stages:
        visit(stage.name, ())
    return [s for s in ordered if s.enabled(config)]


def stage_keys(stages: Sequence[Stage], config: Mapping[str, Any]) -> dict[str, str]:
    """Each enabled stage's key (see the module docstring)."""
    keys: dict[str, str] = {}
    for stage in order_stages(stages, config):
        keys[stage.name] = config_hash({
            **_identity(stage, config, keys),
            "code": stage.code_fingerprint(config),
        })
    return keys


def _identity(stage: Stage, config: Mapping[str, Any], keys: Mapping[str, str]) -> dict:
    """What a stage's key hashes, less its code."""
    return {"stage": stage.name, "version": stage.version, "config": stage.settings(config),
            "upstream": {d: keys[d] for d in stage.depends if d in keys}}


def _announce_code_change(stage: Stage, stage_dir: Path, key: str, identity: str,
                          code: str) -> None:
    """Says on stderr when an earlier run of ``stage`` with the same settings and upstream
    ran other code: its results are not reused (its folder has another key)."""
    if not stage_dir.is_dir():
        return
    for folder in sorted(p for p in stage_dir.iterdir() if p.is_dir() and p.name != key):
        for name, what in ((MANIFEST, "the finished run"), (STARTED, "the interrupted run")):
            try:
                info = json.loads((folder / name).read_text())
            except (OSError, ValueError):
                continue
            if info.get("identity") == identity and info.get("code") not in (None, code):
                print(f"stage {stage.name!r}: code changed since {what} in {folder} (code "
                      f"{info.get('code')} -> {code}); recomputing, not reusing its results",
                      file=sys.stderr)
                return


def _manifest_ok(work_dir: Path, key: str, stage: Stage) -> dict[str, Any] | None:
    path = work_dir / MANIFEST
    if not path.is_file():
        return None
    try:
        manifest = json.loads(path.read_text())
        if not isinstance(manifest, dict):
            raise ValueError(f"holds {type(manifest).__name__}, not an object")
    except (OSError, ValueError) as err:
        set_aside(path, f"stage {stage.name!r}: manifest {path}", f"unreadable ({err})",
                  "running the stage again")
        return None
    if manifest.get("key") != key:
        return None
    for name, info in manifest.get("outputs", {}).items():
        file = work_dir / name
        if not file.is_file() or file.stat().st_size != info["size"]:
            return None
        if "sha256" in info and file_sha256(file) != info["sha256"]:
            return None
    return manifest


def _publish(work_dir: Path, run_dir: Path, names: Sequence[str]) -> None:
    for name in names:
        source, target = work_dir / name, run_dir / name
        if target.is_file() and file_sha256(target) == file_sha256(source):
            continue
        with atomic_path(target) as tmp:
            shutil.copyfile(source, tmp)


class _Bar:
    """One tqdm bar for the whole pipeline, in units of stage weight."""

    def __init__(self, stages: Sequence[Stage], enabled: bool) -> None:
        self.total = sum(s.weight for s in stages) or 1.0
        self.base = 0.0
        self.bar = tqdm(total=100, unit="%", disable=not enabled, desc="reproduce",
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining}")

    def start(self, stage: Stage, status: str) -> Callable[[float], None]:
        self.bar.set_description_str(f"reproduce [{stage.name}: {status}]")

        def update(fraction: float) -> None:
            self.bar.n = round(100 * (self.base + stage.weight * fraction) / self.total, 2)
            self.bar.refresh()

        return update

    def finish(self, stage: Stage) -> None:
        self.base += stage.weight
        self.bar.n = round(100 * self.base / self.total, 2)
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()


def run_pipeline(config: Mapping[str, Any], run_dir: str | os.PathLike[str],
                 stages: Sequence[Stage], *, executor: Executor | None = None,
                 force: Sequence[str] = (), progress: bool = True) -> PipelineResult:
    """Runs the enabled ``stages`` in dependency order into ``run_dir``.

    Args:
        config: the pipeline configuration (see
        :mod:`fgraph_models.isac.experiments.pipeline.presets`).
        run_dir: the run folder; created if absent.
        stages: the stage definitions
            (:data:`fgraph_models.isac.experiments.pipeline.stages.STAGES`).
        executor: where sharded work runs (default: a local process pool).
        force: stage names to run again from scratch even when current (their partial work is
            discarded too; downstream stages follow only if the outputs change).
        progress: show the pipeline's progress bar.

    Raises:
        ValueError: a stage that finished without writing a declared output, naming both.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    ordered = order_stages(stages, config)
    unknown = [f for f in force if f not in {s.name for s in stages}]
    if unknown:
        raise ValueError(f"force names unknown stages {unknown}")
    keys = stage_keys(stages, config)
    own_executor = executor is None
    executor = executor or LocalExecutor()
    bar = _Bar(ordered, progress)
    records: dict[str, StageRecord] = {}
    try:
        for stage in ordered:
            work_dir = run_dir / "stages" / stage.name / keys[stage.name]
            manifest = None if stage.name in force else _manifest_ok(work_dir, keys[stage.name],
                                                                      stage)
            if manifest is not None:
                bar.start(stage, "current")
                _publish(work_dir, run_dir, stage.publish)
                records[stage.name] = StageRecord(stage.name, keys[stage.name], "skipped",
                                                  float(manifest["wall_s"]), str(work_dir))
                bar.finish(stage)
                continue
            if stage.name in force and work_dir.exists():
                shutil.rmtree(work_dir)  # forced: no partial work is reused either
            identity = config_hash(_identity(stage, config, keys))
            code = stage.code_fingerprint(config)
            _announce_code_change(stage, work_dir.parent, keys[stage.name], identity, code)
            work_dir.mkdir(parents=True, exist_ok=True)
            write_json_atomic(work_dir / STARTED, {"stage": stage.name, "key": keys[stage.name],
                                                   "identity": identity, "code": code})
            ctx = StageContext(
                name=stage.name, config=config, work_dir=work_dir,
                inputs={d: run_dir / "stages" / d / keys[d] for d in stage.depends if d in keys},
                run_dir=run_dir, executor=executor, key=keys[stage.name],
                _progress=bar.start(stage, "running"))
            started = time.perf_counter()
            summary = stage.run(ctx) or {}
            wall = time.perf_counter() - started
            missing = [o for o in stage.outputs if not (work_dir / o).is_file()]
            if missing:
                raise ValueError(f"stage {stage.name!r} did not write its outputs {missing} "
                                 f"in {work_dir}")
            outputs = {}
            for name in stage.outputs:
                info: dict[str, Any] = {"size": (work_dir / name).stat().st_size}
                if name in stage.publish:
                    info["sha256"] = file_sha256(work_dir / name)
                outputs[name] = info
            write_json_atomic(work_dir / MANIFEST, {
                "stage": stage.name, "key": keys[stage.name], "version": stage.version,
                "identity": identity, "code": code,
                "config": stage.settings(config),
                "upstream": {d: keys[d] for d in stage.depends if d in keys},
                "outputs": outputs, "summary": dict(summary), "wall_s": wall,
                "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "executor": executor.name, "versions": package_versions(),
            })
            _publish(work_dir, run_dir, stage.publish)
            records[stage.name] = StageRecord(stage.name, keys[stage.name], "ran", wall,
                                              str(work_dir))
            bar.finish(stage)
    finally:
        bar.close()
        if own_executor:
            executor.close()
    write_json_atomic(run_dir / "pipeline.json", {
        "config": config, "stages": {n: dataclasses.asdict(r) for n, r in records.items()},
        "total_wall_s": sum(r.wall_s for r in records.values()),
    })
    return PipelineResult(run_dir, records)


def read_manifest(work_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """The manifest of a completed stage folder.

    Raises:
        ValueError: the folder holds no manifest (the stage did not complete).
    """
    path = Path(work_dir) / MANIFEST
    if not path.is_file():
        raise ValueError(f"stage folder {work_dir} has no {MANIFEST}: the stage did not complete")
    return json.loads(path.read_text())
