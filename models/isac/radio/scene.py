"""The Sionna RT street canyon of the paper (Sec. V) and outdoor position sampling.

The scene is Sionna RT's built-in ``simple_street_canyon``: a main street along the x axis
(y ≈ −8.6 … 9.6 m) between two rows of three box buildings, with two cross streets. The radio
set-up follows Sec. V of the paper:

- **BS** (the ISAC receiver; traced as the Sionna *transmitter*, see below) at (−32, 12, 35) m,
  on the roof of the north-west building (``building_3``, 29.1 m high). It carries a
  16-element uniform linear array at half-wavelength spacing (5 cm at 3 GHz), isotropic
  vertically polarised elements. **Orientation**: Sionna's ``PlanarArray`` places its columns
  along the local y axis with boresight along local +x; the BS is yawed by −90°, so the
  array axis is the world **x axis** (the street direction; element offsets ±0.375 m) and the
  boresight points to world −y, down into the street. The array therefore resolves the
  direction cosine along the street, which sweeps from about −0.8 to +0.97 over the
  reference line (−50, 0) → (50, 0).
- **ME**: one isotropic, vertically polarised antenna at 1.5 m height.
- f_c = 3 GHz; PathSolver with ``max_depth = 3``, specular reflection, refraction and
  diffraction on, ``samples_per_src`` configurable (default 1e5: in measurements on this
  project's CPU it matches 1e6 to a p95 of 0.04 dB in path gain, ~10× faster).

Reciprocity: the channel is the uplink (ME → BS), but every receiver of a batch is traced from
one source, so the BS is Sionna's transmitter and the MEs are its receivers; for the
reciprocal materials of this scene the CFR is the same in both directions.

Backend: importing ``sionna.rt`` selects the CUDA variant when a GPU is present and the LLVM
CPU variant otherwise (which needs ``libllvm19``); :func:`rt_variant` reports which one runs.

Building footprints are read from the scene geometry (:meth:`Footprints.from_scene`), never
hard-coded, and ME positions are sampled uniformly over the **outdoor** part of a
:class:`SamplingRegion` by rejection (:func:`sample_outdoor_positions`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

CARRIER_FREQUENCY_HZ = 3.0e9
BS_POSITION = (-32.0, 12.0, 35.0)
#: Yaw, pitch, roll in radians (Sionna's convention): array axis = world x, boresight = world −y.
BS_ORIENTATION = (-math.pi / 2, 0.0, 0.0)
NUM_BS_ANTENNAS = 16
ME_HEIGHT = 1.5
MAX_DEPTH = 3
DEFAULT_SAMPLES_PER_SRC = 100_000
SCENE_NAME = "simple_street_canyon"
#: A mesh whose vertical extent is below this (m) is ground, not a building.
GROUND_FLATNESS_M = 0.05


@dataclass(frozen=True)
class SamplingRegion:
    """Axis-aligned rectangle (m) over which ME positions are sampled, outdoors only.

    The default, x ∈ [−60, 60], y ∈ [−15, 15], covers the whole main street around the
    reference line (−50, 0) → (50, 0) with 10 m to spare at both ends, plus the mouths of the
    two cross streets (x ≈ −31 … −15 and 16 … 32); the building footprints inside it are
    excluded by :func:`sample_outdoor_positions`.
    """

    x_min: float = -60.0
    x_max: float = 60.0
    y_min: float = -15.0
    y_max: float = 15.0

    def __post_init__(self) -> None:
        values = (self.x_min, self.x_max, self.y_min, self.y_max)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"SamplingRegion: bounds must be finite, got {values}")
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise ValueError(
                f"SamplingRegion: need x_min < x_max and y_min < y_max, got {values}"
            )

    @property
    def area(self) -> float:
        return (self.x_max - self.x_min) * (self.y_max - self.y_min)


@dataclass(frozen=True)
class SceneConfig:
    """Every setting that determines a traced channel; stored in the dataset metadata."""

    scene: str = SCENE_NAME
    carrier_frequency_hz: float = CARRIER_FREQUENCY_HZ
    bs_position: tuple[float, float, float] = BS_POSITION
    bs_orientation: tuple[float, float, float] = BS_ORIENTATION
    num_bs_antennas: int = NUM_BS_ANTENNAS
    antenna_spacing_wavelengths: float = 0.5
    antenna_pattern: str = "iso"
    polarization: str = "V"
    me_height: float = ME_HEIGHT
    max_depth: int = MAX_DEPTH
    samples_per_src: int = DEFAULT_SAMPLES_PER_SRC
    max_num_paths_per_src: int = 1_000_000
    diffraction: bool = True
    specular_reflection: bool = True
    refraction: bool = True
    synthetic_array: bool = True
    solver_seed: int = 42
    region: SamplingRegion = field(default_factory=SamplingRegion)

    def __post_init__(self) -> None:
        if self.samples_per_src < 1:
            raise ValueError(f"samples_per_src must be >= 1, got {self.samples_per_src}")
        if self.max_depth < 0:
            raise ValueError(f"max_depth must be >= 0, got {self.max_depth}")
        if self.num_bs_antennas < 1:
            raise ValueError(f"num_bs_antennas must be >= 1, got {self.num_bs_antennas}")

    def to_metadata(self) -> dict[str, Any]:
        """A flat, JSON/HDF5-attribute friendly dict of the settings."""
        meta = asdict(self)
        meta["region"] = [self.region.x_min, self.region.x_max, self.region.y_min,
                          self.region.y_max]
        return meta


def import_sionna_rt() -> Any:
    """``sionna.rt``, or one line naming what is missing: the ``raytrace`` extra, or (the CPU
    backend failing to start) the LLVM library with its set-up command.

    Raises:
        SystemDependencyError: Sionna RT is not installed or its backend does not start.
    """
    from fgraph_models.isac.system_deps import SystemDependencyError, missing_line

    try:
        import sionna.rt as rt
    except ModuleNotFoundError as err:
        if (err.name or "").split(".")[0] not in ("sionna", "mitsuba", "drjit"):
            raise
        raise SystemDependencyError(
            f"Sionna RT is not installed ({err.name}): pip install 'fgraph[raytrace]' or run "
            "`bash scripts/setup.sh`") from err
    except (ImportError, RuntimeError, OSError) as err:
        raise SystemDependencyError(
            f"Sionna RT did not start ({str(err).splitlines()[0][:160]}); "
            + missing_line("llvm")) from err
    return rt


def rt_variant() -> str:
    """The Mitsuba variant Sionna RT runs on (``cuda_…`` on a GPU, ``llvm_…`` on the CPU)."""
    import_sionna_rt()  # selects the variant on import
    import mitsuba as mi

    return str(mi.variant())


def set_rt_threads(threads: int | None) -> int:
    """Set the LLVM backend's CPU threads (``None``: leave as is); returns the previous count.

    With several threads the PathSolver's floating-point accumulation order varies from run
    to run (relative differences ~1e-5 in the CFR); with ``threads=1`` tracing is bitwise
    reproducible. No effect on the CUDA variant.
    """
    import_sionna_rt()
    import drjit as dr

    previous = int(dr.thread_count())
    if threads is None:
        return previous
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be a positive integer, got {threads!r}")
    dr.set_thread_count(threads)
    return previous


@dataclass(frozen=True)
class Footprints:
    """Building footprints: the vertical projections of the buildings' mesh triangles.

    A ground point lies inside a building when it lies inside the projection of one of the
    building's triangles; for the closed box meshes of the street canyon this is exactly the
    building's floor rectangle, and for any closed mesh it is its footprint (shadow).
    ``triangles`` is ``(m, 3, 2)``, ``owner`` names the building of each triangle.
    """

    names: tuple[str, ...]
    triangles: np.ndarray
    owner: np.ndarray

    @classmethod
    def from_scene(cls, scene: Any) -> Footprints:
        """Read every non-ground mesh of a Sionna scene (loaded with ``merge_shapes=False``)."""
        names: list[str] = []
        tris: list[np.ndarray] = []
        owner: list[np.ndarray] = []
        for name, obj in scene.objects.items():
            mesh = obj.mi_mesh
            verts = np.asarray(mesh.vertex_positions_buffer().numpy(), float).reshape(-1, 3)
            faces = np.asarray(mesh.faces_buffer().numpy(), np.int64).reshape(-1, 3)
            if np.ptp(verts[:, 2]) < GROUND_FLATNESS_M:
                continue  # the ground plane
            tri = verts[faces][:, :, :2]
            area = _signed_area(tri)
            keep = np.abs(area) > 1e-9  # vertical walls project to segments
            names.append(name)
            tris.append(tri[keep])
            owner.append(np.full(int(keep.sum()), len(names) - 1))
        if not names:
            raise ValueError("Footprints.from_scene: the scene has no building meshes")
        return cls(tuple(names), np.concatenate(tris), np.concatenate(owner))

    def building_at(self, points: np.ndarray) -> np.ndarray:
        """Index into ``names`` of the building containing each point ``(..., 2)``; −1 outdoors."""
        pts = np.asarray(points, float)
        flat = pts.reshape(-1, 2)
        out = np.full(flat.shape[0], -1, dtype=np.int64)
        a, b, c = (self.triangles[:, i][None] for i in range(3))
        p = flat[:, None, :]
        d1 = _cross(b - a, p - a)
        d2 = _cross(c - b, p - b)
        d3 = _cross(a - c, p - c)
        neg = (d1 < 0) | (d2 < 0) | (d3 < 0)
        pos = (d1 > 0) | (d2 > 0) | (d3 > 0)
        inside = ~(neg & pos)  # boundary counts as inside
        hit = inside.any(axis=1)
        out[hit] = self.owner[inside[hit].argmax(axis=1)]
        return out.reshape(pts.shape[:-1])

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Boolean mask ``(...)``: the point lies inside (or on the wall of) a building."""
        return self.building_at(points) >= 0

    def outlines(self) -> dict[str, np.ndarray]:
        """Convex outline ``(v, 2)`` of each footprint, for plots."""
        from scipy.spatial import ConvexHull

        result = {}
        for i, name in enumerate(self.names):
            pts = self.triangles[self.owner == i].reshape(-1, 2)
            hull = ConvexHull(pts)
            result[name] = pts[hull.vertices]
        return result


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _signed_area(tri: np.ndarray) -> np.ndarray:
    return 0.5 * _cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def check_outdoor(positions: np.ndarray, footprints: Footprints,
                  name: str = "positions") -> np.ndarray:
    """Validate ``positions (n, 2)``: finite, and none inside a building (ValueError naming it)."""
    pos = np.asarray(positions, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise ValueError(f"{name}: expected shape (n, 2), got {pos.shape}")
    if not np.all(np.isfinite(pos)):
        bad = int(np.argwhere(~np.isfinite(pos))[0, 0])
        raise ValueError(f"{name}[{bad}] is not finite: {pos[bad].tolist()}")
    owner = footprints.building_at(pos)
    if np.any(owner >= 0):
        i = int(np.flatnonzero(owner >= 0)[0])
        raise ValueError(
            f"{name}[{i}] = {pos[i].tolist()} lies inside building "
            f"'{footprints.names[owner[i]]}' ({int((owner >= 0).sum())} such position(s))"
        )
    return pos


def sample_outdoor_positions(n: int, rng: np.random.Generator, footprints: Footprints,
                             region: SamplingRegion | None = None) -> np.ndarray:
    """``n`` positions ``(n, 2)`` uniform over the outdoor part of ``region``.

    Rejection sampling: uniform proposals over the rectangle, those inside a footprint are
    discarded, so the accepted points are uniform over (region ∖ buildings). The draw order
    only depends on ``rng``, so a seed fixes the positions.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    region = region or SamplingRegion()
    out = np.empty((0, 2))
    proposed = 0
    while out.shape[0] < n:
        if proposed >= 100_000 and out.shape[0] == 0:
            raise ValueError(f"sampling region {region} lies entirely inside buildings")
        need = n - out.shape[0]
        batch = max(64, int(need * 1.6))
        prop = np.column_stack([
            rng.uniform(region.x_min, region.x_max, batch),
            rng.uniform(region.y_min, region.y_max, batch),
        ])
        out = np.concatenate([out, prop[~footprints.contains(prop)]])
        proposed += batch
    return out[:n]


class StreetCanyon:
    """The loaded Sionna scene with the BS, a pool of ME receivers and a PathSolver.

    ``StreetCanyon(config)`` loads the scene once; :meth:`place_receivers` moves the pool to
    new ME positions (adding or removing receivers as needed, names ``me00000`` … in the
    order of the positions), and :meth:`solve` runs one PathSolver call for all of them.
    """

    def __init__(self, config: SceneConfig | None = None) -> None:
        rt = import_sionna_rt()

        self.config = config or SceneConfig()
        cfg = self.config
        scene = rt.load_scene(getattr(rt.scene, cfg.scene), merge_shapes=False)
        scene.frequency = cfg.carrier_frequency_hz
        scene.tx_array = rt.PlanarArray(
            num_rows=1, num_cols=cfg.num_bs_antennas,
            vertical_spacing=cfg.antenna_spacing_wavelengths,
            horizontal_spacing=cfg.antenna_spacing_wavelengths,
            pattern=cfg.antenna_pattern, polarization=cfg.polarization,
        )
        scene.rx_array = rt.PlanarArray(num_rows=1, num_cols=1, pattern=cfg.antenna_pattern,
                                        polarization=cfg.polarization)
        scene.add(rt.Transmitter(name="bs", position=list(cfg.bs_position),
                                 orientation=list(cfg.bs_orientation)))
        self.scene = scene
        self.footprints = Footprints.from_scene(scene)
        self._solver = rt.PathSolver()
        self._rt = rt
        self._num_rx = 0

    def place_receivers(self, positions: np.ndarray) -> None:
        """Put the ME receivers at ``positions (n, 2)`` (height ``config.me_height``)."""
        pos = check_outdoor(positions, self.footprints)
        n = pos.shape[0]
        for i in range(n, self._num_rx):
            self.scene.remove(_rx_name(i))
        for i in range(self._num_rx, n):
            self.scene.add(self._rt.Receiver(name=_rx_name(i), position=[0.0, 0.0, 1.0]))
        self._num_rx = n
        h = self.config.me_height
        for i in range(n):
            self.scene.receivers[_rx_name(i)].position = [float(pos[i, 0]), float(pos[i, 1]), h]

    def solve(self) -> Any:
        """One PathSolver call for every placed receiver; returns Sionna ``Paths``."""
        if self._num_rx == 0:
            raise ValueError("StreetCanyon.solve: no receivers placed")
        cfg = self.config
        return self._solver(
            self.scene, max_depth=cfg.max_depth, samples_per_src=int(cfg.samples_per_src),
            max_num_paths_per_src=int(cfg.max_num_paths_per_src),
            synthetic_array=cfg.synthetic_array, los=True,
            specular_reflection=cfg.specular_reflection, refraction=cfg.refraction,
            diffraction=cfg.diffraction, seed=int(cfg.solver_seed),
        )

    @property
    def array_element_offsets(self) -> np.ndarray:
        """BS element positions relative to the array centre, world frame ``(16, 3)`` (m)."""
        wavelength = 299_792_458.0 / self.config.carrier_frequency_hz
        local = np.asarray(self.scene.tx_array.positions(wavelength).numpy()).T
        return local @ _rotation(*self.config.bs_orientation).T


def _rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Sionna's orientation convention: R = R_z(yaw) R_y(pitch) R_x(roll)."""
    cz, sz = math.cos(yaw), math.sin(yaw)
    cy, sy = math.cos(pitch), math.sin(pitch)
    cx, sx = math.cos(roll), math.sin(roll)
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    return rz @ ry @ rx


def _rx_name(i: int) -> str:
    return f"me{i:05d}"


_FOOTPRINTS_CACHE: list[Footprints] = []


def default_footprints() -> Footprints:
    """Footprints of the canyon, read from its meshes (loads the scene once, no tracing)."""
    if not _FOOTPRINTS_CACHE:
        rt = import_sionna_rt()

        scene = rt.load_scene(rt.scene.simple_street_canyon, merge_shapes=False)
        _FOOTPRINTS_CACHE.append(Footprints.from_scene(scene))
    return _FOOTPRINTS_CACHE[0]
