"""Calibration view re-render time: how long the overlay takes to show again when the user switches
the extrinsic set, changes the point size or steps the timeline, with the view's caches (prepared
clouds and KD-trees per frame, the neighbour residual table per calibration and moment) against
the same renders with every cache cleared first (the reference: what each change cost before
the caches, when every toggle decoded the frames and rebuilt the KD-trees).

The bag is a digital-twin recording of the indoor lab with four lidars (OS0, OS1, Velo, Avia;
1024x10 Ouster mode, as the viewer's browser tests use). The view renders synchronously on a
session that a headless Chromium page holds open, so sending to a real browser is included.

    .venv/bin/python bench/calibration_view.py [--data DIR] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from lidarbench.web.viewer.app import ClientSession, ViewerApp
from lidarbench.web.viewer.data import ViewerSettings
from lidarbench.web.viewer.links import viewer_link

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # headless Chromium is a test helper
from headless import chromium  # noqa: E402

SEQ = "BenchCalib"


def make_sequence(root: Path) -> None:
    out = root / "sequences" / SEQ
    if any(out.glob("*.bag")):
        return
    subprocess.run([sys.executable, "-m", "lidarbench", "simulate", "--scene", "indoor_lab", "--duration", "3",
                    "--seed", "1", "--sensors", "OS0,OS1,Velo,Avia", "--resolution", "1024x10", "--no-images",
                    "--out", str(out)], check=True, capture_output=True)


def timed(session: ClientSession, change, cold: bool) -> float:
    """Seconds for one render after `change()` (caches cleared first when `cold`)."""
    view = session.views["Calibration"]
    change()
    if cold:
        getattr(view, "clear_caches", lambda: None)()  # (a view without caches: nothing to clear)
    t0 = time.perf_counter()
    session.render_now()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, help="data directory to hold (or already holding) sequences/BenchCalib")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory()
    data = args.data or Path(tmp.name)
    print(f"preparing the four-lidar twin in {data} ...", flush=True)
    make_sequence(data)
    app = ViewerApp(ViewerSettings(data_dir=data, port=0))
    results: dict[str, dict[str, list[float]]] = {}
    try:
        with chromium() as browser:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(viewer_link(app.url, SEQ, view="Calibration"))
            session = app.wait_for_sessions(1)[0]
            session.wait_loaded()
            view = session.views["Calibration"]
            session.seek(session.clock.start + 1.0)
            session.render_now()
            kinds = list(view.kind.options)
            stamps = session.step_stamps()
            state = {"k": 0, "size": 0, "step": 0}

            def switch_kind() -> None:
                state["k"] = (state["k"] + 1) % len(kinds)
                view.kind.value = kinds[state["k"]]

            def point_size() -> None:
                state["size"] ^= 1
                view.point_size.value = 0.03 if state["size"] else 0.02

            def step_back_and_forth() -> None:  # two moments, so a warm cache has both
                state["step"] ^= 1
                session.seek(float(stamps[10 + state["step"]]))

            for name, change in (("switch extrinsic set", switch_kind), ("point size", point_size),
                                 ("step between two frames", step_back_and_forth)):
                runs: dict[str, list[float]] = {"cached": [], "cold": []}
                for _ in range(len(kinds)):  # warm every set / moment once
                    timed(session, change, cold=False)
                for _ in range(args.repeats):  # cached runs first: a cold run empties the caches
                    runs["cached"].append(timed(session, change, cold=False))
                for _ in range(args.repeats):
                    runs["cold"].append(timed(session, change, cold=True))
                results[name] = runs
            table = view.table.content
    finally:
        app.stop()
        tmp.cleanup()

    load = os.getloadavg()[0]
    print(f"\nCalibration view re-render (median of {args.repeats}; load average {load:.1f})")
    print(f"{'change':<26}{'cached ms':>11}{'cold ms':>10}{'cold / cached':>15}")
    for name, runs in results.items():
        cached, cold = statistics.median(runs["cached"]) * 1e3, statistics.median(runs["cold"]) * 1e3
        print(f"{name:<26}{cached:>11.0f}{cold:>10.0f}{cold / max(cached, 1e-9):>14.1f}x")
    print("(cold: every cache cleared before the render: the per-change cost without the caches)")
    print("table rows:", table.count("<tr>") - 1)


if __name__ == "__main__":
    main()
