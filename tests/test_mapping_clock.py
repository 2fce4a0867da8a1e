"""The clock offset between two lidars from how well the solid-state frames fit the map (mapping/clock.py)."""

from __future__ import annotations

import numpy as np
from lidarbench.pipeline.mapping.clock import ClockConfig, estimate_offset
from scipy.spatial.transform import Rotation


def _room(rng: np.random.Generator, n: int = 60_000) -> np.ndarray:
    """Points on the walls of a 20 x 14 m room (x = +-10, y = +-7), 3 m high, with columns."""
    side = rng.integers(0, 4, n)
    u, z = rng.uniform(-1, 1, n), rng.uniform(0, 3, n)
    x = np.where(side < 2, np.where(side == 0, -10.0, 10.0), 10 * u)
    y = np.where(side < 2, 7 * u, np.where(side == 2, -7.0, 7.0))
    columns = np.column_stack([np.repeat([-4.0, 0.0, 4.0], 2000) + rng.normal(0, 0.2, 6000),
                               np.tile([2.0], 6000) + rng.normal(0, 0.2, 6000), rng.uniform(0, 3, 6000)])  # fmt: skip
    return np.concatenate([np.column_stack([x, y, z]), columns])


def _turning_platform(yaw_rate: float, true_offset_s: float, rng: np.random.Generator):
    """Frames (sensor frame) of a platform at the origin turning at `yaw_rate` rad/s, whose stamps run
    `true_offset_s` behind the pose clock, and the motion and placing callbacks estimate_offset takes."""
    room = _room(rng)
    stamps = 0.1 * np.arange(20)

    def yaw_at(t: float) -> Rotation:
        return Rotation.from_euler("z", yaw_rate * t)

    seen = [_room(rng, 3000) + rng.normal(0, 0.015, (3000 + 6000, 3)) for _ in stamps]  # other points, noisy
    frames = [yaw_at(t + true_offset_s).inv().apply(points) for t, points in zip(stamps, seen, strict=True)]
    motion = [yaw_rate * 10.0 for _ in stamps]  # mm per ms: rad/s x ~10 m median range

    def place(i: int, offset_s: float) -> np.ndarray:
        return yaw_at(stamps[i] + offset_s).apply(frames[i])

    return room, motion, place


def test_the_offset_of_a_turning_platform_is_found_to_a_fraction_of_a_millisecond() -> None:
    rng = np.random.default_rng(4)
    room, motion, place = _turning_platform(0.8, 0.0031, rng)
    found = estimate_offset(motion, place, room, ClockConfig())
    assert found.observable and abs(found.offset_s - 0.0031) < 3e-4, found
    assert found.to_dict()["inlier_share_at_offset"] > found.to_dict()["inlier_share_at_zero"]


def test_a_still_platform_keeps_offset_zero_and_says_why() -> None:
    rng = np.random.default_rng(4)
    room, motion, place = _turning_platform(0.0, 0.0031, rng)
    found = estimate_offset(motion, place, room, ClockConfig())
    assert not found.observable and found.offset_s == 0.0 and "too little motion" in found.note


def test_an_offset_beyond_the_search_is_not_trusted() -> None:
    rng = np.random.default_rng(4)
    room, motion, place = _turning_platform(0.8, 0.025, rng)
    found = estimate_offset(motion, place, room, ClockConfig(search_ms=5.0))
    assert not found.observable and found.offset_s == 0.0 and "edge" in found.note
