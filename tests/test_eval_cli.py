"""`lidarbench ape` / `lidarbench rpe` as a user runs them: real processes, real files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from lidarbench.pipeline.evaluation import ApeConfig, evaluate_ape
from lidarbench.pipeline.trajectory import read_trajectory, write_trajectory
from repo import REPO_ROOT
from test_eval_support import assert_stats_equal, evo_ape, noisy, rigid

GT = REPO_ROOT / "data" / "tiers" / "ground_truth"
REF = GT / "GT_indoor08.csv"
JSON_KEYS = {"rmse", "mean", "median", "std", "min", "max", "sse", "matched", "coverage", "ref_format",
             "est_format", "warnings"}


def _run(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "lidarbench", *map(str, args)], capture_output=True, text=True,
                          cwd=REPO_ROOT, timeout=120)


@pytest.fixture(scope="module")
def est_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A noisy estimate of Indoor08 in the TIERS CSV format."""
    gt = read_trajectory(REF).trajectory
    path = tmp_path_factory.mktemp("cli") / "est_indoor08.csv"
    return write_trajectory(path, noisy(gt, np.random.default_rng(8)), "tiers_csv")


def test_ape_json_has_the_documented_keys_and_evo_numbers(est_csv: Path) -> None:
    proc = _run("ape", REF, est_csv, "--align", "sim3", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert JSON_KEYS <= set(out)
    assert (out["ref_format"], out["est_format"]) == ("tum", "tiers_csv")
    assert out["ref_time_unit"] == "s" and out["est_time_unit"] == "ns"
    ref, est = read_trajectory(REF).trajectory, read_trajectory(est_csv).trajectory
    evo = evo_ape(ref, est, "sim3")
    assert out["matched"] == evo.matched
    assert_stats_equal(out, evo.stats, "cli sim3")
    assert any("nanoseconds" in w for w in out["warnings"])  # the reader's unit note reaches the user
    assert 0.99 < out["coverage"] <= 1.0 and out["diverged"] is False


def test_ape_table_shows_stats_formats_and_warnings(est_csv: Path) -> None:
    proc = _run("ape", REF, est_csv, "--pose-relation", "rot", "--align", "origin")
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    assert "APE w.r.t. rot (deg), origin alignment" in text
    assert "[tum, 900 poses, stamps s]" in text and "[tiers_csv, 900 poses, stamps ns]" in text
    for key in ("rmse", "mean", "median", "std", "min", "max", "sse"):
        assert f"  {key:>7}  " in text
    assert "warnings:" in text and "nanoseconds" in text


def test_offset_n_to_align_and_formats_are_passed_through(tmp_path: Path) -> None:
    gt = read_trajectory(REF).trajectory
    shifted = rigid(gt, np.random.default_rng(2))
    shifted = type(shifted)(shifted.stamps + 2.5, shifted.positions, shifted.quaternions)
    est = write_trajectory(tmp_path / "est.txt", shifted, "tum")
    proc = _run("ape", REF, est, "--offset", "-2.5", "--n-to-align", "300", "--max-diff", "0.02",
                "--ref-format", "tum", "--est-format", "tum", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    ours = evaluate_ape(gt, read_trajectory(est).trajectory, ApeConfig(offset=-2.5, n_to_align=300, max_diff=0.02))
    assert out["matched"] == ours.matched == len(gt) and out["aligned_poses"] == 300
    assert out["rmse"] == pytest.approx(ours.stats["rmse"], abs=1e-12) and out["rmse"] < 1e-9


def test_interpolate_flag(est_csv: Path) -> None:
    proc = _run("ape", REF, est_csv, "--interpolate", "--pose-relation", "full", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    ref, est = read_trajectory(REF).trajectory, read_trajectory(est_csv).trajectory
    evo = evo_ape(ref, est, "se3", "full", interpolate=True)
    assert out["association"] == "interpolated" and out["matched"] == evo.matched
    assert_stats_equal(out, evo.stats, "cli interpolated")


def test_rpe_json_in_metres(est_csv: Path) -> None:
    proc = _run("rpe", REF, est_csv, "--delta", "1", "--delta-unit", "m", "--pose-relation", "rot", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert JSON_KEYS <= set(out) and out["metric"] == "rpe" and out["unit"] == "deg"
    assert out["delta_unit"] == "m" and out["pairs"] > 10


def test_invalid_input_prints_file_line_problem_and_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text("0.0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n0.2 0 zero 0 0 0 0 1\n0.3 0 0 0 0 0 0 1\n")
    proc = _run("ape", REF, bad, "--json")
    assert proc.returncode == 2 and proc.stdout == ""
    assert f"{bad}:3" in proc.stderr and "zero" in proc.stderr
    missing = _run("ape", REF, tmp_path / "nope.txt")
    assert missing.returncode == 2 and "nope.txt" in missing.stderr


def test_unscorable_settings_exit_1_with_the_reason(est_csv: Path) -> None:
    proc = _run("ape", REF, est_csv, "--offset", "1000")
    assert proc.returncode == 1 and "no matching stamps" in proc.stderr
    road03 = GT / "GT_road03.csv"
    proc = _run("ape", road03, road03, "--pose-relation", "full")
    assert proc.returncode == 1 and "no usable orientation" in proc.stderr
    proc = _run("ape", REF, est_csv, "--extrinsic", "NoSuchLidar")
    assert proc.returncode == 2 and "unknown sensor" in proc.stderr


def test_extrinsic_from_the_manifest(est_csv: Path) -> None:
    plain = json.loads(_run("ape", REF, est_csv, "--align", "none", "--json").stdout)
    proc = _run("ape", REF, est_csv, "--align", "none", "--extrinsic", "OS1", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["extrinsic"] == "OS1" and out["rmse"] > plain["rmse"] + 0.3  # OS1 sits ~0.58 m off base_link


def test_plot_writes_a_png(est_csv: Path, tmp_path: Path) -> None:
    for metric in ("ape", "rpe"):
        out = tmp_path / f"{metric}.png"
        proc = _run(metric, REF, est_csv, "--plot", out)
        assert proc.returncode == 0, proc.stderr
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000


def test_ape_imports_neither_open3d_nor_viser_nor_server(est_csv: Path) -> None:
    code = (
        "import json, sys\n"
        "from lidarbench.cli import main\n"
        f"code = main(['ape', {str(REF)!r}, {str(est_csv)!r}, '--json'])\n"
        "print(json.dumps({'code': code, 'modules': sorted(sys.modules)}))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO_ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    last = json.loads(proc.stdout.strip().splitlines()[-1])
    assert last["code"] == 0
    top = {m.split(".")[0] for m in last["modules"]} | {".".join(m.split(".")[:2]) for m in last["modules"]}
    assert not top & {"open3d", "viser", "lidarbench.server", "lidarbench.web"}
    assert "matplotlib" not in top  # only with --plot


EXAMPLE = REPO_ROOT / "data" / "examples" / "indoor06_os0_estimate.tum"
INDOOR06 = GT / "GT_indoor06.csv"


def test_readme_rpe_example_warns_of_the_os0_frame_and_is_right_with_the_extrinsic() -> None:
    wrong = json.loads(_run("rpe", INDOOR06, EXAMPLE, "--delta", "1", "--delta-unit", "m", "--json").stdout)
    assert wrong["rmse"] > 0.5
    offset = [w for w in wrong["warnings"] if "fixed" in w]
    assert offset and ("44." in offset[0] or "45." in offset[0]) and "about z" in offset[0]
    assert offset[0].endswith("score with --extrinsic OS0")
    right = _run("rpe", INDOOR06, EXAMPLE, "--extrinsic", "OS0", "--delta", "1", "--delta-unit", "m", "--json")
    fixed = json.loads(right.stdout)
    assert fixed["rmse"] < 0.05 and not [w for w in fixed["warnings"] if "fixed" in w]


def test_default_alignment_is_named_in_the_table_and_the_json(est_csv: Path) -> None:
    table = _run("ape", REF, est_csv).stdout
    assert "SE(3) Umeyama alignment" in table.splitlines()[0]
    assert "alignment  se3 = evo -a (lidarbench's default; evo's default is none)" in table
    out = json.loads(_run("rpe", REF, est_csv, "--json", "--align", "scale").stdout)
    assert (out["align"], out["align_evo_flags"], out["align_title"]) == ("scale", "-s", "scale correction only")


def test_help_documents_every_new_option() -> None:
    ape = _run("ape", "--help").stdout
    for flag in ("--ref-topic", "--est-topic", "scale", "point_distance", "rot_part", "angle_rad", "--repair-rotations",
                 "evo's own", "TOPIC:PARENT.CHILD"):
        assert flag in ape, flag
    assert "--all-pairs" in _run("rpe", "--help").stdout


@pytest.mark.parametrize(
    ("metric", "ours", "evo"),
    [("ape", ["--align", "scale", "--pose-relation", "point_distance"], ["-s", "-r", "point_distance"]),
     ("rpe", ["--align", "sim3", "--all-pairs", "--delta", "2", "--delta-unit", "m", "--pose-relation", "angle_rad"],
      ["-as", "--all_pairs", "-d", "2", "-u", "m", "-r", "angle_rad"])],
)
def test_cli_equals_the_evo_cli(tmp_path: Path, metric: str, ours: list[str], evo: list[str]) -> None:
    gt = read_trajectory(REF).trajectory
    est = noisy(gt, np.random.default_rng(3))
    ref_path = write_trajectory(tmp_path / "ref.tum", gt, "tum")
    est_path = write_trajectory(tmp_path / "est.tum", est, "tum")
    mine = json.loads(_run(metric, ref_path, est_path, "--json", *ours).stdout)
    zip_path = tmp_path / "evo.zip"
    code = f"import sys; from evo.cli.entry_points import {metric}; sys.argv[0] = 'evo_{metric}'; {metric}()"
    proc = subprocess.run([sys.executable, "-c", code, "tum", ref_path, est_path, *evo, "--save_results", zip_path],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    with zipfile.ZipFile(zip_path) as z:
        stats = json.loads(z.read("stats.json"))
    for key, value in stats.items():
        assert abs(mine[key] - value) <= 1e-9 * max(abs(value), 1e-3), (key, mine[key], value)


@pytest.mark.parametrize("extra", [[], ["--extrinsic", "OS0"], ["--pose-relation", "angle_deg", "--align", "origin"]])
def test_ape_keeps_scipy_pydantic_and_pandas_out(extra: list[str]) -> None:
    # scipy.spatial (~0.4-1.3 s) and pydantic (through the manifest) were most of a whole-process run
    code = (
        "import json, sys\n"
        "from lidarbench.cli import main\n"
        f"code = main(['ape', {str(INDOOR06)!r}, {str(EXAMPLE)!r}, '--json', *{extra!r}])\n"
        "print(json.dumps({'code': code, 'modules': sorted(sys.modules)}))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO_ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    last = json.loads(proc.stdout.strip().splitlines()[-1])
    top = {m.split(".")[0] for m in last["modules"]}
    assert last["code"] == 0 and not top & {"scipy", "pydantic", "pandas", "open3d", "viser", "rosbags"}
    assert "lidarbench.commands.fetch" not in last["modules"]  # only the named command's module is imported


def test_cli_start_up_environment_keeps_evo_numbers_bit_for_bit(tmp_path: Path) -> None:
    """`lidarbench ape` sets OPENBLAS_THREAD_TIMEOUT for a faster start (lidarbench/commands/ape.py); BLAS must
    still run with evo's thread count. 6,000 UTM-scale poses: the dot product behind np.linalg.norm (Sim(3)'s
    variance) is threaded above 10,000 values, and one thread instead of two moves every statistic by ~1e-10."""
    from evo import main_ape
    from evo.core import metrics as evo_metrics
    from evo.core import sync as evo_sync
    from evo.tools import file_interface

    rng = np.random.default_rng(5)
    n = 6000
    stamps = 1.7e9 + np.arange(n) * 0.1
    p = np.array([450123.25, 6712345.75, 112.0]) + np.cumsum(rng.normal(0, 0.3, (n, 3)), axis=0)
    est_p = (p - p[0]) * 1.02 + p[0] + rng.normal(0, 0.03, p.shape)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    ref_path, est_path = tmp_path / "ref.tum", tmp_path / "est.tum"
    for path, pos in ((ref_path, p), (est_path, est_p)):
        np.savetxt(path, np.column_stack([stamps, pos, q]), fmt="%.6f %.4f %.4f %.4f %.1f %.1f %.1f %.1f")
    mine = json.loads(_run("ape", ref_path, est_path, "--align", "sim3", "--json").stdout)
    ref, est = evo_sync.associate_trajectories(file_interface.read_tum_trajectory_file(str(ref_path)),
                                               file_interface.read_tum_trajectory_file(str(est_path)))
    evo = main_ape.ape(ref, est, evo_metrics.PoseRelation.translation_part, align=True, correct_scale=True)
    assert {k: mine[k] for k in evo.stats} == {k: float(v) for k, v in evo.stats.items()}


@pytest.mark.parametrize(("given", "seen"), [(None, "4"), ("20", "20")])
def test_ape_sets_the_blas_spin_timeout_unless_the_user_did(est_csv: Path, given: str | None, seen: str) -> None:
    code = (
        "import os\n"
        "from lidarbench.cli import main\n"
        f"main(['ape', {str(REF)!r}, {str(est_csv)!r}, '--json'])\n"
        "print(os.environ.get('OPENBLAS_THREAD_TIMEOUT'))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_THREAD_TIMEOUT"}
    if given:
        env["OPENBLAS_THREAD_TIMEOUT"] = given
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO_ROOT, env=env,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == seen


def test_ape_pauses_the_collector_only_while_it_runs(est_csv: Path, monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    import gc

    from lidarbench.cli import main
    from lidarbench.commands import ape

    during: list[bool] = []
    score = ape.execute

    def recording(*args: object) -> int:
        during.append(gc.isenabled())
        return score(*args)

    monkeypatch.setattr(ape, "execute", recording)
    assert main(["ape", str(REF), str(est_csv), "--json"]) == 0
    assert during == [False] and gc.isenabled()
    assert json.loads(capsys.readouterr().out)["matched"] > 0


@pytest.mark.parametrize("columns", [None, "60", "200", "0", "wide"])
def test_help_width_is_shutils(columns: str | None, monkeypatch: pytest.MonkeyPatch) -> None:
    """lidarbench.cli's formatter finds the terminal width without importing shutil (kept out of `ape`)."""
    import shutil

    from lidarbench.cli import terminal_columns

    monkeypatch.delenv("COLUMNS", raising=False)
    if columns is not None:
        monkeypatch.setenv("COLUMNS", columns)
    assert terminal_columns() == shutil.get_terminal_size().columns
