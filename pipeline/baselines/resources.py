"""CPU and memory of the process doing the work, sampled from outside with psutil (the paper's ROS resource
monitor reports a node the same way: CPU in percent of one core, so 2 busy threads read 200), and the platform
the figures were measured on.

Memory is the resident set without file-backed pages (RSS - shared): the bag reader memory-maps the bag, and
every scan read leaves its pages resident, so plain RSS grew with the bag (1.35 GB for any pipeline on a
1.25 GB OS0 1024x10 bag) where a ROS node receives its messages over a socket. The plain RSS peak is kept as
rss_total_peak_mb."""

from __future__ import annotations

import os
import platform
import time
from dataclasses import dataclass, field
from typing import Any


@dataclass
class ResourceSampler:
    """Call `sample()` every few hundred ms while the process runs; only samples after `begin()` count."""

    pid: int
    _proc: Any = None
    _t0: float | None = None
    _cpu0: float | None = None
    _t_last: float | None = None
    _cpu_last: float | None = None
    _rss: list[float] = field(default_factory=list)
    _total_peak: float = 0.0

    def __post_init__(self) -> None:
        import psutil

        self._proc = psutil.Process(self.pid)

    def begin(self) -> None:
        """The work starts now (after imports and opening the bag)."""
        self._t0, self._cpu0 = self._read()
        self._t_last, self._cpu_last = self._t0, self._cpu0

    def sample(self) -> None:
        import psutil

        try:
            now, cpu = self._read()
            mem = self._proc.memory_info()
            rss = float(mem.rss - getattr(mem, "shared", 0)) / 2**20
        except (psutil.NoSuchProcess, psutil.ZombieProcess, psutil.AccessDenied):
            return  # it just ended: the last sample stands
        if self._t0 is None:
            return
        self._t_last, self._cpu_last = now, cpu
        self._rss.append(rss)
        self._total_peak = max(self._total_peak, float(mem.rss) / 2**20)

    def _read(self) -> tuple[float, float]:
        times = self._proc.cpu_times()
        return time.perf_counter(), float(times.user + times.system)

    def summary(self) -> dict[str, float | None]:
        """cpu_percent: mean over the work (CPU seconds / wall seconds x 100); rss peak and mean in MiB."""
        cpu = None
        if self._t0 is not None and self._t_last is not None and self._t_last > self._t0:
            cpu = round(100.0 * (float(self._cpu_last or 0) - float(self._cpu0 or 0)) / (self._t_last - self._t0), 1)
        rss = self._rss
        return {"cpu_percent": cpu, "rss_peak_mb": round(max(rss), 1) if rss else None,
                "rss_mean_mb": round(sum(rss) / len(rss), 1) if rss else None,
                "rss_total_peak_mb": round(self._total_peak, 1) if rss else None, "samples": len(rss)}


def platform_info() -> dict[str, Any]:
    """CPU model, cores, RAM and OS of this machine."""
    import psutil

    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": model,
        "cores": psutil.cpu_count(logical=False) or os.cpu_count(),
        "logical_cores": os.cpu_count(),
        "ram_gb": round(psutil.virtual_memory().total / 2**30, 1),
        "os": platform.platform(terse=True),
        "python": platform.python_version(),
    }


def platform_label(info: dict[str, Any], width: int = 80) -> str:
    """One line for a table cell (the submissions' platform column holds 80 characters)."""
    text = f"{info.get('cpu')}, {info.get('logical_cores')} cores, {info.get('ram_gb')} GB, {info.get('os')}"
    return text if len(text) <= width else text[: width - 1] + "…"
