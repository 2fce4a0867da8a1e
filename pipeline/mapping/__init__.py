"""Algorithm 1 of the TIERS paper: a prior map from still Avia submaps, placed by lidar odometry on the
OS0 and merged by GICP, then denoised and voxelised.

Stages (one module each): odometry -> still -> submaps -> merge -> denoise; build.py runs them on a bag."""

from lidarbench.pipeline.mapping.config import MapConfig

__all__ = ["MapConfig"]
