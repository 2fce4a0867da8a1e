"""Scan patterns against the real sensors: VLP-16 firing, Ouster modes, Livox non-repetitive coverage."""

from __future__ import annotations

import numpy as np
import pytest
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.twin import NoiseConfig
from lidarbench.pipeline.twin.patterns import (
    AVIA_PATTERN,
    HORIZON_PATTERN,
    VLP16_ELEVATIONS,
    ouster_rays,
    velodyne_rays,
)
from lidarbench.pipeline.twin.sensors import lidar_spec


def _angles(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.degrees(np.arctan2(d[:, 1], d[:, 0])), np.degrees(np.arcsin(np.clip(d[:, 2], -1, 1)))


def _coverage(pattern, seconds: float, cell_deg: float = 0.25) -> float:
    """Fraction of the elliptical FoV's cells hit by at least one ray."""
    az, el = _angles(pattern.rays(10.0, seconds).directions)
    a, b = pattern.half_h_deg, pattern.half_v_deg
    nx, ny = int(a / cell_deg) + 1, int(b / cell_deg) + 1
    cx, cy = np.meshgrid((np.arange(-nx, nx) + 0.5) * cell_deg, (np.arange(-ny, ny) + 0.5) * cell_deg)
    inside = (cx / a) ** 2 + (cy / b) ** 2 <= 1
    hit = np.zeros_like(inside)
    ix, iy = np.floor(az / cell_deg).astype(int) + nx, np.floor(el / cell_deg).astype(int) + ny
    hit[iy, ix] = True
    return float((hit & inside).sum() / inside.sum())


@pytest.mark.parametrize("pattern", [AVIA_PATTERN, HORIZON_PATTERN], ids=["Avia", "Horizon"])
def test_livox_coverage_grows_with_integration_time(pattern):
    c01, c05, c1 = (_coverage(pattern, t) for t in (0.1, 0.5, 1.0))
    assert c01 < c05 < c1, (c01, c05, c1)
    assert c01 < 0.6, "one frame must not cover the FoV (the pattern is non-repetitive, not a raster)"
    assert c1 > 0.85, "a second of integration covers most of the FoV"
    assert c05 - c01 > 0.25


def test_livox_rates_lines_and_fov():
    for pattern, (h, v) in ((AVIA_PATTERN, (70.4, 77.2)), (HORIZON_PATTERN, (81.7, 25.1))):
        rays = pattern.rays(3.0, 0.1)
        assert len(rays) == 24000  # 240k points/s at 10 Hz
        assert set(np.unique(rays.ring)) == set(range(6))
        az, el = _angles(rays.directions)
        assert np.abs(az).max() <= h / 2 + 1e-6 and np.abs(el).max() <= v / 2 + 1e-6
        assert np.abs(az).max() > h / 2 * 0.97 and np.abs(el).max() > v / 2 * 0.97
        assert np.all(np.diff(rays.offsets) > 0) and rays.offsets.max() < 0.1
        # consecutive frames continue the pattern instead of repeating it
        nxt = pattern.rays(3.1, 0.1)
        assert not np.allclose(nxt.directions[:100], rays.directions[:100])


def test_vlp16_rings_and_firing_order():
    rays = velodyne_rays(10.0)
    az, el = _angles(rays.directions)
    assert len(rays) == 16 * 1808  # 1808 firing sequences of 55.296 us per 0.1 s revolution
    assert np.allclose(el[:16], VLP16_ELEVATIONS)
    assert sorted(np.round(el[:16]).astype(int)) == list(range(-15, 16, 2))
    assert np.array_equal(rays.ring[:16], np.argsort(np.argsort(VLP16_ELEVATIONS)))
    assert np.allclose(np.diff(rays.offsets[:16]), 2.304e-6)
    assert rays.offsets[-1] < 0.1
    unwrapped = np.unwrap(np.radians(az[::16]))
    assert np.all(np.diff(unwrapped) < 0)  # clockwise seen from above
    assert abs(np.degrees(unwrapped[0] - unwrapped[-1]) - 360) < 0.5


@pytest.mark.parametrize("key,fov,rows", [("OS0", 90.0, 128), ("OS1", 45.0, 64)])
@pytest.mark.parametrize("columns", [2048, 1024, 512])
def test_ouster_modes(key, fov, rows, columns):
    spec = lidar_spec(load_manifest(), key, NoiseConfig())
    assert spec.channels == rows and spec.fov_v_deg == fov
    rays = ouster_rays(rows, fov, columns, spec.rate_hz)
    assert rays.shape == (rows, columns) and len(rays) == rows * columns
    _, el = _angles(rays.directions)
    el = el.reshape(rows, columns)
    assert np.isclose(el[0, 0], fov / 2) and np.isclose(el[-1, 0], -fov / 2)
    t = rays.offsets.reshape(rows, columns)
    assert np.all(t == t[0]) and np.all(np.diff(t[0]) > 0)  # a column fires at once
    assert np.isclose(t[0, -1], (columns - 1) / (columns * 10.0))
