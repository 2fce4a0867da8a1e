"""The viewer in headless Chromium against a digital-twin bag, a built map and a real SQLite
database: each view opens, the timeline is driven from the page, the scene nodes are checked on
the server side (the ViewerApp in this process) and screenshots must not be blank."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from conftest import SHORT_TWIN
from headless import canvas_variance, chromium
from lidarbench.pipeline.trajectory import read_trajectory
from lidarbench.pipeline.trajectory.core import Trajectory
from lidarbench.pipeline.trajectory.write import format_trajectory
from lidarbench.pipeline.twin import SceneConfig, SimConfig
from lidarbench.web.viewer.app import ViewerApp
from lidarbench.web.viewer.data import ViewerSettings
from lidarbench.web.viewer.links import viewer_link
from viewer_support import open_tab, until, write_camera_bag

pytestmark = [pytest.mark.browser, pytest.mark.slow]
SEQ = "Twin01"
OTHER = "Twin02"  # a second, shorter twin to switch to
OTHER_TWIN = SimConfig(scene=SceneConfig("indoor_lab", seed=4), duration_s=1.5, seed=4, sensors=("OS0",),
                       resolution="512x10", ouster_images=False, mocap=False)


def _write_map(seq_dir: Path, truth: Trajectory) -> Path:
    """A built map as the mapping job would leave it: OS0 clouds placed by the truth, as PCD,
    shifted far from the origin (as a georeferenced map is) to exercise the re-centring."""
    import open3d as o3d
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.calibration.extrinsics import read_extrinsics
    from lidarbench.pipeline.manifest import load_manifest
    from lidarbench.web.viewer.playback import Downsampler, PoseTrack, prepare_cloud

    extr = read_extrinsics(next(seq_dir.glob("*.extrinsics.json")), load_manifest())["OS0"]
    track = PoseTrack(truth, origin=np.zeros(3))
    clouds = []
    with open_bag(next(seq_dir.glob("*.bag"))) as bag:
        for t in bag.stamps("OS0")[::5]:
            f = bag.frame_at("OS0", float(t))
            clouds.append(prepare_cloud(f.points, "OS0", f.stamp, track.pose(f.stamp) @ extr, None, Downsampler()).xyz)
    xyz = np.concatenate(clouds).astype(np.float64) + np.array([4.0e5, 6.6e6, 30.0])
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    path = seq_dir / "map.pcd"
    o3d.io.write_point_cloud(str(path), pcd)
    # The map's ground truth lives in the same (shifted) frame.
    shifted = Trajectory(truth.stamps, truth.positions + np.array([4.0e5, 6.6e6, 30.0]), truth.quaternions)
    (seq_dir / "groundtruth.tum").write_text(format_trajectory(shifted, "tum"))
    return path


def _make_db(url: str, gt: Trajectory, sequence: str = SEQ, count: int = 2) -> list[int]:
    """Submissions in the server's own schema (migrations of server/), stored as raw uploads."""
    from lidarbench.server.db import prepare
    from lidarbench.server.models import Submission, User

    _, session_factory = prepare(url)
    rng = np.random.default_rng(3)
    ids = []
    with session_factory() as db:
        user = User(name=f"alice-{sequence}", token_hash=sequence.ljust(64, "0")[:64])
        db.add(user)
        db.flush()
        sensors = ("OS0", "OS0", "OS1", "Velo", "Avia")
        for n, noise in enumerate((0.02, 0.10, 0.05, 0.15, 0.03)[:count]):
            est = Trajectory(gt.stamps, gt.positions + rng.normal(0, noise, gt.positions.shape) + [1.0, -2.0, 0.5],
                             gt.quaternions)
            raw = format_trajectory(est, "tum").encode()
            sub = Submission(user_id=user.id, sequence=sequence, method=f"method{n}", sensor=sensors[n],
                             frame="base_link",
                             filename=f"est{n}.tum", format="tum", raw=raw, raw_sha256="0" * 64, status="scored")
            db.add(sub)
            db.flush()
            ids.append(sub.id)
        db.commit()
    return ids


@pytest.fixture(scope="module")
def world(tmp_path_factory, place_twin):
    data = tmp_path_factory.mktemp("viewer") / "data"
    seq_dir = data / "sequences" / SEQ
    place_twin(SHORT_TWIN, seq_dir)
    truth = read_trajectory(next(seq_dir.glob("*.base_link.tum"))).trajectory
    _write_map(seq_dir, truth)
    write_camera_bag(data / "sequences" / "Cams01")
    other = data / "sequences" / OTHER
    place_twin(OTHER_TWIN, other)
    other_truth = read_trajectory(next(other.glob("*.base_link.tum"))).trajectory
    _write_map(other, other_truth)
    url = f"sqlite:///{data / 'lidarbench.db'}"
    ids = _make_db(url, truth, count=4)
    other_ids = _make_db(url, other_truth, OTHER, count=1)
    settings = ViewerSettings(data_dir=data, db_url=url, port=0, leaderboard_url="http://127.0.0.1:1/leaderboard")
    app = ViewerApp(settings)
    with chromium() as browser:
        yield {"app": app, "browser": browser, "ids": ids[:2], "more_ids": ids[2:], "other_ids": other_ids,
               "data": data}
    app.stop()


def _not_blank(page, path: Path) -> float:
    time.sleep(1.5)  # SwiftShader draws a few frames behind
    variance = canvas_variance(page.locator("canvas").first.screenshot(path=str(path)))
    assert variance > 50.0, f"canvas looks blank (pixel variance {variance:.1f}), see {path}"
    return variance


def test_browse_playback_from_the_page(world, tmp_path):
    app = world["app"]
    page, s = open_tab(world, viewer_link(app.url, SEQ))
    view = s.views["Browse"]
    assert s.active_view == "Browse"
    assert set(view.toggles) == {"OS0", "OS1", "Velo", "Avia"}
    until(lambda: all(f"lidar/{k}" in view.nodes for k in view.toggles), what="a cloud per lidar")
    budget = int(view.budget.value)
    assert sum(len(view.nodes[f"lidar/{k}"].points) for k in view.toggles) <= budget

    page.get_by_role("button", name="Play").click()
    until(lambda: s.clock.playing, what="Play from the page")
    t_play = s.clock.t
    until(lambda: s.clock.t > t_play + 1.0, what="time to advance while playing")
    sent = view.frames_sent
    until(lambda: view.frames_sent > sent + 5, what="frames to stream")
    assert s.fps.fps > 0
    page.get_by_role("button", name="Pause").click()
    until(lambda: not s.clock.playing, what="Pause from the page")

    # Frame step lands exactly on the next OS0 frame stamp.
    s.seek(s.clock.start + 1.0)
    page.get_by_role("button", name="next ▶").click()
    stamps = s.step_stamps()
    until(lambda: s.clock.t in set(stamps.tolist()) and s.clock.t > s.clock.start + 1.0, what="frame step")

    # Accumulation, colouring, platform and trail, side-panel images and the IMU plot.
    view.accumulate.value = 4
    view.colour_by.value = "intensity"
    until(lambda: view._rendered.get("OS0", ((),))[0].__len__() == 4, what="4 accumulated frames")
    colours = view.nodes["lidar/OS0"].colors
    assert len(np.unique(colours.reshape(-1, 3), axis=0)) > 10
    assert {"platform", "trail", "grid"} <= set(view.nodes)
    assert np.allclose(view.nodes["platform"].position, s.context.track.pose(s.clock.t)[:3, 3], atol=1e-4)
    assert {("OS0", "range_image"), ("OS0", "reflectivity_image")} <= set(view.images)
    s.seek(s.clock.start + 2.0)
    until(lambda: all(img.image.shape[0] > 8 for img in view.images.values()), what="images")
    until(lambda: view.imu_plot is not None and len(view.imu_plot.data[0]) > 50, what="IMU plot")
    assert view.imu_plot.data[0][-1] <= 0.0 + 1e-6 and view.imu_plot.data[0][0] >= -10.0

    # Follow camera: the world moves so that the platform stays where the camera looks.
    view.follow.value = True
    s.seek(s.clock.start + 2.8)
    target = s.context.track.pose(s.clock.t)[:3, 3]
    until(lambda: np.allclose(np.asarray(view.root.position) + view.nodes["platform"].position, 0, atol=1e-4)
           and np.linalg.norm(target) > 0.5, what="camera following")
    view.follow.value = False
    # Faster than real time (the clock's arithmetic is unit-tested; here: the control reaches it).
    s.speed.value = "4"
    assert s.clock.speed == 4.0
    s.seek(s.clock.start)
    s.set_playing(True)
    until(lambda: s.clock.t > s.clock.start + 2.0, what="4x playback")
    s.set_playing(False)

    # Per-lidar toggle hides that lidar.
    view.toggles["Velo"].value = False
    until(lambda: not view.nodes["lidar/Velo"].visible, what="Velo hidden")
    _not_blank(page, tmp_path / "browse.png")
    page.close()


def test_camera_images_in_the_side_panel(world):
    app = world["app"]
    page, s = open_tab(world, viewer_link(app.url, "Cams01"))
    view = s.views["Browse"]
    assert set(view.images) == {("L515", "color_image"), ("T265", "fisheye1_image")}
    assert s.context.ground_truth is None  # no truth: the platform stays at the origin
    s.seek(s.clock.start + 0.5)
    until(lambda: view.images[("L515", "color_image")].image.shape == (48, 64, 3), what="L515 colour image")
    until(lambda: view.images[("T265", "fisheye1_image")].image.shape == (80, 80, 3), what="T265 fisheye")
    assert view.images[("L515", "color_image")].image[0, -1, 0] == 255
    assert "lidar/Velo" in view.nodes and "Cams01" in s.status.content and "fps" in s.status.content
    page.close()


def test_calibration_overlay_switches_extrinsics(world, tmp_path):
    app = world["app"]
    page, s = open_tab(world, viewer_link(app.url, SEQ))
    page.get_by_role("button", name="Calibration").click()
    until(lambda: s.active_view == "Calibration", what="the calibration view")
    view = s.views["Calibration"]
    until(lambda: view._rendered is not None and len(view.residuals) == 3, what="calibration clouds")
    assert {f"sensor/{k}" for k in ("OS0", "OS1", "Velo", "Avia")} <= set(view.nodes)
    assert not s.views["Browse"].root.visible and view.root.visible
    assert view.kind.value == "twin"
    good = dict(view.residuals)
    assert "twin" in view.kind.options and "nominal" in view.kind.options
    # The twin was simulated with the published extrinsics: nominal ones fit measurably worse.
    view.kind.value = "nominal"
    until(lambda: view._rendered is not None and view._rendered[0] == "nominal", what="nominal extrinsics")
    worse = dict(view.residuals)
    assert worse["OS1"].median_m > good["OS1"].median_m
    assert "NN to OS0" in view.table.content and "Avia" in view.table.content
    _not_blank(page, tmp_path / "calibration.png")
    page.close()


def test_map_view_recentred_with_ground_truth(world, tmp_path):
    app = world["app"]
    page, s = open_tab(world, viewer_link(app.url, SEQ, view="Map"))
    view = s.views["Map"]
    until(lambda: view.shown and "gt" in view.nodes, what="map tiles and trajectory")
    levels = view.levels
    assert levels is not None and levels.centre[1] > 6.5e6
    tiles = {n: h for n, h in view.nodes.items() if n.startswith("tile/")}
    assert len(tiles) == len([t for t in view.shown if levels.levels[view.shown[t]].count(t)])
    assert all(h.precision == "float32" and float(np.abs(h.points).max()) < 100.0 for h in tiles.values())
    assert sum(len(h.points) for h in tiles.values()) == view.points_shown <= view.budget_points
    # The lab's ceiling is found and left out by default, so the room shows from above.
    assert levels.ceiling is not None and view.hide_ceiling.visible and view.hide_ceiling.value
    assert max(float(h.points[:, 2].max()) for h in tiles.values()) <= levels.ceiling + 1e-4
    view.hide_ceiling.value = False
    until(lambda: max(float(h.points[:, 2].max()) for n, h in list(view.nodes.items()) if n.startswith("tile/"))
          > levels.ceiling, what="the ceiling shown again")
    view.hide_ceiling.value = True
    gt_first = s.context.track.positions[0] + s.context.track.origin - levels.centre
    assert np.allclose(view.nodes["gt"].points[0, 0], gt_first, atol=1e-3)
    # A small budget coarsens tiles; only the tiles that changed are sent again.
    view.budget.value = 50
    until(lambda: 0 < view.points_shown <= 50_000, what="budget respected")
    assert sum(len(h.points) for n, h in view.nodes.items() if n.startswith("tile/")) == view.points_shown
    assert max(view.shown.values()) > 0
    _not_blank(page, tmp_path / "map.png")
    page.close()


def test_compare_view_from_a_leaderboard_link(world, tmp_path):
    app, ids = world["app"], world["ids"]
    page, s = open_tab(world, viewer_link(app.url, SEQ, ids, view="Compare"))
    view = s.views["Compare"]
    assert s.selection.submissions == tuple(ids) and s.active_view == "Compare"
    until(lambda: len(view.overlays) == 2, what="both submissions overlaid")
    for i in ids:
        assert f"est/sub:{i}" in view.nodes and f"marker/sub:{i}" in view.nodes
    rmse = [view.overlays[f"sub:{i}"].stats["rmse"] for i in ids]
    assert rmse[0] < rmse[1] < 0.5  # aligned: the constant offset is gone, the noise remains
    assert "APE rmse" in view.legend.content and "method1" in view.legend.content
    assert "leaderboard" in s.header.content
    # The error plot's cursor follows the timeline.
    s.seek(s.clock.start + 2.0)
    until(lambda: abs(view.plot.data[0][np.argmax(view.plot.data[-1])] - 2.0) < 1e-6, what="cursor")
    marker = np.array(view.nodes[f"marker/sub:{ids[0]}"].position, copy=True)
    s.seek(s.clock.start + 0.5)
    until(lambda: not np.allclose(view.nodes[f"marker/sub:{ids[0]}"].position, marker),
           what=f"marker move ({s.last_error}, t={s.clock.t - s.clock.start})")
    view.by_error.value = True
    until(lambda: view._drawn is not None and view._drawn[2], what="colour by error")
    assert len(np.unique(view.nodes[f"est/sub:{ids[1]}"].colors.reshape(-1, 3), axis=0)) > 5
    assert "APE (all runs)" in view.legend.content  # the colour bar of the shared mapping
    view.error_scale.value = "per run"
    until(lambda: view.legend.content.count("APE of #") == 2, what="a colour bar per run")
    _not_blank(page, tmp_path / "compare.png")
    page.close()


def test_compare_gives_n_runs_n_colours_and_labels(world):
    """Each run keeps a colour no other run has (a kept overlay and a newly chosen one used to
    share one) and a label with its method, sensor and leaderboard score."""
    app, ids = world["app"], world["ids"] + world["more_ids"]
    page, s = open_tab(world, viewer_link(app.url, SEQ, ids[:2], view="Compare"))
    view = s.views["Compare"]
    until(lambda: len(view.overlays) == 2, what="two runs")
    view.checks[f"sub:{ids[0]}"].value = False
    view.checks[f"sub:{ids[2]}"].value = True
    until(lambda: set(view.overlays) == {f"sub:{ids[1]}", f"sub:{ids[2]}"}, what="one run swapped")
    assert len({o.colour for o in view.overlays.values()}) == 2
    for key in view.checks:
        view.checks[key].value = True
    until(lambda: len(view.overlays) == len(ids), what="every run")
    overlays = list(view.overlays.values())
    assert len({o.colour for o in overlays}) == len(ids)
    assert len({tuple(np.asarray(view.nodes[f"est/{k}"].colors).reshape(-1)[:3]) for k in view.overlays}) == len(ids)
    labels = [o.candidate.label for o in overlays]
    assert len(set(labels)) == len(ids)
    sensors = dict(zip(ids, ("OS0", "OS0", "OS1", "Velo"), strict=True))
    for key, o in view.overlays.items():
        label, sensor = o.candidate.label, sensors[int(key.split(":")[1])]
        assert f"· {sensor} ·" in label and "method" in label and ("m" in label.rsplit("·", 1)[1] or "N/A" in label)
        assert "(alice" not in label or label.count("(") == 1
        # The checkbox names the run without its score (the narrow panel broke "0.058 m" in two).
        assert view.checks[key].label == label.rsplit(" · ", 1)[0] and view.checks[key].hint == label
    assert all(label in view.legend.content for label in labels)
    page.close()


@pytest.mark.parametrize("form", ["server", "plain query"])
def test_links_into_the_viewer(world, form):
    """The leaderboard's link (server.settings) and a hand-written plain `?sequence=` link both
    open the viewer on the linked sequence, submission and view."""
    from lidarbench.server.settings import Settings

    app, ids = world["app"], world["ids"]
    if form == "server":
        link = Settings(viewer_url=app.url).viewer_link(SEQ, ids[1])
    else:
        link = f"{app.url}?sequence={SEQ}&submission={ids[1]}&view=Compare"
    page, s = open_tab(world, link)
    assert s.selection.sequence == SEQ and s.selection.submissions == (ids[1],)
    assert s.context.files.name == SEQ and s.active_view == "Compare"
    view = s.views["Compare"]
    until(lambda: list(view.overlays) == [f"sub:{ids[1]}"], what="the linked submission overlaid")
    page.close()


def test_two_tabs_keep_their_own_time_and_camera(world):
    app = world["app"]
    page_a, a = open_tab(world, viewer_link(app.url, SEQ))
    page_b, b = open_tab(world, viewer_link(app.url, SEQ, view="Map"))
    assert a is not b and a.client.client_id != b.client.client_id
    a.seek(a.clock.start + 2.5)
    b.seek(b.clock.start + 0.5)
    until(lambda: a.slider.value == 2.5 and b.slider.value == 0.5, what="independent sliders")
    assert a.active_view == "Browse" and b.active_view == "Map"
    until(lambda: not np.allclose(a.client.camera.position, b.client.camera.position), what="own cameras")
    # Each tab's nodes are its own: hiding a lidar in tab A leaves tab B's browser alone.
    b.show_view("Browse")
    until(lambda: "lidar/OS0" in b.views["Browse"].nodes, what="tab B browsing")
    a.views["Browse"].toggles["OS0"].value = False
    until(lambda: not a.views["Browse"].nodes["lidar/OS0"].visible, what="tab A hides OS0")
    assert b.views["Browse"].nodes["lidar/OS0"].visible
    # Tab B switches sequence from its panel; tab A stays where it was.
    b.sequence_dropdown.value = "Indoor06"
    until(lambda: b.context.files.name == "Indoor06" and b._loaded.is_set(), what="tab B on Indoor06")
    assert b.context.source is None and b.context.ground_truth is not None
    assert a.context.files.name == SEQ and a.slider.value == 2.5
    page_a.close()
    page_b.close()
    until(lambda: a.client.client_id not in app.sessions and b.client.client_id not in app.sessions,
           what="sessions closed with their tabs")


def test_a_sequence_switch_resets_every_view(world):
    """After switching sequence the IMU plot, the map and the comparison list all show the new one
    (the IMU plot used to keep the first sequence's series)."""
    app = world["app"]
    page, s = open_tab(world, viewer_link(app.url, SEQ))
    browse, map_view, compare = s.views["Browse"], s.views["Map"], s.views["Compare"]
    s.seek(s.clock.start + 2.0)
    until(lambda: browse.imu_plot is not None and len(browse.imu_plot.data[0]) > 50, what="first IMU plot")
    s.show_view("Map")
    until(lambda: map_view.shown, what="first map")
    assert browse.panel is not None and not browse.panel.visible  # Browse's images/IMU window goes with it
    assert set(compare.candidates) == {f"sub:{i}" for i in world["ids"] + world["more_ids"]}

    s.sequence_dropdown.value = OTHER
    until(lambda: s.context.files.name == OTHER and s._loaded.is_set(), what=f"tab on {OTHER}")
    until(lambda: map_view.shown and map_view.levels is not None, what="the new map")
    assert map_view.levels.path.parent.name == OTHER
    assert set(compare.candidates) == {f"sub:{i}" for i in world["other_ids"]}
    s.show_view("Browse")
    assert set(browse.toggles) == {"OS0"}
    s.seek(s.clock.start + 1.2)
    series = s.context.source.imu("OS0")

    def plot_is_the_new_series() -> bool:
        t = s.clock.t
        lo, hi = np.searchsorted(series.stamps, [t - 10.0, t])
        data = browse.imu_plot.data if browse.imu_plot is not None else ((),)
        return len(data[0]) == hi - lo and np.allclose(data[1], series.angular_velocity[lo:hi, 0])

    until(plot_is_the_new_series, what=f"the IMU plot of {OTHER}")
    page.close()


def test_a_real_sequence_without_a_bag_shows_its_ground_truth(world, tmp_path):
    """Indoor06 (no bag here, the shipped ground truth): Browse draws the path coloured by time,
    then by speed, with the platform at the timeline's time; the Map view draws the path too.
    Forest03 has neither bag nor ground truth: its timeline controls are hidden."""
    app = world["app"]
    page, s = open_tab(world, viewer_link(app.url, "Indoor06"))
    view = s.views["Browse"]
    assert s.context.source is None and s.context.ground_truth is not None
    until(lambda: "gt_path" in view.nodes, what="the ground-truth path")
    path = view.nodes["gt_path"]
    assert path.visible and len(path.points) > 100
    assert len(np.unique(np.asarray(path.colors).reshape(-1, 3), axis=0)) > 20  # a ramp, not one colour
    assert "path: time since start" in view.path_bar.content
    s.seek(s.clock.start + 30.0)
    until(lambda: np.allclose(view.nodes["platform"].position, s.context.track.pose(s.clock.t)[:3, 3], atol=1e-4),
          what="platform at the timeline's time")
    view.path_colour.value = "speed"
    until(lambda: "path: speed" in view.path_bar.content, what="path coloured by speed")
    assert s.slider.max == round(s.slider.max, 2) and "ground truth" in s.presence.content
    _not_blank(page, tmp_path / "indoor06-browse.png")
    # Calibration without a bag: the lidars' frames of the chosen set, and the note why no clouds.
    s.show_view("Calibration")
    calib = s.views["Calibration"]
    until(lambda: {f"sensor/{k}" for k in ("OS0", "OS1", "Velo", "Avia", "Hori")} <= set(calib.nodes),
          what="the lidars' frames")
    assert "No bag for this sequence" in calib.table.content and "Δ publ." in calib.table.content
    assert not any(n.startswith("cloud/") for n in calib.nodes)
    os0 = s.context.extrinsics(calib.kind.value)["OS0"]
    assert np.allclose(calib.nodes["sensor/OS0"].position, os0[:3, 3])
    s.show_view("Map")
    map_view = s.views["Map"]
    until(lambda: "gt" in map_view.nodes, what="the path in the Map view")
    assert "No built map" in map_view.info.content and "ground-truth path" in map_view.info.content
    s.sequence_dropdown.value = "Forest03"
    until(lambda: s.context.files.name == "Forest03" and s._loaded.is_set(), what="Forest03")
    assert not s.slider.visible and not s.play_button.visible
    assert not map_view.show_gt.visible and "gt_path" not in s.views["Browse"].nodes
    page.close()
