"""The CLI turns user errors (LidarbenchError, OSError) into one line and exit code 2, and lets programming
errors raise with their traceback (no broad `except KeyError` / `except ValueError`)."""

from __future__ import annotations

import pytest
from lidarbench.pipeline.errors import LidarbenchError, UnknownNameError
from lidarbench.pipeline.manifest import Manifest

from lidarbench.cli import main


def test_unknown_names_are_user_errors_without_quotes(capsys):
    assert main(["fetch", "Indoor99", "--no-bag", "--data", "unused"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lidarbench: error: unknown sequence 'Indoor99'; known: ")
    assert issubclass(UnknownNameError, LidarbenchError) and issubclass(UnknownNameError, KeyError)


def test_a_programming_error_raises_with_its_traceback(monkeypatch, capsys):
    def broken(self: Manifest, name: str) -> None:
        raise KeyError("a bug, not a user error")

    monkeypatch.setattr(Manifest, "sequence", broken)
    with pytest.raises(KeyError, match="a bug"):
        main(["fetch", "Indoor06", "--no-bag", "--data", "unused"])
    assert capsys.readouterr().err == ""


def test_bad_flag_values_are_config_errors(tmp_path, capsys):
    assert main(["localize", "--scans", str(tmp_path), "--init", str(tmp_path / "i.tum"), "--map",
                 str(tmp_path / "m.pcd"), "--out", str(tmp_path / "o.tum"), "--resolution", "0"]) == 2
    assert "lidarbench: error: flags: resolution must be positive, got 0.0" in capsys.readouterr().err
    assert main(["simulate", "--out", str(tmp_path), "--duration", "-1"]) == 2
    assert "flags: duration must be positive" in capsys.readouterr().err


def test_missing_files_are_os_errors(tmp_path, capsys):
    assert main(["build-map", str(tmp_path), "--out", str(tmp_path / "o"), "--config", str(tmp_path / "no.json")]) == 2
    assert f"{tmp_path / 'no.json'}: No such file or directory" in capsys.readouterr().err
