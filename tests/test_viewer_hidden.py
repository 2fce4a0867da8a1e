"""Hidden ground truth in the viewer: for a sequence an admin marked hidden in the server's
database (real SQLite file made by the server's migrations, flag set by SQL), no view draws the
ground truth, no per-pose error, error plot or colour-by-error exists, and no message sent to
the browser carries ground-truth coordinates; the same sequence visible does show them, and a
toggle while the tab is open takes effect without reconnecting."""

from __future__ import annotations

import dataclasses
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from headless import chromium
from lidarbench.pipeline.trajectory import read_trajectory
from lidarbench.pipeline.trajectory.core import Trajectory
from lidarbench.pipeline.trajectory.write import format_trajectory
from lidarbench.web.viewer.app import ClientSession, ViewerApp
from lidarbench.web.viewer.context import HIDDEN_LABEL
from lidarbench.web.viewer.data import ViewerSettings, ground_truth_hidden
from lidarbench.web.viewer.links import viewer_link
from scipy.spatial import cKDTree
from viewer_support import open_tab, until

SEQ = "Twin01"
BLANK = "Blank01"  # a sequence folder with nothing in it: where a tab starts before switching
PUBLISHED = ((0.0111, 0.0022, 0.0133, 0.97), (0.0555, 0.0066, 0.0577, 0.91))  # mean, std, rmse, coverage


# --- the data layer on its own -------------------------------------------------------------------


def _set_hidden(db: Path, name: str, hidden: bool) -> None:
    """What the server's admin route stores, written by SQL as an admin tool would."""
    with sqlite3.connect(db) as conn:
        conn.execute("INSERT INTO sequence_settings (name, hidden_ground_truth, updated_at) "
                     "VALUES (?, ?, CURRENT_TIMESTAMP) ON CONFLICT(name) DO UPDATE SET "
                     "hidden_ground_truth = excluded.hidden_ground_truth", (name, int(hidden)))


def test_hidden_flag_read_from_the_servers_table(tmp_path):
    from lidarbench.server.db import prepare

    db = tmp_path / "lidarbench.db"
    url = f"sqlite:///{db}"
    assert ground_truth_hidden(url, SEQ) is False  # no database at all
    with sqlite3.connect(db) as conn:  # a database the server's migrations never ran on
        conn.execute("CREATE TABLE other (x INTEGER)")
    assert ground_truth_hidden(url, SEQ) is False
    db.unlink()
    prepare(url)
    assert ground_truth_hidden(url, SEQ) is False  # table, no row: the default
    _set_hidden(db, SEQ, True)
    assert ground_truth_hidden(url, SEQ) is True and ground_truth_hidden(url, SEQ.lower()) is True
    assert ground_truth_hidden(url, "Indoor06") is False
    _set_hidden(db, SEQ, False)
    assert ground_truth_hidden(url, SEQ) is False
    # A file that is there but cannot be read as a database: hidden (never show what may be withheld).
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"not a database" * 100)
    assert ground_truth_hidden(f"sqlite:///{junk}", SEQ) is True


# --- the viewer in a browser ---------------------------------------------------------------------


def _make_db(url: str, truth: Trajectory) -> list[int]:
    from lidarbench.server.db import prepare
    from lidarbench.server.models import Submission, User

    _, factory = prepare(url)
    rng = np.random.default_rng(7)
    ids = []
    with factory() as db:
        user = User(name="carol", token_hash="2" * 64)
        db.add(user)
        db.flush()
        for n, (noise, (mean, std, rmse, cov)) in enumerate(zip((0.02, 0.08), PUBLISHED, strict=True)):
            est = Trajectory(truth.stamps, truth.positions + rng.normal(0, noise, truth.positions.shape)
                             + [2.0, -1.0, 0.3], truth.quaternions)
            sub = Submission(user_id=user.id, sequence=SEQ, method=f"m{n}", sensor="OS0", frame="base_link",
                             filename=f"e{n}.tum", format="tum", raw=format_trajectory(est, "tum").encode(),
                             raw_sha256="0" * 64, status="scored", ape_mean=mean, ape_std=std, ape_rmse=rmse,
                             coverage=cov)
            db.add(sub)
            db.flush()
            ids.append(sub.id)
        db.commit()
    return ids


def _write_map(seq_dir: Path, truth: Trajectory) -> None:
    """A small built map around the trajectory (its content does not matter here)."""
    import open3d as o3d

    rng = np.random.default_rng(1)
    xyz = truth.positions[rng.integers(0, len(truth), 20_000)] + rng.normal(0, 2.0, (20_000, 3))
    o3d.io.write_point_cloud(str(seq_dir / "map.pcd"), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz)))


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    data = tmp_path_factory.mktemp("hidden") / "data"
    seq_dir = data / "sequences" / SEQ
    subprocess.run([sys.executable, "-m", "lidarbench", "simulate", "--scene", "indoor_lab", "--duration", "2",
                    "--seed", "4", "--resolution", "512x10", "--sensors", "OS0", "--out", str(seq_dir)],
                   check=True, capture_output=True)
    (data / "sequences" / BLANK).mkdir()
    truth = read_trajectory(next(seq_dir.glob("*.base_link.tum"))).trajectory
    _write_map(seq_dir, truth)
    db = data / "lidarbench.db"
    ids = _make_db(f"sqlite:///{db}", truth)
    app = ViewerApp(ViewerSettings(data_dir=data, db_url=f"sqlite:///{db}", port=0))
    with chromium() as browser:
        yield {"app": app, "browser": browser, "ids": ids, "db": db, "truth": truth}
    app.stop()


class Tap:
    """Every message the server sends to one tab, kept as sent (viser's recorder hook with a
    filter that keeps nothing itself)."""

    def __init__(self, session: ClientSession) -> None:
        self.messages: list[Any] = []
        session.client._websock_connection.get_message_serializer(self._keep)

    def _keep(self, message: Any) -> bool:
        self.messages.append(message)
        return False

    def arrays(self) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for m in list(self.messages):
            _collect(m, out, [])
        return out

    def strings(self) -> list[str]:
        out: list[str] = []
        for m in list(self.messages):
            _collect(m, [], out)
        return out


def _collect(value: Any, arrays: list[np.ndarray], strings: list[str]) -> None:
    if isinstance(value, np.ndarray):
        arrays.append(value)
    elif isinstance(value, str):
        strings.append(value)
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            _collect(getattr(value, f.name), arrays, strings)
    elif isinstance(value, dict):
        for v in value.values():
            _collect(v, arrays, strings)
    elif isinstance(value, list | tuple):
        for v in value:
            _collect(v, arrays, strings)


def carries_trajectory(arr: np.ndarray, truth: np.ndarray, tol: float = 2e-3) -> bool:
    """Whether an array of 3D points is (a part of) the truth's polyline under some translation
    (every view re-centres on an origin of its own): its first point is put on each truth pose in
    turn and the next points must all land on truth poses, then 90% of all of them."""
    if arr.dtype.kind != "f" or arr.size < 24 or arr.size % 3:
        return False
    pts = np.unique(np.asarray(arr, dtype=np.float64).reshape(-1, 3), axis=0)[:4000]
    if len(pts) < 8:
        return False
    tree = cKDTree(truth)
    probe = pts[1:9]
    for anchor in (pts[0], pts[len(pts) // 2]):
        offsets = anchor - truth  # candidate translations
        d, _ = tree.query((probe[None, :, :] - offsets[:, None, :]).reshape(-1, 3))
        for j in np.flatnonzero((d.reshape(len(truth), -1) < tol).all(axis=1)):
            dist, _ = tree.query(pts - offsets[j])
            if np.mean(dist < tol) > 0.9:
                return True
    return False


def _open(world, link: str) -> tuple[Any, ClientSession]:
    return open_tab(world, link, viewport=(1000, 700))



def _switch(session: ClientSession, name: str, view: str) -> None:
    session.sequence_dropdown.value = name
    until(lambda: session.context.files.name == name and session._pending_sequence is None
           and session._loaded.is_set(), what=f"tab on {name}")
    session.show_view(view)


def _choose_all(session: ClientSession) -> None:
    view = session.views["Compare"]
    for cb in view.checks.values():
        cb.value = True
    until(lambda: len(view.overlays) == len(view.checks) and view._drawn is not None, what="overlays drawn")


def _visit_every_view(session: ClientSession) -> None:
    for name in ("Browse", "Map", "Compare"):
        session.show_view(name)
        session.seek(session.clock.start + 0.8)
        time.sleep(0.6)
    session.set_playing(True)
    time.sleep(1.0)
    session.set_playing(False)


@pytest.mark.browser
@pytest.mark.slow
def test_hidden_sequence_sends_no_ground_truth(world):
    app, truth = world["app"], world["truth"].positions
    _set_hidden(world["db"], SEQ, True)
    page, s = _open(world, viewer_link(app.url, BLANK))
    assert not s.hidden_label.visible
    tap = Tap(s)
    _switch(s, SEQ, "Compare")
    ctx = s.context
    assert ctx.gt_hidden and ctx.ground_truth is None
    assert np.allclose(ctx.track.positions, 0.0)  # the platform's track is not the ground truth's
    assert s.hidden_label.visible and HIDDEN_LABEL in s.hidden_label.content
    _choose_all(s)
    compare = s.views["Compare"]
    assert "gt" not in compare.nodes and "gt_now" not in compare.nodes
    assert compare.plot is None and compare.by_error is None and compare.align is None
    for i in world["ids"]:
        o = compare.overlays[f"sub:{i}"]
        # Not even the submissions' own paths: a good estimate would show the ground truth.
        assert f"est/sub:{i}" not in compare.nodes and f"marker/sub:{i}" not in compare.nodes
        assert len(o.positions) == 0 and len(o.errors) == 0 and not np.isfinite(o.coverage)
        assert {k: v for k, v in o.stats.items() if k != "_align"} == {}
    # The legend has the leaderboard's figures and nothing computed here (no max, no own rmse).
    for mean, std, rmse, cov in PUBLISHED:
        assert f"mean {mean:.3f} m, std {std:.3f}, rmse {rmse:.3f}; coverage {cov:.0%}" in compare.legend.content
    assert "max" not in compare.legend.content
    _visit_every_view(s)
    assert "gt" not in s.views["Map"].nodes and "platform" not in s.views["Map"].nodes
    assert s.views["Map"].shown  # the map itself is shown
    assert np.allclose(s.views["Browse"].nodes["platform"].position, 0.0)
    assert "lidar/OS0" in s.views["Browse"].nodes

    # Nothing that reached this tab carries the ground truth: no polyline, no error plot.
    arrays = tap.arrays()
    assert len(arrays) > 10
    assert not any(carries_trajectory(a, truth) for a in arrays)
    strings = tap.strings()
    assert not any("APE over time" in x or "/gt" in x for x in strings)
    assert any(HIDDEN_LABEL in x for x in strings)
    page.close()


@pytest.mark.browser
@pytest.mark.slow
def test_visible_sequence_shows_ground_truth_and_a_toggle_hides_it(world):
    """The same checks on the same sequence visible find the ground truth (so they can fail);
    hiding it by SQL while the tab is open reloads the tab without it."""
    app, truth = world["app"], world["truth"].positions
    _set_hidden(world["db"], SEQ, False)
    page, s = _open(world, viewer_link(app.url, BLANK))
    tap = Tap(s)
    _switch(s, SEQ, "Compare")
    assert not s.context.gt_hidden and s.context.ground_truth is not None and not s.hidden_label.visible
    _choose_all(s)
    compare = s.views["Compare"]
    assert {"gt", "gt_now"} <= set(compare.nodes) and compare.plot is not None
    assert all(len(o.errors) > 10 for o in compare.overlays.values())
    compare.by_error.value = True
    until(lambda: compare._drawn is not None and compare._drawn[2], what="colour by error")
    _visit_every_view(s)
    assert "gt" in s.views["Map"].nodes
    assert sum(carries_trajectory(a, truth) for a in tap.arrays()) >= 2  # compare and map polylines
    assert any("APE over time" in x for x in tap.strings())

    # An admin hides it while the tab is open: the tab reloads the sequence without it.
    s.show_view("Compare")
    t_before = s.clock.t
    _set_hidden(world["db"], SEQ, True)
    until(lambda: s.context.gt_hidden and s._loaded.is_set() and s._pending_sequence is None,
           what="the tab to notice the hidden setting")
    assert s.context.ground_truth is None and s.hidden_label.visible
    assert abs(s.clock.t - t_before) < 1e-6  # same moment after the reload
    tap.messages.clear()
    _choose_all(s)
    compare = s.views["Compare"]
    assert "gt" not in compare.nodes and compare.plot is None
    _visit_every_view(s)
    assert not any(carries_trajectory(a, truth) for a in tap.arrays())

    # And shown again.
    _set_hidden(world["db"], SEQ, False)
    until(lambda: not s.context.gt_hidden and s._loaded.is_set() and s._pending_sequence is None,
           what="the tab to notice the visible setting")
    _choose_all(s)
    assert "gt" in s.views["Compare"].nodes
    page.close()


@pytest.mark.browser
@pytest.mark.slow
def test_leaderboard_link_to_a_hidden_sequence(world):
    """A leaderboard link straight into the comparison of a hidden sequence: the linked
    submission is listed with its published figures, and its trajectory is not drawn."""
    app, ids = world["app"], world["ids"]
    _set_hidden(world["db"], SEQ, True)
    page, s = _open(world, viewer_link(app.url, SEQ, [ids[0]], view="Compare"))
    compare = s.views["Compare"]
    until(lambda: list(compare.overlays) == [f"sub:{ids[0]}"], what="the linked submission")
    assert "gt" not in compare.nodes and compare.plot is None
    assert len(compare.overlays[f"sub:{ids[0]}"].positions) == 0
    assert not any(name.startswith(("est/", "marker/")) for name in compare.nodes)
    assert "(as published)" in compare.legend.content
    page.close()
