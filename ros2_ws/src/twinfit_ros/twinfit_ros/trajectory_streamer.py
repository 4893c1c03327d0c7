"""The trajectory streamer: executes plans on the two UR5e controllers and the grippers.

Action ``/twinfit/execute_plan`` (twinfit_interfaces/ExecutePlan): the goal names a plan stored by
the planner (``$TWINFIT_PLAN_DIR/<plan_id>.npz``, default ``~/.cache/twinfit/plans``) or carries it
inline. The operation (``twinfit_core.execution.operation``) is built from the arms' current state,
checked before anything is sent (limits on the controllers' splines, joint ranges, continuity,
start state; every transfer and approach against ``CellCollisionWorld`` (arms, open grippers,
table; parameter ``check_collisions``), the release pose, retreat and return with R1 holding the
assembled pair and R2 open and empty (``twinfit_core.pipeline.plan_after_release_world``, the parts
of the plan's ``assembly`` from the assembly registry, parameter ``registry_path``) -- the assembly
motion itself was checked with the parts by the planner) and refused with the reason otherwise. A
plan whose assembly the registry does not know (or cannot load) is refused when collisions are
checked: its parts cannot be checked after the release.

Each phase goes to both ``/<arm>/scaled_joint_trajectory_controller/joint_trajectory`` topics with
the same header stamp ``lead_s`` in the future (one time base), split into messages of at most
``max_points_per_message`` points: a later chunk starts with the points just ahead of the current
trajectory time, so the controller's spline continues through them. Gripper commands are
the plan's own gripper events (``AssemblyPlan.gripper_events``: at the start and the end of the
assembly motion; the operation adds opening both at home), std_msgs/Float64 knuckle positions on
``/<arm>/robotiq_gripper/command`` (or a JointTrajectory of
``<arm>_robotiq_85_left_knuckle_joint``, parameter ``gripper_command_type``).

While a phase runs, the expected state (trajectory time advancing at the measured speed scaling)
is compared with ``/joint_states`` (the newest states and scalings, taken when the monitor needs
them: :mod:`twinfit_ros.state_tap`); a tracking error above ``tracking_error_rad``, joint states
older than ``stale_s``, unequal speed scaling of the arms, or a cancel request end the motion with
a controlled stop (``twinfit_core.execution.stop.stop_along_path``): the running phase slowed down
to rest along its own (collision-checked) path, both arms on one time base, within the limits. It
is sent to both arms in the running trajectory's time base (the phase's header stamp, trajectory
times) and starts with the plan's own points from the current trajectory time to the start of the
deceleration ``stop_lead_s`` ahead, so a stop message delivered late (up to ``stop_lead_s``) continues
the motion seamlessly. Only where the path cannot hold a stop within the limits is it a straight
deceleration, collision-checked (the result's reason says so, and whether it collides).
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Duration, Time
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from std_msgs.msg import Float64
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from twinfit_core.cell.config import default_cell_config, load_cell_config
from twinfit_core.collision.world import CellCollisionWorld
from twinfit_core.errors import TwinfitError
from twinfit_core.execution.monitor import MonitorConfig, TrajectoryClock, assess, tracking_error
from twinfit_core.execution.operation import (
    OPERATION_PARAMETERS,
    OperationConfig,
    Phase,
    build_operation,
    operation_config_from_parameters,
)
from twinfit_core.execution.preflight import joint_range_problem, preflight
from twinfit_core.execution.stop import StopPlan, stop_along_path
from twinfit_core.execution.timing import Limits, TimedTrajectory, TimingConfig
from twinfit_core.kinematics.ur5e import JOINT_NAMES
from twinfit_core.pipeline import plan_after_release_world, plan_assembly_parts
from twinfit_core.plan import AssemblyPlan
from twinfit_interfaces.action import ExecutePlan

from twinfit_ros.spin import spin_node
from twinfit_ros.state_tap import StateTap

ARMS = ("left", "right")


def default_plan_dir() -> Path:
    env = os.environ.get("TWINFIT_PLAN_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "twinfit" / "plans"


def _duration(seconds: float) -> Duration:
    ns = int(round(seconds * 1e9))
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _time(seconds: float) -> Time:
    ns = int(round(seconds * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class Aborted(Exception):
    pass


class TrajectoryStreamer(Node):
    def __init__(self) -> None:
        super().__init__("trajectory_streamer")
        p = self.declare_parameter
        self.controller_topic = p("controller_topic", "/{arm}/scaled_joint_trajectory_controller/joint_trajectory").value
        self.scaling_topic = p("speed_scaling_topic", "/{arm}/speed_scaling_state_broadcaster/speed_scaling").value
        self.gripper_topic = p("gripper_topic", "/{arm}/robotiq_gripper/command").value
        self.gripper_type = p("gripper_command_type", "float64").value
        self.joint_prefix = p("joint_prefix", "{arm}_").value
        self.limits = Limits(np.full(12, float(p("velocity_limit", float(np.pi)).value)),
                             np.full(12, float(p("acceleration_limit", 5.0).value)),
                             np.full(12, float(p("jerk_limit", 50.0).value)))
        self.default_speed_scale = float(p("speed_scale", 1.0).value)
        self.monitor = MonitorConfig(tracking_error_rad=float(p("tracking_error_rad", 0.05).value),
                                     stale_s=float(p("stale_s", 0.2).value),
                                     scaling_mismatch=float(p("scaling_mismatch", 0.05).value))
        self.lead_s = float(p("lead_s", 0.1).value)
        self.state_wait_s = float(p("state_wait_s", 3.0).value)
        # the stop's deceleration starts this far (wall time) after the decision; up to then it is the
        # plan itself, so a stop message delivered this late still continues the motion seamlessly
        self.stop_lead_s = float(p("stop_lead_s", 0.2).value)
        self.rate_hz = float(p("monitor_rate_hz", 100.0).value)
        self.max_points = int(p("max_points_per_message", 500).value)
        self.settle_rad = float(p("settle_tolerance_rad", 0.01).value)
        self.settle_timeout = float(p("settle_timeout_s", 2.0).value)
        self.start_tolerance = float(p("start_tolerance_rad", 0.02).value)
        plan_dir = str(p("plan_dir", "").value)  # "" = $TWINFIT_PLAN_DIR or ~/.cache/twinfit/plans
        self.plan_dir = Path(plan_dir).expanduser() if plan_dir else default_plan_dir()
        # the planner checks the same operation (its execution_params: this node's parameter file)
        values = {}
        for name in OPERATION_PARAMETERS:
            default = getattr(OperationConfig(), name)
            values[name] = p(name, list(default) if isinstance(default, tuple) else default).value
        self.op_config = operation_config_from_parameters(values)
        self.use_cell = bool(p("use_cell_config", True).value)
        self.cell_config = str(p("cell_config", "").value)  # "" = the built-in default cell
        self.check_collisions = bool(p("check_collisions", True).value)
        # the assembly registry the plans' parts come from ("" = the planner's default: $TWINFIT_ROOT's
        # or the repository's config/assemblies.yaml, else the built-in assembly only)
        self.registry_path = str(p("registry_path", "").value)
        self.registry = None
        self.assemblies: dict[str, object] = {}  # plan.assembly -> loaded parts
        self.timing = TimingConfig(output_dt=float(p("output_dt", 0.01).value))
        self.names = [self.joint_prefix.format(arm=arm) + n for arm in ARMS for n in JOINT_NAMES]
        self.lock = threading.Lock()
        group = ReentrantCallbackGroup()
        self.traj_pubs = {arm: self.create_publisher(JointTrajectory, self.controller_topic.format(arm=arm), 10)
                          for arm in ARMS}
        if self.gripper_type == "joint_trajectory":
            self.grip_pubs = {arm: self.create_publisher(JointTrajectory, self.gripper_topic.format(arm=arm), 10)
                              for arm in ARMS}
        else:
            self.grip_pubs = {arm: self.create_publisher(Float64, self.gripper_topic.format(arm=arm), 10)
                              for arm in ARMS}
        # joint states and scalings are taken when the monitor needs them, not dispatched as callbacks
        self.states = StateTap(self, "/joint_states", {arm: self.scaling_topic.format(arm=arm) for arm in ARMS},
                               self._now)
        self.busy = False
        self.cell, self.cell_world = self._load_cell()
        self.collision_free = None  # the running phase's checker (a straight stop off the plan)
        self.phase_checkers: dict[str, object] = {}
        self.server = ActionServer(self, ExecutePlan, "/twinfit/execute_plan", self._execute,
                                   goal_callback=self._on_goal, cancel_callback=lambda _g: CancelResponse.ACCEPT,
                                   callback_group=group)
        self.get_logger().info("trajectory streamer ready: /twinfit/execute_plan")

    def _load_cell(self):
        """The cell and its collision world, built once at start: a goal's pre-flight then only
        checks (imports and building took seconds of the goal's time), and a bad cell file
        stops the node with its reason at start instead of refusing every goal."""
        if not self.use_cell:
            return None, None
        cell = load_cell_config(self.cell_config) if self.cell_config else default_cell_config()
        return cell, CellCollisionWorld(cell) if self.check_collisions else None

    # ---------------------------------------------------------------- inputs
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def measured(self) -> tuple[np.ndarray | None, float | None]:
        """The 12 joint positions and the stamp of the oldest of them."""
        q, times = self.measured_per_arm()
        return q, (None if times is None else min(times))

    def measured_per_arm(self) -> tuple[np.ndarray | None, tuple[float, float] | None]:
        """The 12 joint positions and, per arm, the stamp of its oldest joint (newest messages)."""
        got = self.states.joints(self.names)
        if got is None:
            return None, None
        q, stamps = got
        return q, (min(stamps[:6]), min(stamps[6:]))

    # ---------------------------------------------------------------- action
    def _on_goal(self, _goal) -> GoalResponse:
        with self.lock:
            if self.busy:
                return GoalResponse.REJECT  # one operation at a time
            self.busy = True
        return GoalResponse.ACCEPT

    def _load_plan(self, goal) -> AssemblyPlan:
        if goal.plan_id:
            for ext in (".npz", ".json"):
                path = self.plan_dir / f"{goal.plan_id}{ext}"
                if path.is_file():
                    return AssemblyPlan.load(path)
            raise TwinfitError(f"plan {goal.plan_id!r} not found in {self.plan_dir}")
        from twinfit_ros.plan_msgs import plan_from_msg

        return plan_from_msg(goal.plan)

    def _plan_parts(self, plan: AssemblyPlan):
        """The plan's assembly (meshes) from the registry, cached by name; InputError if unknown."""
        if self.registry is None:
            from twinfit_core.registry import builtin_registry, load_registry

            path = self.registry_path
            if not path:
                from twinfit_ros.planner_node import default_registry_path

                found = default_registry_path()
                path = str(found) if found else ""
            self.registry = load_registry(path) if path else builtin_registry()
        if plan.assembly not in self.assemblies:
            self.assemblies[plan.assembly] = plan_assembly_parts(plan, self.registry)
        return self.assemblies[plan.assembly]

    def _execute(self, handle):
        try:
            return self._run(handle)
        finally:
            self.busy = False

    def _result(self, handle, success: bool, reason: str, error: float, t: float):
        res = ExecutePlan.Result(success=success, reason=reason, final_error_rad=float(error), execution_s=float(t))
        if success:
            handle.succeed()
        elif handle.is_cancel_requested:
            handle.canceled()
        else:
            handle.abort()
        self.get_logger().info(f"execution {'succeeded' if success else 'ended'}: {reason}")
        return res

    def _run(self, handle):
        goal = handle.request
        t0 = time.monotonic()
        try:
            plan = self._load_plan(goal)
            range_problem = joint_range_problem(plan.joint_path)
            if range_problem:
                return self._result(handle, False, f"refused: {range_problem}", float("nan"), 0.0)
            scale = goal.speed_scale if goal.speed_scale > 0 else self.default_speed_scale
            limits = self.limits.scaled(min(scale, 1.0))
            q_now, _ = self.measured()
            deadline = time.monotonic() + self.state_wait_s
            while q_now is None and time.monotonic() < deadline:
                time.sleep(0.05)
                q_now, _ = self.measured()
            if q_now is None:
                return self._result(handle, False, "refused: no joint states from the arms", float("nan"), 0.0)
            cell = self.cell
            collision_free = after_release = None
            if self.cell_world is not None:
                collision_free = self.cell_world.check_edges
                after_release = plan_after_release_world(plan, self._plan_parts(plan), cell).check_edges
            self.collision_free = collision_free  # also checks a straight stop (off the plan)
            self.phase_checkers = {"retreat": after_release, "return": after_release} if after_release else {}
            op = build_operation(plan.joint_path, limits, start=q_now, config=self.op_config, timing=self.timing,
                                 cell=cell, collision_free=collision_free, gripper_events=plan.gripper_events,
                                 collision_free_after_release=after_release)
            check = preflight(op, limits, start_state=q_now, start_tolerance_rad=self.start_tolerance)
        except TwinfitError as exc:
            return self._result(handle, False, f"refused: {exc}", float("nan"), 0.0)
        if not check.ok:
            return self._result(handle, False, f"refused: {check.reason}", float("nan"), 0.0)
        for note in op.notes:
            self.get_logger().info(note)
        total = max(op.duration, 1e-9)
        done = 0.0
        try:
            for phase in op.phases:
                self._run_phase(handle, phase, limits, done, total)
                done += phase.duration
        except Aborted as exc:
            q, _ = self.measured()
            err = float("nan") if q is None else float(np.max(np.abs(q - phase.trajectory.positions[-1])))
            return self._result(handle, False, str(exc), err, time.monotonic() - t0)
        q, _ = self.measured()
        err = float(np.max(np.abs(q - op.phases[-1].trajectory.positions[-1]))) if q is not None else float("nan")
        return self._result(handle, True, "done", err, time.monotonic() - t0)

    # ---------------------------------------------------------------- phases
    def _feedback(self, handle, phase: str, progress: float, err: float, t: float) -> None:
        handle.publish_feedback(ExecutePlan.Feedback(progress=float(min(max(progress, 0.0), 1.0)), phase=phase,
                                                     tracking_error_rad=float(err), time_from_start_s=float(t)))

    def _run_phase(self, handle, phase: Phase, limits: Limits, done: float, total: float) -> None:
        tr = phase.trajectory
        if phase.name in self.phase_checkers:  # after the release: a straight stop is checked with the parts
            self.collision_free = self.phase_checkers[phase.name]
        self._await_fresh_states()
        if tr.positions.shape[0] >= 2:
            self._stream(handle, phase, limits, done, total)
        for cmd in phase.gripper:
            self._send_gripper(cmd.arm, cmd.position)
        if phase.wait_s > 0:
            self._hold(handle, phase, tr.positions[-1], done + tr.duration, total)

    def _hold(self, handle, phase: Phase, q_hold: np.ndarray, done: float, total: float) -> None:
        end = time.monotonic() + phase.wait_s
        while time.monotonic() < end:
            if handle.is_cancel_requested:
                raise Aborted(f"canceled in phase {phase.name}: the arms were holding still (no stop needed)")
            q, t_state = self.measured()
            verdict = assess(self.monitor, now=self._now(), expected=q_hold, measured=q, last_state_time=t_state)
            if not verdict.ok:
                raise Aborted(f"aborted in phase {phase.name}: {verdict.reason}")
            self._feedback(handle, phase.name, (done + phase.wait_s - (end - time.monotonic())) / total,
                           verdict.tracking_error_rad, 0.0)
            time.sleep(1.0 / self.rate_hz)

    def _await_fresh_states(self) -> None:
        """Waits (at most ``stale_s``) until both arms have reported since now: a phase, streamed
        or held, must not start (nor be judged stale) on states from before it was ready (CI once
        saw a hold right after a pre-flight judge 3.3 s old states, when states were still
        executor callbacks). Truly stale states still abort: the monitor sees them once this
        returns."""
        ready = self._now()
        while self._now() - ready < self.monitor.stale_s:
            _, t_arms = self.measured_per_arm()
            if t_arms is not None and min(t_arms) >= ready:
                return
            time.sleep(0.002)

    def _send(self, tr: TimedTrajectory, stamp: float, first: int, last: int, t_offset: float = 0.0) -> None:
        for k, arm in enumerate(ARMS):
            msg = JointTrajectory()
            msg.header.stamp = _time(stamp)
            msg.joint_names = self.names[6 * k:6 * k + 6]
            cols = slice(6 * k, 6 * k + 6)
            for i in range(first, last):
                pt = JointTrajectoryPoint()
                pt.positions = tr.positions[i, cols].tolist()
                pt.velocities = tr.velocities[i, cols].tolist()
                pt.accelerations = tr.accelerations[i, cols].tolist()
                pt.time_from_start = _duration(tr.time[i] + t_offset)
                msg.points.append(pt)
            self.traj_pubs[arm].publish(msg)

    def _send_gripper(self, arm: str, position: float) -> None:
        if self.gripper_type == "joint_trajectory":
            msg = JointTrajectory()
            msg.joint_names = [self.joint_prefix.format(arm=arm) + "robotiq_85_left_knuckle_joint"]
            msg.points = [JointTrajectoryPoint(positions=[float(position)], time_from_start=_duration(0.5))]
            self.grip_pubs[arm].publish(msg)
        else:
            self.grip_pubs[arm].publish(Float64(data=float(position)))

    def _stream(self, handle, phase: Phase, limits: Limits, done: float, total: float) -> None:
        tr = phase.trajectory
        q, t_state = self.measured()
        if q is None:
            raise Aborted(f"aborted before phase {phase.name}: no joint states")
        start_err = tracking_error(tr.positions[0], q)
        if start_err > self.start_tolerance:
            raise Aborted(f"aborted before phase {phase.name}: start state does not match the plan "
                          f"({start_err:.4f} rad > {self.start_tolerance} rad)")
        spline = tr.spline()
        n = tr.positions.shape[0]
        stamp = self._now() + self.lead_s
        sent_to = min(n, self.max_points)
        self._send(tr, stamp, 0, sent_to)
        # one trajectory clock per arm: a scaled controller advances its trajectory time at its own
        # speed scaling (unequal scalings are a reason to stop, see the monitor)
        clocks = [TrajectoryClock(start=stamp), TrajectoryClock(start=stamp)]
        settle_end = None
        period = 1.0 / self.rate_hz
        history_t = [self._now()]
        history_tau: list[list[float]] = [[0.0], [0.0]]
        end_time: float | None = None
        while True:
            now = self._now()
            q, t_arms = self.measured_per_arm()  # also takes the newest speed scalings
            scal = (self.states.scaling("left"), self.states.scaling("right"))
            taus = [clocks[k].advance(now, scal[k]) for k in range(2)]
            history_t.append(now)
            for k in range(2):
                history_tau[k].append(taus[k])
            tau = min(taus)
            t_state = None if t_arms is None else min(t_arms)
            # compare each arm with what was expected when its joint state was measured (its stamp)
            expected = np.empty(12)
            for k, t_arm in enumerate(t_arms if t_arms is not None else (now, now)):
                tau_arm = float(np.interp(t_arm, history_t, history_tau[k]))
                expected[6 * k:6 * k + 6] = spline.evaluate(min(tau_arm, tr.duration))[0][0, 6 * k:6 * k + 6]
            if handle.is_cancel_requested:
                stop = self._stop(tr, stamp, taus, limits, scal)
                raise Aborted(f"canceled in phase {phase.name}: {describe_stop(stop)}")
            verdict = assess(self.monitor, now=now, expected=expected, measured=q, last_state_time=t_state,
                             speed_scalings=scal)
            if not verdict.ok:
                stop = self._stop(tr, stamp, taus, limits, scal)
                raise Aborted(f"aborted in phase {phase.name}: {verdict.reason}; {describe_stop(stop)}")
            self._feedback(handle, phase.name, (done + min(tau, tr.duration)) / total, verdict.tracking_error_rad,
                           tau)
            if sent_to < n and tr.time[sent_to - 1] - tau < 1.0:  # next chunk, overlapping the current time
                first = int(np.searchsorted(tr.time, tau + 2 * self.lead_s))
                sent_to = min(n, first + self.max_points)
                self._send(tr, stamp, first, sent_to)
            if tau >= tr.duration:
                end_time = end_time or now
                # settled = every arm measured at rest at the goal after the trajectory's end
                fresh = t_arms is not None and min(t_arms) >= end_time
                if fresh and verdict.tracking_error_rad <= self.settle_rad:
                    return
                settle_end = settle_end or now + self.settle_timeout
                if now > settle_end:
                    raise Aborted(f"phase {phase.name}: the arms did not reach the goal "
                                  f"({verdict.tracking_error_rad:.4f} rad off)")
            time.sleep(period)

    def _stop(self, tr: TimedTrajectory, stamp: float, taus: list[float], limits: Limits,
              scalings: tuple[float, float]) -> StopPlan:
        """Stop both arms along the running phase trajectory ``tr`` (one time base, within the limits)
        and wait until they are at rest. The deceleration starts ``stop_lead_s`` (wall time, at the
        arms' speed scaling) after the later arm's trajectory time; the message carries the plan's
        points from the earlier arm's trajectory time on, in the phase's own time base (``stamp``)."""
        s_max = float(np.clip(max(scalings), 0.0, 1.0))
        t_now = float(min(taus))
        lead = float(max(taus)) - t_now + self.stop_lead_s * s_max
        stop = stop_along_path(tr, t_now, limits, lead_s=lead, output_dt=self.timing.output_dt,
                               collision_free=self.collision_free)
        if stop.trajectory.positions.shape[0] >= 2:
            self._send(stop.trajectory, stamp, 0, stop.trajectory.positions.shape[0])
        for note in stop.notes:
            self.get_logger().info(f"stop: {note}")
        # a scaled controller plays it at its scaling (which may still be falling): wait at least the
        # stop's trajectory time at the slower arm's scaling (at most 10 s), then until the joint
        # states show standstill (at most 10 s more)
        s_min = float(np.clip(min(scalings), 0.1, 1.0))
        time.sleep(min(max(stop.t_rest - t_now, 0.0) / s_min, 10.0))
        deadline = time.monotonic() + 10.0
        previous, still = None, 0
        while time.monotonic() < deadline and still < 5:
            q, _ = self.measured()
            if q is not None and previous is not None:
                still = still + 1 if np.max(np.abs(q - previous)) < 2e-5 else 0
            previous = q
            time.sleep(0.02)
        return stop


def describe_stop(stop: StopPlan) -> str:
    """How the arms were stopped, for the action's result."""
    if stop.kind == "path":
        return "controlled stop along the planned path"
    if stop.kind == "plan rest":
        return "controlled stop at the planned motion's next standstill (sooner than slowing down along it)"
    if stop.kind == "rest":
        return "controlled stop (already at rest)"
    checked = {None: "not collision-checked", True: "collision-free", False: "COLLIDES"}[stop.collision_free]
    return f"controlled straight stop off the planned path ({checked}, {stop.path_deviation_rad:.3f} rad off)"


def main(args: list[str] | None = None) -> None:
    spin_node(TrajectoryStreamer, args, threads=4)


if __name__ == "__main__":
    main()
