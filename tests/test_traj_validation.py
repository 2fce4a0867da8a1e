"""Every validation problem is found, located (file, line, column) and described; errors raise
InputError carrying all findings, warnings reach TrajectoryFile.findings."""

from __future__ import annotations

import numpy as np
import pytest
from lidarbench.pipeline.diagnostics import InputError, Severity
from lidarbench.pipeline.trajectory import format_trajectory, parse_trajectory, read_trajectory
from lidarbench.pipeline.trajectory.core import Trajectory

GOOD = "1.0 0 0 0 0 0 0 1\n1.1 0.1 0 0 0 0 0 1\n"


def _errors(data: bytes | str, name: str = "est.tum", **kwargs) -> list[tuple[int | None, int | None, str]]:
    with pytest.raises(InputError) as err:
        parse_trajectory(data, name, **kwargs)
    assert all(f.path == name for f in err.value.findings)
    return [(f.line, f.column, f.message) for f in err.value.findings if f.severity is Severity.ERROR]


@pytest.fixture(params=["numpy", "pandas", "python"])
def engine(request):
    return request.param


def test_wrong_column_count_says_expected_and_found(engine):
    text = GOOD + "1.2 0 0 0 0 0 1\n1.3 0 0 0 0 0 0 1 5\n"
    assert _errors(text, engine=engine) == [
        (3, None, "expected 8 columns for TUM: stamp x y z qx qy qz qw; found 7"),
        (4, None, "expected 8 columns for TUM: stamp x y z qx qy qz qw; found 9"),
    ]


def test_wrong_column_count_in_tiers_csv():
    good = "1645961844820816858,1,2,3,0,0,0,0,0,0,1, \n"
    errors = _errors(good + good.replace(",1, ", ",1,") + "1645961844830816858,1,2,3,0,0,0,0,0,1, \n", "gt.csv")
    assert errors == [(3, None, "expected 11 columns for TIERS OptiTrack CSV: epoch ns, x, y, z, roll, pitch, yaw, "
                                "qx, qy, qz, qw,; found 10")]  # fmt: skip


def test_non_numeric_cell_is_quoted_with_its_column(engine):
    assert _errors(GOOD + "1.2 0 abc 0 0 0 0 1\n", engine=engine) == [(3, 3, "column 3 (y): 'abc' is not a number")]


def test_non_numeric_stamp_in_csv():
    text = "1645961844820816858,1,2,3,0,0,0,0,0,0,1, \n1645961844830816858,1,2,3,0,0,0,0,0,0,1, \n"
    text += "16459618448408x6858,1,2,3,0,0,0,0,0,0,1, \n"
    assert _errors(text, "gt.csv") == [(3, 1, "column 1 (stamp_ns): '16459618448408x6858' is not a number")]


@pytest.mark.parametrize(
    ("cell", "kind"),
    [("nan", "NaN"), ("NaN", "NaN"), ("inf", "infinite"), ("-Infinity", "infinite"), ("1e400", "infinite")],
)
def test_nan_and_inf_are_errors(cell, kind, engine):
    errors = _errors(GOOD + f"1.2 0 0 {cell} 0 0 0 1\n", engine=engine)
    assert errors == [(3, 4, f"column 4 (z): '{cell}' is {kind}; every value must be a finite number")]


def test_decreasing_stamps_name_both_lines(engine):
    text = GOOD + "# comment\n1.05 0 0 0 0 0 0 1\n1.3 0 0 0 0 0 0 1\n"
    assert _errors(text, engine=engine) == [
        (4, None, "stamp 1.05 s is earlier than 1.1 s on line 2: stamps must not decrease (sort the file by time)")
    ]


def test_many_errors_are_aggregated():
    text = GOOD + "".join(f"{2 + i} 0 x 0 0 0 0 1\n" for i in range(12))
    errors = _errors(text)
    assert [e[0] for e in errors] == [3, 4, 5, 6, 7, None]
    assert errors[-1][2] == "non-numeric cells: 12 lines in total, on lines 3, 4, 5, 6, 7 and 7 more"


def test_many_decreasing_stamps_are_aggregated():
    stamps = [10.0 - 0.1 * i for i in range(20)]
    errors = _errors("".join(f"{s!r} 0 0 0 0 0 0 1\n" for s in stamps))
    assert [e[0] for e in errors] == [2, 3, 4, 5, 6, None]
    assert errors[-1][2] == "decreasing stamps: 19 in total, on lines 2, 3, 4, 5, 6 and 14 more"


def test_all_kinds_of_errors_are_reported_together():
    text = GOOD + "1.2 0 0 0 0 0 1\n1.3 0 q 0 0 0 0 1\n1.4 nan 0 0 0 0 0 1\n"
    errors = _errors(text)
    assert [(e[0], e[1]) for e in errors] == [(3, None), (4, 3), (5, 2)]


def test_duplicate_stamps_are_a_warning_with_lines(engine):
    tf = parse_trajectory(GOOD + "1.1 0.2 0 0 0 0 0 1\n1.2 0 0 0 0 0 0 1\n", "dup.tum", engine=engine)
    assert len(tf.trajectory) == 4
    assert [(f.severity, f.line, f.message) for f in tf.findings] == [
        (Severity.WARNING, 3, "stamp 1.1 s repeats the stamp on line 2"),
        (Severity.WARNING, None, "1 duplicate stamps: all poses kept, as evo does"),
    ]


def test_duplicate_policy_first_and_mean():
    text = GOOD + "1.1 0.2 0 0 0 0 0 1\n1.2 0 0 0 0 0 0 1\n"
    first = parse_trajectory(text, "dup.tum", duplicates="first").trajectory
    mean = parse_trajectory(text, "dup.tum", duplicates="mean").trajectory
    np.testing.assert_array_equal(first.stamps, [1.0, 1.1, 1.2])
    np.testing.assert_array_equal(first.positions[:, 0], [0.0, 0.1, 0.0])
    np.testing.assert_allclose(mean.positions[:, 0], [0.0, 0.15, 0.0])
    with pytest.raises(ValueError, match="duplicates must be one of"):
        parse_trajectory(text, "dup.tum", duplicates="drop")


def test_too_few_poses(engine):
    one = "only 1 pose in the file; at least 2 are needed to score it"
    assert _errors("1.0 0 0 0 0 0 0 1\n", engine=engine) == [(None, None, one)]
    assert _errors(GOOD, min_poses=3) == [(None, None, "only 2 poses in the file; at least 3 are needed to score it")]
    assert len(parse_trajectory(GOOD, "ok.tum", min_poses=2).trajectory) == 2


def test_too_few_poses_after_merging_duplicates():
    text = "1.0 0 0 0 0 0 0 1\n1.0 0.1 0 0 0 0 0 1\n"
    assert len(parse_trajectory(text, "d.tum").trajectory) == 2
    assert _errors(text, duplicates="first")[0][2] == "only 1 pose in the file; at least 2 are needed to score it"


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"", "the file is empty"),
        (b"\n \r\n\t\n", "the file is empty"),
        (b"# timestamp x y z qx qy qz qw\n# none\n", "no data rows: the file has only comments or blank lines"),
    ],
)  # fmt: skip
def test_empty_inputs(data, message):
    assert _errors(data) == [(None, None, message)]


def test_binary_data_names_the_byte_offset():
    data = GOOD.encode() + b"\x89PNG\r\n\x1a\n\x00\x00"
    message = "binary data (a NUL byte) at byte offset 46: this is not a text trajectory file"
    assert _errors(data) == [(5, None, message)]


def test_undecodable_text_names_the_byte_offset_and_line():
    data = GOOD.encode() + b"1.2 0 0 0 0 0 0 1\n1.3 \xff\xfe 0 0 0 0 0 1\n"
    assert _errors(data) == [
        (4, None, "byte 0xff at byte offset 60 is not UTF-8 text: this is not a text trajectory file "
                  "(or it uses another encoding)")
    ]  # fmt: skip


def test_utf8_in_comments_is_fine():
    tf = parse_trajectory("# Trajektorie über den Flur\n" + GOOD, "utf8.tum")
    assert len(tf.trajectory) == 2 and tf.findings == []


def test_unknown_layout_cannot_be_detected():
    assert _errors("1 2 3 4 5\n6 7 8 9 10\n") == [
        (1, None, "cannot tell the format: the first data row has 5 values; known formats: tum (8), tiers_csv (11), "
                  "fastlio_csv (11), kitti (12), euroc (8 or 17). Check the file, or give its format explicitly")
    ]  # fmt: skip


def test_wrong_given_format_gets_a_hint():
    text = format_trajectory(Trajectory(np.arange(3.0), np.zeros((3, 3)), np.tile([0, 0, 0, 1.0], (3, 1))), "kitti")
    errors = _errors(text, fmt="tum")
    assert errors[0] == (1, None, "expected 8 columns for TUM: stamp x y z qx qy qz qw; found 12")
    assert errors[-1] == (None, None, "the file looks like kitti, not tum: check the format given")


def test_slightly_off_unit_quaternion_is_normalised_with_a_warning(engine):
    tf = parse_trajectory(GOOD + "1.2 0 0 0 0 0 0 1.001\n", "q.tum", engine=engine)
    assert tf.trajectory.has_orientation
    np.testing.assert_array_equal(tf.trajectory.quaternions[2], [0, 0, 0, 1])
    assert [(f.line, f.message) for f in tf.findings] == [(3, "quaternion norm 1.001000000 is not 1: normalised")]


def test_text_rounding_of_quaternions_is_silent():
    tf = parse_trajectory(GOOD + "1.2 0 0 0 0.70710678 0 0 0.70710678\n", "q.tum")
    assert tf.findings == [] and tf.trajectory.has_orientation
    # kept as read, as evo keeps it (its quaternion_matrix normalises; so does ours)
    np.testing.assert_array_equal(tf.trajectory.quaternions[2], [0.70710678, 0, 0, 0.70710678])


def test_zero_quaternion_makes_the_file_position_only(engine):
    tf = parse_trajectory(GOOD + "1.2 5 6 7 0 0 0 0\n", "q.tum", engine=engine)
    assert not tf.trajectory.has_orientation
    np.testing.assert_array_equal(tf.trajectory.positions[2], [5, 6, 7])
    assert [(f.line, f.message) for f in tf.findings] == [
        (3, "orientation unusable: 1 of 3 orientations are not valid rotations (first on line 3: quaternion norm 0); "
            "positions kept, scored position-only")
    ]  # fmt: skip


def test_some_bad_quaternions_are_listed():
    text = GOOD + "1.2 0 0 0 0 0 0 2\n1.3 0 0 0 0 0 0 0.5\n"
    tf = parse_trajectory(text, "q.tum")
    assert not tf.trajectory.has_orientation
    assert [f.line for f in tf.findings] == [3, 3, 4]
    assert tf.findings[1].message == "quaternion norm 2: not a valid rotation"


def test_kitti_bad_rotation_makes_the_file_position_only():
    text = "1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 1 0 2 0 2 0 0 1 3\n"
    tf = parse_trajectory(text, "k.txt")
    assert tf.format == "kitti" and not tf.trajectory.has_orientation
    np.testing.assert_array_equal(tf.trajectory.positions[1], [1, 2, 3])
    assert tf.findings[0].line == 2
    assert "rotation is not orthonormal (max |R^T R - I| = 3, det = 4)" in tf.findings[0].message


def test_kitti_slightly_off_rotation_is_scored_as_it_is_with_a_warning():
    text = "1 0 0 0 0 1 0 0 0 0 1 0\n1.001 0 0 0 0 1 0 0 0 0 1 0\n"
    tf = parse_trajectory(text, "k.txt")
    assert tf.trajectory.has_orientation
    assert [(f.line, f.severity) for f in tf.findings] == [(2, Severity.WARNING)]
    assert "scored as it is, as evo does" in tf.findings[0].message
    assert tf.trajectory.rotations[1, 0, 0] == 1.001


def test_kitti_repair_is_explicit_and_reported():
    text = "1 0 0 0 0 1 0 0 0 0 1 0\n1.001 0 0 0 0 1 0 0 0 0 1 0\n"
    tf = parse_trajectory(text, "k.txt", repair_rotations=True)
    np.testing.assert_allclose(tf.trajectory.rotations[1], np.eye(3), atol=1e-15)
    assert any("replaced by their nearest rotations" in f.message for f in tf.findings)


def test_missing_file_is_an_input_error(tmp_path):
    with pytest.raises(InputError) as err:
        read_trajectory(tmp_path / "missing.tum")
    assert "cannot read the file: No such file or directory" in str(err.value)


def test_input_error_carries_warnings_too():
    text = "timestamp x y z qx qy qz qw\n" + GOOD + "1.2 0 0 0 0 0 x 1\n"
    with pytest.raises(InputError) as err:
        parse_trajectory(text, "mixed.tum")
    # errors first, then the warnings found so far; the cell is located on physical line 4
    assert [(f.severity, f.line, f.column) for f in err.value.findings] == [
        (Severity.ERROR, 4, 7),
        (Severity.WARNING, 1, None),
    ]


def test_input_error_after_parsing_keeps_the_unit_note():
    text = "1654618298000000000 0 0 0 0 0 0 1\n1654618297000000000 0 0 0 0 0 0 1\n"
    with pytest.raises(InputError) as err:
        parse_trajectory(text, "ns.tum")
    messages = [f.message for f in err.value.findings]
    assert messages[0].startswith("stamp 1654618297.0 s is earlier than 1654618298.0 s on line 1")
    assert messages[1].startswith("stamps read as nanoseconds")


def test_a_real_ros_bag_is_rejected_as_binary(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    bag = tmp_path / "run.bag"
    typestore = get_typestore(Stores.ROS1_NOETIC)
    with Writer(bag) as writer:
        conn = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=typestore)
        msg = typestore.types["std_msgs/msg/String"](data="hello")
        writer.write(conn, 1, typestore.serialize_ros1(msg, "std_msgs/msg/String"))
    with pytest.raises(InputError) as err:
        read_trajectory(bag)
    finding = err.value.findings[0]
    assert finding.path == str(bag) and finding.line is not None
    assert "binary data (a NUL byte) at byte offset" in finding.message
    assert "this is not a text trajectory file" in finding.message


def test_line_numbers_skip_comments_and_blank_lines_in_vectorised_parsers(engine):
    text = "# recorded 2022-06-07\n1.0 0 0 0 0 0 0 1\n\n# pause\n1.0 0.1 0 0 0 0 0 1\n1.2 0 0 0 0 0 0 1\n"
    tf = parse_trajectory(text, "c.tum", engine=engine)
    assert tf.trajectory.meta["parser"] == engine
    assert [(f.line, f.message) for f in tf.findings][0] == (5, "stamp 1.0 s repeats the stamp on line 2")


def test_errors_after_a_header_name_the_right_line_in_every_engine(engine):
    text = "# comment\ntimestamp x y z qx qy qz qw\n" + GOOD + "1.05 0 0 0 0 0 0 1\n"
    errors = _errors(text, engine=engine)
    assert errors == [
        (5, None, "stamp 1.05 s is earlier than 1.1 s on line 4: stamps must not decrease (sort the file by time)")
    ]


def test_nanosecond_csv_problems_are_located(engine):
    row = "{},1,2,3,0,0,0,0,0,0,1, \n"
    text = row.format(1645961844820816858) + row.format(1645961844830816858) + row.format(1645961844825816858)
    errors = _errors(text, "gt.csv", engine=engine)
    assert errors[0][0] == 3
    assert errors[0][2].startswith("stamp 1645961844.8258169 s is earlier than 1645961844.8308167 s on line 2")
