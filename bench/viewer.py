"""Viewer playback speed: OS0-128 frames per second the viewer reaches (decode + downsample +
send to a connected browser), at the default point budget, against sending raw full-resolution
frames (the reference) in the same script, and the per-frame decode + downsample cost against the
bag reader's normalised frame_at (the reference for the decode); plus the browser's own frame rate
(requestAnimationFrame callbacks per second in headless Chromium, SwiftShader WebGL).

The bag is a digital-twin recording (OS0 only, 2048x10 like the real OS0-128: 262,144 points per
frame, 10 Hz). Playback runs at 8x real time so the viewer, not the clock, is the limit.

    .venv/bin/python bench/viewer.py [--bag BAG_DIR] [--seconds 6] [--repeats 3] [--keep DIR]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from lidarbench.web.viewer.app import ClientSession, ViewerApp
from lidarbench.web.viewer.data import ViewerSettings
from lidarbench.web.viewer.links import viewer_link

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # headless Chromium is a test helper
from headless import chromium, count_animation_frames  # noqa: E402

SEQ = "BenchOS0"


def make_sequence(root: Path, duration: float) -> None:
    out = root / "sequences" / SEQ
    if any(out.glob("*.bag")):
        return
    subprocess.run([sys.executable, "-m", "lidarbench", "simulate", "--scene", "indoor_lab", "--duration",
                    str(duration), "--seed", "2", "--sensors", "OS0", "--resolution", "2048x10", "--no-imu",
                    "--out", str(out)], check=True, capture_output=True)


def stage_times(session: ClientSession, frames: int, budget: int | None) -> dict[str, float]:
    """Median ms per frame of each stage as the browser view runs them, synchronously on the
    session (no playback clock); plus, as the reference, the reader's frame_at (normalised copy
    of every point) followed by the same preparation."""
    from lidarbench.web.viewer.playback import colour_frames, prepare_cloud

    view = session.views["Browse"]
    ctx = session.context
    assert ctx is not None and ctx.source is not None
    stamps = ctx.source.stamps("OS0")[:frames]
    extrinsic = ctx.extrinsics()["OS0"]
    times: dict[str, list[float]] = {"decode": [], "downsample": [], "send": [], "ref_decode": [], "ref_downsample": []}
    for s in stamps:
        t0 = time.perf_counter()
        raw = ctx.source.cloud("OS0", float(s))
        t1 = time.perf_counter()
        frame = prepare_cloud(raw.points, "OS0", raw.stamp, ctx.track.pose(raw.stamp) @ extrinsic, budget,
                              view.sampler, stamp_ns=raw.stamp_ns)
        colours = colour_frames([frame], "sensor", "OS0")
        t2 = time.perf_counter()
        with session.lock:
            view._send_cloud("lidar/OS0", frame.xyz, colours)
            session.client.flush()
        t3 = time.perf_counter()
        ref = ctx.source.frame("OS0", float(s))
        t4 = time.perf_counter()
        prepare_cloud(ref.points, "OS0", ref.stamp, ctx.track.pose(ref.stamp) @ extrinsic, budget, view.sampler)
        t5 = time.perf_counter()
        for key, dt in (("decode", t1 - t0), ("downsample", t2 - t1), ("send", t3 - t2), ("ref_decode", t4 - t3),
                        ("ref_downsample", t5 - t4)):
            times[key].append(dt)
    return {k: statistics.median(v) * 1e3 for k, v in times.items()}


def playback_run(session: ClientSession, page: object, seconds: float) -> tuple[float, float, int]:
    """(viewer fps, browser rAF fps, points per update) over `seconds` of 8x playback."""
    view = session.views["Browse"]
    session.seek(session.clock.start)
    session.speed.value = "8"
    time.sleep(0.5)
    n0, p0 = view.frames_sent, view.points_sent
    session.set_playing(True)
    t0 = time.perf_counter()
    client_fps = count_animation_frames(page, seconds)
    elapsed = time.perf_counter() - t0
    session.set_playing(False)
    frames = view.frames_sent - n0
    points = (view.points_sent - p0) // max(frames, 1)
    return frames / elapsed, client_fps, points


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", type=Path, help="data directory already holding sequences/BenchOS0")
    ap.add_argument("--seconds", type=float, default=6.0, help="playback seconds per run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=6.0, help="seconds of twin recording to make")
    ap.add_argument("--keep", type=Path, help="keep the generated data here")
    args = ap.parse_args()

    tmp = tempfile.TemporaryDirectory()
    data = args.bag or args.keep or Path(tmp.name)
    print(f"preparing OS0-128 twin recording in {data} ...", flush=True)
    make_sequence(data, args.duration)
    app = ViewerApp(ViewerSettings(data_dir=data, port=0))
    results: dict[str, dict[str, list[float]]] = {}
    try:
        with chromium() as browser:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(viewer_link(app.url, SEQ))
            session = app.wait_for_sessions(1)[0]
            session.wait_loaded()
            view = session.views["Browse"]
            default_budget = int(view.budget.value)
            for label, full in (("default budget", False), ("raw full resolution", True)):
                view.full_res.value = full
                budget = None if full else default_budget
                runs: dict[str, list[float]] = {"fps": [], "client_fps": [], "points": []}
                for _ in range(args.repeats):
                    fps, client_fps, points = playback_run(session, page, args.seconds)
                    runs["fps"].append(fps)
                    runs["client_fps"].append(client_fps)
                    runs["points"].append(points)
                stages = stage_times(session, 20, budget)
                runs.update({f"{k}_ms": [v] for k, v in stages.items()})
                results[label] = runs
    finally:
        app.stop()
        tmp.cleanup()

    print(f"\nOS0-128 playback at 8x real time ({args.repeats} runs x {args.seconds:.0f} s, medians)")
    print(f"{'mode':<22}{'points/update':>14}{'viewer fps':>12}{'browser fps':>13}"
          f"{'decode ms':>11}{'downsample ms':>15}{'send ms':>9}{'frame_at ms':>13}{'its downsample':>16}")
    med = {k: {m: float(np.median(v)) for m, v in r.items()} for k, r in results.items()}
    for label, m in med.items():
        print(f"{label:<22}{m['points']:>14,.0f}{m['fps']:>12.1f}{m['client_fps']:>13.1f}"
              f"{m['decode_ms']:>11.1f}{m['downsample_ms']:>15.1f}{m['send_ms']:>9.1f}"
              f"{m['ref_decode_ms']:>13.1f}{m['ref_downsample_ms']:>16.1f}")
    print("(decode: the viewer's driver-layout read; frame_at: the reader's normalised frame, the reference)")
    ref, ours = med["raw full resolution"], med["default budget"]
    ours_prep = ours["decode_ms"] + ours["downsample_ms"]
    ref_prep = ours["ref_decode_ms"] + ours["ref_downsample_ms"]
    print(f"ratio decode+downsample per frame at the default budget, frame_at path / viewer path: "
          f"{ref_prep / max(ours_prep, 1e-9):.2f}x ({ref_prep:.1f} ms -> {ours_prep:.1f} ms)")
    print(f"\nratio viewer fps default budget / raw full resolution: {ours['fps'] / max(ref['fps'], 1e-9):.2f}x")
    print(f"ratio browser fps default budget / raw full resolution: "
          f"{ours['client_fps'] / max(ref['client_fps'], 1e-9):.2f}x")
    print(f"real time needs 10 fps; default budget reaches {ours['fps'] / 10:.1f}x real time")


if __name__ == "__main__":
    main()
