"""Scan patterns: for one frame, the ray directions in the sensor frame, each ray's time offset
from the frame stamp, and its ring (spinning) or line (Livox) number.

Spinning lidars repeat the same pattern every revolution; the Livox pattern is a function of the
sensor's running time, so consecutive frames continue the rosette and coverage keeps growing."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

# VLP-16 laser elevations (deg) in firing order (laser id 0..15), per the VLP-16 manual.
VLP16_ELEVATIONS = np.array([-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15], dtype=np.float64)
VLP16_FIRING_S = 2.304e-6  # one laser firing
VLP16_SEQUENCE_S = 55.296e-6  # 16 firings plus recharge


@dataclass(frozen=True)
class FrameRays:
    """One frame's rays. Rays sharing a firing time share a pose: `pose_index` maps rays to `pose_offsets`."""

    directions: np.ndarray  # (M, 3) float32 unit vectors, sensor frame (the precision of the published clouds)
    offsets: np.ndarray  # (M,) float64 s from the frame stamp
    ring: np.ndarray  # (M,) uint16 ring (0 = lowest beam for Velodyne, 0 = top for Ouster) or Livox line
    pose_offsets: np.ndarray  # (K,) float64 s
    pose_index: np.ndarray  # (M,) int
    shape: tuple[int, int] | None = None  # (rows, columns) for organised clouds
    # (M, 3) float32 where each beam leaves the sensor (None: all from the origin); the range a driver reports
    # is then the beam's path plus `range_offset_m` (Ouster: lidar_origin_to_beam_origin)
    origins: np.ndarray | None = None
    range_offset_m: float = 0.0

    def __post_init__(self) -> None:
        for a in (self.directions, self.offsets, self.ring, self.pose_offsets, self.pose_index, self.origins):
            if a is not None:
                a.flags.writeable = False  # shared between frames (cached patterns)

    def __len__(self) -> int:
        return len(self.offsets)


def _unit(azimuth: np.ndarray, elevation: np.ndarray) -> np.ndarray:
    ce = np.cos(elevation)
    return np.stack([ce * np.cos(azimuth), ce * np.sin(azimuth), np.sin(elevation)], -1).astype(np.float32)


# Ouster firmware metadata, lidar_origin_to_beam_origin_mm (Ouster sensor SDK defaults / OS0 and OS1 user
# manuals): the beams leave the optics on a circle of this radius around the sensor's z axis.
OUSTER_BEAM_ORIGIN_M = {"OS0": 0.02767, "OS1": 0.015806}
# Shape of the beam altitude tables (deg). Published Ouster metadata (beam_altitude_angles) are not a uniform
# linspace: the spacing varies smoothly along the column (wide-angle optics; a few percent wider at the ends of
# the OS0's 90 deg column), the OS1 table is off-centre (about +16.6 .. -16.0 deg on 64-beam units), and each
# beam carries a per-unit calibration residual of a few hundredths of a degree. The TIERS units' own tables are
# in their recordings' metadata, which the twin does not have, so these are representative, fixed tables.
OUSTER_ALTITUDE_MODEL = {"OS0": (0.06, 0.0, 0.03), "OS1": (0.03, 0.3, 0.02)}  # (edge stretch, centre deg, residual)


@lru_cache(maxsize=8)
def ouster_altitudes(key: str, channels: int, fov_v_deg: float) -> np.ndarray:
    """The beam altitude table (deg, top beam first) of the realistic Ouster model: within the datasheet FoV,
    spacing stretched toward the ends by `edge stretch`, shifted by `centre`, plus a fixed residual per beam."""
    stretch, centre, residual = OUSTER_ALTITUDE_MODEL[key]
    u = np.linspace(1.0, -1.0, channels)
    shaped = u * (1 + stretch * (u**2 - 1))
    beam = np.arange(channels)
    wiggle = residual * np.sin(2.39996 * beam + 0.7) * np.cos(0.61 * beam)  # fixed, unit-like, not seeded
    out = fov_v_deg / 2 * shaped + centre + wiggle
    out.flags.writeable = False
    return out


@lru_cache(maxsize=8)  # the pattern is identical every revolution; build it once per mode
def ouster_rays(channels: int, fov_v_deg: float, columns: int, rate_hz: float,
                altitudes_deg: tuple[float, ...] | None = None, beam_origin_m: float = 0.0) -> FrameRays:  # fmt: skip
    """Organised rows x columns; row 0 is the top beam, column 0 faces the connector (-x of os_sensor),
    and the head turns clockwise seen from above, as in the Ouster driver's destaggered clouds. Without an
    altitude table the beams are spaced uniformly over the FoV and leave from the origin (the ideal preset)."""
    if altitudes_deg is None:
        elevation = np.radians(np.linspace(fov_v_deg / 2, -fov_v_deg / 2, channels))
    else:
        elevation = np.radians(np.asarray(altitudes_deg, dtype=np.float64))
    col = np.arange(columns)
    azimuth = np.pi - 2 * np.pi * col / columns
    az, el = np.meshgrid(azimuth, elevation)
    col_time = col / (columns * rate_hz)
    index = np.broadcast_to(col, (channels, columns)).ravel()
    ring = np.repeat(np.arange(channels, dtype=np.uint16), columns)
    origins = None
    if beam_origin_m > 0:
        a = az.ravel()
        origins = (beam_origin_m * np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], -1)).astype(np.float32)
    return FrameRays(_unit(az.ravel(), el.ravel()), col_time[index], ring, col_time, index, (channels, columns),
                     origins, beam_origin_m)  # fmt: skip


@lru_cache(maxsize=4)
def velodyne_rays(rate_hz: float) -> FrameRays:
    """Firing sequences of 16 lasers, azimuth advancing with time, clockwise from the rear; ring 0 is
    the lowest beam (velodyne_pointcloud's convention). Times are from the first firing."""
    sequences = int(1.0 / (rate_hz * VLP16_SEQUENCE_S))
    seq_t = np.arange(sequences)[:, None] * VLP16_SEQUENCE_S
    t = (seq_t + np.arange(16)[None, :] * VLP16_FIRING_S).ravel()
    azimuth = np.pi - 2 * np.pi * rate_hz * t
    elevation = np.radians(np.tile(VLP16_ELEVATIONS, sequences))
    ring = np.tile(np.argsort(np.argsort(VLP16_ELEVATIONS)).astype(np.uint16), sequences)
    return FrameRays(_unit(azimuth, elevation), t, ring, t, np.arange(len(t)))


@dataclass(frozen=True)
class RosettePattern:
    """A Risley-prism style rosette: two counter-rotating terms with incommensurate frequencies, six
    emitters turned 60 degrees apart. Half-FoV in degrees along y (horizontal) and z (vertical)."""

    half_h_deg: float
    half_v_deg: float
    f1_hz: float
    f2_hz: float
    points_per_s: int = 240_000
    lines: int = 6
    line_delay_s: float = 0.37e-3

    def rays(self, start_s: float, period_s: float) -> FrameRays:
        """Rays emitted in [start_s, start_s + period_s) of sensor running time, round-robin over lines."""
        first = int(np.ceil(start_s * self.points_per_s - 1e-9))
        last = int(np.ceil((start_s + period_s) * self.points_per_s - 1e-9))
        n = np.arange(first, last)
        tau = n / self.points_per_s
        line = (n % self.lines).astype(np.uint16)
        phase = tau + line * self.line_delay_s
        z = 0.5 * (np.exp(2j * np.pi * self.f1_hz * phase) + np.exp(-2j * np.pi * self.f2_hz * phase))
        z *= np.exp(2j * np.pi * line / self.lines)
        azimuth = np.radians(self.half_h_deg) * z.real
        elevation = np.radians(self.half_v_deg) * z.imag
        offsets = tau - start_s
        return FrameRays(_unit(azimuth, elevation), offsets, line, offsets, np.arange(len(n)))


def _golden_rosette(half_h_deg: float, half_v_deg: float, sweep_hz: float, petals: int) -> RosettePattern:
    """A rosette whose radial sweep (sum frequency) and precession (difference frequency) have the ratio
    petals + 1/golden: the least rational choice, so successive sweeps keep falling between earlier ones
    and coverage grows steadily instead of saturating on a near-repeating pattern."""
    golden = (5**0.5 - 1) / 2
    diff = sweep_hz / (petals + golden)
    return RosettePattern(half_h_deg, half_v_deg, (sweep_hz + diff) / 2, (sweep_hz - diff) / 2)


# Coverage at 0.25 deg cells (tests/test_twin_patterns.py): Avia about 1/4 of the FoV in one 0.1 s
# frame, 70 % in 0.5 s, 95 % in 1 s; the flatter Horizon about 40 %, 87 %, ~100 %.
AVIA_PATTERN = _golden_rosette(35.2, 38.6, 109.2, 8)
HORIZON_PATTERN = _golden_rosette(40.85, 12.55, 90.0, 5)


@dataclass(frozen=True)
class ZigzagPattern:
    """The Livox Horizon's non-repetitive trace (Horizon user manual: 81.7 x 25.1 deg rectangular FoV, 6 lasers,
    240k points/s, 0.1 s coverage comparable to a 64-line spinning lidar): each line zig-zags horizontally across
    the whole FoV while drifting slowly up and down, the six lines a sixth of a vertical cycle apart. The two
    frequencies have a golden-ratio relation, so the trace never closes on itself and coverage keeps growing."""

    half_h_deg: float
    half_v_deg: float
    f_h_hz: float  # horizontal sweeps (back and forth) per second
    f_v_hz: float
    points_per_s: int = 240_000
    lines: int = 6

    def rays(self, start_s: float, period_s: float) -> FrameRays:
        first = int(np.ceil(start_s * self.points_per_s - 1e-9))
        last = int(np.ceil((start_s + period_s) * self.points_per_s - 1e-9))
        n = np.arange(first, last)
        tau = n / self.points_per_s
        line = (n % self.lines).astype(np.uint16)
        azimuth = np.radians(self.half_h_deg) * _triangle(self.f_h_hz * tau + line / (2 * self.lines))
        elevation = np.radians(self.half_v_deg) * _triangle(self.f_v_hz * tau + line / self.lines)
        offsets = tau - start_s
        return FrameRays(_unit(azimuth, elevation), offsets, line, offsets, np.arange(len(n)))


def _triangle(x: np.ndarray) -> np.ndarray:
    """Triangle wave of period 1 in [-1, 1]."""
    return 4 * np.abs(x - np.floor(x + 0.5)) - 1


# 6 lines x 2 sweeps x 53 Hz x 0.1 s = 64 horizontal traces per frame (the manual's "64-line" comparison).
HORIZON_REAL_PATTERN = ZigzagPattern(40.85, 12.55, 53.0, 53.0 / (10 + (5**0.5 - 1) / 2))
