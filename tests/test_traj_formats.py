"""Every format round-trips through its writer and reader; layout variants (CRLF, comments,
commas, tabs, headers) read the same; auto-detection reports what it decided."""

from __future__ import annotations

import numpy as np
import pytest
from lidarbench.pipeline.trajectory import (
    FORMAT_NAMES,
    Trajectory,
    format_trajectory,
    parse_trajectory,
    read_trajectory,
    write_euroc,
    write_fastlio_csv,
    write_kitti,
    write_tiers_csv,
    write_trajectory,
    write_tum,
)


def _synthetic(n: int = 200, t0: float = 1654618298.56, seed: int = 1) -> Trajectory:
    rng = np.random.default_rng(seed)
    stamps = t0 + np.cumsum(rng.uniform(0.005, 0.02, n))
    positions = np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0) * 10
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    return Trajectory(stamps, positions, q)


def _same_rotation(a: np.ndarray, b: np.ndarray) -> float:
    """Largest deviation between quaternion sets, treating q and -q as equal."""
    return float(np.max(np.abs(np.abs(np.einsum("ij,ij->i", a, b)) - 1.0)))


@pytest.mark.parametrize("fmt", FORMAT_NAMES)
@pytest.mark.parametrize("engine", ["numpy", "pandas", "python"])
def test_round_trip(fmt, engine, tmp_path):
    t0 = 3131.131520832 if fmt == "fastlio_csv" else 1654618298.56
    traj = _synthetic(t0=t0)
    path = write_trajectory(tmp_path / f"est.{fmt}", traj, fmt)
    back = parse_trajectory(path.read_bytes(), str(path), engine=engine)
    assert back.format == fmt and back.detected
    assert back.trajectory.meta["parser"] == engine
    got = back.trajectory
    assert len(got) == len(traj)
    np.testing.assert_allclose(got.positions, traj.positions, rtol=0, atol=1e-9)
    assert _same_rotation(got.quaternions, traj.quaternions) < 1e-9
    if fmt == "kitti":
        assert not got.has_stamps and back.time_unit == "index"
        np.testing.assert_array_equal(got.stamps, np.arange(len(traj)))
    else:
        assert got.has_stamps
        np.testing.assert_allclose(got.stamps, traj.stamps, rtol=0, atol=1e-9)
        assert back.time_unit == ("s" if fmt == "tum" else "ns")


def test_tum_round_trip_is_exact(tmp_path):
    traj = _synthetic()
    got = read_trajectory(write_tum(tmp_path / "a.tum", traj)).trajectory
    np.testing.assert_array_equal(got.stamps, traj.stamps)
    np.testing.assert_array_equal(got.positions, traj.positions)


def test_named_writers_match_format_trajectory(tmp_path):
    traj = _synthetic(20)
    writers = {"tum": write_tum, "tiers_csv": write_tiers_csv, "fastlio_csv": write_fastlio_csv,
               "kitti": write_kitti, "euroc": write_euroc}  # fmt: skip
    for fmt, writer in writers.items():
        assert writer(tmp_path / fmt, traj).read_text() == format_trajectory(traj, fmt)


def test_tiers_csv_writer_matches_the_dataset_layout():
    real = read_trajectory("data/tiers/ground_truth/indoor01_optitrack.csv").trajectory.subset(np.arange(3))
    text = format_trajectory(real, "tiers_csv")
    first = text.splitlines()[0]
    assert first.endswith(", ")
    cells = first.split(",")
    assert len(cells) == 12 and len(cells[0]) == 19
    original = open("data/tiers/ground_truth/indoor01_optitrack.csv").readline().split(",")
    # roll, pitch, yaw recomputed from the quaternion agree with the dataset's own columns
    np.testing.assert_allclose([float(c) for c in cells[4:7]], [float(c) for c in original[4:7]], atol=1e-8)
    assert abs(int(cells[0]) - int(original[0])) < 300  # float64 seconds keep ~0.2 us at epoch scale


def test_euroc_uses_wxyz_order_and_header():
    traj = _synthetic(3)
    text = format_trajectory(traj, "euroc")
    header, row = text.splitlines()[:2]
    assert header.startswith("#timestamp [ns],p_RS_R_x [m]")
    assert [float(c) for c in row.split(",")[4:8]] == pytest.approx(list(traj.quaternions[0, [3, 0, 1, 2]]))


def test_euroc_17_columns_with_velocity_and_biases():
    header = "#timestamp,p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z [],"
    header += "v_RS_R_x,v_RS_R_y,v_RS_R_z,b_w_RS_S_x,b_w_RS_S_y,b_w_RS_S_z,b_a_RS_S_x,b_a_RS_S_y,b_a_RS_S_z"
    rows = [
        "1403636579758555392,4.688319,-1.786938,0.783338,0.534108,-0.153029,-0.827383,-0.082152,"
        "-0.027876,0.033207,0.800006,-0.003172,0.021267,0.078502,-0.025266,0.136696,0.075593",
        "1403636579763555584,4.688177,-1.786770,0.787350,0.534640,-0.152990,-0.826976,-0.082863,"
        "-0.029272,0.033992,0.804161,-0.003172,0.021267,0.078502,-0.025266,0.136696,0.075593",
    ]
    tf = parse_trajectory("\n".join([header, *rows]) + "\n", "data.csv")
    assert tf.format == "euroc" and tf.time_unit == "ns"
    np.testing.assert_allclose(tf.trajectory.positions[1], [4.688177, -1.786770, 0.787350])
    q = np.array([-0.153029, -0.827383, -0.082152, 0.534108])
    # within 1e-5 of unit norm the quaternion is kept as read (evo normalises only inside its matrix)
    np.testing.assert_array_equal(tf.trajectory.quaternions[0], q)
    # float64 epoch seconds resolve ~0.24 us, so nanosecond differences survive only to that level
    assert tf.trajectory.stamps[1] - tf.trajectory.stamps[0] == pytest.approx(0.005000192, abs=3e-7)


def test_euroc_eight_columns_detected_by_header():
    text = format_trajectory(_synthetic(5), "euroc")
    assert parse_trajectory(text, "gt.csv").format == "euroc"
    # without the header, 8 comma-separated values are TUM (x, y, z, w order)
    assert parse_trajectory(text.split("\n", 1)[1], "gt.csv").format == "tum"


TUM_LINES = [
    "1.0 0 0 0 0 0 0 1",
    "1.1 0.1 0 0 0 0 0 1",
    "1.2 0.2 0.1 0 0 0 0.7071067811865476 0.7071067811865476",
]


def _expected() -> Trajectory:
    return parse_trajectory("\n".join(TUM_LINES) + "\n", "plain.tum").trajectory


@pytest.mark.parametrize(
    "text",
    [
        "\r\n".join(TUM_LINES) + "\r\n",
        "# timestamp tx ty tz qx qy qz qw\n\n" + "\n# a comment\n".join(TUM_LINES) + "\n\n",
        "\n".join(",".join(ln.split()) for ln in TUM_LINES) + "\n",
        "\n".join(", ".join(ln.split()) for ln in TUM_LINES),
        "\n".join("\t".join(ln.split()) for ln in TUM_LINES) + "\n",
        "\n".join("  " + "   ".join(ln.split()) + " " for ln in TUM_LINES) + "\n",
        "\n".join(ln + "  # inline note" for ln in TUM_LINES) + "\n",
        "\ufeff" + "\n".join(TUM_LINES) + "\n",
        "\n".join([TUM_LINES[0], "  ".join(TUM_LINES[1].split()), TUM_LINES[2].replace(" ", "\t", 1) + " "]) + "\n",
    ],
    ids=["crlf", "comments-blank-lines", "comma", "comma-space-no-final-newline", "tabs", "many-spaces",
         "inline-comments", "bom", "single-spaces-then-other-spacing"],
)  # fmt: skip
@pytest.mark.parametrize("engine", ["numpy", "pandas", "python"])
def test_tum_layout_variants(text, engine):
    tf = parse_trajectory(text.encode(), "variant.tum", engine=engine)
    assert tf.format == "tum" and tf.detected and tf.time_unit == "s"
    assert tf.trajectory.meta["parser"] == engine
    assert tf.findings == []
    want = _expected()
    np.testing.assert_array_equal(tf.trajectory.stamps, want.stamps)
    np.testing.assert_array_equal(tf.trajectory.positions, want.positions)
    np.testing.assert_allclose(tf.trajectory.quaternions, want.quaternions, atol=1e-15)


def test_column_header_line_is_skipped_and_reported():
    tf = parse_trajectory(
        "timestamp,x,y,z,qx,qy,qz,qw\n" + "\n".join(",".join(ln.split()) for ln in TUM_LINES), "h.csv"
    )
    assert tf.format == "tum" and len(tf.trajectory) == 3
    assert [(f.line, f.message) for f in tf.findings] == [
        (1, "read as a column header and skipped: 'timestamp,x,y,z,qx,qy,qz,qw'")
    ]


def test_errors_after_a_header_name_the_right_line():
    from lidarbench.pipeline.diagnostics import InputError

    text = "# comment\ntimestamp x y z qx qy qz qw\n" + "\n".join(TUM_LINES) + "\n1.3 0 0 0 0 0 x 1\n"
    with pytest.raises(InputError) as err:
        parse_trajectory(text, "h.tum")
    assert (err.value.findings[0].line, err.value.findings[0].column) == (6, 7)


def test_given_format_is_used_and_reported_as_not_detected():
    text = format_trajectory(_synthetic(10, t0=1654618298.56), "tiers_csv")
    tf = parse_trajectory(text, "x.csv", fmt="fastlio_csv")
    assert tf.format == "fastlio_csv" and not tf.detected
    assert "format fastlio_csv (given)" in tf.describe()
    assert parse_trajectory(text, "x.csv").format == "tiers_csv"


def test_tiers_csv_without_trailing_comma_reads():
    text = format_trajectory(_synthetic(10), "tiers_csv").replace(", \n", "\n")
    tf = parse_trajectory(text, "x.csv")
    assert tf.format == "tiers_csv" and len(tf.trajectory) == 10


def test_unknown_format_name_is_a_value_error():
    with pytest.raises(ValueError, match="unknown trajectory format 'bag'"):
        parse_trajectory("1 0 0 0 0 0 0 1\n", "x", fmt="bag")


@pytest.mark.parametrize(
    ("scale", "unit", "digits"), [(1e3, "ms", 13), (1e6, "us", 16), (1e9, "ns", 19)]
)  # fmt: skip
def test_integer_stamp_units_are_detected_from_magnitude_and_rate(scale, unit, digits):
    stamps = 1654618298.0 + np.arange(50) * 0.01
    lines = [f"{round(s * scale)} 1 2 3 0 0 0 1" for s in stamps]
    tf = parse_trajectory("\n".join(lines), "u.tum")
    assert tf.time_unit == unit
    np.testing.assert_allclose(tf.trajectory.stamps, stamps, atol=1e-6)
    assert any(f"({digits}-digit" in f.message and "converted to seconds" in f.message for f in tf.findings)


def test_ns_format_with_second_stamps_says_so():
    lines = [f"{1.0 + i * 0.1},1,2,3,0,0,0,0,0,0,1, " for i in range(5)]
    tf = parse_trajectory("\n".join(lines), "s.csv", fmt="tiers_csv")
    assert tf.time_unit == "s"
    assert any("the format specifies nanoseconds" in f.message for f in tf.findings)


def test_kitti_comma_and_space_variants():
    text = format_trajectory(_synthetic(10), "kitti")
    a = parse_trajectory(text, "k.txt").trajectory
    b = parse_trajectory(text.replace(" ", ","), "k.txt").trajectory
    np.testing.assert_array_equal(a.positions, b.positions)
    assert parse_trajectory(text.replace(" ", ","), "k.txt").format == "kitti"


def test_data_after_a_long_comment_block_is_found():
    comments = "".join(f"# calibration note {i:05d} " + "x" * 60 + "\n" for i in range(2000))  # > 64 KiB
    tf = parse_trajectory(comments + "\n".join(TUM_LINES) + "\n", "long.tum")
    assert tf.format == "tum" and len(tf.trajectory) == 3
