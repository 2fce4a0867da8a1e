"""Progress reporting and cancellation for long pipeline work.

Pipeline functions take `progress: Progress | None`. The CLI passes a tqdm-backed one, the server
a job-backed one that stores the percentage and checks for cancellation."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field


class Cancelled(RuntimeError):
    """Raised inside pipeline work when the caller asked to stop."""


@dataclass
class Progress:
    """Reports fraction done in [0, 1] per named stage; `should_stop` is polled between steps."""

    report: Callable[[str, float, str], None] = lambda stage, fraction, message: None
    should_stop: Callable[[], bool] = lambda: False
    log: Callable[[str], None] = lambda line: None

    def update(self, stage: str, fraction: float, message: str = "") -> None:
        if self.should_stop():
            raise Cancelled(f"cancelled during {stage}")
        self.report(stage, min(max(fraction, 0.0), 1.0), message)

    def sub(self, stage: str, start: float, end: float) -> Progress:
        """A progress that maps [0, 1] of a sub-stage onto [start, end] of this one."""
        span = end - start
        return Progress(
            report=lambda s, f, m: self.report(stage if s == stage else f"{stage}: {s}", start + span * f, m),
            should_stop=self.should_stop,
            log=self.log,
        )


def silent() -> Progress:
    return Progress()


@dataclass
class TqdmProgress:
    """A CLI progress bar: one tqdm bar, relabelled per stage, in percent."""

    desc: str = ""
    _bar: object = field(default=None, init=False, repr=False)

    def as_progress(self) -> Progress:
        return Progress(report=self._report, log=self._log)

    def _report(self, stage: str, fraction: float, message: str) -> None:
        from tqdm import tqdm

        if self._bar is None:
            fmt = "{l_bar}{bar}| {n:.0f}% [{elapsed}<{remaining}]"
            self._bar = tqdm(total=100, desc=self.desc or stage, unit="%", bar_format=fmt)
        bar = self._bar
        bar.set_description(stage)  # type: ignore[attr-defined]
        if message:
            bar.set_postfix_str(message)  # type: ignore[attr-defined]
        bar.n = round(fraction * 100, 1)  # type: ignore[attr-defined]
        bar.refresh()  # type: ignore[attr-defined]

    def _log(self, line: str) -> None:
        import sys

        from tqdm import tqdm

        tqdm.write(line, file=sys.stderr)  # beside the bar: stdout carries a command's --json output alone

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()  # type: ignore[attr-defined]
