"""`lidarbench benchmark CONFIG.yaml --out DIR`: a matrix of pipeline runs (sequences x sensors x pipelines
and parameter sweeps) on Dask: a local loopback cluster by default, or an existing one by address."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "benchmark", help="run a benchmark matrix (sequences x sensors x pipelines) on Dask",
        description="Each cell (sequence x sensor x pipeline/parameters) is one Dask task running its pipeline in "
        "its own process. Rows stream into OUT/results.csv as cells finish, OUT/table.md holds the APE and "
        "resource tables, OUT/runs/<cell>/ each trajectory. Cells already done are skipped, so a rerun (or "
        "--resume) runs only what is missing or changed.")
    p.add_argument("config", type=Path, help="the matrix (YAML: sequences, sensors, pipelines, sweep)")
    p.add_argument("--out", type=Path, required=True, help="output folder (results.csv, table.md, runs/)")
    p.add_argument("--data", type=Path, help="data directory whose sequences/<Name>/ hold the bags "
                   "(default ./var or $LIDARBENCH_DATA)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 "
                   "(default: a local cluster on 127.0.0.1 for this run)")
    p.add_argument("--workers", type=int, default=2, help="worker processes of the local cluster (default 2)")
    p.add_argument("--resume", action="store_true", help="run only the cells not done yet (also the default)")
    p.add_argument("--force", action="store_true", help="run every cell again, done or not")
    p.add_argument("--submit", metavar="URL", help="also store each ok cell on this lidarbench server as a "
                   "measured row (a rerun adds none twice)")
    p.add_argument("--token", help="an admin's API token for --submit (lidarbench user add NAME --admin prints one)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import os

    from lidarbench.commands._common import fail, print_json
    from lidarbench.pipeline.baselines.registry import load_registry
    from lidarbench.pipeline.benchmark.cluster import advertised_resources, dask_client, run_matrix
    from lidarbench.pipeline.benchmark.matrix import BenchmarkConfig, Located, expand
    from lidarbench.pipeline.benchmark.results import ResultsDir, row_key
    from lidarbench.pipeline.errors import LidarbenchError
    from lidarbench.pipeline.manifest import load_manifest
    from lidarbench.pipeline.progress import Cancelled

    if args.submit and not args.token:
        return fail("--submit needs --token")
    data = args.data or Path(os.environ.get("LIDARBENCH_DATA") or "var")
    try:
        config = BenchmarkConfig.load(args.config)
        pipelines = load_registry().info
        located = Located(tuple(s.key for s in load_manifest().sensors if s.is_lidar), data)
        out = ResultsDir(args.out)
        submit = _submitter(args)
        cells = expand(config, located, pipelines) if config.locality == "shared" else []  # before any cluster
        if cells and not args.force and len(out.done(cells)) == len(cells):
            report = run_matrix(None, config, cells, out)  # all done: no cluster to start
        else:
            with dask_client(args.scheduler, args.workers, allowed_failures=config.retries) as client:
                if config.locality == "resources":
                    cells = expand(config, located, pipelines, advertised_resources(client))
                pending = len(cells) - (0 if args.force else len(out.done(cells)))
                bar = _bar(pending)
                report = run_matrix(client, config, cells, out, force=args.force,
                                    on_row=lambda row: (bar(row), submit and submit(row)))
        keys = {c.key for c in cells}  # rows of this config's cells (results.csv keeps older settings' rows)
        sent = submit.finish([r for r in out.rows() if row_key(r) in keys]) if submit else None
    except Cancelled as exc:
        return fail(str(exc), code=130)
    except (LidarbenchError, OSError) as exc:
        return fail(str(exc))
    summary = {"cells": report.total, "skipped_done": report.skipped, "ran": report.ran, "ok": report.ok,
               "failed": report.failed, "results": str(out.csv_path), "table": str(report.table)}
    if sent is not None:
        summary["submitted"] = {"new": sent.sent, "already_there": sent.present, "refused": sent.refused}
    if args.json:
        print_json(summary)
    else:
        print(f"{report.total} cells: {report.skipped} already done, {report.ran} ran ({report.ok} ok, "
              f"{report.failed} not ok) -> {out.csv_path}, {report.table}")
        if sent is not None:
            print(sent.line())
    return 0 if report.failed == 0 and not (sent and sent.refused) else 1


def _bar(total: int):  # noqa: ANN202 - a closure over the tqdm bar
    from tqdm import tqdm

    bar = tqdm(total=total, desc="cells", unit="cell", disable=total == 0)

    def advance(row: dict[str, str]) -> None:
        bar.update(1)
        bar.set_postfix_str(f"{row['sequence']} {row['sensor']} {row['label']}: {row['status']}")
        if bar.n >= bar.total:
            bar.close()

    return advance


def _submitter(args: argparse.Namespace):  # noqa: ANN202 - a Submitter, or None (imports httpx only with --submit)
    if not args.submit:
        return None
    from lidarbench.pipeline.benchmark.submit import Submitter

    submitter = Submitter(args.submit, args.token, args.out)
    submitter.check()  # before any cell runs: a wrong token must not cost a whole matrix
    return submitter
