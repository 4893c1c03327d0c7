"""twinfit recorder: writes the configured topics into a rosbag2 MCAP bag.

rclpy needs the message type of a subscription, so the topics are a configured list of
``"topic|type"`` (ROS type names, e.g. ``/joint_states|sensor_msgs/msg/JointState``); each is
subscribed with ``raw=True`` and the CDR bytes go to the bag unchanged. Topics of
``latched_topics`` are subscribed transient-local (their last message is received even if it was
published before the recorder started) and recorded with that QoS.

Parameters:
  ``output`` (string): bag directory to create; "" = ``<output_parent>/rec-<UTC timestamp>``.
  ``output_parent`` (string, default ``bags``).
  ``topics`` (string[]): ``topic|type`` entries (see :data:`DEFAULT_TOPICS`).
  ``latched_topics`` (string[]): the transient-local ones.
  ``flush_period_s`` (double, default 0.5): the messages received are written to the file as a
      complete MCAP chunk and synced to the disk at least this often.

SIGINT or SIGTERM closes the bag (MCAP summary + ``metadata.yaml``) so it stays readable. After
SIGKILL, OOM or power loss the file ends without its summary; ``twinfit bag recover DIR`` rebuilds
the bag from every message flushed until then (all but the last ``flush_period_s`` at most).
"""

from __future__ import annotations

import importlib
import signal
import threading
from pathlib import Path
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from twinfit_core.bags import BagWriter, make_typestore, timestamped_dir
from twinfit_core.errors import InputError

DEFAULT_TOPICS = (
    "/twinfit/plan|twinfit_interfaces/msg/Plan",
    "/twinfit/plan_request|std_msgs/msg/String",
    "/twinfit/markers|visualization_msgs/msg/MarkerArray",
    "/twinfit/frames|geometry_msgs/msg/TransformStamped",
    "/tf_static|tf2_msgs/msg/TFMessage",
    "/joint_states|sensor_msgs/msg/JointState",
    "/left/scaled_joint_trajectory_controller/joint_trajectory|trajectory_msgs/msg/JointTrajectory",
    "/right/scaled_joint_trajectory_controller/joint_trajectory|trajectory_msgs/msg/JointTrajectory",
)
DEFAULT_LATCHED = (
    "/twinfit/plan", "/twinfit/plan_request", "/twinfit/markers", "/twinfit/frames", "/tf_static",
)


def parse_topic_list(entries: list[str]) -> dict[str, str]:
    """``["/a|pkg/msg/T", ...]`` -> ``{"/a": "pkg/msg/T"}``; InputError on a malformed entry."""
    topics: dict[str, str] = {}
    for entry in entries:
        topic, sep, msgtype = entry.partition("|")
        topic, msgtype = topic.strip(), msgtype.strip()
        parts = msgtype.split("/")
        if not sep or not topic.startswith("/") or len(parts) != 3 or parts[1] != "msg":
            raise InputError(f"recorder topic entry {entry!r}: expected '/topic|package/msg/Type'")
        topics[topic] = msgtype
    return topics


def message_class(msgtype: str) -> Any:
    """The rclpy message class of ``package/msg/Type``."""
    package, _, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError):
        raise InputError(f"message type {msgtype} is not available in this environment") from None


def latched_qos(depth: int = 10) -> QoSProfile:
    return QoSProfile(
        depth=depth,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


class Recorder(Node):
    def __init__(self) -> None:
        super().__init__("twinfit_recorder")
        self.declare_parameter("output", "")
        self.declare_parameter("output_parent", "bags")
        self.declare_parameter("topics", list(DEFAULT_TOPICS))
        self.declare_parameter("latched_topics", list(DEFAULT_LATCHED))
        self.declare_parameter("flush_period_s", 0.5)
        flush_period = float(self.get_parameter("flush_period_s").value)
        if not 0.0 < flush_period <= 60.0:
            raise InputError(f"recorder flush_period_s must be in (0, 60] s, got {flush_period}")
        topics = parse_topic_list(list(self.get_parameter("topics").value))
        latched = set(self.get_parameter("latched_topics").value)
        output = str(self.get_parameter("output").value)
        path = Path(output) if output else timestamped_dir(self.get_parameter("output_parent").value, "rec")
        path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self.bag = BagWriter(path, make_typestore())
        for topic, msgtype in topics.items():
            cls = message_class(msgtype)
            self.bag.add_topic(topic, msgtype, latched=topic in latched)
            qos = latched_qos() if topic in latched else QoSProfile(depth=1000)
            self.create_subscription(cls, topic, self._writer_for(topic), qos, raw=True)
        self.create_timer(flush_period, self.flush)
        self.get_logger().info(f"recording {len(topics)} topics to {path}")

    def flush(self) -> None:
        """Write what was received as a complete chunk and sync it (bounds what a crash loses)."""
        with self._lock:
            if self.bag.closed:
                return
            try:
                self.bag.flush()
            except OSError as exc:  # a full or failing disk: say so, keep recording into memory
                self.get_logger().error(f"cannot flush {self.bag.path}: {exc}")

    def _writer_for(self, topic: str):
        use_sim_time = bool(self.get_parameter("use_sim_time").value)

        def write(data: bytes, info: Any) -> None:
            # when the middleware received it (as ros2 bag record stamps), not when the executor got
            # to it: a flush or a busy executor would bunch the receipt times
            received = 0 if use_sim_time or not isinstance(info, dict) else int(info.get("received_timestamp", 0))
            t_ns = received if received > 0 else self.get_clock().now().nanoseconds
            with self._lock:
                if not self.bag.closed:
                    self.bag.write_cdr(topic, t_ns, data)

        return write

    def close(self) -> None:
        with self._lock:
            if not self.bag.closed:
                self.bag.close()
                counts = ", ".join(f"{t}: {n}" for t, n in self.bag.counts.items())
                print(f"twinfit recorder: closed {self.bag.path} ({counts})", flush=True)


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        node = Recorder()
    except InputError as exc:
        print(f"twinfit recorder: error: {exc}", flush=True)
        rclpy.try_shutdown()
        raise SystemExit(2) from None
    try:
        while not stop.is_set() and rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.close()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
