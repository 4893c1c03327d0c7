"""The streamer's state tap on real rclpy entities: joint states and speed scalings are taken by
hand (newest wins, bounded queue) and never dispatched by an executor spinning the node."""

from __future__ import annotations

import threading
import time

import pytest

pytest.importorskip("rclpy")


def test_the_tap_takes_the_newest_states_and_the_executor_leaves_them_alone(ros_node):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from twinfit_ros.state_tap import StateTap

    topic, scaling_topic = f"/tap_test_{time.monotonic_ns()}/joint_states", f"/tap_test_{time.monotonic_ns()}/scaling"
    node = Node(f"tap_test_{time.monotonic_ns()}")
    tap = StateTap(node, topic, {"left": scaling_topic}, lambda: 0.0, depth=5)
    dispatched = []
    node.create_subscription(JointState, topic, dispatched.append, 50)  # an ordinary one, for comparison
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    try:
        pub = ros_node.create_publisher(JointState, topic, 50)
        scaling = ros_node.create_publisher(Float64, scaling_topic, 10)
        deadline = time.monotonic() + 20.0
        while (pub.get_subscription_count() < 2 or scaling.get_subscription_count() < 1) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert pub.get_subscription_count() == 2, "the subscriptions were not discovered"
        assert tap.joints(["a", "b"]) is None  # nothing yet
        for i in range(20):
            msg = JointState(name=["a", "b"], position=[float(i), -float(i)])
            msg.header.stamp.sec = 100 + i
            pub.publish(msg)
            time.sleep(0.005)
        scaling.publish(Float64(data=0.5))
        deadline = time.monotonic() + 10.0
        while len(dispatched) < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(dispatched) == 20  # the executor ran, and delivered every message to the ordinary one
        time.sleep(0.2)
        taken = tap.poll()
        # the tap's queue held only the newest 5 states (and the scaling): the older ones were dropped;
        # had the executor dispatched the tap's subscriptions, nothing would be left to take
        assert 2 <= taken <= 6, taken
        q, stamps = tap.joints(["a", "b"])
        assert list(q) == [19.0, -19.0] and stamps == [119.0, 119.0]
        assert tap.scaling("left") == 0.5
        assert tap.poll() == 0  # taken once
    finally:
        stop.set()
        spinner.join(2)
        node.destroy_node()
