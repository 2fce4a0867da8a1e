"""The benchmark matrix without a cluster: config checks with file:line, sweep expansion, cell identity,
the results folder, and the NDT chunk plan and join of ground truth at scale."""

from __future__ import annotations

import numpy as np
import pytest
from lidarbench.pipeline.benchmark.cell import CellOutcome
from lidarbench.pipeline.benchmark.groundtruth import join, plan_chunks
from lidarbench.pipeline.benchmark.matrix import BenchmarkConfig, Located, expand
from lidarbench.pipeline.benchmark.results import COLUMNS, ResultsDir
from lidarbench.pipeline.errors import BenchmarkError
from lidarbench.pipeline.ndt.sequence import LocalizationResult, PoorMatch


class Info:
    name = "slam"
    default_params = {"voxel": 0.5, "iters": 10, "deskew": True, "threshold": None}

    def refusal(self, sensor: str) -> str | None:
        return None if sensor != "Avia" else "needs a spinning lidar"


def lookup(name: str) -> Info:
    if name != "slam":
        raise BenchmarkError(f"unknown pipeline {name!r}; known: slam")
    return Info()


@pytest.fixture
def located(tmp_path):
    for name in ("SeqA", "SeqB"):
        (tmp_path / "sequences" / name).mkdir(parents=True)
        (tmp_path / "sequences" / name / f"{name}.bag").write_bytes(b"")
    return Located(("OS0", "OS1", "Avia"), tmp_path)


def config(text: str) -> BenchmarkConfig:
    return BenchmarkConfig.parse(text, "m.yaml")


def test_sweep_expands_to_one_cell_per_combination_with_stable_keys(located):
    cfg = config("sequences: [SeqA, SeqB]\nsensors: [OS0]\npipelines:\n  - slam\n"
                 "  - {name: slam, label: s, params: {deskew: false}, sweep: {voxel: [0.2, 1], iters: [5, 20]}}\n")
    cells = expand(cfg, located, lookup)
    assert len(cells) == 2 * (1 + 4)
    labels = [c.label for c in cells if c.sequence == "SeqA"]
    assert labels[0] == "slam" and "s[voxel=0.2,iters=5]" in labels and "s[voxel=1,iters=20]" in labels
    assert all(c.params["deskew"] is False for c in cells if c.label.startswith("s["))
    again = expand(cfg, located, lookup)
    assert [c.key for c in cells] == [c.key for c in again] and len({c.key for c in cells}) == len(cells)
    assert cells[0].bag == str((located.data_dir / "sequences" / "SeqA" / "SeqA.bag").resolve())


@pytest.mark.parametrize("text, problem", [
    ("sequences: [SeqA]\nsensors: [OS0]\npipelines: [slam]\nretry: 2\n", "m.yaml:4: unknown key 'retry'; accepted"),
    ("sequences: [SeqA, SeqX]\nsensors: [OS0]\npipelines: [slam]\n", "m.yaml:1: unknown sequence 'SeqX'; the data "
                                                                    "directory has: SeqA, SeqB"),
    ("sequences: [SeqA]\nsensors:\n  - OS0\n  - OS7\npipelines: [slam]\n", "m.yaml:4: unknown sensor 'OS7'"),
    ("sequences: [SeqA]\nsensors: [OS0]\npipelines:\n  - other\n", "m.yaml:4: unknown pipeline 'other'; known: slam"),
    ("sequences: [SeqA]\nsensors: [OS0]\npipelines:\n  - slam\n  - {name: slam, params: {vox: 1}}\n",
     "m.yaml:5: unknown parameter 'vox' of pipeline 'slam'; accepted: voxel, iters, deskew, threshold"),
    ("sequences: [SeqA]\nsensors: [OS0]\npipelines:\n  - {name: slam, sweep: {iters: [1, 2.5]}}\n",
     "parameter 'iters' of pipeline 'slam' takes a int (default 10), not 2.5"),
    ("sequences: [SeqA]\nsensors: [Avia]\npipelines: [slam]\n", "cannot run on Avia: needs a spinning lidar"),
    ("sequences: [SeqA]\nsensors: [OS0]\npipelines: [slam, slam]\n", "repeats slam"),
    ("sequences: [SeqA]\nsensors: [OS0]\npipelines:\n  - {name: slam, sweep: {voxel: 0.5}}\n", "non-empty list"),
    ("sequences: [SeqA\n", "m.yaml:2:1: invalid YAML"),
])
def test_bad_configs_name_the_line_and_the_accepted_values(located, text, problem):
    with pytest.raises(BenchmarkError) as err:
        expand(config(text), located, lookup)
    assert problem in str(err.value)


def test_results_keep_one_row_per_cell_and_know_what_is_done(located, tmp_path):
    cfg = config("sequences: [SeqA]\nsensors: [OS0]\npipelines:\n  - {name: slam, sweep: {voxel: [0.2, 1.0]}}\n")
    cells = expand(cfg, located, lookup)
    out = ResultsDir(tmp_path / "out")
    out.start({c.key for c in cells})
    out.record(cells[0], CellOutcome("ok", 0.1, 0.09, 0.02, 95.0, 200.0, 12.0, 3.0, "tcp://127.0.0.1:1",
                                     trajectory_tum="1 0 0 0 0 0 0 1\n"))
    out.record(cells[1], CellOutcome("failed", error="the pipeline process was killed by SIGABRT"))
    assert out.done(cells) == {cells[0].key}
    out.start({cells[1].key})  # the rerun of the failed cell replaces its row
    out.record(cells[1], CellOutcome("diverged", error="APE translation RMSE 7 m > 5 m", trajectory_tum="x"))
    rows = out.rows()
    assert [r["status"] for r in rows] == ["ok", "diverged"] and tuple(rows[0]) == COLUMNS
    table = out.write_table().read_text()
    assert "0.090 / 0.020" in table and "N/A" in table and "| slam[voxel=0.2] | OS0 | 95.0 | 200.0 | 12.0 |" in table


def _result(n: int, offset: float, poor_at: int | None = None) -> LocalizationResult:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = offset + np.arange(n)
    flag = np.zeros(n, bool)
    warnings = []
    if poor_at is not None:
        flag[poor_at] = True
        warnings.append(PoorMatch(poor_at, offset + poor_at, "low fitness"))
    return LocalizationResult(offset + np.arange(n, dtype=float), poses, np.ones(n), np.zeros(n), np.zeros(n),
                              np.ones(n, int), np.ones(n, bool), flag, np.zeros(n, bool), np.zeros(n), warnings)


def test_ndt_chunks_start_from_the_map_pose_and_join_in_scan_order():
    times = np.arange(10, dtype=float)
    extrinsic = np.eye(4)
    extrinsic[2, 3] = 0.5

    def pose_at(t: float) -> np.ndarray:
        m = np.eye(4)
        m[0, 3] = 2.0 * t
        return m

    chunks = plan_chunks(times, pose_at, extrinsic, 4, warmup=1)
    assert [(c.first, c.lead, c.start, c.stop) for c in chunks] == [(0, 0, None, 3.5), (4, 3, 2.5, 7.5),
                                                                     (8, 7, 6.5, None)]
    assert np.allclose(chunks[1].initial[:3, 3], [6.0, 0.0, 0.5])  # the map's pose at the warm-up scan
    # each later chunk also localised its warm-up scan, which the join drops
    parts = [_result(4, 0.0), _result(5, 3.0, poor_at=2), _result(3, 7.0, poor_at=0)]
    joined = join(list(reversed(chunks)), list(reversed(parts)))  # finished in any order
    assert np.array_equal(joined.stamps, times) and np.array_equal(joined.poses[:, 0, 3], times)
    assert joined.warnings == [PoorMatch(5, 5.0, "low fitness")] and joined.poor[5]
    with pytest.raises(ValueError):
        plan_chunks(times, pose_at, extrinsic, 0)
