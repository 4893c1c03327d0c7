"""The planner's frames on /tf_static as tf2_msgs/TFMessage: the workspace's tf2_msgs, the underlay
check that skips it, and a recorded bag read back with rosbags' standard Jazzy typestore.

The system test plans the built-in assembly with a real planner node, then starts the recorder with
the shipped ``recorder.yaml``: the latched /tf_static message reaches it although it was published
before the recorder started.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from conftest import REPO, NodeProcess, call_service

UNDERLAY_HAS = REPO / "scripts" / "underlay_has.sh"
VENV = Path(os.environ.get("TWINFIT_VENV", REPO / ".venv"))
PLAN_FRAMES = {"left_base_link", "right_base_link", "twinfit_static_part", "twinfit_moving_part"}


def _has(package: str, *prefixes: str, ament_prefix_path: str | None = None) -> bool:
    env = {**os.environ, "AMENT_PREFIX_PATH": ament_prefix_path or ""}
    code = subprocess.run(["sh", str(UNDERLAY_HAS), package, *prefixes], env=env, timeout=10).returncode
    assert code in (0, 1), f"underlay_has.sh exit code {code}"
    return code == 0


def test_underlay_check_sees_a_prefix_that_has_tf2_msgs(tmp_path):
    fake = tmp_path / "opt" / "ros" / "jazzy"
    marker = fake / "share" / "ament_index" / "resource_index" / "packages" / "tf2_msgs"
    marker.parent.mkdir(parents=True)
    marker.write_text("")
    assert _has("tf2_msgs", str(fake))
    assert _has("tf2_msgs", ament_prefix_path=f"{tmp_path / 'other'}:{fake}")
    assert not _has("tf2_msgs", str(tmp_path / "other"))
    assert not _has("tf2_msgs", ament_prefix_path="")


def test_underlay_check_of_the_wheel_venv_builds_the_workspace_copy():
    if not (VENV / "share" / "ament_index").is_dir():
        pytest.skip(f"no wheel venv at {VENV}")
    assert _has("geometry_msgs", str(VENV))  # the check reads the venv's ament index
    assert not _has("tf2_msgs", str(VENV)), "the wheels provide tf2_msgs now: the workspace copy is not needed"
    assert (REPO / "ros2_ws" / "install" / "tf2_msgs").is_dir(), "tf2_msgs not built: run scripts/setup.sh"


def test_setup_and_dockerfile_skip_tf2_msgs_through_the_check():
    for path in (REPO / "scripts" / "setup.sh", REPO / "docker" / "Dockerfile"):
        text = path.read_text()
        assert "underlay_has.sh tf2_msgs" in text and "--packages-skip tf2_msgs" in text, path.name


def test_tf2_msgs_type_imports_and_matches_the_jazzy_definition():
    from geometry_msgs.msg import TransformStamped
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore
    from tf2_msgs.msg import TFMessage

    assert TFMessage.get_fields_and_field_types() == {"transforms": "sequence<geometry_msgs/TransformStamped>"}
    frame = TransformStamped(child_frame_id="twinfit_static_part")
    frame.header.frame_id = "world"
    frame.transform.translation.z = 0.25
    frame.transform.rotation.w = 1.0
    store = get_typestore(Stores.ROS2_JAZZY)
    back = store.deserialize_cdr(serialize_message(TFMessage(transforms=[frame])), "tf2_msgs/msg/TFMessage")
    assert [t.child_frame_id for t in back.transforms] == ["twinfit_static_part"]
    assert back.transforms[0].header.frame_id == "world" and back.transforms[0].transform.translation.z == 0.25


def test_planned_frames_are_latched_on_tf_static_and_recorded(tmp_path, ros_node):
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosbags.interfaces import QosDurability
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    from tf2_msgs.msg import TFMessage
    from twinfit_interfaces.srv import PlanAssembly

    planner = NodeProcess(
        "twinfit_ros", "planner_node",
        ["--ros-args", "--params-file", str(REPO / "config" / "planner.yaml"),
         "-p", f"registry_path:={REPO / 'config' / 'assemblies.yaml'}",
         "-p", f"execution_params:={REPO / 'config' / 'execution.yaml'}", "-p", f"plan_dir:={tmp_path / 'plans'}",
         "-p", "max_time_budget_s:=120.0"],
        tmp_path,
    )
    recorder = None
    try:
        req = PlanAssembly.Request()
        req.assembly.name, req.algorithm, req.time_budget_s, req.valid_placements, req.seed = \
            "builtin", "gpw", 30.0, 1, 3
        resp = call_service(ros_node, PlanAssembly, "/twinfit/plan_assembly", req, timeout=240.0, resend_after=None)
        assert resp.success, resp.message

        # as tf2_ros' StaticTransformBroadcaster: reliable, transient local (discovery does not carry
        # the depth; one message per plan is checked below)
        infos = ros_node.get_publishers_info_by_topic("/tf_static")
        assert len(infos) == 1 and infos[0].topic_type == "tf2_msgs/msg/TFMessage"
        qos = infos[0].qos_profile
        assert qos.durability == DurabilityPolicy.TRANSIENT_LOCAL and qos.reliability == ReliabilityPolicy.RELIABLE

        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        got: list = []
        ros_node.create_subscription(TFMessage, "/tf_static", got.append, latched)
        deadline = time.monotonic() + 15
        while not got and time.monotonic() < deadline:
            rclpy.spin_once(ros_node, timeout_sec=0.1)
        assert len(got) == 1, "the latched /tf_static message did not reach a late subscriber"
        assert {t.child_frame_id for t in got[0].transforms} == PLAN_FRAMES  # all frames in one message
        assert {t.header.frame_id for t in got[0].transforms} == {"world"}

        # the shipped recorder configuration, started after the plan
        bag = tmp_path / "bag"
        recorder = NodeProcess(
            "twinfit_ros", "recorder",
            ["--ros-args", "--params-file", str(REPO / "ros2_ws" / "src" / "twinfit_bringup" / "config" /
                                                "recorder.yaml"), "-p", f"output:={bag}"],
            tmp_path,
        )
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and ros_node.count_subscribers("/tf_static") < 2:
            time.sleep(0.1)
        time.sleep(2.0)  # the latched messages are delivered after matching
        assert recorder.stop(signal.SIGINT, timeout=20) == 0, recorder.output()
        assert "/tf_static: 1" in recorder.output(), recorder.output()
    finally:
        code = planner.stop(signal.SIGINT, timeout=20)
    assert code == 0, planner.output()

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == "/tf_static"]
        assert len(conns) == 1 and conns[0].msgtype == "tf2_msgs/msg/TFMessage"
        # recorded latched: `ros2 bag play` and the replay node republish it transient-local
        assert [q.durability for q in conns[0].ext.offered_qos_profiles] == [QosDurability.TRANSIENT_LOCAL]
        msgs = [store.deserialize_cdr(raw, "tf2_msgs/msg/TFMessage")
                for _conn, _t, raw in reader.messages(connections=conns)]
    assert len(msgs) == 1
    transforms = {t.child_frame_id: t for t in msgs[0].transforms}
    assert set(transforms) == PLAN_FRAMES
    assert all(t.header.frame_id == "world" for t in transforms.values())
    q = transforms["twinfit_moving_part"].transform.rotation
    assert abs(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2 - 1.0) < 1e-6
