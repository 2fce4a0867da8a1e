"""Trajectories from bag topics (ROS1 and ROS2, written here with rosbags): every pose message type
read as evo 1.38.1 reads it (its own read_bag_trajectory), scored to the same numbers; tf transforms
by TOPIC:PARENT.CHILD; errors that name the topic and list the ones that hold poses; and the CLI forms
`ape BAG --ref-topic --est-topic` and one bag topic against a file."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from evo import main_ape, main_rpe
from evo.core import metrics as evo_metrics
from evo.core import sync as evo_sync
from evo.tools import file_interface
from lidarbench.pipeline.bags.poses import PoseTopicError, pose_topics, read_pose_topic
from lidarbench.pipeline.evaluation import ApeConfig, RpeConfig, evaluate_ape, evaluate_rpe
from lidarbench.pipeline.trajectory import write_tum
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from test_eval_parity import assert_parity

N = 400
TYPES = {
    "/gt": "geometry_msgs/msg/PoseStamped",
    "/pose_cov": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "/odom": "nav_msgs/msg/Odometry",
    "/tfs": "geometry_msgs/msg/TransformStamped",
}


def _poses(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    stamps = 1654618298.0 + np.arange(N) * 0.05 + (rng.random(N) * 0.004 if seed else 0.0)
    yaw = np.cumsum(rng.normal(0, 0.03, N))
    p = np.cumsum(np.column_stack([np.cos(yaw), np.sin(yaw), rng.normal(0, 0.02, N)]) * 0.1, axis=0)
    p += rng.normal(0, 0.01 * seed, p.shape) + [4.5e5, 6.7e6, 100.0]  # georeferenced, as GNSS ground truth
    q = np.column_stack([rng.normal(0, 0.01, N), rng.normal(0, 0.01, N), np.sin(yaw / 2), np.cos(yaw / 2)])
    return stamps, p, q / np.linalg.norm(q, axis=1)[:, None]


def _write(path: Path, fmt: str) -> None:
    store = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in store.fielddefs:
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    t = store.types
    if fmt == "ros1":
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import Writer

        writer = Writer(path, version=Writer.VERSION_LATEST)
    writer.open()

    def conn(topic: str, msgtype: str):  # noqa: ANN202
        if fmt == "ros1":
            msgdef, md5 = store.generate_msgdef(msgtype)
            return writer.add_connection(topic, msgtype, msgdef=msgdef, md5sum=md5)
        return writer.add_connection(topic, msgtype, typestore=store)

    def ser(msg: object, msgtype: str) -> bytes:
        return store.serialize_ros1(msg, msgtype) if fmt == "ros1" else store.serialize_cdr(msg, msgtype)

    def header(stamp: float, frame: str):  # noqa: ANN202
        ns = round(stamp * 1e9)
        time = t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        if fmt == "ros1":
            return t["std_msgs/msg/Header"](seq=0, stamp=time, frame_id=frame)
        return t["std_msgs/msg/Header"](stamp=time, frame_id=frame)

    conns = {topic: conn(topic, msgtype) for topic, msgtype in TYPES.items()}
    tf_conn = conn("/tf", "tf2_msgs/msg/TFMessage")
    conn("/empty", "geometry_msgs/msg/PoseStamped")  # a topic without messages
    conn("/imu", "sensor_msgs/msg/Imu")
    seeds = {"/gt": 0, "/pose_cov": 1, "/odom": 2, "/tfs": 3}
    data = {topic: _poses(seed) for topic, seed in seeds.items()}
    for k in range(N):
        for topic, msgtype in TYPES.items():
            stamps, p, q = data[topic]
            point = t["geometry_msgs/msg/Point"](x=p[k, 0], y=p[k, 1], z=p[k, 2])
            vec = t["geometry_msgs/msg/Vector3"](x=p[k, 0], y=p[k, 1], z=p[k, 2])
            quat = t["geometry_msgs/msg/Quaternion"](x=q[k, 0], y=q[k, 1], z=q[k, 2], w=q[k, 3])
            pose = t["geometry_msgs/msg/Pose"](position=point, orientation=quat)
            cov = t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))
            h = header(stamps[k], "map")
            if topic == "/gt":
                msg = t[msgtype](header=h, pose=pose)
            elif topic == "/pose_cov":
                msg = t[msgtype](header=h, pose=cov)
            elif topic == "/odom":
                twist = t["geometry_msgs/msg/TwistWithCovariance"](
                    twist=t["geometry_msgs/msg/Twist"](linear=vec, angular=vec), covariance=np.zeros(36)
                )
                msg = t[msgtype](header=h, child_frame_id="base_link", pose=cov, twist=twist)
            else:
                transform = t["geometry_msgs/msg/Transform"](translation=vec, rotation=quat)
                msg = t[msgtype](header=h, child_frame_id="base_link", transform=transform)
                other = t[msgtype](
                    header=header(stamps[k], "base_link"), child_frame_id="os0_sensor", transform=transform
                )
                tf_msg = t["tf2_msgs/msg/TFMessage"](transforms=[other, msg])
                writer.write(tf_conn, round(stamps[k] * 1e9), ser(tf_msg, "tf2_msgs/msg/TFMessage"))
            writer.write(conns[topic], round(stamps[k] * 1e9), ser(msg, msgtype))
    writer.close()


@pytest.fixture(scope="module", params=["ros1", "ros2"])
def bag(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp(f"bag_{request.param}")
    path = d / "poses.bag" if request.param == "ros1" else d / "poses"
    _write(path, request.param)
    return path


def _evo_reader(path: Path):  # noqa: ANN202
    if path.suffix == ".bag":
        from rosbags.rosbag1 import Reader

        return Reader(path)
    from rosbags.rosbag2 import Reader

    return Reader(path)


def test_every_pose_message_type_reads_as_evo_reads_it(bag: Path) -> None:
    with _evo_reader(bag) as reader:
        for topic in TYPES:
            ours, _ = read_pose_topic(bag, topic)
            evo = file_interface.read_bag_trajectory(reader, topic)
            assert np.array_equal(ours.stamps, evo.timestamps), topic
            assert np.array_equal(ours.positions, evo.positions_xyz), topic
            assert np.array_equal(ours.quaternions[:, [3, 0, 1, 2]], evo.orientations_quat_wxyz), topic


@pytest.mark.parametrize("est_topic", ["/pose_cov", "/odom", "/tfs"])
def test_bag_topics_score_as_evo_ape_and_rpe_bag(bag: Path, est_topic: str) -> None:
    ref, _ = read_pose_topic(bag, "/gt")
    est, _ = read_pose_topic(bag, est_topic)
    with _evo_reader(bag) as reader:
        evo_ref = file_interface.read_bag_trajectory(reader, "/gt")
        evo_est = file_interface.read_bag_trajectory(reader, est_topic)
    for relation, evo_relation in (
        ("trans", evo_metrics.PoseRelation.translation_part),
        ("angle_deg", evo_metrics.PoseRelation.rotation_angle_deg),
        ("full", evo_metrics.PoseRelation.full_transformation),
    ):
        r, e = evo_sync.associate_trajectories(evo_ref, evo_est, max_diff=0.01)
        matched = r.num_poses
        evo_ape = main_ape.ape(r, e, evo_relation, align=True)
        ours = evaluate_ape(ref, est, ApeConfig(pose_relation=relation))
        assert ours.matched == matched
        assert_parity(ours.stats, evo_ape.stats, f"{bag.name} {est_topic} ape {relation}")
        r, e = evo_sync.associate_trajectories(evo_ref, evo_est, max_diff=0.01)
        evo_rpe = main_rpe.rpe(r, e, evo_relation, delta=2.0, delta_unit=evo_metrics.Unit.meters, align=True)
        ours_rpe = evaluate_rpe(ref, est, RpeConfig(pose_relation=relation, delta=2.0, delta_unit="m"))
        assert_parity(ours_rpe.stats, evo_rpe.stats, f"{bag.name} {est_topic} rpe {relation}")


def test_tf_transform_by_parent_and_child(bag: Path) -> None:
    # evo reads /tf through ROS's tf2 buffer (not installable here); the same transforms published as
    # TransformStamped on /tfs are read by evo above, and the tf spec must give exactly those poses.
    tf, _ = read_pose_topic(bag, "/tf:map.base_link")
    direct, _ = read_pose_topic(bag, "/tfs")
    assert np.array_equal(tf.stamps, direct.stamps) and np.array_equal(tf.positions, direct.positions)
    assert np.array_equal(tf.quaternions, direct.quaternions)
    specs = {t.spec for t in pose_topics(bag)}
    assert specs == {*TYPES, "/tf:map.base_link", "/tf:base_link.os0_sensor"}


@pytest.mark.parametrize(
    ("spec", "problem"),
    [
        ("/nope", "is not in the bag"),
        ("/empty", "holds no poses"),
        ("/imu", "holds sensor_msgs/msg/Imu, not poses"),
        ("/tf", "a tf topic: use /tf:PARENT.CHILD"),
        ("/tf:map.nowhere", "holds no poses"),
    ],
)
def test_topic_errors_name_the_topic_and_list_those_with_poses(bag: Path, spec: str, problem: str) -> None:
    with pytest.raises(PoseTopicError) as err:
        read_pose_topic(bag, spec)
    text = str(err.value)
    assert repr(spec) in text and problem in text
    assert "/gt (PoseStamped" in text and "/tf:map.base_link (TFMessage" in text and "/empty" not in text.split(";")[1]


def _cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "lidarbench", *map(str, args)], capture_output=True, text=True)


def test_cli_two_topics_of_one_bag_and_a_topic_against_a_file(bag: Path, tmp_path: Path) -> None:
    both = _cli("ape", bag, "--ref-topic", "/gt", "--est-topic", "/odom", "--json")
    assert both.returncode == 0, both.stderr
    summary = json.loads(both.stdout)
    ref, _ = read_pose_topic(bag, "/gt")
    est, _ = read_pose_topic(bag, "/odom")
    assert summary["rmse"] == evaluate_ape(ref, est).stats["rmse"]
    assert summary["align"] == "se3" and summary["ref_file"] == f"{bag}:/gt"
    gt_file = write_tum(tmp_path / "gt.tum", ref)
    mixed = _cli("rpe", gt_file, bag, "--est-topic", "/odom", "--json", "--all-pairs", "--pose-relation", "rot_part")
    assert mixed.returncode == 0, mixed.stderr
    expected = evaluate_rpe(ref, est, RpeConfig(pose_relation="rot_part", all_pairs=True))
    assert json.loads(mixed.stdout)["rmse"] == pytest.approx(expected.stats["rmse"], rel=1e-12)
    missing = _cli("ape", bag, "--ref-topic", "/gt", "--est-topic", "/nope")
    assert missing.returncode == 2 and "'/nope' is not in the bag" in missing.stderr and "/odom" in missing.stderr
    no_topic = _cli("ape", bag, gt_file)
    assert no_topic.returncode == 2 and "--ref-topic" in no_topic.stderr and "/tfs" in no_topic.stderr
