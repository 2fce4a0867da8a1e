"""`lidarbench demo`: build the demo data once (a digital-twin sequence, a demo user with scored
submissions on the real ground truth), then run the web server and the 3D viewer and print their URLs."""

from __future__ import annotations

import argparse
from pathlib import Path

DEMO_SEQUENCE = "Twin-IndoorLab"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo",
        help="generate the demo data (cached) and start the server and viewer",
        description="Simulate a TIERS-layout digital-twin sequence into DATA/sequences/Twin-IndoorLab and build "
        "its map (first run only; later runs reuse both), seed a demo user and scored submissions on the shipped "
        "ground truth, then start the leaderboard server and the 3D viewer and print their URLs.",
    )
    p.add_argument("--data", type=Path, default=Path("var"), help="data directory (default ./var)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000, help="web server port (default 8000)")
    p.add_argument("--viewer-port", type=int, default=8080, help="3D viewer port (default 8080)")
    p.add_argument("--duration", type=float, help="seconds of twin recording (default: SimConfig.duration_s)")
    p.add_argument("--resolution", default="1024x10", choices=("2048x10", "1024x10", "512x10"),
                   help="Ouster mode of the twin sequence (default 1024x10)")
    p.add_argument("--prepare-only", action="store_true", help="build the demo data and exit without serving")
    p.add_argument("--no-baselines", action="store_true",
                   help="do not run the measured demo rows (KISS-ICP and LIO-SAM on the twin's OS0; cached)")
    p.set_defaults(func=run)


def prepare_demo(data: Path, duration: float | None, resolution: str) -> Path:
    """The demo twin bag under data/sequences/, simulated on first use and reused afterwards."""
    from lidarbench.pipeline.config import load_config
    from lidarbench.pipeline.progress import TqdmProgress
    from lidarbench.pipeline.twin import SimConfig, simulate
    from lidarbench.pipeline.twin.simulate import cached

    demo = {"scene.name": "indoor_lab", "scene.seed": 7, "seed": 7, "resolution": resolution}
    config = load_config(SimConfig, None, {**demo, **({} if duration is None else {"duration_s": duration})})
    out = data / "sequences" / DEMO_SEQUENCE
    found = cached(config, out)
    if found is not None:
        print(f"demo sequence: reusing {found.bag}", flush=True)
        return found.bag
    print(f"demo sequence: simulating {config.duration_s:g} s of the indoor lab twin into {out} (first run only)",
          flush=True)
    bar = TqdmProgress("simulate")
    try:
        result = simulate(config, out, bar.as_progress(), overwrite=True)
    finally:
        bar.close()
    return result.bag


def _seed_baselines(settings: object, bag: Path) -> None:
    """Measured rows on the demo twin, when the [baselines] extra (evalio) is installed."""
    import importlib.util

    if importlib.util.find_spec("evalio") is None:
        print("demo: no measured rows (install lidarbench[baselines] for evalio's pipelines)", flush=True)
        return
    from lidarbench.server.seed import seed_measured

    seed_measured(settings, DEMO_SEQUENCE, bag)  # type: ignore[arg-type]


def prepare_demo_map(bag: Path) -> Path | None:
    """The demo twin's built map (Algorithm 1) in a `map/` folder beside its bag, built on first use
    and reused while it is newer than the bag, so the Map view has something to show."""
    from lidarbench.pipeline.errors import LidarbenchError
    from lidarbench.pipeline.mapping.build import build_map
    from lidarbench.pipeline.progress import TqdmProgress

    out = Path(bag).parent / "map"
    pcd = out / "map.pcd"
    if pcd.is_file() and pcd.stat().st_mtime >= Path(bag).stat().st_mtime:
        print(f"demo map: reusing {pcd}", flush=True)
        return pcd
    print(f"demo map: building the twin's map into {out} (first run only)", flush=True)
    bar = TqdmProgress("build-map")
    try:
        result = build_map(bag, out, progress=bar.as_progress())
    except LidarbenchError as exc:  # a twin too short for a still period: the demo still serves, without a map
        print(f"demo map: not built ({exc})", flush=True)
        return None
    finally:
        bar.close()
    return Path(result.files["pcd"])


def run(args: argparse.Namespace) -> int:
    from lidarbench.commands.serve import serve
    from lidarbench.server.seed import seed_demo
    from lidarbench.server.settings import Settings

    settings = Settings.from_env(host=args.host, port=args.port, data_dir=str(args.data))
    bag = prepare_demo(settings.data_dir, args.duration, args.resolution)
    prepare_demo_map(bag)
    seed_demo(settings)
    if not args.no_baselines:
        _seed_baselines(settings, bag)
    if args.prepare_only:
        return 0
    return serve(settings, viewer_port=args.viewer_port)
