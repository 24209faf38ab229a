"""The dataset stage of ``isac reproduce``: ray tracing, locally or sharded by position chunks.

With the local executor and ``threads`` unset,
:func:`fgraph_models.isac.radio.dataset.generate_dataset` traces its chunks itself (one PathSolver
call per chunk, all cores). With Dask, or with ``threads = 1`` (the ``quick`` and ``tiny``
presets), the chunks become shards traced on the executor's workers (the local pool runs one
single-threaded worker per core); each finished chunk is committed into the dataset module's own
work folder, so both paths resume from the same files and assemble the same ``channels.h5`` (bit
for bit with ``threads = 1``, tested).
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from typing import Any

from fgraph_models.isac.experiments.pipeline.runner import Stage, StageContext


def _raytraced(config: Mapping[str, Any]) -> bool:
    return config.get("sensor") == "raytraced"


def dataset_settings(config: Mapping[str, Any]) -> dict[str, Any]:
    """Sizes, scene/solver settings, chunk size, seed and threads of the dataset stage.

    ``dataset.scene`` overrides :class:`~fgraph_models.isac.radio.scene.SceneConfig` fields
    (another Sionna scene, BS position, array size …); the ray-traced sensor of the closed loop
    then reads the same settings back from the dataset's metadata.
    """
    import dataclasses
    from dataclasses import replace

    from fgraph_models.isac.radio.dataset_presets import get_preset
    from fgraph_models.isac.radio.scene import SceneConfig

    section = config["dataset"]
    base = get_preset(section["preset"])
    sizes = base.sizes if section.get("positions") is None else base.scaled(section["positions"])
    spp = section.get("samples_per_src") or base.samples_per_src
    fields = {f.name for f in dataclasses.fields(SceneConfig)} - {"region"}
    unknown = sorted(set(section.get("scene") or {}) - fields)
    if unknown:
        raise ValueError(f"dataset.scene: unknown SceneConfig fields {unknown}; "
                         f"known: {sorted(fields)}")
    overrides = {k: (tuple(v) if isinstance(v, list) else v)
                 for k, v in (section.get("scene") or {}).items()}
    scene = replace(SceneConfig(), **overrides, samples_per_src=int(spp))
    return {"seed": config["seed"], "sizes": sizes, "scene": scene.to_metadata(),
            "chunk_size": int(section.get("chunk_size") or base.chunk_size),
            "threads": section.get("threads")}


def run_dataset(ctx: StageContext) -> dict[str, Any]:
    """Traces ``channels.h5`` (see the module docstring)."""
    from fgraph_models.isac.radio.dataset import generate_dataset
    from fgraph_models.isac.radio.scene import SceneConfig

    settings = dataset_settings(ctx.config)
    scene = _scene_config(SceneConfig, settings["scene"])
    if ctx.executor.name == "dask" or settings["threads"] == 1:
        # chunks as shards: Dask workers, or the local pool's single-threaded workers side by
        # side (one LLVM thread each: bitwise deterministic tracing at the speed of all cores)
        _trace_chunks_on_executor(ctx, settings, scene)
    with _watch_chunks(ctx, settings):
        path = generate_dataset(ctx.work_dir, settings["sizes"], settings["seed"], config=scene,
                                chunk_size=settings["chunk_size"], progress=False,
                                threads=settings["threads"])
    ctx.progress(1, 1)
    return {"file": path.name, "sizes": settings["sizes"],
            "seeds": {"position draw": settings["seed"]}}


def _scene_config(cls: Any, meta: Mapping[str, Any]) -> Any:
    import dataclasses

    from fgraph_models.isac.radio.scene import SamplingRegion

    fields = {f.name for f in dataclasses.fields(cls)}
    values = {k: (tuple(v) if isinstance(v, list) else v) for k, v in meta.items()
              if k in fields and k != "region"}
    x0, x1, y0, y1 = meta["region"]
    return cls(**values, region=SamplingRegion(x_min=x0, x_max=x1, y_min=y0, y_max=y1))


class _watch_chunks:
    """Reports the dataset's committed chunk files to the progress bar from a thread."""

    def __init__(self, ctx: StageContext, settings: Mapping[str, Any]) -> None:
        from fgraph_models.isac.radio.dataset import WORK_DIR_NAME

        self.ctx, self.work = ctx, ctx.work_dir / WORK_DIR_NAME
        total = sum(settings["sizes"].values())
        self.n_chunks = -(-total // settings["chunk_size"])
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        while not self.stop.wait(1.0):
            done = len(list(self.work.glob("chunk_*.npy"))) if self.work.is_dir() else 0
            self.ctx.progress(done, self.n_chunks + 1)

    def __enter__(self) -> _watch_chunks:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join()


def trace_chunk(positions: Any, scene: Any, threads: int | None) -> dict[str, Any]:
    """Shard function: the noiseless CFR of one chunk of positions (one PathSolver call)."""
    from fgraph_models.isac.radio.channels import trace_cfr

    return {"cfr": trace_cfr(_canyon(scene, threads), positions)}


_CANYONS: dict[str, Any] = {}


def _canyon(scene: Any, threads: int | None) -> Any:
    from fgraph_models.isac.experiments.pipeline.hashing import config_hash
    from fgraph_models.isac.radio.scene import StreetCanyon, set_rt_threads

    key = config_hash(scene.to_metadata())
    if key not in _CANYONS:
        set_rt_threads(threads)
        _CANYONS.clear()
        _CANYONS[key] = StreetCanyon(scene)
    return _CANYONS[key]


def _trace_chunks_on_executor(ctx: StageContext, settings: Mapping[str, Any], scene: Any) -> None:
    from fgraph_models.isac.experiments.executors import Shard
    from fgraph_models.isac.radio import dataset
    from fgraph_models.isac.radio.channels import NoiseModel

    if (ctx.work_dir / dataset.FILE_NAME).exists():
        return
    work = ctx.work_dir / dataset.WORK_DIR_NAME
    sizes, chunk = settings["sizes"], settings["chunk_size"]
    plan = dataset.dataset_plan(sizes, settings["seed"], scene, chunk, NoiseModel())
    positions = dataset.start_or_resume(
        work, plan, _canyon(scene, settings["threads"]).footprints, scene.region)
    shards = []
    for j, start in enumerate(range(0, positions.shape[0], chunk)):
        if not (work / f"chunk_{j:05d}.npy").exists():
            shards.append(Shard(f"chunk_{j:05d}", trace_chunk,
                                {"positions": positions[start:start + chunk], "scene": scene,
                                 "threads": settings["threads"]}))
    results = ctx.run_shards(shards, name="chunk_shards")
    for key, result in results.items():
        index = int(key.removeprefix("chunk_"))
        dataset.commit_chunk(work, index, result["cfr"], positions, chunk)


DATASET_STAGE = Stage(
    name="dataset", run=run_dataset, sections=("seed", "dataset"), resolve=dataset_settings,
    code=("fgraph_models.isac.radio.dataset",), outputs=("channels.h5",), weight=3.0,
    enabled=_raytraced)
