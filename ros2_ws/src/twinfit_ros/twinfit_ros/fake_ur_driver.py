"""A stand-in for one UR5e with its ``scaled_joint_trajectory_controller`` (tests, CI, demo).

Subscribes to ``trajectory_msgs/JointTrajectory`` on the controller topic, builds the spline the
joint_trajectory_controller builds (cubic with positions+velocities, quintic with accelerations,
see ``twinfit_core.execution.interpolation``), from the desired state at reception to the first
point still ahead, and follows it with the trajectory time advancing at the speed scaling.
Integrates in 500 Hz steps; publishes ``/joint_states`` (the arm's prefixed joint names) and
``/<arm>/speed_scaling_state_broadcaster/speed_scaling`` (std_msgs/Float64) in
``speed_scaling_units``: ``percent`` (default, as the UR driver's broadcaster publishes it: 100 =
full speed, 0 = paused) or ``fraction``. The scaling parameters below are fractions either way.

Fault injection (parameters): ``latency_s`` (messages take effect late), ``drop_every`` (every
n-th message is lost), ``stall_joint``/``stall_after_s`` (a joint freezes that long after the
first trajectory starts), ``lag_tau_s`` (first-order tracking lag), ``speed_scaling`` /
``speed_scaling_after``/``speed_scaling_change_s`` (scaling changes that long after start, over
``speed_scaling_ramp_s``),
``stop_publishing_after_s`` (joint states go stale that long after the first trajectory starts),
``nan_joint``/``nan_after_s`` (that joint's published position is NaN from then on),
``offset_joint``/``offset_rad`` (a calibration error: that joint's published position is off by
``offset_rad`` once the first trajectory starts), ``stamp_offset_s`` (joint states stamped that far
off, e.g. a driver clock ahead).
"""

from __future__ import annotations

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from trajectory_msgs.msg import JointTrajectory
from twinfit_core.execution.interpolation import JointSpline, controller_spline
from twinfit_core.execution.operation import DEFAULT_HOME
from twinfit_core.kinematics.ur5e import JOINT_NAMES

from twinfit_ros.spin import spin_node

INTEGRATION_HZ = 500.0


class FakeURDriver(Node):
    def __init__(self) -> None:
        super().__init__("fake_ur_driver")
        arm = self.declare_parameter("arm", "left").value
        prefix = self.declare_parameter("prefix", f"{arm}_").value
        topic = self.declare_parameter("controller_topic",
                                       f"/{arm}/scaled_joint_trajectory_controller/joint_trajectory").value
        scaling_topic = self.declare_parameter(
            "speed_scaling_topic", f"/{arm}/speed_scaling_state_broadcaster/speed_scaling").value
        initial = list(self.declare_parameter("initial_positions", [float(x) for x in DEFAULT_HOME[:6]]).value)
        self.publish_hz = float(self.declare_parameter("publish_rate_hz", 100.0).value)
        self.latency = float(self.declare_parameter("latency_s", 0.0).value)
        self.drop_every = int(self.declare_parameter("drop_every", 0).value)
        self.stall_joint = int(self.declare_parameter("stall_joint", -1).value)
        self.stall_after = float(self.declare_parameter("stall_after_s", 0.0).value)
        self.lag_tau = float(self.declare_parameter("lag_tau_s", 0.0).value)
        self.scaling = float(self.declare_parameter("speed_scaling", 1.0).value)
        self.scaling_after = float(self.declare_parameter("speed_scaling_after", 1.0).value)
        self.scaling_change = float(self.declare_parameter("speed_scaling_change_s", -1.0).value)
        self.stop_after = float(self.declare_parameter("stop_publishing_after_s", -1.0).value)
        self.scaling_ramp = float(self.declare_parameter("speed_scaling_ramp_s", 0.3).value)
        self.scaling_units = str(self.declare_parameter("speed_scaling_units", "percent").value)
        if self.scaling_units not in ("percent", "fraction"):
            raise ValueError(f"speed_scaling_units must be 'percent' or 'fraction', got {self.scaling_units!r}")
        self.nan_joint = int(self.declare_parameter("nan_joint", -1).value)
        self.nan_after = float(self.declare_parameter("nan_after_s", 0.0).value)
        self.offset_joint = int(self.declare_parameter("offset_joint", -1).value)
        self.offset_rad = float(self.declare_parameter("offset_rad", 0.0).value)
        self.stamp_offset = float(self.declare_parameter("stamp_offset_s", 0.0).value)
        self.names = [prefix + n for n in JOINT_NAMES]
        self.desired = np.array(initial, dtype=np.float64)
        self.desired_v = np.zeros(6)
        self.desired_a = np.zeros(6)
        self.actual = self.desired.copy()
        self.spline: JointSpline | None = None
        self.tau = 0.0  # trajectory time of the active spline
        self.active_stamp = -1.0
        self.active_offset = 0.0
        self.scaling_now = float(self.scaling)
        self.received = 0
        self.pending: list[tuple[float, JointTrajectory]] = []
        self.first_start: float | None = None
        self.t_start = self._now()
        self.last_step = self.t_start
        self.state_pub = self.create_publisher(JointState, "/joint_states", 50)
        self.scaling_pub = self.create_publisher(Float64, scaling_topic, 10)
        self.traj_sub = self.create_subscription(JointTrajectory, topic, self._on_trajectory, 10)
        self.create_timer(1.0 / self.publish_hz, self._tick)
        self.get_logger().info(f"fake UR5e '{arm}' on {topic}")

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_trajectory(self, msg: JointTrajectory, info: dict) -> None:
        """A message takes effect ``latency_s`` after it was published (its source timestamp): a
        real-time controller receives it on the wire, whenever this process gets to run."""
        self.received += 1
        if self.drop_every > 0 and self.received % self.drop_every == 0:
            self.get_logger().warn(f"dropping trajectory message {self.received} (fault injection)")
            return
        sent = int(info.get("source_timestamp", 0) or 0) * 1e-9
        due = (sent if sent > 0.0 else self._now()) + self.latency
        k = len(self.pending)
        while k > 0 and self.pending[k - 1][0] > due:
            k -= 1
        self.pending.insert(k, (due, msg))

    def _take_arrived(self) -> None:
        """Messages already delivered are taken before a tick integrates past their due time (the
        executor runs a late timer before the subscription that became ready during the delay)."""
        while True:
            with self.traj_sub.handle:
                taken = self.traj_sub.handle.take_message(self.traj_sub.msg_type, self.traj_sub.raw)
            if taken is None:
                return
            self._on_trajectory(taken[0], taken[1])

    def _accept(self, msg: JointTrajectory, now: float) -> None:
        try:
            idx = [list(msg.joint_names).index(n) for n in self.names]
        except ValueError:
            self.get_logger().error(f"trajectory joints {list(msg.joint_names)} are not {self.names}")
            return
        if not msg.points:
            self.spline = None  # an empty trajectory stops the controller (hold)
            self.desired_v[:] = 0.0
            self.desired_a[:] = 0.0
            return
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        start = now if stamp == 0.0 else stamp
        tff = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points])
        if stamp != 0.0 and stamp == self.active_stamp and self.spline is not None:
            # a continuation of the running trajectory: its points in that trajectory's (scaled) time
            t = tff - (self.tau + self.active_offset)
            offset = self.tau + self.active_offset
        else:
            t = tff + start - now
            offset = now - start
        self.active_stamp = stamp
        pos = np.array([[p.positions[i] for i in idx] for p in msg.points])
        has_v = all(len(p.velocities) == len(msg.joint_names) for p in msg.points)
        has_a = all(len(p.accelerations) == len(msg.joint_names) for p in msg.points)
        vel = np.array([[p.velocities[i] for i in idx] for p in msg.points]) if has_v else np.zeros_like(pos)
        acc = np.array([[p.accelerations[i] for i in idx] for p in msg.points]) if has_a else None
        ahead = t > 1e-9
        if not np.any(ahead):
            t, pos, vel = t[-1:] * 0 + 1e-3, pos[-1:], vel[-1:] * 0
            acc = None if acc is None else acc[-1:] * 0
        else:
            t, pos, vel = t[ahead], pos[ahead], vel[ahead]
            acc = None if acc is None else acc[ahead]
        # the state the new trajectory starts from, in trajectory time (playback multiplies by scaling)
        sc = max(self.scaling_now, 1e-3)
        self.spline = controller_spline(t, pos, vel, acc,
                                        start_state=(self.desired, self.desired_v / sc, self.desired_a / sc**2))
        self.tau = 0.0
        self.active_offset = offset  # trajectory time of the message's stamp frame at tau = 0
        if self.first_start is None:
            self.first_start = start

    def _accept_due(self, t: float) -> None:
        """Messages due by ``t`` take effect at ``t`` (the state is integrated up to ``t``)."""
        while self.pending and self.pending[0][0] <= t:
            self._accept(self.pending.pop(0)[1], t)

    def _scaling_target(self, now: float) -> float:
        if self.scaling_change >= 0 and self.first_start is not None and \
                now - self.first_start >= self.scaling_change:
            return self.scaling_after
        return self.scaling

    def _scaling_step(self, now: float, h: float) -> float:
        """The scaling moves to its target over ``speed_scaling_ramp_s`` (like the pendant slider)."""
        target = self._scaling_target(now)
        rate = h / self.scaling_ramp if self.scaling_ramp > 0 else 1.0
        self.scaling_now += float(np.clip(target - self.scaling_now, -rate, rate))
        return self.scaling_now

    def _tick(self) -> None:
        now = self._now()
        self._take_arrived()
        t_begin = self.last_step
        dt_total = max(now - t_begin, 0.0)
        self.last_step = now
        steps = max(int(round(dt_total * INTEGRATION_HZ)), 1)
        h = dt_total / steps
        stalled = self.stall_joint >= 0 and self.first_start is not None and \
            now - self.first_start >= self.stall_after
        for k in range(steps):
            # a real-time controller takes a message up at its due time: a tick this process ran
            # late (a loaded machine) must not make it later, so it is accepted between the steps
            self._accept_due(t_begin + k * h)
            scaling = self._scaling_step(t_begin + (k + 1) * h, h)
            if self.spline is not None:
                self.tau += h * scaling
                p, v, a, _ = self.spline.evaluate(self.tau)
                self.desired, self.desired_v, self.desired_a = p[0], v[0] * scaling, a[0] * scaling**2
                if self.tau > self.spline.times[-1]:
                    self.desired_v[:] = 0.0
                    self.desired_a[:] = 0.0
            target = self.desired
            if self.lag_tau > 0:
                new = self.actual + (target - self.actual) * min(h / self.lag_tau, 1.0)
            else:
                new = target.copy()
            if stalled:
                new[self.stall_joint] = self.actual[self.stall_joint]
            self.actual = new
        self._accept_due(now)  # from the state just integrated up to now
        if self.stop_after >= 0 and self.first_start is not None and now - self.first_start >= self.stop_after:
            return
        msg = JointState()
        ns = int(round((now + self.stamp_offset) * 1e9))  # stamped with the instant the state was integrated to
        msg.header.stamp.sec, msg.header.stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        msg.name = self.names
        published = self.actual.copy()
        started = self.first_start is not None
        if started and self.offset_joint >= 0:
            published[self.offset_joint] += self.offset_rad
        if started and self.nan_joint >= 0 and now - self.first_start >= self.nan_after:
            published[self.nan_joint] = float("nan")
        msg.position = published.tolist()
        msg.velocity = self.desired_v.tolist() if not stalled else \
            [0.0 if i == self.stall_joint else float(x) for i, x in enumerate(self.desired_v)]
        self.state_pub.publish(msg)
        self._publish_scaling()

    def _publish_scaling(self) -> None:
        factor = float(self.scaling_now)
        self.scaling_pub.publish(Float64(data=100.0 * factor if self.scaling_units == "percent" else factor))


def main(args: list[str] | None = None) -> None:
    spin_node(FakeURDriver, args)


if __name__ == "__main__":
    main()
