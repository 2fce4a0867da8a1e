"""Free-space carving (mapping/carve.py) and the completeness figure (twin_checks), on synthetic clouds."""

from __future__ import annotations

import numpy as np
from lidarbench.pipeline.mapping.carve import RangeImage, carve_free_space
from lidarbench.pipeline.mapping.config import CarveConfig
from lidarbench.pipeline.mapping.twin_checks import ObservedSurface, map_completeness


def _wall(x: float, rng: np.random.Generator, n: int = 40_000) -> np.ndarray:
    """Points of the plane x = const, 8 m wide and 6 m high, with 1 cm noise."""
    return np.column_stack([np.full(n, x) + rng.normal(0, 0.01, n), rng.uniform(-4, 4, n), rng.uniform(-3, 3, n)])


def _person(centre_y: float, rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    return np.column_stack([rng.uniform(2.8, 3.1, n), rng.uniform(centre_y - 0.2, centre_y + 0.2, n),
                            rng.uniform(-1.0, 0.7, n)])  # fmt: skip


def _scan(points: np.ndarray, origin: np.ndarray, config: CarveConfig) -> RangeImage:
    pose = np.eye(4)
    pose[:3, 3] = origin
    return RangeImage.of(points - origin, pose, config)


def test_carving_removes_what_later_scans_saw_through_and_keeps_the_static_surfaces() -> None:
    rng = np.random.default_rng(5)
    config = CarveConfig()
    wall, pillar = _wall(6.0, rng), _person(-2.0, rng)  # the "pillar" stands still in every scan
    walker = _person(1.0, rng)  # in the map (seen once), gone from the later scans
    world = np.concatenate([wall, pillar, walker])
    views = [_scan(np.concatenate([_wall(6.0, rng, 150_000), _person(-2.0, rng)]), np.array([0.0, y, 0.0]), config)
             for y in (-0.5, 0.0, 0.5)]  # fmt: skip  (dense enough to fill the 1024x128 bins, as an OS0 scan)
    kept = carve_free_space(world, views, config)
    in_walker = (np.abs(kept[:, 0] - 2.95) < 0.2) & (np.abs(kept[:, 1] - 1.0) < 0.25)
    in_pillar = (np.abs(kept[:, 0] - 2.95) < 0.2) & (np.abs(kept[:, 1] + 2.0) < 0.25)
    assert in_walker.sum() < 0.05 * len(walker)
    assert in_pillar.sum() >= 0.95 * len(pillar)
    on_wall = np.abs(kept[:, 0] - 6.0) < 0.1
    assert on_wall.sum() >= 0.98 * len(wall)  # the wall behind the walker is seen, not carved
    assert len(carve_free_space(world, views, CarveConfig(enabled=False))) == len(world)


def test_completeness_is_the_share_of_observed_samples_with_a_map_point_within_2_cm() -> None:
    rng = np.random.default_rng(1)
    samples = np.column_stack([rng.uniform(0, 10, 5000), rng.uniform(0, 2, 5000), np.zeros(5000)])
    observed = ObservedSurface(samples, 9000, 8000)
    half = samples[samples[:, 0] < 5] + np.array([0.0, 0.0, 0.015])  # 1.5 cm off: within the threshold
    far = samples[samples[:, 0] >= 5] + np.array([0.0, 0.0, 0.03])  # 3 cm off: not mapped
    out = map_completeness(np.concatenate([half, far]), observed, np.array([[-5.0, 1.0, 0.0]]))
    assert abs(out["completeness"] - np.mean(samples[:, 0] < 5)) < 1e-9
    assert out["observed_samples"] == 5000 and "definition" in out
    assert out["completeness_near"] == 1.0  # the samples within 10 m of the path (x < 5) are the mapped half
    bands = {band["from_m"]: band for band in out["by_range"]}
    assert bands[0.0]["completeness"] == 1.0 and bands[10.0]["completeness"] < 0.01  # x >= 5: all beyond 10 m
    assert bands[20.0]["share"] == 0.0 and bands[20.0]["completeness"] is None
    assert abs(bands[10.0]["completeness_within"] - out["completeness"]) < 1e-9


def _corridor_scan(origin: np.ndarray, yaw: float, rng: np.random.Generator) -> np.ndarray:
    """An OS0-like scan (64 beams, 1024 columns turned by `yaw`) of the walls y = +-1.5 m of a corridor."""
    az, el = np.meshgrid(np.linspace(-np.pi, np.pi, 1024, endpoint=False) + yaw, np.radians(np.linspace(-20, 20, 64)))
    across = np.where(np.sin(az) >= 0, 1.5 - origin[1], -1.5 - origin[1])
    with np.errstate(divide="ignore"):
        r = (across / (np.cos(el) * np.sin(az))).reshape(-1) + rng.normal(0, 0.01, az.size)
    rays = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    ok = np.isfinite(r) & (r > 0) & (r < 30)
    return rays[ok] * r[ok, None]


def test_walls_seen_at_a_grazing_angle_are_not_carved_when_the_neighbouring_bins_are_looked_at() -> None:
    rng = np.random.default_rng(3)
    origins = [np.array([x, 0.1 * np.sin(x), 0.0]) for x in (0.0, 0.35, 0.7, 1.05)]
    scans = [_corridor_scan(o, yaw, rng) for o, yaw in zip(origins, (0.0011, 0.0047, 0.0023, 0.0039), strict=True)]
    world = np.concatenate([s + o for s, o in zip(scans, origins, strict=True)])
    far = np.abs(world[:, 0]) > 10  # where one azimuth bin spans tens of cm of wall
    kept_far = {}
    for reach in (0, 1):
        config = CarveConfig(reach_bins=reach)
        views = [_scan(s + o, o, config) for s, o in zip(scans, origins, strict=True)]
        kept = carve_free_space(world, views, config)
        kept_far[reach] = np.sum(np.abs(kept[:, 0]) > 10) / far.sum()
    assert kept_far[0] < 0.995  # a cell's own bin's return, from farther along the wall, voted it free
    assert kept_far[1] == 1.0
