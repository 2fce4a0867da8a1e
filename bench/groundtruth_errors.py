"""Where a twin run's ground-truth trajectory error comes from: per pose the error against the twin's exact truth
(SE(3)-aligned as `lidarbench groundtruth`'s report does), in base_link axes (along/across/up), against the
platform's speed and over time, and the RMSE if the truth were sampled a time shift later (a stamp convention or
clock error shows as a minimum away from 0 ms).

    .venv/bin/python bench/groundtruth_errors.py GT_DIR BAG [--est groundtruth.tum]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def _tum(path: Path) -> tuple[np.ndarray, np.ndarray, Rotation]:
    a = np.loadtxt(path, comments="#")
    return a[:, 0], a[:, 1:4], Rotation.from_quat(a[:, 4:8])


def _truth_at(stamps: np.ndarray, pos: np.ndarray, rot: Rotation, t: np.ndarray) -> tuple[np.ndarray, Rotation]:
    t = np.clip(t, stamps[0], stamps[-1])
    return np.stack([np.interp(t, stamps, pos[:, k]) for k in range(3)], 1), Slerp(stamps, rot)(t)


def _umeyama(ref: np.ndarray, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mr, me = ref.mean(0), est.mean(0)
    u, _, vt = np.linalg.svd((ref - mr).T @ (est - me))
    s = np.eye(3)
    s[2, 2] = np.sign(np.linalg.det(u @ vt))
    r = u @ s @ vt
    return r, mr - r @ me


def errors(t_est: np.ndarray, p_est: np.ndarray, r_est: Rotation, truth: tuple, shift: float = 0.0) -> dict:
    p_ref, r_ref = _truth_at(*truth, t_est + shift)
    r, t = _umeyama(p_ref, p_est)
    p_al = p_est @ r.T + t
    r_al = Rotation.from_matrix(r) * r_est
    d_world = p_al - p_ref
    d_body = r_ref.inv().apply(d_world)  # base_link axes of the truth
    rot_err = (r_ref.inv() * r_al).as_rotvec()
    return {"p_ref": p_ref, "r_ref": r_ref, "d_body": d_body, "rot": np.degrees(rot_err)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("gt_dir", type=Path)
    parser.add_argument("bag", type=Path)
    parser.add_argument("--est", default="groundtruth.tum")
    args = parser.parse_args()
    stem = args.bag.name.removesuffix(".bag")
    truth = _tum(args.bag.parent / f"{stem}.base_link.tum")
    sim = json.loads((args.bag.parent / f"{stem}.sim.json").read_text())
    t0 = float(sim["derived"]["start_time"])
    offset = sim["derived"].get("realism", {}).get("clock_offset_s", {}).get("OS0", 0.0)
    t_est, p_est, r_est = _tum(args.gt_dir / args.est)
    print(f"{len(t_est)} poses; OS0 clock offset {1000 * offset:+.2f} ms; still {sim['derived']['still_intervals_s']}")
    e = errors(t_est, p_est, r_est, truth)
    # speed from the truth itself
    r_ref = e["r_ref"]
    dt = 0.05
    pa, ra = _truth_at(*truth, t_est - dt)
    pb, rb = _truth_at(*truth, t_est + dt)
    speed = np.linalg.norm(pb - pa, axis=1) / (2 * dt)
    yaw_rate = np.degrees(np.linalg.norm((ra.inv() * rb).as_rotvec(), axis=1)) / (2 * dt)
    v_body = r_ref.inv().apply(pb - pa) / (2 * dt)
    d, rot = e["d_body"], e["rot"]
    norm = np.linalg.norm(d, axis=1)
    print(f"RMSE {1000 * np.sqrt(np.mean(norm**2)):.2f} mm; per base_link axis (x fwd, y left, z up) RMSE mm: "
          f"{np.round(1000 * np.sqrt(np.mean(d**2, 0)), 2)}, mean mm {np.round(1000 * d.mean(0), 2)}")
    print(f"rotation RMSE {np.sqrt(np.mean(np.sum(rot**2, 1))):.3f} deg; per axis (roll, pitch, yaw) RMSE deg "
          f"{np.round(np.sqrt(np.mean(rot**2, 0)), 3)}, mean {np.round(rot.mean(0), 3)}")
    bins = [(0, 0.02), (0.02, 0.3), (0.3, 0.6), (0.6, 0.9), (0.9, 5)]
    print("speed bin m/s | n | RMSE mm | x y z RMSE mm | mean x y z mm | rot RMSE deg | r p y mean deg")
    for lo, hi in bins:
        m = (speed >= lo) & (speed < hi)
        if not m.any():
            continue
        print(f"{lo:.2f}-{hi:.2f} | {m.sum()} | {1000 * np.sqrt(np.mean(norm[m] ** 2)):.2f} | "
              f"{np.round(1000 * np.sqrt(np.mean(d[m] ** 2, 0)), 1)} | {np.round(1000 * d[m].mean(0), 1)} | "
              f"{np.sqrt(np.mean(np.sum(rot[m] ** 2, 1))):.3f} | {np.round(rot[m].mean(0), 3)}")
    print("time s | speed m/s | v_body | yaw rate deg/s | err x y z mm | rot r p y deg")
    for k in range(0, len(t_est), 5):
        print(f"{t_est[k] - t0:6.2f} | {speed[k]:.2f} | {np.round(v_body[k], 2)} | {yaw_rate[k]:5.1f} | "
              f"{np.round(1000 * d[k], 1)} | {np.round(rot[k], 3)}")
    print("truth shift ms | RMSE mm | rot RMSE deg")
    for shift_ms in (-100, -75, -50, -40, -30, -20, -10, -5, 0, 5, 10, 20, 30, 40, 50, 75, 100):
        s = errors(t_est, p_est, r_est, truth, shift_ms / 1000)
        n = np.linalg.norm(s["d_body"], axis=1)
        print(f"{shift_ms:+4d} | {1000 * np.sqrt(np.mean(n**2)):.2f} | {np.sqrt(np.mean(np.sum(s['rot']**2, 1))):.3f}")


if __name__ == "__main__":
    main()
