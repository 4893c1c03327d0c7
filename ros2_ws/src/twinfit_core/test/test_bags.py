"""rosbag2 MCAP bags written with twinfit_core.bags and read back by rosbags and the mcap reader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from twinfit_core.bags import (
    BagWriter,
    bag_info,
    find_mcap,
    make_typestore,
    read_messages,
    read_raw,
    read_with_mcap,
    timestamped_dir,
)
from twinfit_core.errors import InputError

NAMES = [f"left_{j}" for j in ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint")]


def _messages(ts):
    Time = ts.types["builtin_interfaces/msg/Time"]
    Duration = ts.types["builtin_interfaces/msg/Duration"]
    Header = ts.types["std_msgs/msg/Header"]
    JointState = ts.types["sensor_msgs/msg/JointState"]
    JointTrajectory = ts.types["trajectory_msgs/msg/JointTrajectory"]
    Point = ts.types["trajectory_msgs/msg/JointTrajectoryPoint"]
    header = Header(stamp=Time(sec=1, nanosec=2), frame_id="world")
    states = [
        JointState(
            header=header,
            name=NAMES,
            position=np.array([0.1 * i, -0.2, 0.3]),
            velocity=np.zeros(3),
            effort=np.zeros(0),
        )
        for i in range(20)
    ]
    points = [
        Point(
            positions=np.array([0.01 * k, 0.0, 1.0]),
            velocities=np.zeros(0),
            accelerations=np.zeros(0),
            effort=np.zeros(0),
            time_from_start=Duration(sec=k, nanosec=0),
        )
        for k in range(5)
    ]
    traj = JointTrajectory(header=header, joint_names=NAMES, points=points)
    return states, traj


def test_typestore_knows_twinfit_interfaces():
    ts = make_typestore()
    for name in ("Plan", "PlanMetrics", "GripperEvent", "CellBounds", "AssemblySpec"):
        assert f"twinfit_interfaces/msg/{name}" in ts.fielddefs
    msgdef, _ = ts.generate_msgdef("twinfit_interfaces/msg/Plan", ros_version=2)
    assert "trajectory_msgs/JointTrajectory left_trajectory" in msgdef


def test_bag_roundtrip_rosbags_and_mcap(tmp_path: Path):
    ts = make_typestore()
    states, traj = _messages(ts)
    path = tmp_path / "run"
    with BagWriter(path, ts) as bag:
        bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        bag.add_topic("/left/joint_trajectory", "trajectory_msgs/msg/JointTrajectory", latched=True)
        bag.write("/left/joint_trajectory", 1_000, traj)
        bag.set_custom_data("twinfit.request", '{"seed": 3}')
        for i, msg in enumerate(states):
            bag.write("/joint_states", 2_000 + i * 10_000_000, msg)
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    assert meta["message_count"] == 21
    qos = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"] for t in meta["topics_with_message_count"]}
    assert "durability: 1" in str(qos["/left/joint_trajectory"]) or "transient" in str(qos).lower()
    info = bag_info(path)
    assert info["topics"]["/joint_states"] == {"type": "sensor_msgs/msg/JointState", "count": 20, "latched": False}
    assert info["topics"]["/left/joint_trajectory"]["latched"] is True
    assert info["custom_data"] == {"twinfit.request": '{"seed": 3}'}
    assert info["duration_s"] == pytest.approx((2_000 + 19e7 - 1_000) * 1e-9)

    got = list(read_messages(path))
    assert [t for t, _, _ in got][:2] == ["/left/joint_trajectory", "/joint_states"]
    np.testing.assert_allclose(got[5][2].position, states[4].position)
    assert got[0][2].points[3].time_from_start.sec == 3

    decoded = list(read_with_mcap(path))
    assert len(decoded) == 21
    topic, schema, t_ns, msg = decoded[0]
    assert (topic, schema, t_ns) == ("/left/joint_trajectory", "trajectory_msgs/msg/JointTrajectory", 1_000)
    assert list(msg.joint_names) == NAMES and len(msg.points) == 5
    assert decoded[-1][3].position == pytest.approx(list(states[-1].position))

    raw = list(read_raw(path, topics=["/joint_states"]))
    assert len(raw) == 20 and raw[0].data == bytes(ts.serialize_cdr(states[0], "sensor_msgs/msg/JointState"))


def test_custom_plan_message_roundtrip(tmp_path: Path):
    ts = make_typestore()
    Plan = ts.types["twinfit_interfaces/msg/Plan"]
    Metrics = ts.types["twinfit_interfaces/msg/PlanMetrics"]
    Bounds = ts.types["twinfit_interfaces/msg/CellBounds"]
    Pose = ts.types["geometry_msgs/msg/Pose"]
    Point = ts.types["geometry_msgs/msg/Point"]
    Quat = ts.types["geometry_msgs/msg/Quaternion"]
    PoseArray = ts.types["geometry_msgs/msg/PoseArray"]
    _, traj = _messages(ts)
    pose = Pose(position=Point(x=0.1, y=0.2, z=0.3), orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0))
    plan = Plan(
        plan_id="abc",
        assembly="builtin",
        algorithm="gpw",
        objective="makespan",
        left_trajectory=traj,
        right_trajectory=traj,
        static_part_pose=pose,
        moving_part_pose=pose,
        left_grasp=pose,
        right_grasp=pose,
        relative_path=PoseArray(header=traj.header, poses=[pose, pose]),
        gripper_events=[],
        metrics=Metrics(
            makespan_deg=12.5, makespan_s=0.2, path_error_m=1e-4, path_error_bound_m=2e-4, trials=3, valid=2,
            success_rate=2 / 3, planning_s=1.0, waypoints=2,
            cell_bounds=Bounds(base_distance=1.0, parts_diameter=0.2, cell_size=1.5, cell_size_min=1.0,
                               single_side_deviation=0.1),
        ),
    )
    path = tmp_path / "plan"
    with BagWriter(path, ts) as bag:
        bag.add_topic("/twinfit/plan", "twinfit_interfaces/msg/Plan", latched=True)
        bag.write("/twinfit/plan", 5, plan)
    ((_, _, back),) = list(read_messages(path))
    assert back.plan_id == "abc" and back.metrics.valid == 2 and len(back.relative_path.poses) == 2
    ((_, schema, _, dec),) = list(read_with_mcap(path))
    assert schema == "twinfit_interfaces/msg/Plan"
    assert dec.metrics.makespan_deg == 12.5 and dec.left_trajectory.joint_names == NAMES


def test_writer_refuses_bad_use(tmp_path: Path):
    (tmp_path / "exists").mkdir()
    with pytest.raises(InputError, match="already exists"):
        BagWriter(tmp_path / "exists")
    with pytest.raises(InputError, match="does not exist"):
        BagWriter(tmp_path / "no" / "bag")
    bag = BagWriter(tmp_path / "b")
    with pytest.raises(InputError, match="unknown message type"):
        bag.add_topic("/x", "nope_msgs/msg/Nope")
    with pytest.raises(InputError, match="was not added"):
        bag.write_cdr("/y", 0, b"")
    bag.add_topic("/x", "std_msgs/msg/String")
    with pytest.raises(InputError, match="already has type"):
        bag.add_topic("/x", "std_msgs/msg/Float64")
    bag.close()
    bag.close()
    assert bag_info(tmp_path / "b")["messages"] == 0
    with pytest.raises(InputError, match="no .mcap"):
        find_mcap(tmp_path / "exists")


def test_timestamped_dir_is_unique(tmp_path: Path):
    a = timestamped_dir(tmp_path, "demo")
    a.mkdir()
    b = timestamped_dir(tmp_path, "demo")
    assert a != b and a.name.startswith("demo-") and not b.exists()
