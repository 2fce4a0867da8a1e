"""WGS84 geodetic -> local ENU metres (origin given as latitude, longitude, altitude)."""

from __future__ import annotations

import numpy as np

_A = 6378137.0  # WGS84 semi-major axis, m
_F = 1.0 / 298.257223563
_E2 = _F * (2.0 - _F)


def geodetic_to_ecef(lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray) -> np.ndarray:
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = _A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
    x = (n + alt_m) * np.cos(lat) * np.cos(lon)
    y = (n + alt_m) * np.cos(lat) * np.sin(lon)
    z = (n * (1.0 - _E2) + alt_m) * np.sin(lat)
    return np.stack([x, y, z], axis=-1)


def geodetic_to_enu(
    lat_deg: np.ndarray | float,
    lon_deg: np.ndarray | float,
    alt_m: np.ndarray | float,
    origin: tuple[float, float, float],
) -> np.ndarray:
    """(..., 3) east, north, up in metres of the points relative to `origin` (lat, lon, alt)."""
    lat0, lon0, alt0 = origin
    d = geodetic_to_ecef(np.asarray(lat_deg, float), np.asarray(lon_deg, float), np.asarray(alt_m, float))
    d = d - geodetic_to_ecef(np.asarray(lat0, float), np.asarray(lon0, float), np.asarray(alt0, float))
    la, lo = np.radians(lat0), np.radians(lon0)
    rot = np.array(
        [
            [-np.sin(lo), np.cos(lo), 0.0],
            [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)],
            [np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)],
        ]
    )
    return d @ rot.T


def enu_to_geodetic(enu: np.ndarray, origin: tuple[float, float, float]) -> np.ndarray:
    """Inverse of geodetic_to_enu: (..., 3) lat, lon (degrees), alt (m). Latitude by fixed-point iteration,
    which settles well below 1e-9 deg within eight steps at terrestrial altitudes."""
    lat0, lon0, alt0 = origin
    la, lo = np.radians(lat0), np.radians(lon0)
    rot = np.array(
        [
            [-np.sin(lo), np.cos(lo), 0.0],
            [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)],
            [np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)],
        ]
    )
    ecef = np.asarray(enu, float) @ rot + geodetic_to_ecef(np.asarray(lat0), np.asarray(lon0), np.asarray(alt0))
    x, y, z = ecef[..., 0], ecef[..., 1], ecef[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - _E2))
    for _ in range(8):
        n = _A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
        alt = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - _E2 * n / (n + alt)))
    n = _A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
    alt = p / np.cos(lat) - n
    return np.stack([np.degrees(lat), np.degrees(lon), alt], axis=-1)
