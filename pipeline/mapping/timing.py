"""Wall and CPU seconds per pipeline stage: on a machine shared with other work the wall time tells more about
the others than about the stage, the CPU time (all threads of this process) does not."""

from __future__ import annotations

import time
from dataclasses import dataclass, field


@dataclass
class StageClock:
    wall: dict[str, float] = field(default_factory=dict)
    cpu: dict[str, float] = field(default_factory=dict)
    _started: tuple[float, float] = (0.0, 0.0)

    def start(self) -> None:
        self._started = (time.perf_counter(), time.process_time())

    def stop(self, stage: str) -> None:
        """Record the time since the last start() as `stage`."""
        wall, cpu = self._started
        self.wall[stage] = time.perf_counter() - wall
        self.cpu[stage] = time.process_time() - cpu
