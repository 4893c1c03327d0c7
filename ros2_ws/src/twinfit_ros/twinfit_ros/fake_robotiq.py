"""A stand-in for a Robotiq 2F-85: moves ``<prefix>robotiq_85_left_knuckle_joint`` at finite speed
toward the last command and publishes it on ``/joint_states``.

Command: std_msgs/Float64 (knuckle rad, 0 open .. ~0.7929 closed) on ``command_topic``
(``command_type: float64``) or trajectory_msgs/JointTrajectory whose last point's position is the
target (``command_type: joint_trajectory``). On the real cell the same position goes to the
driver's ``/robotiq_gripper_controller/gripper_cmd`` action (control_msgs ParallelGripperCommand /
GripperCommand: ``command.position`` = knuckle angle, ``max_effort``), see config/execution.yaml.

Parameters for the grippers' checks: ``object_knuckle_rad`` (a part between the fingers: a close
stops at this angle, as a real 2F-85 stops on the part; -1 = nothing between the fingers, a close
goes all the way) and ``stuck`` (a fault: the fingers do not move).
"""

from __future__ import annotations

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from trajectory_msgs.msg import JointTrajectory

from twinfit_ros.spin import spin_node

KNUCKLE = "robotiq_85_left_knuckle_joint"
CLOSED = 0.7929


class FakeRobotiq(Node):
    def __init__(self) -> None:
        super().__init__("fake_robotiq")
        arm = self.declare_parameter("arm", "left").value
        prefix = self.declare_parameter("prefix", f"{arm}_").value
        topic = self.declare_parameter("command_topic", f"/{arm}/robotiq_gripper/command").value
        kind = self.declare_parameter("command_type", "float64").value
        self.speed = float(self.declare_parameter("speed_rad_s", 1.6).value)  # ~0.5 s open<->closed
        rate = float(self.declare_parameter("publish_rate_hz", 50.0).value)
        self.position = float(self.declare_parameter("initial_position", 0.0).value)
        self.target = self.position
        self.object = float(self.declare_parameter("object_knuckle_rad", -1.0).value)
        self.stuck = bool(self.declare_parameter("stuck", False).value)
        self.name = prefix + KNUCKLE
        if kind == "joint_trajectory":
            self.create_subscription(JointTrajectory, topic, self._on_trajectory, 10)
        else:
            self.create_subscription(Float64, topic, self._on_command, 10)
        self.pub = self.create_publisher(JointState, "/joint_states", 20)
        self.dt = 1.0 / rate
        self.create_timer(self.dt, self._tick)

    def _set(self, value: float) -> None:
        self.target = min(max(float(value), 0.0), CLOSED)
        if self.object >= 0.0:  # the fingers stop on the part
            self.target = min(self.target, self.object)

    def _on_command(self, msg: Float64) -> None:
        self._set(msg.data)

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        if msg.points and self.name in msg.joint_names:
            self._set(msg.points[-1].positions[list(msg.joint_names).index(self.name)])

    def _tick(self) -> None:
        step = 0.0 if self.stuck else self.speed * self.dt
        delta = self.target - self.position
        self.position += max(-step, min(step, delta))
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = [self.name]
        msg.position = [self.position]
        self.pub.publish(msg)


def main(args: list[str] | None = None) -> None:
    spin_node(FakeRobotiq, args)


if __name__ == "__main__":
    main()
