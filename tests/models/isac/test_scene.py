"""Street canyon: footprints from the meshes, outdoor sampling, BS array geometry, LOS physics."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("sionna.rt")

from fgraph_models.isac.radio.channels import subcarrier_offsets, trace_cfr
from fgraph_models.isac.radio.scene import (
    BS_POSITION,
    SamplingRegion,
    SceneConfig,
    StreetCanyon,
    check_outdoor,
    default_footprints,
    sample_outdoor_positions,
)

C = 299_792_458.0


def _mesh_boxes() -> dict[str, np.ndarray]:
    """Independent oracle: the xy bounding box of every non-flat mesh, straight from the file."""
    import sionna.rt as rt

    scene = rt.load_scene(rt.scene.simple_street_canyon, merge_shapes=False)
    boxes = {}
    for name, obj in scene.objects.items():
        v = np.asarray(obj.mi_mesh.vertex_positions_buffer().numpy()).reshape(-1, 3)
        if np.ptp(v[:, 2]) > 1.0:
            boxes[name] = np.array([v[:, 0].min(), v[:, 0].max(), v[:, 1].min(), v[:, 1].max()])
    return boxes


@pytest.fixture(scope="module")
def boxes() -> dict[str, np.ndarray]:
    return _mesh_boxes()


def _in_boxes(points: np.ndarray, boxes: dict[str, np.ndarray]) -> np.ndarray:
    inside = np.zeros(points.shape[0], bool)
    for b in boxes.values():
        inside |= ((points[:, 0] >= b[0]) & (points[:, 0] <= b[1])
                   & (points[:, 1] >= b[2]) & (points[:, 1] <= b[3]))
    return inside


def test_footprints_match_mesh_boxes(boxes):
    fp = default_footprints()
    assert sorted(fp.names) == sorted(boxes)
    assert len(fp.names) == 6
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-90, 90, 40_000), rng.uniform(-60, 60, 40_000)])
    np.testing.assert_array_equal(fp.contains(pts), _in_boxes(pts, boxes))
    for name, b in boxes.items():  # the centre of each box is attributed to that building
        centre = np.array([[(b[0] + b[1]) / 2, (b[2] + b[3]) / 2]])
        assert fp.names[fp.building_at(centre)[0]] == name
    # the reference line is in the open street
    line = np.column_stack([np.linspace(-50, 50, 201), np.zeros(201)])
    assert not fp.contains(line).any()


def test_bs_sits_on_a_roof():
    fp = default_footprints()
    assert fp.names[fp.building_at(np.array([BS_POSITION[:2]]))[0]] == "building_3"


def test_outdoor_sampling_is_uniform_and_seeded(boxes):
    fp = default_footprints()
    region = SamplingRegion()
    n = 20_000
    pos = sample_outdoor_positions(n, np.random.default_rng(7), fp, region)
    assert pos.shape == (n, 2)
    assert not _in_boxes(pos, boxes).any()
    assert pos[:, 0].min() >= region.x_min and pos[:, 0].max() <= region.x_max
    assert pos[:, 1].min() >= region.y_min and pos[:, 1].max() <= region.y_max
    np.testing.assert_array_equal(pos, sample_outdoor_positions(n, np.random.default_rng(7), fp))
    # Uniformity: the share of samples in a probe window equals its share of the outdoor area,
    # areas computed exactly from the boxes (rectangle intersections), within 4 standard errors.
    def outdoor_area(x0, x1, y0, y1):
        area = (x1 - x0) * (y1 - y0)
        for b in boxes.values():
            w = max(0.0, min(x1, b[1]) - max(x0, b[0]))
            h = max(0.0, min(y1, b[3]) - max(y0, b[2]))
            area -= w * h
        return area

    total = outdoor_area(region.x_min, region.x_max, region.y_min, region.y_max)
    for window in [(-40, -10, -15, 15), (10, 60, 0, 15), (-60, 60, -15, -8)]:
        p = outdoor_area(*window) / total
        frac = np.mean((pos[:, 0] >= window[0]) & (pos[:, 0] <= window[1])
                       & (pos[:, 1] >= window[2]) & (pos[:, 1] <= window[3]))
        se = math.sqrt(p * (1 - p) / n)
        assert abs(frac - p) < 4 * se, (window, frac, p)


def test_bad_positions_are_named():
    fp = default_footprints()
    with pytest.raises(ValueError, match=r"positions\[1\].*building_6"):
        check_outdoor(np.array([[0.0, 0.0], [0.0, -20.0]]), fp)
    with pytest.raises(ValueError, match=r"positions\[0\].*not finite"):
        check_outdoor(np.array([[np.nan, 0.0]]), fp)
    with pytest.raises(ValueError, match=r"shape \(n, 2\)"):
        check_outdoor(np.zeros((3, 3)), fp)
    with pytest.raises(ValueError, match="entirely inside buildings"):
        sample_outdoor_positions(5, np.random.default_rng(0), fp,
                                 SamplingRegion(-10.0, 10.0, 15.0, 30.0))  # in building_4
    with pytest.raises(ValueError, match="x_min < x_max"):
        SamplingRegion(x_min=1.0, x_max=0.0)
    with pytest.raises(ValueError, match="samples_per_src"):
        SceneConfig(samples_per_src=0)


@pytest.fixture(scope="module")
def los_canyon() -> StreetCanyon:
    """LOS-only tracing (max_depth 0, no diffraction): the CFR has a closed form."""
    return StreetCanyon(SceneConfig(max_depth=0, diffraction=False, samples_per_src=1000))


def test_bs_array_is_a_half_wavelength_ula_along_x(los_canyon):
    off = los_canyon.array_element_offsets
    lam = C / 3e9
    assert off.shape == (16, 3)
    np.testing.assert_allclose(np.diff(off[:, 0]), lam / 2, rtol=1e-6)
    np.testing.assert_allclose(off[:, 1:], 0.0, atol=1e-9)
    np.testing.assert_allclose(off.mean(axis=0), 0.0, atol=1e-9)


def test_los_cfr_matches_free_space_closed_form(los_canyon):
    """H[m, i] = λ/(4πd) exp(−j2π(f_c + f_i) d_m / c): amplitude, absolute delay, array phase."""
    pos = np.array([[-20.0, 0.0], [10.0, 5.0], [45.0, -3.0]])
    h = trace_cfr(los_canyon, pos).astype(np.complex128)
    lam = C / 3e9
    bs = np.array(BS_POSITION)
    me = np.column_stack([pos, np.full(3, 1.5)])
    d = np.linalg.norm(me - bs, axis=1)
    # amplitude: free-space path gain
    gain = np.broadcast_to((lam / (4 * np.pi * d))[:, None, None], h.shape)
    np.testing.assert_allclose(np.abs(h), gain, rtol=2e-3)
    # absolute delay: the phase step between subcarriers is exp(−j2π Δf d/c)
    step = np.angle(np.mean(h[:, :, 1:] * np.conj(h[:, :, :-1]), axis=(1, 2)))
    expected = -2 * np.pi * 250e3 * d / C
    np.testing.assert_allclose(step, np.angle(np.exp(1j * expected)), atol=1e-4)
    # array phase: elements spaced λ/2 along +x, H[m+1]/H[m] = exp(+jπ u_x), u = (me − bs)/d
    u = (me - bs) / d[:, None]
    ratio = np.angle(np.mean(h[:, 1:, :] * np.conj(h[:, :-1, :]), axis=(1, 2)))
    np.testing.assert_allclose(ratio, np.angle(np.exp(1j * np.pi * u[:, 0])), atol=2e-3)
    # the whole closed form, carrier phase referenced to the absolute distance (no delay
    # normalisation); Sionna's synthetic array applies the element phase at the carrier
    f = subcarrier_offsets()
    r = los_canyon.array_element_offsets
    closed = (gain * np.exp(-2j * np.pi * (3e9 + f)[None, None, :] * (d / C)[:, None, None])
              * np.exp(2j * np.pi * (u @ r.T) / lam)[:, :, None])
    np.testing.assert_allclose(h, closed, rtol=0, atol=5e-3 * gain.max())


def test_receiver_order_follows_positions(los_canyon):
    pos = np.array([[-20.0, 0.0], [10.0, 5.0], [45.0, -3.0], [0.0, -7.0]])
    a = trace_cfr(los_canyon, pos)
    b = trace_cfr(los_canyon, pos[::-1])[::-1]
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4 * np.abs(a).max())
    c = trace_cfr(los_canyon, pos[:2])  # the pool shrinks
    np.testing.assert_allclose(c, a[:2], rtol=1e-4, atol=1e-4 * np.abs(a).max())
    with pytest.raises(ValueError, match="building"):
        trace_cfr(los_canyon, np.array([[0.0, 20.0]]))


@pytest.mark.skipif(shutil.which("nvidia-smi") is not None,
                    reason="with a GPU Sionna RT runs on CUDA and needs no LLVM")
def test_a_missing_llvm_is_named_in_one_line(tmp_path):
    """Before: a missing LLVM surfaced as a worker pool breaking three times. Now the command
    stops with one line naming the system package and the set-up command."""
    env = {**os.environ, "DRJIT_LIBLLVM_PATH": str(tmp_path / "no" / "libLLVM.so")}
    proc = subprocess.run([sys.executable, "-m", "fgraph_models.isac.cli.main", "dataset",
                           "--preset", "tiny", "--out", str(tmp_path / "data")],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert "Traceback" not in proc.stderr
    assert "libllvm19" in lines[-1] and "bash scripts/setup.sh" in lines[-1]
