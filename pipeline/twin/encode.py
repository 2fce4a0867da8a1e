"""Scans to the drivers' message contents: Ouster organised clouds and images, Velodyne clouds,
Livox CustomMsg points. Intensity models are simple but monotonic in reflectance and incidence,
with retro-reflective surfaces (albedo >= 0.9) reported in the drivers' high reflectivity band."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.bags.layouts import LIVOX_POINT_DTYPE, OUSTER_DTYPE, VELODYNE_DTYPE
from lidarbench.pipeline.twin.lidar import Scan

RETRO = 0.9
# Range image scale: the twin writes range in units of 4 mm so that OS1's 120 m fits in mono16.
RANGE_IMAGE_MM_PER_COUNT = 4.0


@dataclass(frozen=True)
class OusterImages:
    range: np.ndarray  # (rows, cols) uint16, RANGE_IMAGE_MM_PER_COUNT mm per count
    reflectivity: np.ndarray  # (rows, cols) uint8
    nearir: np.ndarray  # (rows, cols) uint16 (ambient)


def ouster_cloud(s: Scan, outdoor: bool, rng: np.random.Generator) -> np.ndarray:
    """An organised cloud (rows x columns, row-major) in OUSTER_DTYPE; invalid returns are all zero
    except `t`, `ring` and `ambient`, as the driver leaves them."""
    out = np.zeros(len(s.range_m), OUSTER_DTYPE)
    out["x"], out["y"], out["z"] = s.points[:, 0], s.points[:, 1], s.points[:, 2]
    r = np.maximum(s.range_m, 0.5)
    signal = 4000.0 * s.albedo * s.cos_incidence / (r / 4.0) ** 2
    out["intensity"] = np.where(s.valid, np.minimum(signal, 65535.0), 0.0)
    out["t"] = np.round(s.rays.offsets * 1e9).astype(np.uint32)
    refl = np.where(s.albedo >= RETRO, 255 + 500 * (s.albedo - RETRO) / (1 - RETRO), s.albedo / RETRO * 254)
    out["reflectivity"] = np.where(s.valid, refl, 0).astype(np.uint16)
    out["ring"] = s.rays.ring.astype(np.uint8)
    base = 400.0 if outdoor else 30.0
    ambient = base * (0.3 + s.albedo) * rng.uniform(0.8, 1.2, len(s.albedo))
    out["ambient"] = np.minimum(ambient, 65535).astype(np.uint16)
    out["range"] = np.round(s.range_m * 1000.0).astype(np.uint32)
    return out


def ouster_images(cloud: np.ndarray, shape: tuple[int, int]) -> OusterImages:
    """The img_node images from the organised cloud (destaggered: rows = beams, columns = azimuth)."""
    rng = np.minimum(np.round(cloud["range"] / RANGE_IMAGE_MM_PER_COUNT), 65535).astype(np.uint16)
    refl = np.minimum(cloud["reflectivity"], 255).astype(np.uint8)
    return OusterImages(rng.reshape(shape), refl.reshape(shape), cloud["ambient"].reshape(shape).copy())


def velodyne_cloud(s: Scan) -> np.ndarray:
    """Only returns, in firing order, VELODYNE_DTYPE; `time` in s from the message stamp (first firing)."""
    keep = s.valid
    out = np.zeros(int(keep.sum()), VELODYNE_DTYPE)
    p = s.points[keep]
    out["x"], out["y"], out["z"] = p[:, 0], p[:, 1], p[:, 2]
    albedo = s.albedo[keep]
    calibrated = np.where(albedo >= RETRO, 200 + 550 * (albedo - RETRO), albedo / RETRO * 100)
    out["intensity"] = np.round(calibrated * (0.7 + 0.3 * s.cos_incidence[keep]))
    out["ring"] = s.rays.ring[keep]
    out["time"] = s.rays.offsets[keep]
    return out


def livox_points(s: Scan) -> np.ndarray:
    """Only returns, LIVOX_POINT_DTYPE; offset_time in ns from the frame's timebase (its first point)."""
    keep = s.valid
    out = np.zeros(int(keep.sum()), LIVOX_POINT_DTYPE)
    p = s.points[keep]
    out["offset_time"] = np.round(s.rays.offsets[keep] * 1e9).astype(np.uint32)
    out["x"], out["y"], out["z"] = p[:, 0], p[:, 1], p[:, 2]
    albedo = s.albedo[keep]
    out["reflectivity"] = np.where(albedo >= RETRO, 151 + 1000 * (albedo - RETRO), albedo / RETRO * 150)
    out["line"] = s.rays.ring[keep].astype(np.uint8)
    return out
