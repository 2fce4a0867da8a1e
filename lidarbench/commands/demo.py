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
        description="Simulate a TIERS-layout digital-twin sequence into DATA/sequences/Twin-IndoorLab (first run "
        "only; later runs reuse it), seed a demo user and scored submissions on the shipped ground truth, then "
        "start the leaderboard server and the 3D viewer and print their URLs.",
    )
    p.add_argument("--data", type=Path, default=Path("var"), help="data directory (default ./var)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000, help="web server port (default 8000)")
    p.add_argument("--viewer-port", type=int, default=8080, help="3D viewer port (default 8080)")
    p.add_argument("--duration", type=float, default=20.0, help="seconds of twin recording (default 20)")
    p.add_argument("--resolution", default="1024x10", choices=("2048x10", "1024x10", "512x10"),
                   help="Ouster mode of the twin sequence (default 1024x10)")
    p.add_argument("--prepare-only", action="store_true", help="build the demo data and exit without serving")
    p.add_argument("--no-baselines", action="store_true",
                   help="do not run the measured demo rows (KISS-ICP and LIO-SAM on the twin's OS0; cached)")
    p.set_defaults(func=run)


def prepare_demo(data: Path, duration: float, resolution: str) -> Path:
    """The demo twin bag under data/sequences/, simulated on first use and reused afterwards."""
    from lidarbench.pipeline.progress import TqdmProgress
    from lidarbench.pipeline.twin import SceneConfig, SimConfig, simulate
    from lidarbench.pipeline.twin.simulate import cached

    config = SimConfig(scene=SceneConfig("indoor_lab", seed=7), duration_s=duration, seed=7, resolution=resolution)
    out = data / "sequences" / DEMO_SEQUENCE
    found = cached(config, out)
    if found is not None:
        print(f"demo sequence: reusing {found.bag}", flush=True)
        return found.bag
    print(f"demo sequence: simulating {duration:g} s of the indoor lab twin into {out} (first run only)", flush=True)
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


def run(args: argparse.Namespace) -> int:
    from lidarbench.commands._common import fail
    from lidarbench.commands.serve import serve
    from lidarbench.server.seed import seed_demo
    from lidarbench.server.settings import Settings

    try:
        settings = Settings.from_env(host=args.host, port=args.port, data_dir=str(args.data))
    except ValueError as exc:
        return fail(str(exc))
    bag = prepare_demo(settings.data_dir, args.duration, args.resolution)
    seed_demo(settings)
    if not args.no_baselines:
        _seed_baselines(settings, bag)
    if args.prepare_only:
        return 0
    return serve(settings, viewer_port=args.viewer_port)
