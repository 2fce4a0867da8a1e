"""Table III and Table IV of the paper, reproduced on the digital twin by a plain local loop.

Simulates the five twin scenes (cached under DATA/sequences/Twin-<Scene>/, so the server lists them as twin
sequences), runs each pipeline on each spinning lidar (cached beside the bag in baselines/), and writes
DATA/tables/table3_ape.{csv,md} (APE mean / std per sequence and method, N/A when diverged by the leaderboard's
rule) and table4_resources.{csv,md} (CPU %, peak RSS, pose rate, realtime factor on this machine), which the
leaderboard page shows.

    nice -n 10 .venv/bin/python scripts/twin_tables.py --data var --pipelines kiss-icp,lio-sam
"""

from __future__ import annotations

import argparse
from pathlib import Path

SPINNING = ("OS0", "OS1", "Velo")


def twin_bag(data: Path, scene: str, duration: float, resolution: str) -> tuple[str, Path]:
    from lidarbench.pipeline.twin import SceneConfig, SimConfig, cached, simulate

    name = "Twin-" + "".join(part.capitalize() for part in scene.split("_"))
    config = SimConfig(scene=SceneConfig(scene, seed=1), duration_s=duration, seed=1, sensors=SPINNING,
                       resolution=resolution, ouster_images=False)
    out = data / "sequences" / name
    found = cached(config, out)
    if found is None:
        print(f"simulating {name} ({duration:g} s, {', '.join(SPINNING)} at {resolution})", flush=True)
        found = simulate(config, out, overwrite=True)
    return name, found.bag


def main() -> None:
    from lidarbench.pipeline.baselines.cache import cached_run
    from lidarbench.pipeline.baselines.resources import platform_info, platform_label
    from lidarbench.pipeline.baselines.run import RunRequest
    from lidarbench.pipeline.baselines.tables import Cell, write_tables
    from lidarbench.pipeline.errors import BaselineError
    from lidarbench.pipeline.twin import SCENES

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("var"))
    parser.add_argument("--scenes", default=",".join(SCENES))
    parser.add_argument("--sensors", default=",".join(SPINNING))
    parser.add_argument("--pipelines", default="kiss-icp,lio-sam")
    parser.add_argument("--duration", type=float, default=12.0, help="seconds per twin run (default 12)")
    parser.add_argument("--resolution", default="512x10")
    args = parser.parse_args()
    cells = []
    for scene in args.scenes.split(","):
        name, bag = twin_bag(args.data, scene, args.duration, args.resolution)
        for sensor in args.sensors.split(","):
            for pipeline in args.pipelines.split(","):
                out = bag.parent / "baselines" / f"{pipeline}_{sensor}.tum"
                try:
                    result, reused = cached_run(RunRequest(pipeline, bag, sensor, out))
                except BaselineError as exc:  # the pipeline cannot take this lidar: the cell stays empty
                    print(f"{name} {pipeline} {sensor}: skipped: {exc}", flush=True)
                    continue
                ape = (result.summary.get("ape") or {}).get("mean")
                print(f"{name} {pipeline} {sensor}: {result.status}{' (cached)' if reused else ''}, APE mean "
                      f"{'N/A' if ape is None else f'{ape:.3f} m'}" + (f": {result.error}" if result.error else ""),
                      flush=True)
                cells.append(Cell(name, result.summary))
    written = write_tables(cells, args.data / "tables", platform_label(platform_info()))
    for path in written.values():
        print(f"wrote {path}")
    print((args.data / "tables" / "table3_ape.md").read_text())
    print((args.data / "tables" / "table4_resources.md").read_text())


if __name__ == "__main__":
    main()
