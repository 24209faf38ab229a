"""The ray-traced channel dataset ``DIR/channels.h5``: resumable generation and checked loading.

Layout (HDF5, h5py): groups ``stage1``, ``stage2``, ``test``, each with ``positions (n, 2)
float64`` (ME ground positions, m) and ``cfr (n, 16, 400) complex64``, the noiseless unit-pilot
CFR of :mod:`fgraph_models.isac.radio.channels` (antenna × subcarrier, absolute delays). Root
attributes carry the scene, BS and arrays, frequencies, solver settings, seed, split sizes, power
and noise per subcarrier, the Sionna variant and the package versions (``metadata_json`` holds all
of them).

Generation (:func:`generate_dataset`) is atomic and resumable:

1. All positions (stage1, then stage2, then test) are drawn at once from
   ``numpy.random.default_rng(seed)``, outdoors only, and saved with the plan into the work
   folder ``DIR/.channels.partial/`` (each file through the atomic store,
   :mod:`fgraph_models.isac.store`).
2. The positions are traced in fixed chunks of ``chunk_size`` receivers, one PathSolver call
   per chunk; each finished chunk is saved atomically as ``chunk_XXXXX.npy``.
3. When every chunk exists, ``channels.h5`` is assembled through the atomic store and the
   work folder is removed.

A run killed at any point leaves either complete chunk files or nothing; rerunning the same
command reuses the stored positions and completed chunks, so no sample is lost or duplicated,
and the chunks are the same receiver sets as in an uninterrupted run.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np

from fgraph_models.isac.radio.channels import (
    NUM_SUBCARRIERS,
    SUBCARRIER_SPACING_HZ,
    NoiseModel,
    subcarrier_offsets,
)
from fgraph_models.isac.radio.dataset_presets import SPLITS
from fgraph_models.isac.radio.scene import NUM_BS_ANTENNAS, SceneConfig
from fgraph_models.isac.store import atomic_path, set_aside, write_text_atomic

FILE_NAME = "channels.h5"
WORK_DIR_NAME = ".channels.partial"
FORMAT = "fgraph-isac-channels"
FORMAT_VERSION = 1
_PACKAGES = ("sionna-rt", "mitsuba", "drjit", "numpy", "scipy", "h5py", "fgraph")


@dataclass(frozen=True)
class ChannelSplit:
    """One split: ``positions (n, 2)`` float64 and the noiseless ``cfr (n, 16, 400)`` complex64."""

    name: str
    positions: np.ndarray
    cfr: np.ndarray

    def __len__(self) -> int:
        return int(self.positions.shape[0])


def package_versions() -> dict[str, str]:
    """Installed versions of the packages that determine the traced channels."""
    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def save_npy_atomic(path: Path, array: np.ndarray) -> None:
    """``np.save`` through the atomic store (the work folder's positions and chunks)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        np.save(handle, array)


def chunk_ok(path: Path, n: int) -> bool:
    """Whether the committed chunk ``path`` holds ``n`` CFRs ``(n, 16, 400)`` complex64 (read
    from its header). A chunk that cannot be read or has another shape is named on stderr and
    moved aside (``.corrupt``), so it is traced again."""
    if not path.exists():
        return False
    try:
        block = np.load(path, mmap_mode="r")
        ok = block.shape == (n, NUM_BS_ANTENNAS, NUM_SUBCARRIERS) and block.dtype == np.complex64
        reason = f"holds {block.shape} {block.dtype}, expected ({n}, {NUM_BS_ANTENNAS}, " \
                 f"{NUM_SUBCARRIERS}) complex64"
        del block
    except (OSError, ValueError, EOFError) as err:
        ok, reason = False, f"unreadable ({err})"
    if not ok:
        set_aside(path, f"dataset chunk {path}", reason, "tracing it again")
    return ok


def dataset_plan(sizes: dict[str, int], seed: int, config: SceneConfig, chunk_size: int,
                 noise: NoiseModel) -> dict[str, Any]:
    """Everything that determines a dataset's contents (stored in it and in its work folder:
    a resumed or reused dataset must have been made with the same plan)."""
    plan = {"format": FORMAT, "format_version": FORMAT_VERSION, "seed": int(seed),
            "sizes": {s: int(sizes[s]) for s in SPLITS}, "chunk_size": int(chunk_size),
            "scene": config.to_metadata(), "noise": noise.to_metadata()}
    return json.loads(json.dumps(plan, sort_keys=True))  # the form it has after a reload


def _check_sizes(sizes: dict[str, int]) -> None:
    if set(sizes) != set(SPLITS):
        raise ValueError(f"sizes: expected keys {list(SPLITS)}, got {sorted(sizes)}")
    for split, n in sizes.items():
        if int(n) < 1:
            raise ValueError(f"sizes[{split!r}] must be >= 1, got {n}")


def start_or_resume(work: Path, plan: dict[str, Any], footprints: Any, region: Any) -> np.ndarray:
    """The ME positions of the dataset being traced in the work folder ``work``: drawn once
    (outdoors, uniformly over ``region``, seeded by the plan) and saved with the plan;
    a resumed run reloads them after checking that its plan is the folder's (ValueError)."""
    from fgraph_models.isac.radio.scene import sample_outdoor_positions

    plan_file = work / "plan.json"
    if plan_file.exists():
        _require_same_plan(json.loads(plan_file.read_text()), plan, plan_file)
        return np.load(work / "positions.npy")
    work.mkdir(parents=True, exist_ok=True)
    positions = sample_outdoor_positions(sum(plan["sizes"].values()),
                                         np.random.default_rng(plan["seed"]), footprints, region)
    save_npy_atomic(work / "positions.npy", positions)
    write_text_atomic(plan_file, json.dumps(plan, indent=1, sort_keys=True))
    return positions


def commit_chunk(work: Path, index: int, cfr: np.ndarray, positions: np.ndarray,
                 chunk_size: int) -> None:
    """Store the traced CFRs of chunk ``index`` atomically (``chunk_<index>.npy``); a CFR
    that is not finite is a ValueError naming its position."""
    start = index * chunk_size
    if not np.all(np.isfinite(cfr.view(np.float32))):
        bad = start + int(np.flatnonzero(~np.isfinite(cfr).all(axis=(1, 2)))[0])
        raise ValueError(f"traced CFR of position {bad} ({positions[bad].tolist()}) "
                         "is not finite")
    save_npy_atomic(work / f"chunk_{index:05d}.npy", cfr)


def generate_dataset(out_dir: str | os.PathLike, sizes: dict[str, int], seed: int,
                     config: SceneConfig | None = None, chunk_size: int = 500,
                     noise: NoiseModel | None = None, progress: bool = True,
                     threads: int | None = None) -> Path:
    """Trace the dataset into ``out_dir/channels.h5`` (resuming an interrupted run); its path.

    ``sizes`` maps ``stage1``/``stage2``/``test`` to sample counts. An existing complete file
    made with the same plan is returned as is; one made with another plan is a ValueError.
    ``threads`` sets the LLVM backend's threads
    (:func:`fgraph_models.isac.radio.scene.set_rt_threads`; ``1`` makes the channels bitwise
    reproducible, the default all cores reproduces them to float32 accumulation order, ~1e-5
    relative).
    """
    from fgraph_models.isac.radio.scene import set_rt_threads

    _check_sizes(sizes)
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    previous_threads = set_rt_threads(threads)
    try:
        return _generate(out_dir, sizes, seed, config, chunk_size, noise, progress)
    finally:
        set_rt_threads(previous_threads)


def _generate(out_dir: str | os.PathLike, sizes: dict[str, int], seed: int,
              config: SceneConfig | None, chunk_size: int, noise: NoiseModel | None,
              progress: bool) -> Path:
    from tqdm import tqdm

    from fgraph_models.isac.radio.channels import trace_cfr
    from fgraph_models.isac.radio.scene import StreetCanyon

    config = config or SceneConfig()
    noise = noise or NoiseModel()
    out = Path(out_dir)
    final = out / FILE_NAME
    plan = dataset_plan(sizes, seed, config, chunk_size, noise)
    if final.exists():
        existing = json.loads(read_metadata(final)["plan_json"])
        _require_same_plan(existing, plan, final)
        return final
    out.mkdir(parents=True, exist_ok=True)
    work = out / WORK_DIR_NAME
    canyon = StreetCanyon(config)
    positions = start_or_resume(work, plan, canyon.footprints, config.region)
    total = positions.shape[0]
    starts = range(0, total, chunk_size)
    done = [j for j, start in enumerate(starts)
            if chunk_ok(work / f"chunk_{j:05d}.npy", min(chunk_size, total - start))]
    bar = tqdm(total=total, unit="pos", desc="tracing", disable=not progress,
               initial=sum(min(chunk_size, total - j * chunk_size) for j in done))
    for j, start in enumerate(starts):
        if j in done:
            continue
        stop = min(start + chunk_size, total)
        commit_chunk(work, j, trace_cfr(canyon, positions[start:stop]), positions, chunk_size)
        bar.update(stop - start)
    bar.close()
    _assemble(final, work, positions, plan, config, noise, canyon)
    shutil.rmtree(work)
    return final


def _require_same_plan(existing: dict, plan: dict, where: Path) -> None:
    for key, value in plan.items():
        old = existing.get(key)
        if old == value:
            continue
        if isinstance(value, dict) and isinstance(old, dict):
            diff = {k: (old.get(k), value.get(k)) for k in sorted(set(old) | set(value))
                    if old.get(k) != value.get(k)}
        else:
            diff = {key: (old, value)}
        raise ValueError(
            f"{where} was made with a different {key!r} (stored vs requested: {diff}); "
            "remove it or choose another output folder"
        )


def _assemble(final: Path, work: Path, positions: np.ndarray, plan: dict[str, Any],
              config: SceneConfig, noise: NoiseModel, canyon: Any) -> None:
    import h5py

    from fgraph_models.isac.radio.scene import rt_variant

    sizes, chunk = plan["sizes"], plan["chunk_size"]
    total = positions.shape[0]
    chunk_files = [work / f"chunk_{j:05d}.npy" for j in range(-(-total // chunk))]
    missing = [f.name for f in chunk_files if not f.exists()]
    if missing:
        raise ValueError(f"{work}: missing chunk files {missing[:3]} (interrupted?)")
    meta = {
        **{f"scene_{k}": v for k, v in config.to_metadata().items()},
        **noise.to_metadata(),
        # σ² of the complex noise per CFR entry (unit-pilot units), the name the training
        # code reads; None under allocation='band' (it depends on k there).
        "noise_variance_per_subcarrier": noise.to_metadata().get("noise_variance_unit_pilot"),
        "format": FORMAT, "format_version": FORMAT_VERSION, "seed": plan["seed"],
        "split_sizes": sizes, "chunk_size": chunk,
        "num_subcarriers": NUM_SUBCARRIERS, "subcarrier_spacing_hz": SUBCARRIER_SPACING_HZ,
        "band_rule": "k central subcarriers: indices (400-k)//2 ... (400-k)//2+k-1",
        "cfr_layout": "cfr[sample, bs_antenna, subcarrier]; unit-power pilot, absolute delays "
                      "(normalize_delays=False), baseband offsets (i-200)*spacing",
        "bs_array": f"ULA, {NUM_BS_ANTENNAS} iso V elements, half-wavelength, axis = world x",
        "me_array": "1 iso V element",
        "rt_variant": rt_variant(), "package_versions": package_versions(),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    with atomic_path(final) as tmp, h5py.File(tmp, "w") as h5:
        for key, value in meta.items():
            if value is None:
                continue
            h5.attrs[key] = json.dumps(value) if isinstance(value, (dict, list, tuple)) else value
        h5.attrs["subcarrier_offsets_hz"] = subcarrier_offsets()
        h5.attrs["bs_element_offsets_m"] = canyon.array_element_offsets
        h5.attrs["metadata_json"] = json.dumps(meta, sort_keys=True)
        h5.attrs["plan_json"] = json.dumps(plan, sort_keys=True)
        offset, hi = 0, 0
        datasets = {}
        for split in SPLITS:
            n = sizes[split]
            grp = h5.create_group(split)
            grp.create_dataset("positions", data=positions[offset:offset + n])
            datasets[split] = (offset, grp.create_dataset(
                "cfr", shape=(n, NUM_BS_ANTENNAS, NUM_SUBCARRIERS), dtype=np.complex64,
                chunks=(min(n, 64), NUM_BS_ANTENNAS, NUM_SUBCARRIERS)))
            offset += n
        for j, path in enumerate(chunk_files):
            block = np.load(path)
            expected = (min(chunk, total - j * chunk), NUM_BS_ANTENNAS, NUM_SUBCARRIERS)
            if block.shape != expected or block.dtype != np.complex64:
                raise ValueError(f"{path}: chunk has shape {block.shape} {block.dtype}, "
                                 f"expected {expected} complex64; delete it and rerun")
            lo, hi = j * chunk, j * chunk + block.shape[0]
            for split_offset, dset in datasets.values():
                a, b = max(lo, split_offset), min(hi, split_offset + dset.shape[0])
                if a < b:
                    dset[a - split_offset:b - split_offset] = block[a - lo:b - lo]
        if offset != total or hi != total:
            raise ValueError(f"{work}: chunks cover {hi} of {offset} positions")


def _resolve(path: str | os.PathLike) -> Path:
    p = Path(path)
    if p.is_dir() or (not p.exists() and p.suffix != ".h5"):  # a dataset folder
        p = p / FILE_NAME
    if not p.is_file():
        raise ValueError(f"dataset file {p} does not exist (run `isac dataset --out {p.parent}`)")
    return p


def _open(path: Path) -> Any:
    import h5py

    try:
        h5 = h5py.File(path, "r")
    except OSError as err:
        raise ValueError(f"dataset file {path} is not a readable HDF5 file "
                         f"(corrupt or truncated?): {err}") from None
    try:
        fmt = h5.attrs.get("format")
    except (OSError, KeyError) as err:
        h5.close()
        raise ValueError(f"dataset file {path}: cannot read its attributes "
                         f"(corrupt or truncated?): {err}") from None
    if fmt != FORMAT:
        h5.close()
        raise ValueError(f"dataset file {path} is not an fgraph channel dataset "
                         f"(format attribute {fmt!r})")
    return h5


def read_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """Root attributes of a dataset (file or folder), JSON-encoded values decoded."""
    p = _resolve(path)
    with _open(p) as h5:
        try:
            meta = dict(json.loads(h5.attrs["metadata_json"]))
            meta["plan_json"] = h5.attrs["plan_json"]
            meta["subcarrier_offsets_hz"] = np.asarray(h5.attrs["subcarrier_offsets_hz"])
            meta["bs_element_offsets_m"] = np.asarray(h5.attrs["bs_element_offsets_m"])
        except (OSError, KeyError, ValueError) as err:
            raise ValueError(f"dataset file {p}: metadata missing or unreadable "
                             f"(corrupt?): {err}") from None
    return meta


def _group(h5: Any, path: Path, split: str) -> Any:
    if split not in SPLITS:
        raise ValueError(f"split must be one of {list(SPLITS)}, got {split!r}")
    if split not in h5 or "positions" not in h5[split] or "cfr" not in h5[split]:
        raise ValueError(f"dataset file {path} lacks group {split!r} with positions and cfr "
                         "(corrupt or incomplete?)")
    return h5[split]


def load_split(path: str | os.PathLike, split: str, indices: np.ndarray | slice | None = None,
               check_finite: bool = True) -> ChannelSplit:
    """Read ``split`` (optionally rows ``indices``, sorted) of a dataset file or folder, checked.

    The one loader of the dataset (training, evaluation, sensors and tests all read through it).
    A ``ValueError`` names the file and split when: the file is missing, not HDF5 or not an
    fgraph channel dataset (its ``format`` attribute); the split is unknown or lacks
    ``positions``/``cfr``; the shapes are not ``(n, 2)`` and ``(n, 16, 400)``; the CFR is not
    complex64; the split (or the selection) is empty; and, with ``check_finite``, a position
    or channel is NaN/inf (naming the first bad sample).
    """
    p = _resolve(path)
    with _open(p) as h5:
        grp = _group(h5, p, split)
        pos_ds, cfr_ds = grp["positions"], grp["cfr"]
        n = pos_ds.shape[0]
        if pos_ds.shape != (n, 2) or cfr_ds.shape != (n, NUM_BS_ANTENNAS, NUM_SUBCARRIERS):
            raise ValueError(f"{p}[{split}]: positions {pos_ds.shape} and cfr {cfr_ds.shape} "
                             f"do not match (n, 2) and (n, {NUM_BS_ANTENNAS}, "
                             f"{NUM_SUBCARRIERS})")
        if cfr_ds.dtype != np.complex64:
            raise ValueError(f"{p}[{split}]/cfr: expected complex64, got {cfr_ds.dtype}")
        sel = slice(None) if indices is None else indices
        try:
            positions = np.asarray(pos_ds[sel], dtype=np.float64)
            cfr = np.asarray(cfr_ds[sel])
        except (OSError, KeyError) as err:
            raise ValueError(f"dataset file {p}: cannot read {split!r} (corrupt?): {err}") from None
    if positions.shape[0] == 0:
        raise ValueError(f"{p}[{split}] is empty" if n == 0 else
                         f"{p}[{split}]: the selection {indices!r} holds no sample")
    if check_finite:
        rows = np.arange(n)[sel]
        bad_pos = ~np.isfinite(positions).all(axis=-1)
        bad_cfr = ~np.isfinite(cfr.view(np.float32)).all(axis=(-2, -1))
        if bad_pos.any() or bad_cfr.any():
            what = "positions" if bad_pos.any() else "cfr"
            i = int(rows[np.flatnonzero(bad_pos | bad_cfr)[0]])
            count = int((bad_pos | bad_cfr).sum())
            raise ValueError(f"{p}[{split}]: {what} of sample {i} is NaN/inf "
                             f"({count} bad sample(s))")
    return ChannelSplit(split, positions, cfr)


#: Root attributes that may hold the noise variance per subcarrier (in the CFR's squared
#: units), in the order they are looked for.
NOISE_ATTRS = (
    "noise_variance_per_subcarrier",
    "noise_var_per_subcarrier",
    "noise_variance",
    "noise_var",
)


def noise_variance(path: str | os.PathLike) -> float:
    """The noise variance per subcarrier of a dataset (file or folder), from its root attributes.

    Raises:
        ValueError: no attribute of :data:`NOISE_ATTRS`, or a value that is not finite and > 0
            (the dataset was traced with ``allocation='band'``, whose noise depends on k).
    """
    p = _resolve(path)
    with _open(p) as h5:
        for key in NOISE_ATTRS:
            if key in h5.attrs:
                value = float(np.asarray(h5.attrs[key]).reshape(-1)[0])
                if not (np.isfinite(value) and value > 0):
                    raise ValueError(f"dataset file {p}: attribute {key}={value} must be > 0")
                return value
        raise ValueError(f"dataset file {p} has none of the noise attributes {NOISE_ATTRS}; "
                         f"found {sorted(h5.attrs)}")


def make_tiny_dataset(out_dir: str | os.PathLike, seed: int = 0,
                      sizes: dict[str, int] | None = None, samples_per_src: int = 10_000,
                      chunk_size: int = 8) -> Path:
    """A small real ray-traced dataset for tests (the ``tiny`` preset; seconds on a CPU)."""
    from dataclasses import replace

    from fgraph_models.isac.radio.dataset_presets import get_preset

    config = replace(SceneConfig(), samples_per_src=int(samples_per_src))
    return generate_dataset(out_dir, sizes or get_preset("tiny").sizes, seed, config=config,
                            chunk_size=chunk_size, progress=False, threads=1)


def scene_config_from_metadata(path: str | os.PathLike) -> SceneConfig:
    """The :class:`SceneConfig` a dataset was traced with (so a sensor can trace the same way)."""
    import dataclasses

    from fgraph_models.isac.radio.scene import SamplingRegion

    meta = read_metadata(path)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(SceneConfig):
        key = f"scene_{f.name}"
        if key not in meta:
            raise ValueError(f"dataset {path}: metadata lacks {key!r}")
        values[f.name] = meta[key]
    values["region"] = SamplingRegion(*values["region"])
    for name in ("bs_position", "bs_orientation"):
        values[name] = tuple(float(v) for v in values[name])
    return SceneConfig(**values)
