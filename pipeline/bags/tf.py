"""The rigid part of a bag's tf tree: which sensor frames are mounted on one body, and where.

A bag's /tf_static (and /tf transforms that never change, as older ROS1 recordings republish their
fixed joints on /tf) links the frames a robot's sensors publish in. Frames that reach the same
root through such fixed transforms can be drawn together in that root; transforms that move (a
map -> odom -> base_link chain) are the robot's motion, not its mounting, and are left out."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from lidarbench.pipeline.bags.poses import StampedTransform
from scipy.spatial.transform import Rotation

FIXED_M = 1e-3  # a /tf transform whose translation varies less than this (and rotation less than
FIXED_DEG = 0.05  # this) over the recording is a fixed joint republished, not motion


@dataclass(frozen=True)
class FrameLinks:
    """Sensor frames placed in one common frame: `to_root[frame]` maps frame coordinates into `root`.
    Frames in `unlinked` have no fixed chain to `root` (drawn in their own frame)."""

    root: str | None
    to_root: dict[str, np.ndarray] = field(default_factory=dict)
    unlinked: tuple[str, ...] = ()


def fixed_edges(transforms: list[StampedTransform]) -> dict[str, tuple[str, np.ndarray]]:
    """child -> (parent, child->parent 4x4) of every fixed transform: /tf_static's (the last one
    published for a child wins) and /tf's that never change."""
    static: dict[str, tuple[str, np.ndarray]] = {}
    moving: dict[tuple[str, str], list[np.ndarray]] = {}
    for tf in transforms:
        if tf.static:
            static[tf.child] = (tf.parent, tf.matrix)
        else:
            moving.setdefault((tf.parent, tf.child), []).append(tf.matrix)
    edges = dict(static)
    for (parent, child), mats in moving.items():
        if child in edges:
            continue
        stack = np.stack(mats)
        spread = float(np.linalg.norm(stack[:, :3, 3] - stack[0, :3, 3], axis=1).max())
        turn = Rotation.from_matrix(stack[:, :3, :3]) * Rotation.from_matrix(stack[0, :3, :3]).inv()
        if spread < FIXED_M and float(np.degrees(turn.magnitude()).max()) < FIXED_DEG:
            edges[child] = (parent, stack[0])
    return edges


def _chain(frame: str, edges: dict[str, tuple[str, np.ndarray]]) -> tuple[str, np.ndarray]:
    """(root, frame->root 4x4) following fixed edges up from `frame` (a loop ends the walk)."""
    m, seen, at = np.eye(4), {frame}, frame
    while at in edges:
        parent, edge = edges[at]
        if parent in seen:
            break
        m = edge @ m
        seen.add(parent)
        at = parent
    return at, m


def link_frames(frames: list[str], transforms: list[StampedTransform]) -> FrameLinks:
    """The common frame of the sensor `frames`: the root most of them reach through fixed transforms
    (at least two frames, or one frame with a fixed chain above it); None when no transform links them."""
    edges = fixed_edges(transforms)
    frames = [f.lstrip("/") for f in frames if f]
    chains = {f: _chain(f, edges) for f in dict.fromkeys(frames)}
    counts: dict[str, int] = {}
    for f, (root, _) in chains.items():
        if root != f:
            counts[root] = counts.get(root, 0) + 1
    for f in chains:  # a frame that is itself the root others hang from belongs to it
        if f in counts:
            counts[f] += 1
    if not counts:
        return FrameLinks(None, {}, tuple(chains))
    root = max(counts, key=lambda r: (counts[r], r))
    linked = {f: m for f, (r, m) in chains.items() if r == root}
    return FrameLinks(root, linked, tuple(f for f in chains if f not in linked))
