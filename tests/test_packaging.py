"""The built wheel works outside the checkout: it installs only the `lidarbench` package (with the manifest and
the dataset's ground-truth files inside), and from a directory elsewhere `lidarbench ape --extrinsic`,
`lidarbench simulate` + `lidarbench info` on a twin bag and `lidarbench serve` (one request) work.

The fresh venv reuses the installed dependencies (numpy, open3d, ...) through a .pth file naming the running
interpreter's package folders, except any that holds a `lidarbench` package (a checkout or an editable
install), so the wheel is the only lidarbench it can import."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import sysconfig
import time
import zipfile
from pathlib import Path

import httpx
import pytest
from repo import REPO_ROOT
from test_server_support import free_port

pytestmark = pytest.mark.slow

# what a clean clone holds that the build does not need (and a developer's checkout may hold a lot of)
IGNORED = shutil.ignore_patterns(".git", ".venv", "var", "build", "dist", "*.egg-info", "__pycache__", "out",
                                 ".pytest_cache", ".ruff_cache")


def _build_wheel(tmp: Path) -> Path:
    """`pip wheel --no-deps` of a copy of the checkout (pip builds in the source tree; the copy keeps
    build/ and egg-info out of the checkout and apart from concurrent runs)."""
    for need in ("setuptools", "wheel"):  # the build runs without isolation: no download of build tools
        if not _importable(need):
            pytest.fail(f"{need} is missing: install the test extra (pip install -e '.[test]')")
    source = tmp / "src"
    shutil.copytree(REPO_ROOT, source, symlinks=True, ignore=IGNORED)
    out = tmp / "wheel"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(out),
                    str(source)], check=True, capture_output=True, text=True)
    (wheel,) = out.glob("lidarbench-*.whl")
    return wheel


def _importable(name: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(name) is not None


def _fresh_venv(tmp: Path, wheel: Path) -> Path:
    """A venv holding the wheel alone; then a .pth shares the running interpreter's site-packages folders (for
    the dependencies), leaving out any that holds a `lidarbench` folder. The wheel goes in first, so pip sees an
    environment without lidarbench (the shared folders' editable-install metadata is none of its business)."""
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps",
                    str(wheel)], check=True, capture_output=True, text=True)
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             check=True, capture_output=True, text=True).stdout.strip()
    shared = [p for p in sys.path if p.endswith("site-packages") and Path(p).is_dir()
              and not (Path(p) / "lidarbench").exists()]
    assert sysconfig.get_paths()["purelib"] in shared
    Path(purelib, "zz_shared_dependencies.pth").write_text("\n".join(shared) + "\n")
    return venv


def _env(venv: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("LIDARBENCH_", "PYTHON", "VIRTUAL_ENV"))}
    return {**env, "PATH": f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}", "PYTHONUNBUFFERED": "1"}


def test_wheel_installs_and_runs_outside_the_checkout(tmp_path: Path) -> None:
    wheel = _build_wheel(tmp_path)
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith((".dist-info", ".data"))}
    assert top == {"lidarbench"}, f"top-level packages besides lidarbench: {sorted(top - {'lidarbench'})}"
    assert "lidarbench/data_manifest.json" in names
    for f in (REPO_ROOT / "data" / "tiers").rglob("*"):
        if f.is_file():
            assert f"lidarbench/data/tiers/{f.relative_to(REPO_ROOT / 'data' / 'tiers')}" in names
    assert any(n.startswith("lidarbench/server/migrations/versions/") for n in names)
    assert "lidarbench/web/templates/error.html" in names

    venv = _fresh_venv(tmp_path, wheel)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = _env(venv)
    lidarbench = str(venv / "bin" / "lidarbench")

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        proc = subprocess.run([lidarbench, *args], cwd=work, env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, f"lidarbench {' '.join(args)} exited {proc.returncode}:\n{proc.stderr}"
        return proc

    where = subprocess.run([str(venv / "bin" / "python"), "-c", "import lidarbench, lidarbench.pipeline.manifest as m;"
                            " print(lidarbench.__file__); print(m.DEFAULT_MANIFEST)"],
                           cwd=work, env=env, capture_output=True, text=True, check=True).stdout.split()
    for path in where:  # the package and its manifest come from the venv, never from the checkout
        assert Path(path).resolve().is_relative_to(venv.resolve()), path

    shutil.copy(REPO_ROOT / "data" / "tiers" / "ground_truth" / "GT_indoor06.csv", work)
    shutil.copy(REPO_ROOT / "data" / "examples" / "indoor06_os0_estimate.tum", work)
    ape = run("ape", "GT_indoor06.csv", "indoor06_os0_estimate.tum", "--extrinsic", "OS0")
    assert "APE w.r.t. trans" in ape.stdout and "rmse" in ape.stdout

    run("simulate", "--out", "twin", "--duration", "1", "--sensors", "OS0", "--resolution", "512x10",
        "--no-images", "--scene", "corridor")
    (bag,) = (work / "twin").glob("*.bag")
    info = run("info", str(bag.relative_to(work)))
    assert "OS0-128" in info.stdout and "points/frame" in info.stdout

    _serve_one_request(lidarbench, work, env)


def _serve_one_request(lidarbench: str, work: Path, env: dict[str, str]) -> None:
    port = free_port()
    log = open(work / "serve.log", "wb")
    proc = subprocess.Popen([lidarbench, "serve", "--host", "127.0.0.1", "--port", str(port), "--no-viewer",
                             "--data", "var"], cwd=work, env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        while True:
            assert proc.poll() is None, f"serve exited {proc.returncode}:\n{(work / 'serve.log').read_text()}"
            try:
                response = httpx.get(f"http://127.0.0.1:{port}/api/sequences", timeout=2)
                break
            except httpx.HTTPError:
                assert time.monotonic() < deadline, f"serve did not answer:\n{(work / 'serve.log').read_text()}"
                time.sleep(0.3)
        assert response.status_code == 200, response.text
        assert any(s["name"] == "Indoor06" for s in response.json())
        assert (work / "var" / "lidarbench.db").is_file()  # the data directory defaults stay relative to cwd
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        log.close()
