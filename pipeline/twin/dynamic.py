"""Moving geometry of the realistic preset: people walking beside the platform indoors, plants swaying in the
forest. Each frame casts its rays against `Dynamics.mesh_at(t)` apart from the static scene and keeps the nearer
hit (twin/lidar.py), so the scene mesh written beside the bag stays the static scene; the .sim.json lists what
moved (`describe`).

A frame uses one snapshot of the moving objects (at the frame's middle): a person walking 1.2 m/s moves 6 cm in
half a 0.1 s sweep, which smears their returns no more than a real sweep would."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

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
        tilt = _tilt(a)
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ tilt
        b.rotated_box(self.base + rot @ np.array([0, 0, self.size[2] / 2]), self.size, self.yaw, LEAF, tilt)

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> SwayingPlant:
        """The plant of one `Dynamics.describe` entry (a .sim.json written before the phase was recorded gets
        phase 0: its sway range, all that `nearest_on_plants` uses, is complete without it)."""
        return cls(np.asarray(record["base"], dtype=np.float64), np.asarray(record["size_m"], dtype=np.float64),
                   float(record["yaw"]), float(np.radians(record["amplitude_deg"])), float(record["frequency_hz"]),
                   float(record.get("phase", 0.0)))  # fmt: skip

    @property
    def reach_m(self) -> float:
        """Radius about the hinge of a sphere holding the panel at any tilt."""
        return float(np.linalg.norm([self.size[0] / 2, self.size[1] / 2, self.size[2]]))

    def nearest_in_sway(self, points: np.ndarray, max_error_m: float = 0.001) -> tuple[np.ndarray, np.ndarray]:
        """(distance, closest surface point) of each of `points` (N, 3) to this panel at the tilt within its sway
        range (+-amplitude) that brings it closest. The range is sampled finely enough that the distance exceeds
        the exact minimum by at most `max_error_m`: a point at r from the hinge moves at most r * da when the
        panel turns by da, so the nearest sample (da <= step / 2) is within r * step / 2 of the optimum."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        yaw = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        local = (points - self.base) @ yaw  # panel frame at rest: hinge at the origin, tilt about y
        # points far beyond the panel's reach are far from it at any tilt: their error, r * step / 2, is the same
        # small share of their distance, so the step is set by the near ones
        r = min(float(np.linalg.norm(local, axis=1).max(initial=0.0)), self.reach_m + 0.5)
        steps = max(2, int(np.ceil(2 * self.amplitude_rad * r / (2 * max_error_m))) + 1)
        half = self.size / 2
        centre = np.array([0.0, 0.0, half[2]])
        best_d = np.full(len(points), np.inf)
        best_q = np.zeros_like(local)
        best_a = np.zeros(len(points))
        for a in np.linspace(-self.amplitude_rad, self.amplitude_rad, steps):
            q = local @ _tilt(a) - centre  # the point in the frame of the panel tilted by a
            d = _box_surface_distance(q, half)
            better = d < best_d
            best_d[better], best_q[better], best_a[better] = d[better], q[better], a
        closest = np.empty_like(local)
        for a in np.unique(best_a):
            sel = best_a == a
            closest[sel] = (_box_surface_point(best_q[sel], half) + centre) @ _tilt(a).T
        return best_d, closest @ yaw.T + self.base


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
                   "amplitude_deg": float(np.degrees(pl.amplitude_rad)), "frequency_hz": pl.frequency_hz,
                   "phase": pl.phase} for pl in self.plants]  # fmt: skip
        return {"people": people, "swaying_plants": plants,
                "plant_geometry": "panel of size_m (thickness, width, height) turned by yaw about z, hinged at the "
                "middle of its bottom edge (base), tilted about its width axis by amplitude_deg * sin(2 pi "
                "frequency_hz t + phase)",
                "note": "not in the scene mesh; cast per frame at the frame's middle time"}  # fmt: skip


def plants_of_run(sim_json: dict[str, Any]) -> tuple[SwayingPlant, ...]:
    """The swaying plants a twin run recorded in its .sim.json (none for other scenes or the ideal preset)."""
    dynamics = sim_json.get("derived", {}).get("realism", {}).get("dynamics") or {}
    return tuple(SwayingPlant.from_record(r) for r in dynamics.get("swaying_plants", []))


def nearest_on_plants(points: np.ndarray, plants: tuple[SwayingPlant, ...], upper: np.ndarray | None = None,
                      max_error_m: float = 0.001) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """(distance, closest point, plant index) of each of `points` (N, 3) to the nearest plant at its nearest
    pose within its sway range (`SwayingPlant.nearest_in_sway`); inf and -1 where no plant is nearer than
    `upper` (per point, e.g. its distance to the static mesh), which bounds the work to the points near a plant."""
    points = np.asarray(points, dtype=np.float64)
    best = np.full(len(points), np.inf) if upper is None else np.asarray(upper, dtype=np.float64).copy()
    closest = np.full_like(points, np.nan)
    index = np.full(len(points), -1, dtype=np.int64)
    for i, plant in enumerate(plants):
        # the panel lies within reach_m of its hinge, so no point farther than that plus its bound can be nearer
        sel = np.flatnonzero(np.linalg.norm(points - plant.base, axis=1) - plant.reach_m < best)
        if not len(sel):
            continue
        d, c = plant.nearest_in_sway(points[sel], max_error_m)
        nearer = d < best[sel]
        hit = sel[nearer]
        best[hit], closest[hit], index[hit] = d[nearer], c[nearer], i
    best[index < 0] = np.inf
    return best, closest, index


def _tilt(a: float) -> np.ndarray:
    """Rotation by `a` about the panel's local y axis (its width)."""
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _box_surface_distance(q: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Unsigned distance of points `q` (box frame, centred) to the surface of the box of half sizes `half`."""
    excess = np.abs(q) - half
    outside = np.linalg.norm(np.maximum(excess, 0.0), axis=1)
    return np.where(outside > 0, outside, -excess.max(axis=1))


def _box_surface_point(q: np.ndarray, half: np.ndarray) -> np.ndarray:
    """The point of the box surface nearest to each of `q` (box frame): clamped when outside, pushed out along
    the axis of the nearest face when inside."""
    out = np.clip(q, -half, half)
    inside = np.all(np.abs(q) < half, axis=1)
    if inside.any():
        qi = q[inside]
        axis = np.argmax(np.abs(qi) - half, axis=1)  # the face with the smallest margin
        rows = np.arange(len(qi))
        pushed = qi.copy()
        pushed[rows, axis] = np.where(qi[rows, axis] >= 0, 1.0, -1.0) * half[axis]
        out[inside] = pushed
    return out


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
