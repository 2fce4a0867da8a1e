"""Glass panes of the realistic preset: window-like panels of GLASS albedo a few centimetres in front of the
walls (and cabinets) beside the platform's path in the indoor scenes. They are static, so they are part of the
scene mesh; what a beam does at GLASS triangles (through, mirrored, dropped) is twin/lidar.py's GlassModel."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from lidarbench.pipeline.twin.lidar import Caster
from lidarbench.pipeline.twin.meshkit import MeshBuilder
from lidarbench.pipeline.twin.scenes import GLASS, Scene

GLAZED_SCENES = ("indoor_lab", "corridor", "hall")


def with_glass_panes(scene: Scene, count: int, rng: np.random.Generator) -> tuple[Scene, int]:
    """The scene plus up to `count` panes (1.2 x 1.4 m, 0.6-2.0 m above the floor, 8 cm in front of the surface a
    sideways ray from the path meets within 8 m). Returns (scene, panes added)."""
    if scene.name not in GLAZED_SCENES or count <= 0:
        return scene, 0
    caster = Caster(scene)
    b = MeshBuilder()
    b.add(scene.vertices, scene.triangles, 0.0)
    added = 0
    for _ in range(count * 5):
        if added == count:
            break
        k = int(rng.integers(len(scene.path)))
        p, q = scene.path[k], scene.path[(k + 1) % len(scene.path)]
        tangent = (q - p) / np.linalg.norm(q - p)
        side = np.array([-tangent[1], tangent[0]]) * rng.choice([-1.0, 1.0])
        origin = np.array([[*p, 1.3]], dtype=np.float32)
        direction = np.array([[*side, 0.0]], dtype=np.float32)
        t, _, _ = caster.cast(origin, direction)
        if not 0.8 < float(t[0]) < 8.0:
            continue
        centre = np.array([*(p + side * (float(t[0]) - 0.08)), 1.3])
        b.rotated_box(centre, np.array([0.01, 1.2, 1.4]), float(np.arctan2(side[1], side[0])), GLASS)
        added += 1
    vertices, triangles, albedo = b.arrays()
    albedo[: len(scene.triangles)] = scene.albedo
    return replace(scene, vertices=vertices, triangles=triangles, albedo=albedo), added
