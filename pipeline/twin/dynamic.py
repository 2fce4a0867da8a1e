"""Moving geometry of the realistic preset: people walking beside the platform indoors, plants swaying in the
forest. Each frame casts its rays against `Dynamics.mesh_at(t)` apart from the static scene and keeps the nearer
hit (twin/lidar.py), so the scene mesh written beside the bag stays the static scene; the .sim.json lists what
moved (`describe`).

A frame uses one snapshot of the moving objects (at the frame's middle): a person walking 1.2 m/s moves 6 cm in
half a 0.1 s sweep, which smears their returns no more than a real sweep would."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.twin.meshkit import MeshBuilder
from lidarbench.pipeline.twin.scenes import LEAF, Scene
from scipy.spatial import cKDTree

CLOTH = 0.4  # typical clothing reflectance at 905 nm
# Lateral offset of the people's walkway from the platform's path: outside the loop, clear of the cart and (in
# the 2.6 m corridor, whose lanes are at +-0.3 m) inside the walls.
WALKWAY_OFFSET_M = {"indoor_lab": 1.1, "hall": 1.5, "corridor": 0.6}


@dataclass(frozen=True)
class Person:
    """A person (torso box and head) walking a closed polyline at constant speed."""

    walkway: np.ndarray  # (N, 2) closed polyline
    speed_mps: float  # signed: negative walks the loop backwards
    start_m: float
    width_m: float
    height_m: float

    def pose(self, t: float) -> tuple[np.ndarray, float]:
        """(xy, heading) at time t."""
        closed = np.vstack([self.walkway, self.walkway[:1]])
        seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        s = (self.start_m + self.speed_mps * t) % cum[-1]
        i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
        f = (s - cum[i]) / seg[i]
        a, b = closed[i], closed[i + 1]
        heading = float(np.arctan2(*(b - a)[::-1]))
        return a + f * (b - a), heading if self.speed_mps >= 0 else heading + np.pi

    def add_to(self, b: MeshBuilder, t: float, ground: float) -> None:
        xy, yaw = self.pose(t)
        torso = self.height_m - 0.25
        b.rotated_box(np.array([*xy, ground + torso / 2]), np.array([0.28, self.width_m, torso]), yaw, CLOTH)
        b.rotated_box(np.array([*xy, ground + torso + 0.12]), np.array([0.22, 0.2, 0.24]), yaw, CLOTH)


@dataclass(frozen=True)
class SwayingPlant:
    """A leafy panel (branch, bush) hinged at its base, swinging about a horizontal axis in the wind."""

    base: np.ndarray  # (3,)
    size: np.ndarray  # (3,) thickness, width, height
    yaw: float
    amplitude_rad: float
    frequency_hz: float
    phase: float

    def add_to(self, b: MeshBuilder, t: float) -> None:
        a = self.amplitude_rad * np.sin(2 * np.pi * self.frequency_hz * t + self.phase)
        tilt = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])  # about local y
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ tilt
        b.rotated_box(self.base + rot @ np.array([0, 0, self.size[2] / 2]), self.size, self.yaw, LEAF, tilt)


@dataclass(frozen=True)
class Dynamics:
    people: tuple[Person, ...]
    plants: tuple[SwayingPlant, ...]
    ground: object  # Scene.ground

    def mesh_at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        b = MeshBuilder()
        for p in self.people:
            p.add_to(b, t, float(self.ground(p.pose(t)[0][None])[0]))  # type: ignore[operator]
        for plant in self.plants:
            plant.add_to(b, t)
        return b.arrays()

    def spheres_at(self, t: float) -> np.ndarray:
        """(K, 4) bounding spheres (centre, radius) of the objects at time t, so a frame casts only the rays that
        can meet one (a cheap pre-test: most rays miss every person)."""
        out = []
        for p in self.people:
            xy = p.pose(t)[0]
            ground = float(self.ground(xy[None])[0])  # type: ignore[operator]
            out.append([*xy, ground + p.height_m / 2, p.height_m / 2 + 0.1])
        for plant in self.plants:  # the hinge swings the panel within a sphere about its base of its diagonal
            out.append([*plant.base, float(np.linalg.norm(plant.size))])
        return np.array(out, dtype=np.float64).reshape(-1, 4)

    def describe(self, duration: float, rate_hz: float = 10.0) -> dict[str, object]:
        """What moved, for the .sim.json: each person's track (t, x, y, heading) and each plant's swing."""
        times = np.arange(0.0, duration + 1e-9, 1.0 / rate_hz)
        people = []
        for p in self.people:
            track = [[float(t), *map(float, p.pose(t)[0]), p.pose(t)[1]] for t in times]
            people.append({"speed_mps": abs(p.speed_mps), "height_m": p.height_m, "width_m": p.width_m,
                           "track_t_x_y_heading": track})  # fmt: skip
        plants = [{"base": pl.base.tolist(), "size_m": pl.size.tolist(), "yaw": pl.yaw,
                   "amplitude_deg": float(np.degrees(pl.amplitude_rad)), "frequency_hz": pl.frequency_hz}
                  for pl in self.plants]  # fmt: skip
        return {"people": people, "swaying_plants": plants,
                "note": "not in the scene mesh; cast per frame at the frame's middle time"}  # fmt: skip


def build_dynamics(scene: Scene, people: int, speed_mps: float, plants: int, sway_deg: float,
                   rng: np.random.Generator) -> Dynamics | None:  # fmt: skip
    """People in the indoor scenes, swaying plants in the forest; None where the scene has neither."""
    if scene.name in WALKWAY_OFFSET_M and people > 0:
        walkway = _offset_outward(scene.path, WALKWAY_OFFSET_M[scene.name])
        length = float(np.linalg.norm(np.diff(np.vstack([walkway, walkway[:1]]), axis=0), axis=1).sum())
        crowd = tuple(
            Person(walkway, (1 if i % 2 else -1) * speed_mps * rng.uniform(0.8, 1.2), rng.uniform(0, length),
                   rng.uniform(0.4, 0.5), rng.uniform(1.6, 1.9))
            for i in range(people)
        )  # fmt: skip
        return Dynamics(crowd, (), scene.ground)
    if scene.name == "forest" and plants > 0:
        return Dynamics((), _plants(scene, plants, sway_deg, rng), scene.ground)
    return None


def _offset_outward(path: np.ndarray, offset: float) -> np.ndarray:
    tangent = np.roll(path, -1, axis=0) - np.roll(path, 1, axis=0)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1) / np.linalg.norm(tangent, axis=1)[:, None]
    outward = np.sign(((path - path.mean(0)) * normal).sum(1, keepdims=True))
    outward[outward == 0] = 1
    return path + offset * outward * normal


def _plants(scene: Scene, count: int, sway_deg: float, rng: np.random.Generator) -> tuple[SwayingPlant, ...]:
    """Branches and bushes 1.2-6 m from the path (where the lidars see them up close), 0.5-3 m above ground."""
    dense = _densify(scene.path, 0.1)
    tree = cKDTree(dense)
    out: list[SwayingPlant] = []
    while len(out) < count:
        anchor = dense[rng.integers(len(dense))]
        xy = anchor + rng.uniform(-6, 6, 2)
        if tree.query(xy)[0] < 1.2:
            continue
        size = np.array([0.08, rng.uniform(0.4, 1.0), rng.uniform(0.5, 1.5)])
        ground = float(scene.ground(xy[None])[0])
        base = np.array([*xy, ground + rng.uniform(0.3, 2.0)])
        out.append(SwayingPlant(base, size, rng.uniform(0, np.pi), np.radians(sway_deg) * rng.uniform(0.5, 1.0),
                                rng.uniform(0.3, 1.2), rng.uniform(0, 2 * np.pi)))  # fmt: skip
    return tuple(out)


def _densify(path: np.ndarray, step: float) -> np.ndarray:
    closed = np.vstack([path, path[:1]])
    pts = []
    for a, b in zip(closed[:-1], closed[1:], strict=True):
        n = max(1, int(np.linalg.norm(b - a) / step))
        pts.append(a + (b - a) * np.linspace(0, 1, n, endpoint=False)[:, None])
    return np.vstack(pts)
