"""The CLI's progress: its log lines stay off stdout, which carries a command's --json output alone."""

from __future__ import annotations

from lidarbench.pipeline.progress import TqdmProgress


def test_progress_log_lines_go_to_stderr(capsys) -> None:
    bar = TqdmProgress("test")
    progress = bar.as_progress()
    progress.update("stage", 0.5, "half")
    progress.log("dense map: Avia clock offset +0.50 ms")
    bar.close()
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "clock offset" in captured.err
