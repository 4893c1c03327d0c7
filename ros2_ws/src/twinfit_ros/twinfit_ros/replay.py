"""twinfit replay: publishes a bag's topics with their original timing (or faster).

Parameters:
  ``bag`` (string, required): rosbag2 directory (or .mcap file).
  ``rate`` (double, default 1.0): time scale; 2.0 plays twice as fast; 0 = as fast as possible.
  ``topics`` (string[]): topics to play; empty = all.
  ``restamp`` (bool, default true): shift ``header.stamp`` of messages that have one by
      (play start - bag start), so e.g. JointTrajectory start stamps lie in the present again
      (a controller would otherwise skip a trajectory stamped in the past).
  ``wait_for_subscribers_s`` (double, default 5): before playing, wait up to this long until every
      non-latched topic has a subscriber (latched topics are published transient-local).
  ``start_delay_s`` (double, default 0.5): pause after the wait (discovery settling).
  ``allow_hardware_topics`` (bool, default false): also publish the topics that command or fake a
      robot (:func:`hardware_topic`: controller trajectories, gripper commands, ``/joint_states``,
      speed scaling). Without it a bag replayed on a live cell cannot move it: such topics named
      in ``topics`` are refused (exit 2), and with ``topics`` empty they are skipped with a note.

Messages are published as CDR bytes (no conversion) except when restamped. The node exits when
the bag is played (latched topics stay available ``linger_s`` seconds more, default 1).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from twinfit_core.bags import bag_info, make_typestore, read_raw
from twinfit_core.errors import InputError

from twinfit_ros.recorder import latched_qos, message_class

HARDWARE_TYPES = ("trajectory_msgs/msg/JointTrajectory", "sensor_msgs/msg/JointState")


def hardware_topic(topic: str, msgtype: str) -> bool:
    """Whether publishing ``topic`` could move a robot or fake its state: controller trajectories,
    gripper commands, joint states and the drivers' speed scaling."""
    name = topic.rstrip("/")
    last = name.rsplit("/", 1)[-1]
    return (msgtype in HARDWARE_TYPES or msgtype.startswith("control_msgs/")
            or last in ("joint_states", "joint_trajectory", "speed_scaling")
            or "joint_trajectory_controller" in name
            or ("gripper" in name and last in ("command", "cmd", "gripper_cmd", "position_command")))


def restamped(typestore: Any, data: bytes, msgtype: str, offset_ns: int) -> bytes:
    """``data`` with ``header.stamp`` shifted by ``offset_ns`` (unchanged if it has none or it is 0).

    rosbags (de)serializes: its CDR is exact, while rclpy's ``serialize_message`` leaves the end
    padding uninitialized and unannounced, which strict readers refuse.
    """
    fields = dict(typestore.fielddefs[msgtype][1])
    if "header" not in fields:
        return data
    msg = typestore.deserialize_cdr(data, msgtype)
    stamp = msg.header.stamp
    if stamp.sec == 0 and stamp.nanosec == 0:
        return data  # "start now" stays "start now"
    sec, nanosec = divmod(max(stamp.sec * 1_000_000_000 + stamp.nanosec + offset_ns, 0), 1_000_000_000)
    stamp_type = type(stamp)
    header = type(msg.header)(stamp=stamp_type(sec=int(sec), nanosec=int(nanosec)), frame_id=msg.header.frame_id)
    msg = type(msg)(**{**{k: getattr(msg, k) for k in fields}, "header": header})
    return bytes(typestore.serialize_cdr(msg, msgtype))


class Replay(Node):
    def __init__(self) -> None:
        super().__init__("twinfit_replay")
        self.declare_parameter("bag", "")
        self.declare_parameter("rate", 1.0)
        self.declare_parameter("topics", [""])
        self.declare_parameter("restamp", True)
        self.declare_parameter("wait_for_subscribers_s", 5.0)
        self.declare_parameter("start_delay_s", 0.5)
        self.declare_parameter("linger_s", 1.0)
        self.declare_parameter("allow_hardware_topics", False)
        bag = str(self.get_parameter("bag").value)
        if not bag:
            raise InputError("replay: set the 'bag' parameter (-p bag:=bags/reference)")
        self.bag = Path(bag).expanduser()
        self.rate = float(self.get_parameter("rate").value)
        if not self.rate >= 0.0:
            raise InputError(f"replay: rate must be >= 0, got {self.rate}")
        info = bag_info(self.bag)
        wanted = [t for t in self.get_parameter("topics").value if t]
        unknown = sorted(set(wanted) - set(info["topics"]))
        if unknown:
            raise InputError(f"replay: topics {unknown} are not in {self.bag}; it has {sorted(info['topics'])}")
        self.topics = {t: v for t, v in info["topics"].items() if not wanted or t in wanted}
        self.skipped: list[str] = []
        if not bool(self.get_parameter("allow_hardware_topics").value):
            hardware = sorted(t for t, v in self.topics.items() if hardware_topic(t, v["type"]))
            if hardware and wanted:
                raise InputError(f"replay: refusing to publish {hardware}: they command or fake a robot "
                                 f"(a replay on a live cell would move it); set -p allow_hardware_topics:=true "
                                 f"to publish them on purpose (e.g. to driver stubs)")
            self.skipped = hardware
            self.topics = {t: v for t, v in self.topics.items() if t not in hardware}
        self.start_ns = int(info["start_ns"])
        self.restamp = bool(self.get_parameter("restamp").value)
        self.typestore = make_typestore()
        self.publishers_: dict[str, Any] = {}
        self.classes: dict[str, Any] = {}
        for topic, meta in self.topics.items():
            cls = message_class(meta["type"])
            self.classes[topic] = cls
            qos = latched_qos() if meta["latched"] else QoSProfile(depth=1000)
            self.publishers_[topic] = self.create_publisher(cls, topic, qos)

    def wait_for_subscribers(self) -> None:
        deadline = time.monotonic() + float(self.get_parameter("wait_for_subscribers_s").value)
        plain = [t for t, m in self.topics.items() if not m["latched"] and m["count"]]
        while time.monotonic() < deadline:
            if all(self.publishers_[t].get_subscription_count() > 0 for t in plain):
                break
            rclpy.spin_once(self, timeout_sec=0.05)
        time.sleep(float(self.get_parameter("start_delay_s").value))

    def play(self) -> int:
        """Publish every message at its (scaled) time; returns the number published."""
        wall0 = time.monotonic()
        offset_ns = self.get_clock().now().nanoseconds - self.start_ns
        count = 0
        for m in read_raw(self.bag, topics=list(self.topics)):
            if self.rate > 0:
                due = wall0 + (m.t_ns - self.start_ns) * 1e-9 / self.rate
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            data = restamped(self.typestore, m.data, m.msgtype, offset_ns) if self.restamp else m.data
            self.publishers_[m.topic].publish(data)
            count += 1
        return count


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    code = 0
    node = None
    try:
        node = Replay()
        if node.skipped:
            print(f"twinfit replay: not publishing {node.skipped} (they command or fake a robot; "
                  f"-p allow_hardware_topics:=true publishes them)", flush=True)
        node.wait_for_subscribers()
        count = node.play()
        print(f"twinfit replay: published {count} messages of {node.bag}", flush=True)
        end = time.monotonic() + float(node.get_parameter("linger_s").value)
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    except InputError as exc:
        print(f"twinfit replay: error: {exc}", flush=True)
        code = 2
    except KeyboardInterrupt:
        code = 130
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    raise SystemExit(code)


if __name__ == "__main__":
    main()
