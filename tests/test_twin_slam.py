"""A real lidar odometry (KISS-ICP, with its per-point-time deskewing) localises on a twin bag read back
through pipeline.bags: the long corridor is not geometrically degenerate, and the clouds' timing and
motion distortion are what a SLAM method expects."""

from __future__ import annotations

import numpy as np
import pytest
from lidarbench.pipeline.bags.reader import open_bag
from lidarbench.pipeline.twin import MotionConfig, SceneConfig, SimConfig, rebuild, simulate


@pytest.mark.slow
def test_kiss_icp_follows_the_truth_in_the_corridor(tmp_path):
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = SimConfig(
        scene=SceneConfig("corridor", seed=1), seed=1, duration_s=12.0, sensors=("OS0",), resolution="512x10",
        motion=MotionConfig(initial_still_s=1.0, ramp_s=1.0), imus=False, ouster_images=False, mocap=False,
    )  # fmt: skip
    res = simulate(cfg, tmp_path)
    kc = KISSConfig()
    kc.data.max_range, kc.data.min_range, kc.mapping.voxel_size = 50.0, 0.3, 0.25
    odometry = KissICP(kc)
    estimates, stamps = [], []
    with open_bag(res.bag) as bag:
        for frame in bag.frames(["OS0"]):
            valid = frame.raw["range"] > 0
            times = frame.points["time"][valid].astype(np.float64) / 0.1  # scan-relative in [0, 1)
            odometry.register_frame(frame.xyz()[valid].astype(np.float64), times)
            estimates.append(odometry.last_pose.copy())
            stamps.append(frame.stamp - cfg.start_time)
    _, motion, mounts = rebuild(cfg)
    # KISS-ICP deskews to the middle of each sweep, so its pose is the sensor's at stamp + half a period.
    rot, pos = motion.poses(np.array(stamps) + 0.05)
    truth = np.zeros((len(stamps), 4, 4))
    truth[:, :3, :3], truth[:, :3, 3], truth[:, 3, 3] = rot, pos, 1.0
    truth = truth @ mounts["OS0"].matrix
    relative = np.linalg.inv(truth[0]) @ truth
    err = np.linalg.norm(np.array(estimates)[:, :3, 3] - relative[:, :3, 3], axis=1)
    travelled = np.linalg.norm(np.diff(relative[:, :3, 3], axis=0), axis=1).sum()
    assert travelled > 6.0
    assert err.max() < 0.15 and err[-1] < 0.1, f"max {err.max():.3f} m, final {err[-1]:.3f} m over {travelled:.1f} m"
