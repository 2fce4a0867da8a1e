"""Platform motion of a pushed cart: a C2 path through the scene, a smooth stop-and-go speed
profile starting still, heading along the path, roll/pitch from the terrain plus a small sway.

All derivatives are analytic (velocity, acceleration, body angular rate), so the IMU model is
consistent with the poses by construction rather than by numerical differentiation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.twin.config import MotionConfig
from lidarbench.pipeline.twin.scenes import Scene
from scipy.interpolate import CubicSpline

GRAVITY = np.array([0.0, 0.0, -9.80665])


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10 - 15 * x + 6 * x**2)


def _smoothstep_d(x: np.ndarray) -> np.ndarray:
    inside = (x > 0) & (x < 1)
    return np.where(inside, 30 * x**2 * (1 - x) ** 2, 0.0)


def _smoothstep_dd(x: np.ndarray) -> np.ndarray:
    inside = (x > 0) & (x < 1)
    return np.where(inside, 60 * x * (1 - x) * (1 - 2 * x), 0.0)


def _smoothstep_int(x: np.ndarray) -> np.ndarray:
    """Integral of the smoothstep from 0 to x (0 before, grows linearly with slope 1 after x = 1)."""
    xc = np.clip(x, 0.0, 1.0)
    return xc**4 * (2.5 - 3 * xc + xc**2) + np.maximum(x - 1.0, 0.0)


def euler_zyx_matrices(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    m = np.empty((len(yaw), 3, 3))
    m[:, 0, 0], m[:, 0, 1], m[:, 0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    m[:, 1, 0], m[:, 1, 1], m[:, 1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    m[:, 2, 0], m[:, 2, 1], m[:, 2, 2] = -sp, cp * sr, cp * cr
    return m


@dataclass(frozen=True)
class Kinematics:
    """Platform (base_link) state at N times, world frame unless noted."""

    t: np.ndarray
    position: np.ndarray  # (N, 3)
    rotation: np.ndarray  # (N, 3, 3) base_link -> world
    velocity: np.ndarray  # (N, 3)
    acceleration: np.ndarray  # (N, 3)
    omega_body: np.ndarray  # (N, 3) angular rate in base_link


@dataclass(frozen=True)
class SpeedProfile:
    """v(t) = cruise * sum of smooth ramps up at `starts` and down at `stops`."""

    cruise: float
    ramp: float
    starts: np.ndarray
    stops: np.ndarray

    def _terms(self, t: np.ndarray, fn: object) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)[..., None]
        up = fn((t - self.starts) / self.ramp)  # type: ignore[operator]
        down = fn((t - self.stops) / self.ramp)  # type: ignore[operator]
        return (up - down).sum(-1)

    def distance(self, t: np.ndarray) -> np.ndarray:
        return self.cruise * self.ramp * self._terms(t, _smoothstep_int)

    def speed(self, t: np.ndarray) -> np.ndarray:
        return self.cruise * self._terms(t, _smoothstep)

    def accel(self, t: np.ndarray) -> np.ndarray:
        return self.cruise / self.ramp * self._terms(t, _smoothstep_d)

    def jerk(self, t: np.ndarray) -> np.ndarray:
        return self.cruise / self.ramp**2 * self._terms(t, _smoothstep_dd)

    def still_intervals(self, duration: float) -> list[tuple[float, float]]:
        """Intervals where the platform does not move (speed exactly zero)."""
        out, t0 = [], 0.0
        for a, b in zip(self.starts, self.stops, strict=True):
            if a > t0:
                out.append((t0, float(min(a, duration))))
            t0 = float(b + self.ramp)
        if t0 < duration:
            out.append((t0, duration))
        return out


def speed_profile(cfg: MotionConfig, duration: float, rng: np.random.Generator) -> SpeedProfile:
    """Still start (capped at a quarter of the run), then drive / stop alternately."""
    t = min(cfg.initial_still_s, duration / 4)
    starts, stops = [], []
    while t < duration:
        drive = max(2.5 * cfg.ramp_s, rng.uniform(0.6, 1.4) * cfg.stop_every_s)
        starts.append(t)
        stops.append(t + drive - cfg.ramp_s)
        t += drive + rng.uniform(*cfg.stop_duration_s)
    return SpeedProfile(cfg.speed_mps, cfg.ramp_s, np.array(starts), np.array(stops))


@dataclass(frozen=True)
class Vibration:
    """Small platform vibration on six axes (world x, y, z in m; roll, pitch, yaw in rad): a slow sway present
    all the time plus a faster one scaled by speed / cruise. Each is a sum of three sinusoids per axis with
    weights summing to one, so `still_amp` / `moving_amp` bound the axis' excursion. Analytic derivatives keep
    the IMU consistent with the truth."""

    still_amp: np.ndarray  # (6,)
    moving_amp: np.ndarray  # (6,)
    still_freq_hz: np.ndarray  # (6, 3)
    moving_freq_hz: np.ndarray  # (6, 3)
    phases: np.ndarray  # (2, 6, 3)
    weights: np.ndarray  # (2, 6, 3)

    @classmethod
    def draw(cls, still_m: float, still_rad: float, moving_m: float, moving_rad: float,
             rng: np.random.Generator) -> Vibration:  # fmt: skip
        w = rng.uniform(0.5, 1.0, (2, 6, 3))
        return cls(
            np.array([still_m] * 3 + [still_rad] * 3), np.array([moving_m] * 3 + [moving_rad] * 3),
            rng.uniform(0.3, 0.8, (6, 3)), rng.uniform(4.0, 12.0, (6, 3)),
            rng.uniform(0, 2 * np.pi, (2, 6, 3)), w / w.sum(-1, keepdims=True),
        )  # fmt: skip

    def _waves(self, t: np.ndarray, which: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        f = self.still_freq_hz if which == 0 else self.moving_freq_hz
        w = 2 * np.pi * f
        ph = t[:, None, None] * w + self.phases[which]
        c = self.weights[which]
        sin, cos = np.sin(ph), np.cos(ph)
        return (c * sin).sum(-1), (c * w * cos).sum(-1), -(c * w**2 * sin).sum(-1)

    def terms(self, t: np.ndarray, m: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[np.ndarray, ...]:
        """(value, first, second derivative), each (N, 6); `m` is speed / cruise with its two derivatives."""
        g, g1, g2 = self._waves(t, 0)
        h, h1, h2 = self._waves(t, 1)
        m0, m1, m2 = (x[:, None] for x in m)
        a0, a1 = self.still_amp, self.moving_amp
        value = a0 * g + a1 * m0 * h
        first = a0 * g1 + a1 * (m1 * h + m0 * h1)
        second = a0 * g2 + a1 * (m2 * h + 2 * m1 * h1 + m0 * h2)
        return value, first, second


class Motion:
    """The platform trajectory over a scene's closed path, optionally with a small vibration on top."""

    def __init__(self, scene: Scene, cfg: MotionConfig, duration: float, rng: np.random.Generator,
                 vibration: Vibration | None = None) -> None:  # fmt: skip
        self.cfg = cfg
        self.duration = duration
        self.profile = speed_profile(cfg, duration, rng)
        self._path, self.length = _arc_length_spline(scene.path)
        s = np.linspace(0, self.length, max(16, int(self.length / 0.5)), endpoint=False)
        xy, tangent = self._path(s), self._path(s, 1)
        normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1) / np.linalg.norm(tangent, axis=1)[:, None]
        # The wheels average the ground over the cart's footprint (~1.5 m), so smooth before fitting.
        z = _circular_mean(scene.ground(xy), 3)
        side = _circular_mean((scene.ground(xy + 0.3 * normal) - scene.ground(xy - 0.3 * normal)) / 0.6, 3)
        self._z = _periodic(s, z, self.length)
        self._roll = _periodic(s, np.arctan(side), self.length)
        self._sway = rng.uniform(0, 2 * np.pi, 4)
        self.vibration = vibration

    def _sway_terms(self, t: np.ndarray, v: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, ...]:
        """Roll/pitch sway proportional to speed (zero while still) and their time derivatives."""
        amp = np.radians(self.cfg.wobble_deg) / self.cfg.speed_mps
        w = 2 * np.pi * np.array([0.9, 2.1, 1.1, 2.7])
        ph = w * t[:, None] + self._sway
        base = np.sin(ph) * np.array([1.0, 0.4, 1.0, 0.4])
        rate = np.cos(ph) * w * np.array([1.0, 0.4, 1.0, 0.4])
        roll = amp * v * (base[:, 0] + base[:, 1])
        pitch = amp * v * (base[:, 2] + base[:, 3])
        droll = amp * (a * (base[:, 0] + base[:, 1]) + v * (rate[:, 0] + rate[:, 1]))
        dpitch = amp * (a * (base[:, 2] + base[:, 3]) + v * (rate[:, 2] + rate[:, 3]))
        return roll, pitch, droll, dpitch

    def kinematics(self, t: np.ndarray) -> Kinematics:
        t = np.asarray(t, dtype=np.float64)
        s, v, a = self.profile.distance(t), self.profile.speed(t), self.profile.accel(t)
        p1, p2 = self._path(s, 1), self._path(s, 2)
        xy = self._path(s)
        z, z1, z2 = self._z(s) + self.cfg.base_height_m, self._z(s, 1), self._z(s, 2)
        position = np.column_stack([xy, z])
        velocity = np.column_stack([p1 * v[:, None], z1 * v])
        acceleration = np.column_stack([p2 * (v**2)[:, None] + p1 * a[:, None], z2 * v**2 + z1 * a])
        yaw = np.arctan2(p1[:, 1], p1[:, 0])
        dyaw = (p1[:, 0] * p2[:, 1] - p1[:, 1] * p2[:, 0]) / (p1**2).sum(1) * v
        sroll, spitch, dsroll, dspitch = self._sway_terms(t, v, a)
        slope = np.hypot(p1[:, 0], p1[:, 1])
        pitch = -np.arctan(z1 / slope) + spitch
        dpitch = -(z2 / slope) / (1 + (z1 / slope) ** 2) * v + dspitch
        roll = self._roll(s) + sroll
        droll = self._roll(s, 1) * v + dsroll
        if self.vibration is not None:
            cruise = self.cfg.speed_mps
            m = (v / cruise, a / cruise, self.profile.jerk(t) / cruise)
            vib, vib1, vib2 = self.vibration.terms(t, m)
            position, velocity, acceleration = position + vib[:, :3], velocity + vib1[:, :3], acceleration + vib2[:, :3]
            roll, pitch, yaw = roll + vib[:, 3], pitch + vib[:, 4], yaw + vib[:, 5]
            droll, dpitch, dyaw = droll + vib1[:, 3], dpitch + vib1[:, 4], dyaw + vib1[:, 5]
        rotation = euler_zyx_matrices(yaw, pitch, roll)
        omega = np.column_stack(
            [
                droll - dyaw * np.sin(pitch),
                dpitch * np.cos(roll) + dyaw * np.sin(roll) * np.cos(pitch),
                -dpitch * np.sin(roll) + dyaw * np.cos(roll) * np.cos(pitch),
            ]
        )
        return Kinematics(t, position, rotation, velocity, acceleration, omega)

    def poses(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rotations (N, 3, 3), positions (N, 3)) of base_link in the world."""
        k = self.kinematics(t)
        return k.rotation, k.position

    def angular_acceleration(self, t: np.ndarray, h: float = 1e-4) -> np.ndarray:
        """Body-frame angular acceleration by central difference (only the IMU lever arm needs it)."""
        t = np.asarray(t, dtype=np.float64)
        return (self.kinematics(t + h).omega_body - self.kinematics(t - h).omega_body) / (2 * h)


def _periodic(s: np.ndarray, values: np.ndarray, length: float) -> CubicSpline:
    x = np.append(s, length)
    return CubicSpline(x, np.concatenate([values, values[:1]]), bc_type="periodic", extrapolate="periodic")


def _arc_length_spline(waypoints: np.ndarray) -> tuple[CubicSpline, float]:
    """A periodic C2 spline of the closed path, re-parametrised so its parameter is (nearly) arc length."""
    first = _periodic(_chord(waypoints), waypoints, _chord_total(waypoints))
    u = np.linspace(0, _chord_total(waypoints), 4000, endpoint=False)
    dense = first(u)
    seg = np.linalg.norm(np.diff(np.vstack([dense, dense[:1]]), axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(s[-1])
    knots = np.linspace(0, length, max(12, int(length / 0.5)), endpoint=False)
    resampled = np.column_stack([np.interp(knots, s[:-1], dense[:, i]) for i in range(2)])
    return _periodic(knots, resampled, length), length


def _circular_mean(values: np.ndarray, half_width: int) -> np.ndarray:
    kernel = np.ones(2 * half_width + 1) / (2 * half_width + 1)
    padded = np.concatenate([values[-half_width:], values, values[:half_width]])
    return np.convolve(padded, kernel, mode="valid")


def _chord(p: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def _chord_total(p: np.ndarray) -> float:
    return float(_chord(p)[-1] + np.linalg.norm(p[0] - p[-1]))
