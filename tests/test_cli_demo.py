"""`lidarbench demo`: builds the twin sequence once, seeds scored submissions, serves leaderboard + viewer."""

from __future__ import annotations

import importlib.util
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(data: Path, port: int, viewer_port: int) -> tuple[subprocess.Popen, Path]:
    log = data.parent / f"demo-{time.monotonic_ns()}.log"
    proc = subprocess.Popen(
        [sys.executable, "-m", "lidarbench", "demo", "--data", str(data), "--port", str(port),
         "--viewer-port", str(viewer_port), "--duration", "4", "--resolution", "512x10"],
        stdout=open(log, "wb"), stderr=subprocess.STDOUT, start_new_session=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    return proc, log


def _wait_for(url: str, proc: subprocess.Popen, log: Path, timeout: float = 240) -> httpx.Response:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"demo exited with {proc.returncode}:\n{log.read_text(errors='replace')}")
        try:
            response = httpx.get(url, timeout=3)
            if response.status_code == 200:
                return response
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    raise AssertionError(f"{url} did not answer in {timeout} s:\n{log.read_text(errors='replace')}")


def _stop(proc: subprocess.Popen) -> None:
    os.killpg(proc.pid, signal.SIGINT)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def test_demo_serves_leaderboard_and_viewer_and_reuses_its_data(tmp_path: Path, browser) -> None:
    data = tmp_path / "var"
    port, viewer_port = _free_port(), _free_port()
    proc, log = _start(data, port, viewer_port)
    try:
        board = _wait_for(f"http://127.0.0.1:{port}/leaderboard", proc, log)
        out = log.read_text()
        viewer_url = re.search(r"3D viewer\s+(http://\S+)", out).group(1)
        assert _wait_for(viewer_url, proc, log).status_code == 200
        assert "KISS-ICP (demo)" in board.text and "published" in board.text
        assert f"127.0.0.1:{viewer_url.rsplit(':', 1)[1].strip('/')}" in board.text, "rows link into the viewer"
        subs = httpx.get(f"http://127.0.0.1:{port}/api/leaderboard", params={"sequence": "Indoor06"}).json()
        assert subs, "demo submissions are scored and ranked"
        assert "API token: lb_" in out
        twin = httpx.get(f"http://127.0.0.1:{port}/api/leaderboard", params={"sequence": "Twin-IndoorLab"}).json()
        if importlib.util.find_spec("evalio") is not None:  # the [baselines] extra seeds measured rows
            measured = {r["method"].split()[0] for r in twin["rows"] if r["origin"] == "measured"}
            assert measured == {"kiss-icp", "lio-sam"}, twin["rows"]
        # A 4 s twin starts with 1 s standing still: enough for Algorithm 1's one submap, so the map is built.
        assert "demo map: building" in out and "demo map: not built" not in out
    finally:
        _stop(proc)
    assert list((data / "sequences" / "Twin-IndoorLab").glob("*.bag"))
    proc, log = _start(data, port, viewer_port)
    try:
        _wait_for(f"http://127.0.0.1:{port}/leaderboard", proc, log)
        assert "demo sequence: reusing" in log.read_text() and "demo map: reusing" in log.read_text()
        if importlib.util.find_spec("evalio") is not None:
            assert "demo baseline kiss-icp on OS0: measured row" in log.read_text()
            assert "(cached run)" in log.read_text()
    finally:
        _stop(proc)
    _the_demo_map_view_shows_the_built_map(data, browser)


def _the_demo_map_view_shows_the_built_map(data: Path, browser) -> None:
    """The viewer on the demo's data directory (in this process, to read its scene state): the Map view
    of the demo twin draws the map `demo` built, not "No built map"."""
    import numpy as np
    from lidarbench.web.viewer.app import ViewerApp
    from lidarbench.web.viewer.data import ViewerSettings
    from lidarbench.web.viewer.links import viewer_link
    from viewer_support import open_tab, until

    from lidarbench.commands.demo import DEMO_SEQUENCE

    built = data / "sequences" / DEMO_SEQUENCE / "map" / "map.pcd"
    assert built.is_file()
    app = ViewerApp(ViewerSettings(data_dir=data, port=0))
    try:
        page, s = open_tab({"app": app, "browser": browser}, viewer_link(app.url, DEMO_SEQUENCE, view="Map"))
        view = s.views["Map"]
        until(lambda: view.shown and view.points_shown > 10_000, timeout=60, what="the demo map's tiles")
        # build-map writes the map as PCD and PLY: the viewer may read either
        assert view.levels is not None and view.levels.path.resolve().parent == built.resolve().parent
        assert "No built map" not in view.info.content and "map height" in view.colour_bar.content
        tiles = [h for n, h in view.nodes.items() if n.startswith("tile/")]
        assert tiles and all(len(np.unique(np.asarray(h.colors).reshape(-1, 3), axis=0)) > 1 for h in tiles[:3])
        page.close()
    finally:
        app.stop()
