"""start_viewer / stop as `lidarbench serve` uses them: in the same process as a real uvicorn
serving the real server app, the viewer starts without reading the data directory, serves its
page, and stop() ends its tab threads and frees its port while uvicorn keeps serving."""

from __future__ import annotations

import socket
import threading
import time
import urllib.request

import pytest
from headless import chromium
from lidarbench.web.viewer.app import start_viewer
from lidarbench.web.viewer.data import ViewerSettings
from lidarbench.web.viewer.links import viewer_link

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _port_free(port: int) -> bool:
    """Whether a server could listen on the port now. SO_REUSEADDR as every server sets it: the
    closed connections' TIME_WAIT does not count, a socket still listening does."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            s.listen()
        except OSError:
            return False
        return True


def _get(url: str) -> int:
    with urllib.request.urlopen(url, timeout=10) as r:
        return int(r.status)


@pytest.fixture
def uvicorn_server(tmp_path):
    import uvicorn
    from lidarbench.server.app import create_app
    from lidarbench.server.settings import Settings

    port = _free_port()
    app = create_app(Settings(data_dir=tmp_path / "data", port=port))
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.time() + 30
    while not server.started and time.time() < deadline:
        time.sleep(0.05)
    assert server.started, "uvicorn did not start"
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(timeout=10)


def test_viewer_beside_uvicorn_starts_and_stops_cleanly(tmp_path, uvicorn_server):
    port = _free_port()
    missing = tmp_path / "not-yet"  # the viewer reads nothing until a tab connects
    viewer = start_viewer(ViewerSettings(data_dir=missing, db_url=f"sqlite:///{tmp_path / 'none.db'}", port=port))
    try:
        assert viewer.port == port and viewer.url == f"http://127.0.0.1:{port}/"
        assert not missing.exists() and not _port_free(port)
        assert _get(viewer.url) == 200 and _get(uvicorn_server + "/leaderboard") == 200
        with chromium() as browser:
            page = browser.new_page()
            page.goto(viewer_link(viewer.url, "Indoor06", view="Map"))  # shipped ground truth, no bag
            session = viewer.wait_for_sessions(1)[0]
            ctx = session.wait_loaded()
            assert ctx.files.name == "Indoor06" and ctx.ground_truth is not None
            threads = [t for t in threading.enumerate() if t.name.startswith("viewer-client-")]
            assert threads
            viewer.stop()
            assert viewer.sessions == {}
            assert not any(t.is_alive() for t in threads)
            page.close()
    finally:
        viewer.stop()  # a second stop is harmless
    assert _port_free(port)
    assert _get(uvicorn_server + "/leaderboard") == 200  # uvicorn is untouched by the viewer's stop

    # The same port can be taken again at once (serve restarted in one process).
    again = start_viewer(ViewerSettings(data_dir=missing, port=port))
    try:
        assert again.port == port and _get(again.url) == 200
    finally:
        again.stop()
    assert _port_free(port)
