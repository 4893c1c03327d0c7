"""Recorder and replay as real nodes: a bag survives SIGTERM, both readers agree, replay reproduces it."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import NodeProcess
from twinfit_core.bags import bag_info, read_messages, read_with_mcap

TOPICS = [
    "/twinfit/plan|twinfit_interfaces/msg/Plan",
    "/joint_states|sensor_msgs/msg/JointState",
    "/left/scaled_joint_trajectory_controller/joint_trajectory|trajectory_msgs/msg/JointTrajectory",
]


def _params_file(tmp: Path, name: str, node: str, params: dict) -> Path:
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump({node: {"ros__parameters": params}}))
    return path


def _recorder(tmp: Path, bag: Path, name: str = "rec") -> NodeProcess:
    params = _params_file(tmp, name, "twinfit_recorder",
                          {"output": str(bag), "topics": TOPICS, "latched_topics": ["/twinfit/plan"]})
    return NodeProcess("twinfit_ros", "recorder", ["--ros-args", "--params-file", str(params)], tmp)


def _small_plan():
    from twinfit_core.plan import AssemblyPlan

    n = 5
    jp = np.zeros((n, 12))
    jp[:, 0] = np.linspace(0.0, 0.5, n)
    rel = np.repeat(np.eye(4)[None], n, axis=0)
    rel[:, 2, 3] = np.linspace(0.1, 0.0, n)
    return AssemblyPlan(plan_id="", assembly="builtin", algorithm="gpw", objective="makespan", joint_path=jp,
                        relative_path=rel, static_pose=np.eye(4), moving_pose=rel[0], left_grasp=np.eye(4),
                        right_grasp=np.eye(4), metrics={"makespan_deg": 28.6, "valid": 1, "trials": 2},
                        cell_bounds={"base_distance": 0.9}, seed=1)


def _wait_subscribed(node, publisher, timeout=10.0):
    import rclpy

    deadline = time.monotonic() + timeout
    while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    assert publisher.get_subscription_count() > 0, "the recorder did not subscribe"


def _record_run(ros_node, tmp: Path, bag: Path) -> tuple[str, int]:
    """Latched plan published BEFORE the recorder starts, then 40 joint states and a trajectory."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    from twinfit_interfaces.msg import Plan
    from twinfit_ros.plan_msgs import plan_to_msg

    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    plan_pub = ros_node.create_publisher(Plan, "/twinfit/plan", latched)
    plan = _small_plan()
    plan_pub.publish(plan_to_msg(plan))
    rec = _recorder(tmp, bag)
    js_pub = ros_node.create_publisher(JointState, "/joint_states", 100)
    traj_pub = ros_node.create_publisher(JointTrajectory, "/left/scaled_joint_trajectory_controller/joint_trajectory", 10)
    _wait_subscribed(ros_node, js_pub)
    _wait_subscribed(ros_node, traj_pub)
    time.sleep(0.5)
    traj = JointTrajectory(joint_names=["left_shoulder_pan_joint"])
    traj.header.stamp = ros_node.get_clock().now().to_msg()
    traj.points = [JointTrajectoryPoint(positions=[0.1 * k]) for k in range(3)]
    traj_pub.publish(traj)
    for i in range(40):
        msg = JointState(name=["left_shoulder_pan_joint"], position=[0.01 * i])
        js_pub.publish(msg)
        rclpy.spin_once(ros_node, timeout_sec=0.0)
        time.sleep(0.02)
    time.sleep(0.5)
    code = rec.stop(signal.SIGTERM)
    assert code == 0, f"recorder exit code {code} on SIGTERM:\n{rec.output()}"
    assert "closed" in rec.output()
    for pub in (plan_pub, js_pub, traj_pub):  # nothing of this run may leak into a later recording
        ros_node.destroy_publisher(pub)
    return plan.plan_id, 40


def test_recorder_bag_is_readable_after_sigterm_by_rosbags_and_mcap(ros_node, tmp_path):
    bag = tmp_path / "run"
    plan_id, n_states = _record_run(ros_node, tmp_path, bag)
    assert (bag / "metadata.yaml").is_file() and (bag / "run.mcap").is_file()
    info = bag_info(bag)
    assert info["topics"]["/twinfit/plan"]["count"] == 1 and info["topics"]["/twinfit/plan"]["latched"]
    assert info["topics"]["/joint_states"]["count"] == n_states
    assert info["topics"]["/left/scaled_joint_trajectory_controller/joint_trajectory"]["count"] == 1

    by_rosbags = list(read_messages(bag))
    plans = [m for t, _, m in by_rosbags if t == "/twinfit/plan"]
    assert plans[0].plan_id == plan_id and len(plans[0].left_trajectory.points) == 5
    states = [m.position[0] for t, _, m in by_rosbags if t == "/joint_states"]
    np.testing.assert_allclose(states, 0.01 * np.arange(n_states))

    by_mcap = list(read_with_mcap(bag))
    assert len(by_mcap) == len(by_rosbags)
    schemas = {topic: schema for topic, schema, _, _ in by_mcap}
    assert schemas["/twinfit/plan"] == "twinfit_interfaces/msg/Plan"
    mcap_plan = next(m for t, _, _, m in by_mcap if t == "/twinfit/plan")
    assert mcap_plan.plan_id == plan_id and mcap_plan.metrics.makespan_deg == pytest.approx(28.6)
    mcap_states = [m.position[0] for t, _, _, m in by_mcap if t == "/joint_states"]
    np.testing.assert_allclose(mcap_states, states)
    assert [t for _, _, t, _ in by_mcap] == [t for _, t, _ in by_rosbags]


def test_replay_reproduces_the_recorded_run(ros_node, tmp_path):
    first = tmp_path / "first"
    _record_run(ros_node, tmp_path, first)
    again = tmp_path / "again"
    rec = _recorder(tmp_path, again, name="rec2")
    time.sleep(1.5)
    replay = NodeProcess("twinfit_ros", "replay",
                         ["--ros-args", "-p", f"bag:={first}", "-p", "rate:=2.0", "-p", "wait_for_subscribers_s:=10.0",
                          "-p", "allow_hardware_topics:=true"],
                         tmp_path)
    replay.proc.wait(60)
    assert replay.proc.returncode == 0, replay.output()
    assert "published 42 messages" in replay.output()
    time.sleep(0.3)
    assert rec.stop(signal.SIGTERM) == 0, rec.output()

    a = list(read_messages(first))
    b = list(read_messages(again))
    # per topic the same messages in the same order (across topics, DDS does not order delivery)
    for topic in {t for t, _, _ in a}:
        ma = [m for t, _, m in a if t == topic]
        mb = [m for t, _, m in b if t == topic]
        assert len(mb) == len(ma), topic
        if topic == "/joint_states":
            assert [list(m.position) for m in mb] == [list(m.position) for m in ma]
        elif topic == "/twinfit/plan":
            assert mb[0].plan_id == ma[0].plan_id
    # timing: the joint states come twice as fast (rate 2). Compared by the median interval between
    # receipts: on a loaded machine the first few replayed messages can reach the new recorder
    # together as its subscription completes, which moves the span but hardly the median
    ta = np.array([t for topic, t, _ in a if topic == "/joint_states"]) * 1e-9
    tb = np.array([t for topic, t, _ in b if topic == "/joint_states"]) * 1e-9
    assert float(np.median(np.diff(tb))) == pytest.approx(float(np.median(np.diff(ta))) / 2.0, rel=0.25)
    # restamped: the trajectory header lies near the replay time, not the original time
    traj_a = next(m for t, _, m in a if t.endswith("joint_trajectory"))
    traj_b = next(m for t, _, m in b if t.endswith("joint_trajectory"))
    stamp_b = traj_b.header.stamp.sec + traj_b.header.stamp.nanosec * 1e-9
    stamp_a = traj_a.header.stamp.sec + traj_a.header.stamp.nanosec * 1e-9
    assert stamp_b > stamp_a + 1.0


def test_replay_rejects_a_missing_bag(tmp_path):
    replay = NodeProcess("twinfit_ros", "replay", ["--ros-args", "-p", f"bag:={tmp_path / 'nope'}"], tmp_path)
    replay.proc.wait(30)
    assert replay.proc.returncode == 2
    assert "error:" in replay.output() and "Traceback" not in replay.output()


def _hardware_bag(path: Path) -> None:
    """A bag with controller, gripper and joint-state topics beside a harmless latched one."""
    from twinfit_core.bags import BagWriter

    with BagWriter(path) as bag:
        ts = bag.typestore
        bag.add_topic("/twinfit/plan_request", "std_msgs/msg/String", latched=True)
        bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        bag.add_topic("/left/scaled_joint_trajectory_controller/joint_trajectory", "trajectory_msgs/msg/JointTrajectory")
        bag.add_topic("/left/robotiq_gripper/command", "std_msgs/msg/Float64")
        t0 = 1_000_000_000
        bag.write("/twinfit/plan_request", t0, ts.types["std_msgs/msg/String"](data="{}"))
        bag.write("/left/robotiq_gripper/command", t0 + 1000, ts.types["std_msgs/msg/Float64"](data=0.7))
        Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
        traj = ts.types["trajectory_msgs/msg/JointTrajectory"](
            header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""), joint_names=["left_shoulder_pan_joint"],
            points=[])
        bag.write("/left/scaled_joint_trajectory_controller/joint_trajectory", t0 + 2000, traj)
        for i in range(5):
            state = ts.types["sensor_msgs/msg/JointState"](
                header=Header(stamp=Time(sec=1, nanosec=i), frame_id=""), name=["left_shoulder_pan_joint"],
                position=np.array([0.1 * i]), velocity=np.array([], dtype=float), effort=np.array([], dtype=float))
            bag.write("/joint_states", t0 + 3000 + i * 10_000_000, state)


def test_replay_refuses_named_hardware_topics_without_the_explicit_parameter(tmp_path):
    bag = tmp_path / "hw"
    _hardware_bag(bag)
    replay = NodeProcess("twinfit_ros", "replay",
                         ["--ros-args", "-p", f"bag:={bag}", "-p", "topics:=[/joint_states,/twinfit/plan_request]"],
                         tmp_path)
    replay.proc.wait(30)
    out = replay.output()
    assert replay.proc.returncode == 2, out
    assert "refusing to publish ['/joint_states']" in out and "allow_hardware_topics" in out
    assert "Traceback" not in out


def test_replay_of_a_whole_bag_publishes_no_hardware_topic_unless_allowed(ros_node, tmp_path):
    import rclpy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64, String
    from trajectory_msgs.msg import JointTrajectory

    bag = tmp_path / "hw"
    _hardware_bag(bag)
    seen: dict[str, int] = {"states": 0, "traj": 0, "gripper": 0, "request": 0}

    def count(key: str):
        return lambda _m: seen.__setitem__(key, seen[key] + 1)

    from twinfit_ros.recorder import latched_qos

    ros_node.create_subscription(JointState, "/joint_states", count("states"), 100)
    ros_node.create_subscription(JointTrajectory, "/left/scaled_joint_trajectory_controller/joint_trajectory",
                                 count("traj"), 10)
    ros_node.create_subscription(Float64, "/left/robotiq_gripper/command", count("gripper"), 10)
    ros_node.create_subscription(String, "/twinfit/plan_request", count("request"), latched_qos())

    def play(*extra: str) -> str:
        replay = NodeProcess("twinfit_ros", "replay", ["--ros-args", "-p", f"bag:={bag}", "-p",
                                                       "wait_for_subscribers_s:=10.0", "-p", "linger_s:=2.0",
                                                       *extra], tmp_path)
        while replay.alive():
            rclpy.spin_once(ros_node, timeout_sec=0.05)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            rclpy.spin_once(ros_node, timeout_sec=0.05)
        assert replay.stop() == 0, replay.output()
        return replay.output()

    out = play()
    assert "published 1 messages" in out and "not publishing" in out, out
    assert seen == {"states": 0, "traj": 0, "gripper": 0, "request": 1}
    out = play("-p", "allow_hardware_topics:=true")
    assert "published 8 messages" in out, out
    assert seen["states"] == 5 and seen["traj"] == 1 and seen["gripper"] == 1, seen
