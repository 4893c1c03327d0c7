"""The trajectory streamer: executes plans on the two UR5e controllers and the grippers.

One module because the goal thread, the monitors and the stop on exit share the node's running
phase and its last message; the operation, the checks and the stops are twinfit_core's.

Action ``/twinfit/execute_plan`` (twinfit_interfaces/ExecutePlan): the goal names a plan stored by
the planner (``$TWINFIT_PLAN_DIR/<plan_id>.npz``, default ``~/.cache/twinfit/plans``) or carries it
inline. The operation (``twinfit_core.execution.operation``) is built from the arms' current state,
checked before anything is sent (limits on the controllers' splines, joint ranges, continuity,
start state; every transfer and approach against ``CellCollisionWorld`` (arms, open grippers,
table; parameter ``check_collisions``), the release pose, retreat, put-down and return with R1
holding the assembled pair and R2 open and empty (``twinfit_core.pipeline.plan_operation_end``, which
also chooses R2's release opening and retreat and R1's put-down pose for the parts of the plan's
``assembly`` from the assembly registry, parameter ``registry_path``) -- the assembly
motion itself was checked with the parts by the planner) and refused with the reason otherwise. A
plan whose assembly the registry does not know (or cannot load) is refused when collisions are
checked: its parts cannot be checked after the release.

Each phase goes to both ``/<arm>/scaled_joint_trajectory_controller/joint_trajectory`` topics with
the same header stamp ``lead_s`` in the future (one time base), split into messages of at most
``max_points_per_message`` points: a later chunk starts with the points just ahead of the current
trajectory time, so the controller's spline continues through them. Every message is built during
the pre-flight and the stamp is taken just before publishing, so the lead only has to cover the
publishing; the monitor's clocks start at the stamp even when a message was out late (the
controller then samples it at the current time of its time base). Gripper commands are the plan's
own gripper events (``AssemblyPlan.gripper_events``: at the start and the end of the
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

import math
import os
import threading
import time
import traceback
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
from twinfit_core.execution.assembly_check import assembly_motion_problem, plan_holding_world
from twinfit_core.execution.chunks import Chunk, plan_chunks
from twinfit_core.execution.grip_check import grip_problem, knuckle_on_part
from twinfit_core.execution.limits import JointBounds, cell_bounds
from twinfit_core.execution.monitor import (
    SCALING_UNITS,
    MonitorConfig,
    PauseWatch,
    TrajectoryClock,
    assess,
    nonfinite_problem,
    scaling_factor,
    tracking_error,
)
from twinfit_core.execution.operation import (
    AFTER_RELEASE_PHASES,
    OPERATION_PARAMETERS,
    OperationConfig,
    Phase,
    build_operation,
    operation_config_from_parameters,
)
from twinfit_core.execution.path_timing import TimingConfig
from twinfit_core.execution.preflight import joint_range_problem, preflight
from twinfit_core.execution.relative_monitor import (
    RelativePoseMonitor,
    assembly_clearance,
    relative_pose_bound,
)
from twinfit_core.execution.stop import StopPlan, stop_along_path
from twinfit_core.execution.timing import Limits, TimedTrajectory
from twinfit_core.kinematics.ur5e import JOINT_NAMES
from twinfit_core.pipeline import plan_assembly_parts, plan_operation_end
from twinfit_core.plan import AssemblyPlan
from twinfit_interfaces.action import ExecutePlan

from twinfit_ros.spin import spin_node_until_exit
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
        # joint limits: the cell's, per joint (cell_config's joint_limits); these scalars may only
        # lower them (0 = no cap), see twinfit_core.execution.limits
        self.limit_caps = {f"{name}_cap": float(p(f"{name}_limit", 0.0).value)
                           for name in ("velocity", "acceleration", "jerk")}
        # a message is replaced this long (trajectory time) before its stop tail begins
        self.chunk_refresh_s = float(p("chunk_refresh_s", 1.0).value)
        # fault injection (tests only; < 0 = off): the feedback loop raises this long after the
        # goal's first motion was sent
        self.fault_raise_after_s = float(p("fault_injection_feedback_raise_after_s", -1.0).value)
        # fault injection (tests only; 0 = off): building each controller message takes this much
        # longer, as on a loaded machine
        self.fault_build_delay_s = float(p("fault_injection_build_delay_s", 0.0).value)
        self.exit_request = ""  # why the node is ending ("" = it is not): every running motion stops
        self.motion_sent_at: float | None = None
        self.stream_state: tuple | None = None  # the streamed phase (for a stop after an exception)
        self.held_chunk: Chunk | None = None  # the last message sent of the streamed phase
        self.chunks: dict[str, list[Chunk]] = {}
        self.chunk_msgs: dict[str, list[dict[str, JointTrajectory]]] = {}  # both arms' messages per chunk
        self.default_speed_scale = float(p("speed_scale", 1.0).value)
        self.monitor = MonitorConfig(tracking_error_rad=float(p("tracking_error_rad", 0.05).value),
                                     stale_s=float(p("stale_s", 0.2).value),
                                     scaling_mismatch=float(p("scaling_mismatch", 0.05).value),
                                     pause_timeout_s=float(p("pause_timeout_s", 5.0).value),
                                     future_stamp_s=float(p("future_stamp_tolerance_s", 0.1).value))
        # the UR driver's speed_scaling_state_broadcaster publishes percent (100 = full speed)
        self.scaling_units = str(p("speed_scaling_units", "percent").value)
        if self.scaling_units not in SCALING_UNITS:
            raise TwinfitError(f"speed_scaling_units must be one of {', '.join(SCALING_UNITS)}, "
                               f"got {self.scaling_units!r}")
        # the parts' relative pose during the assembly motion: a fraction of the assembly's clearance,
        # else an explicit distance
        self.relative_check = bool(p("relative_pose_check", True).value)
        self.relative_fraction = float(p("relative_pose_clearance_fraction", 0.5).value)
        self.relative_tolerance = float(p("relative_pose_tolerance_m", 0.0005).value)
        window = float(p("relative_pose_time_window_s", 0.1).value)
        if not (math.isfinite(window) and window >= 0.0):
            raise TwinfitError(f"relative_pose_time_window_s must be >= 0, got {window}")
        # the common time shifts of both arms' planned states the measured relative pose is compared with
        steps = int(np.ceil(window / 0.0025))
        shifts = np.linspace(-window, window, 2 * steps + 1) if steps else np.zeros(1)
        self.relative_shifts = shifts[np.argsort(np.abs(shifts), kind="stable")]
        # the grippers' close: reached the knuckle angle on the part (or the command) within the timeout
        self.grip_on_part = bool(p("gripper_closes_on_part", True).value)
        self.grip_timeout = float(p("gripper_timeout_s", 3.0).value)
        self.grip_tolerance = float(p("gripper_tolerance_rad", 0.05).value)
        self.relative_monitor: RelativePoseMonitor | None = None
        self.grip_expected: dict[str, float] = {}
        self.newest_stamp: float | None = None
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
        self.bounds = cell_bounds(self.cell, **self.limit_caps)
        self.limits = self.bounds.motion
        self.collision_free = None  # the running phase's checker (a straight stop off the plan)
        self.phase_checkers: dict[str, object] = {}
        self.server = ActionServer(self, ExecutePlan, "/twinfit/execute_plan", self._execute,
                                   goal_callback=self._on_goal, cancel_callback=lambda _g: CancelResponse.ACCEPT,
                                   callback_group=group)
        self.get_logger().info("trajectory streamer ready: /twinfit/execute_plan")

    def _load_cell(self):
        """The cell and its collision world, built once at start: a goal's pre-flight then only
        checks (the imports and the build take seconds a goal should not wait), and a bad cell file
        stops the node with its reason at start instead of refusing every goal."""
        if not self.use_cell:
            return None, None
        cell = load_cell_config(self.cell_config) if self.cell_config else default_cell_config()
        return cell, CellCollisionWorld(cell) if self.check_collisions else None

    def finish(self, reason: str, timeout_s: float = 30.0) -> None:
        """Before the node ends (``reason``): a running goal stops the arms with a controlled stop and
        ends with the reason; returns once it has (at most ``timeout_s``). Idle, the controllers hold
        the end of the last phase, at rest."""
        self.exit_request = reason
        if not self.busy:
            return
        self.get_logger().warning(f"{reason}: stopping the running motion before the node ends")
        deadline = time.monotonic() + timeout_s
        while self.busy and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.3)  # the goal's result reaches its client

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
        self.newest_stamp = max(stamps)
        return q, (min(stamps[:6]), min(stamps[6:]))

    # ---------------------------------------------------------------- action
    def _on_goal(self, _goal) -> GoalResponse:
        with self.lock:
            if self.busy:
                return GoalResponse.REJECT  # one operation at a time
            self.busy = True
        return GoalResponse.ACCEPT

    def _load_plan(self, goal) -> AssemblyPlan:
        if goal.plan_id:  # the id is checked against the store's pattern before any file is touched
            from twinfit_core.plan_store import PlanStore

            return PlanStore(self.plan_dir).load(goal.plan_id, cell=self.cell)
        from twinfit_ros.plan_msgs import plan_from_msg

        return plan_from_msg(goal.plan)

    def _plan_parts(self, plan: AssemblyPlan):
        """The plan's assembly (meshes) from the registry, cached by name; InputError if unknown."""
        if self.registry is None:
            from twinfit_core.registry import builtin_registry, load_registry

            path = self.registry_path
            if not path:
                from twinfit_core.datasets import default_registry_path

                found = default_registry_path()
                path = str(found) if found else ""
            self.registry = load_registry(path) if path else builtin_registry()
        if plan.assembly not in self.assemblies:
            self.assemblies[plan.assembly] = plan_assembly_parts(plan, self.registry)
        return self.assemblies[plan.assembly]

    def _execute(self, handle):
        self.motion_sent_at = None
        try:
            return self._run(handle)
        except Exception as exc:  # any failure: the arms are stopped before the goal ends, with the reason
            return self._fail(handle, exc)
        finally:
            self.stream_state = None
            self.held_chunk = None
            self.busy = False

    def _fail(self, handle, exc: Exception):
        """An unexpected exception while executing: a controlled stop of the streamed phase (if one
        is running), then a failed result naming the exception."""
        what = f"internal error {type(exc).__name__}: {exc}"
        self.get_logger().error(f"execution failed: {what}\n{traceback.format_exc()}")
        state = self.stream_state
        if state is None:
            after = "the arms were at rest (no stop needed)" if self.motion_sent_at is not None else "nothing was sent"
            return self._result(handle, False, f"failed: {what}; {after}", float("nan"), 0.0)
        name, tr, stamp, taus, limits, scal = state
        try:
            how = describe_stop(self._stop(tr, stamp, taus, limits, scal))
        except Exception as again:  # noqa: BLE001 - the running message still ends in its stop tail
            how = f"no stop could be sent ({type(again).__name__}: {again}): the running message's stop tail stops them"
        return self._result(handle, False, f"failed in phase {name}: {what}; {how}", float("nan"), 0.0)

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
            range_problem = joint_range_problem(plan.joint_path, self.bounds.lower, self.bounds.upper)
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
            bad_state = nonfinite_problem(q_now, "the arms' joint states")
            if bad_state:
                return self._result(handle, False, f"refused: {bad_state}", float("nan"), 0.0)
            cell = self.cell
            collision_free = end = holding = None
            if self.cell_world is not None:
                parts = self._plan_parts(plan)
                collision_free = self.cell_world.check_edges
                end = plan_operation_end(plan, parts, cell, self.op_config)
                holding = plan_holding_world(plan, parts, cell).check_edges
            self.collision_free = collision_free  # also checks a straight stop (off the plan)
            self.phase_checkers = {name: end.collision_free for name in AFTER_RELEASE_PHASES} if end else {}
            op = build_operation(plan.joint_path, limits, start=q_now, config=self.op_config, timing=self.timing,
                                 cell=cell, collision_free=collision_free, gripper_events=plan.gripper_events,
                                 after_release=end)
            check = preflight(op, limits, start_state=q_now, start_tolerance_rad=self.start_tolerance,
                              lower=self.bounds.lower, upper=self.bounds.upper)
            # the assembly motion with both parts held: the planner checked its own plans so, but an
            # inline plan (or a file written elsewhere) has not been
            assembly_problem = "" if holding is None else assembly_motion_problem(op.phase("assembly").trajectory,
                                                                                   holding)
            self._prepare_monitors(plan, op)
        except TwinfitError as exc:
            return self._result(handle, False, f"refused: {exc}", float("nan"), 0.0)
        if assembly_problem:
            check.ok = False
            check.reasons.append(assembly_problem)
        if not check.ok:
            return self._result(handle, False, f"refused: {check.reason}", float("nan"), 0.0)
        try:  # the messages of every phase, each ending at rest, checked before anything is sent
            self.chunks = self._plan_messages(op, limits)
        except TwinfitError as exc:
            return self._result(handle, False, f"refused: {exc}", float("nan"), 0.0)
        if handle.is_cancel_requested or self.exit_request:
            return self._result(handle, False, f"{self.exit_request or 'canceled'} during the pre-flight: nothing "
                                f"was sent", float("nan"), time.monotonic() - t0)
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

    def _plan_messages(self, op, limits: Limits) -> dict[str, list[Chunk]]:
        """Each streamed phase as messages that each end at rest within the limits, on the plan
        (stop tails, :mod:`twinfit_core.execution.chunks`)."""
        bounds = JointBounds(self.bounds.lower, self.bounds.upper, limits)
        out = {}
        self.chunk_msgs = {}
        for phase in op.phases:
            if phase.trajectory.positions.shape[0] >= 2:
                try:
                    out[phase.name] = plan_chunks(phase.trajectory, bounds, max_points=self.max_points,
                                                  refresh_s=self.chunk_refresh_s, output_dt=self.timing.output_dt)
                except TwinfitError as exc:
                    raise TwinfitError(f"phase {phase.name}: {exc}") from None
                # built now, before anything is sent: a phase's start stamp then only has to cover publishing
                self.chunk_msgs[phase.name] = [self._build(c.trajectory, 0, c.points) for c in out[phase.name]]
                tails = len(out[phase.name]) - 1
                if tails:
                    self.get_logger().info(f"phase {phase.name}: {tails + 1} messages, each ending in a stop tail "
                                           f"but the last")
        return out

    def _known_parts(self, plan: AssemblyPlan):
        """The plan's parts when the registry knows them, else None (the monitors then fall back)."""
        try:
            return self._plan_parts(plan)
        except TwinfitError:
            return None

    def _prepare_monitors(self, plan: AssemblyPlan, op) -> None:
        """The relative-pose monitor of the assembly motion and the grippers' expected close."""
        parts = self._known_parts(plan) if (self.relative_check and self.cell is not None) or self.grip_on_part \
            else None
        self.relative_monitor = None
        if self.relative_check and self.cell is not None:
            bound = relative_pose_bound(None if parts is None else assembly_clearance(parts), self.relative_fraction,
                                        self.relative_tolerance)
            self.relative_monitor = RelativePoseMonitor(self.cell, plan.left_grasp, plan.right_grasp, bound,
                                                        None if parts is None else parts.moving.vertices)
        self.grip_expected = {}
        for cmd in op.phase("close").gripper:
            expected = float(cmd.position)
            if self.grip_on_part and parts is not None and self.cell is not None:
                part, grasp = (parts.static, plan.left_grasp) if cmd.arm == "left" else (parts.moving, plan.right_grasp)
                expected = knuckle_on_part(self.cell, part.vertices, grasp, cmd.position)
            elif self.grip_on_part:
                self.get_logger().info(f"{cmd.arm} gripper: the plan's parts are not known, its close is "
                                       f"checked against the command")
            self.grip_expected[cmd.arm] = expected

    def _check_grip(self, phase: Phase, sent: float) -> None:
        """After the close: every closed gripper at its expected knuckle angle within the timeout
        (from the command), else the operation ends here, before the assembly motion (the arms stand
        still during the close)."""
        if self.grip_timeout <= 0 or not self.grip_expected:
            return
        names = {arm: self.joint_prefix.format(arm=arm) + "robotiq_85_left_knuckle_joint" for arm in self.grip_expected}
        deadline = sent + self.grip_timeout
        # a closing finger passes through the expected angle: it counts once it has come to rest there
        history: dict[str, list[tuple[float, float]]] = {arm: [] for arm in self.grip_expected}
        while True:
            problems = []
            now = time.monotonic()
            for arm, expected in self.grip_expected.items():
                got = self.states.joints([names[arm]])
                value = None if got is None else float(got[0][0])
                problems.append(grip_problem(arm, value, expected, self.grip_tolerance))
                if value is not None:
                    history[arm].append((now, value))
            problems = [x for x in problems if x]
            if not problems and all(_at_rest(h, now, GRIP_SETTLE_S) for h in history.values()):
                return
            if time.monotonic() > deadline:
                problems = problems or ["the grippers were still moving"]
                raise Aborted(f"aborted in phase {phase.name}: {'; '.join(problems)} "
                              f"({self.grip_timeout:.1f} s after the command; the arms were holding still, "
                              f"no stop needed)")
            time.sleep(0.02)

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
            self.stream_state = None  # at rest at the phase's end: nothing left to stop
        sent = time.monotonic()
        for cmd in phase.gripper:
            self._send_gripper(cmd.arm, cmd.position)
        if phase.wait_s > 0:
            self._hold(handle, phase, tr.positions[-1], done + tr.duration, total)
        if phase.name == "close" and phase.gripper:
            self._check_grip(phase, sent)

    def _hold(self, handle, phase: Phase, q_hold: np.ndarray, done: float, total: float) -> None:
        end = time.monotonic() + phase.wait_s
        while time.monotonic() < end:
            if handle.is_cancel_requested or self.exit_request:
                raise Aborted(f"{self.exit_request or 'canceled'} in phase {phase.name}: the arms were holding still "
                              f"(no stop needed)")
            q, t_state = self.measured()
            verdict = assess(self.monitor, now=self._now(), expected=q_hold, measured=q, last_state_time=t_state,
                             newest_state_time=self.newest_stamp)
            if not verdict.ok:
                raise Aborted(f"aborted in phase {phase.name}: {verdict.reason}")
            self._feedback(handle, phase.name, (done + phase.wait_s - (end - time.monotonic())) / total,
                           verdict.tracking_error_rad, 0.0)
            time.sleep(1.0 / self.rate_hz)

    def _await_fresh_states(self) -> None:
        """Waits (at most ``stale_s``) until both arms have reported since now: a phase, streamed
        or held, must not start (nor be judged stale) on states from before it was ready (a long
        pre-flight leaves the newest states behind). Truly stale states still abort: the monitor
        sees them once this returns."""
        ready = self._now()
        while self._now() - ready < self.monitor.stale_s:
            _, t_arms = self.measured_per_arm()
            if t_arms is not None and min(t_arms) >= ready:
                return
            time.sleep(0.002)

    def _send(self, tr: TimedTrajectory, stamp: float, first: int, last: int) -> dict[str, float]:
        """Both arms' messages of points ``first:last`` of ``tr``, stamped ``stamp``; see :meth:`_publish`."""
        return self._publish(self._build(tr, first, last), stamp)

    def _build(self, tr: TimedTrajectory, first: int, last: int) -> dict[str, JointTrajectory]:
        """Both arms' messages of points ``first:last`` of ``tr``, not stamped yet: building hundreds
        of points takes a while (more on a loaded machine), so it must not eat into a stamp's lead."""
        wire: dict[str, JointTrajectory] = {}
        if self.fault_build_delay_s > 0.0:
            time.sleep(self.fault_build_delay_s)
        for k, arm in enumerate(ARMS):
            msg = JointTrajectory()
            msg.joint_names = self.names[6 * k:6 * k + 6]
            cols = slice(6 * k, 6 * k + 6)
            for i in range(first, last):
                pt = JointTrajectoryPoint()
                pt.positions = tr.positions[i, cols].tolist()
                pt.velocities = tr.velocities[i, cols].tolist()
                pt.accelerations = tr.accelerations[i, cols].tolist()
                pt.time_from_start = _duration(tr.time[i])
                msg.points.append(pt)
            wire[arm] = msg
        return wire

    def _publish(self, wire: dict[str, JointTrajectory], stamp: float) -> dict[str, float]:
        """Stamps both arms' messages with the common start time ``stamp`` and publishes them back to
        back (the message objects: ``serialize_message`` returns its buffer with trailing bytes that
        recorded bags keep). Returns when each arm's message was out (this node's clock)."""
        out: dict[str, float] = {}
        for arm in ARMS:
            wire[arm].header.stamp = _time(stamp)
            self.traj_pubs[arm].publish(wire[arm])
            out[arm] = self._now()
        return out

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
        if handle.is_cancel_requested or self.exit_request:
            raise Aborted(f"{self.exit_request or 'canceled'} before phase {phase.name}: the arms were at rest "
                          f"(nothing sent for it)")
        spline = tr.spline()
        # the phase's messages, each ending at rest (planned before anything was sent); the next one
        # replaces the held one before its stop tail begins
        chunks = self.chunks.get(phase.name)
        if chunks is None:
            bounds = JointBounds(self.bounds.lower, self.bounds.upper, limits)
            chunks = plan_chunks(tr, bounds, max_points=self.max_points, refresh_s=self.chunk_refresh_s,
                                 output_dt=self.timing.output_dt)
        wires = self.chunk_msgs.get(phase.name)
        if wires is None or len(wires) != len(chunks):
            wires = [self._build(c.trajectory, 0, c.points) for c in chunks]
        # both arms' first messages carry one common start time lead_s ahead, taken once they are
        # built: only publishing has to fit into the lead
        stamp = self._now() + self.lead_s
        k_sent = 0
        self.held_chunk = chunks[0]
        published = self._publish(wires[0], stamp)
        if self.motion_sent_at is None:
            self.motion_sent_at = time.monotonic()
        # one trajectory clock per arm: a scaled controller advances its trajectory time at its own
        # speed scaling from the message's arrival, the wait for its stamp included; a message taken
        # up after its stamp starts that far along (the controller samples it at the current time)
        clocks = [TrajectoryClock(start=published[arm], delay=stamp - published[arm]) for arm in ARMS]
        behind = max(published.values()) - stamp
        if behind > 0.0:
            self.get_logger().warning(f"phase {phase.name}: its first messages were out {behind:.3f} s after their "
                                      f"start stamp (lead_s {self.lead_s:g} s): the controllers start that far "
                                      f"along the plan")
        settle_end = None
        period = 1.0 / self.rate_hz
        history_t = [self._now()]
        history_tau: list[list[float]] = [[0.0], [0.0]]
        end_time: float | None = None
        pause = PauseWatch()
        relative = self.relative_monitor if phase.name == "assembly" else None
        while True:
            now = self._now()
            q, t_arms = self.measured_per_arm()  # also takes the newest speed scalings
            # each arm's factor (fraction) from the driver's units; the clock follows it
            scal = (scaling_factor(self.states.scaling("left"), self.scaling_units),
                    scaling_factor(self.states.scaling("right"), self.scaling_units))
            taus = [clocks[k].advance(now, scal[k]) for k in range(2)]
            history_t.append(now)
            for k in range(2):
                history_tau[k].append(taus[k])
            tau = min(taus)
            self.stream_state = (phase.name, tr, stamp, list(taus), limits, scal)
            if 0 <= self.fault_raise_after_s <= time.monotonic() - self.motion_sent_at:
                raise RuntimeError(f"fault injection: the feedback loop raised "
                                   f"{self.fault_raise_after_s:g} s after the first motion was sent")
            t_state = None if t_arms is None else min(t_arms)
            # compare each arm with what was expected when its joint state was measured (its stamp)
            expected = np.empty(12)
            tau_arms = [0.0, 0.0]
            for k, t_arm in enumerate(t_arms if t_arms is not None else (now, now)):
                tau_arms[k] = float(np.interp(t_arm, history_t, history_tau[k]))
                expected[6 * k:6 * k + 6] = spline.evaluate(min(tau_arms[k], tr.duration))[0][0, 6 * k:6 * k + 6]
            if handle.is_cancel_requested or self.exit_request:
                stop = self._stop(tr, stamp, taus, limits, scal)
                raise Aborted(f"{self.exit_request or 'canceled'} in phase {phase.name}: {describe_stop(stop)}")
            verdict = assess(self.monitor, now=now, expected=expected, measured=q, last_state_time=t_state,
                             speed_scalings=scal, newest_state_time=self.newest_stamp,
                             paused_s=pause.update(now, scal, self.monitor.pause_factor))
            # a factor that is not a number gives no speed: the stop's lead assumes full speed
            known = tuple(f if math.isfinite(f) else 1.0 for f in scal)
            if verdict.paused:
                # the controllers hold still while paused: the stop replaces what they hold, so a
                # resume brings the arms to rest along the plan instead of continuing it
                stop = self._stop(tr, stamp, taus, limits, known, wait=False)
                raise Aborted(f"aborted in phase {phase.name}: {verdict.reason}; {describe_stop(stop)} sent "
                              f"(played when the arms resume)")
            if not verdict.ok:
                stop = self._stop(tr, stamp, taus, limits, known)
                raise Aborted(f"aborted in phase {phase.name}: {verdict.reason}; {describe_stop(stop)}")
            relative_problem = ""
            if relative is not None and q is not None:
                near = np.empty((self.relative_shifts.shape[0], 12))
                for k in range(2):
                    t_k = np.clip(tau_arms[k] + self.relative_shifts, 0.0, tr.duration)
                    near[:, 6 * k:6 * k + 6] = spline.evaluate(t_k)[0][:, 6 * k:6 * k + 6]
                relative_problem = relative.check(near, q)
            if relative_problem:
                stop = self._stop(tr, stamp, taus, limits, known)
                raise Aborted(f"aborted in phase {phase.name}: {relative_problem}; {describe_stop(stop)}")
            self._feedback(handle, phase.name, (done + min(tau, tr.duration)) / total, verdict.tracking_error_rad,
                           tau)
            if k_sent + 1 < len(chunks) and tau >= chunks[k_sent + 1].send_after:
                # the next message, its first points already behind both controllers: it continues the
                # plan's own segment; it must be taken up before the held message's stop tail begins
                late = max(taus) + self.lead_s - chunks[k_sent].deadline
                if late >= 0.0:
                    stop = self._stop(tr, stamp, taus, limits, known)
                    raise Aborted(f"aborted in phase {phase.name}: the stream fell behind (the next message was "
                                  f"due {late + self.lead_s:.3f} s before the held one's stop tail began); "
                                  f"{describe_stop(stop)}")
                held = chunks[k_sent]
                k_sent += 1
                self.held_chunk = chunks[k_sent]
                published = self._publish(wires[k_sent], stamp)
                # each controller's trajectory time when its message was out: past the held message's
                # deadline that arm was already on its stop tail and jumps back onto the plan
                reached = max(taus[k] + max(published[arm] - now, 0.0) * known[k] for k, arm in enumerate(ARMS))
                if reached >= held.deadline:
                    taus = [clocks[k].advance(self._now(), scal[k]) for k in range(2)]
                    stop = self._stop(tr, stamp, taus, limits, known)
                    raise Aborted(f"aborted in phase {phase.name}: the stream fell behind (the next message was out "
                                  f"{reached - held.deadline:.3f} s after the held one's stop tail began); "
                                  f"{describe_stop(stop)}")
            if tau >= tr.duration:
                if relative is not None and end_time is None:
                    self.get_logger().info(f"assembly: largest relative pose deviation of the parts "
                                           f"{1e3 * relative.largest_m:.4f} mm (limit {relative.bound.describe()})")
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
              scalings: tuple[float, float], wait: bool = True) -> StopPlan:
        """Stop both arms along the running phase trajectory ``tr`` (one time base, within the limits)
        and wait until they are at rest. The deceleration starts ``stop_lead_s`` (wall time, at the
        arms' speed scaling) after the later arm's trajectory time; the message carries the plan's
        points from the earlier arm's trajectory time on, in the phase's own time base (``stamp``)."""
        s_max = float(np.clip(max(scalings), 0.0, 1.0))
        t_now = float(min(taus))
        lead = float(max(taus)) - t_now + self.stop_lead_s * s_max
        held = self.held_chunk
        if held is not None and held.tail is not None and t_now + lead >= held.deadline:
            # the held message's stop tail begins before a new stop could replace it: it is the stop
            # (checked before it was sent; a later message would jump off it)
            stop = held.tail
            self.get_logger().info("stop: the held message's own stop tail")
        else:
            stop = stop_along_path(tr, t_now, JointBounds(self.bounds.lower, self.bounds.upper, limits), lead_s=lead,
                                   output_dt=self.timing.output_dt, collision_free=self.collision_free)
            if not stop.checked:  # never sent as if it had passed: the held message ends in a checked stop
                self.get_logger().error("stop: it fails its own check; nothing sent, the held message ends at rest")
                if held is not None and held.tail is not None:
                    stop = held.tail
            elif stop.trajectory.positions.shape[0] >= 2:
                self._send(stop.trajectory, stamp, 0, stop.trajectory.positions.shape[0])
                self.held_chunk = None
        for note in stop.notes:
            self.get_logger().info(f"stop: {note}")
        if not wait:  # the arms are not moving (paused): nothing to wait for
            return stop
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


#: a gripper's knuckle counts as at rest when it moved less than GRIP_REST_RAD over this long
GRIP_SETTLE_S = 0.2
GRIP_REST_RAD = 0.002


def _at_rest(history: list[tuple[float, float]], now: float, span: float) -> bool:
    """Whether the readings ``(time, value)`` cover ``span`` seconds back from ``now`` and moved
    less than :data:`GRIP_REST_RAD` in that time."""
    if not history or now - history[0][0] < span:
        return False
    recent = [v for t, v in history if t >= now - span]
    older = [v for t, v in history if t < now - span]
    values = recent + older[-1:]
    return max(values) - min(values) < GRIP_REST_RAD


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
    # SIGINT, SIGTERM or a callback's exception: the running motion is stopped before the node ends
    spin_node_until_exit(TrajectoryStreamer, lambda node, why: node.finish(why), args, threads=4)


if __name__ == "__main__":
    main()
