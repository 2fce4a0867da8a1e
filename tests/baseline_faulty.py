"""Pipelines that misbehave the ways real ones do, plugged in as a user's own (module:attr): the runner must
fail the run with their message and write nothing."""

from __future__ import annotations

import os

import numpy as np
from lidarbench.pipeline.baselines.base import TIERS_LIDARS, PipelineInfo


class _Faulty:
    mode = ""

    def __init__(self, name: str) -> None:
        self.name = name

    def info(self) -> PipelineInfo:
        return PipelineInfo(self.name, "0.0", "https://example.invalid", f"fails: {self.mode}", {"fail_at": 5}, False,
                            "tests", dict.fromkeys(TIERS_LIDARS))

    def start(self, params, lidar, imu):
        return _Run(self.mode, int(params["fail_at"]))


class _Run:
    def __init__(self, mode: str, fail_at: int) -> None:
        self.mode, self.fail_at, self.n = mode, fail_at, 0

    def add_imu(self, stamp, gyro, accel) -> None:
        return None

    def add_lidar(self, stamp, grid):
        self.n += 1
        pose = np.eye(4)
        if self.mode != "identity":
            pose[0, 3] = 0.05 * self.n
        if self.n >= self.fail_at:
            if self.mode == "throw":
                raise RuntimeError(f"solver failed on scan {self.n}")
            if self.mode == "abort":
                os.abort()  # what a failed assertion in compiled code does
            if self.mode == "diverge":
                pose[0, 3] = 1000.0
        return [(stamp, pose)]

    def finish(self):
        return []


class Throwing(_Faulty):
    mode = "throw"


class Aborting(_Faulty):
    mode = "abort"


class Diverging(_Faulty):
    mode = "diverge"


class IdentityOnly(_Faulty):
    mode = "identity"
