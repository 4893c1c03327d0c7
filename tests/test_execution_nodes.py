"""Execution on real nodes: trajectory_streamer + two fake UR5e drivers + two fake Robotiq grippers,
each in its own subprocess; the test records /joint_states and the controller topics."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

# collision-free in the default cell (CellCollisionWorld), as are the transfers from/to HOME
Q_START = [-0.07, -1.48, 1.81, -1.11, -1.79, 0.15, 0.2, -1.78, 1.07, -1.1, -1.77, -0.19]
HOME = [0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0] * 2  # = config/execution.yaml home
ACC, JERK = 5.0, 50.0
# R1's home lowered until its TCP is 4 cm above the table (tool down): free without parts
LOW_HOME = [0.0, -2.07, 2.72, -2.21, -1.5708, 0.0]
PARAMS = str(Path(__file__).resolve().parents[1] / "config" / "execution.yaml")


def make_plan(plan_dir, *, break_limits: bool = False, start=None, assembly: str = "builtin") -> str:
    """A plan of the built-in assembly's parts (its grasps, B2 assembled in B1 at every step) on a
    straight two-arm motion: the streamer checks the retreat and return with R1 holding the pair."""
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.execution.operation import tool_z_line
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly
    from twinfit_core.grasps import assembly_grasps
    from twinfit_core.pipeline import relative_poses
    from twinfit_core.plan import AssemblyPlan

    cell = default_cell_config()
    path = tool_z_line(np.array(Q_START if start is None else start), cell, 0.05, 1000, ("left", "right"))
    if break_limits:
        path[:, 2] = np.linspace(1.5, 3.3, path.shape[0])  # the elbow beyond its +-pi range
    parts = builtin_assembly()
    assembled, _ = relative_poses(parts)
    left_grasp, right_grasp = assembly_grasps(parts)
    rel = np.repeat(assembled[None], path.shape[0], axis=0)
    plan = AssemblyPlan(plan_id="", assembly=assembly, algorithm="gpw", objective="minmax", joint_path=path,
                        relative_path=rel, static_pose=np.eye(4), moving_pose=np.eye(4), left_grasp=left_grasp,
                        right_grasp=right_grasp)
    plan.save(plan_dir / f"{plan.plan_id}.npz")
    return plan.plan_id


RECORDERS: list[Recorder] = []


class Recorder:
    """Joint states and controller messages seen by the test process."""

    def __init__(self, node) -> None:
        RECORDERS.append(self)
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        self.node = node
        self.states: dict[str, list[tuple[float, list[float], list[float]]]] = {"left": [], "right": []}
        self.controller_msgs = 0
        self.last_msg: dict[str, object] = {}  # the newest controller message per arm
        self.lock = threading.Lock()
        node.create_subscription(JointState, "/joint_states", self._on_state, 200)
        for arm in ("left", "right"):
            node.create_subscription(JointTrajectory, f"/{arm}/scaled_joint_trajectory_controller/joint_trajectory",
                                     self._on_traj(arm), 10)

    def _on_state(self, msg) -> None:
        if not msg.name or not msg.name[0].endswith("shoulder_pan_joint"):
            return
        arm = "left" if msg.name[0].startswith("left_") else "right"
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        with self.lock:
            self.states[arm].append((t, list(msg.position), list(msg.velocity)))

    def _on_traj(self, arm: str):
        def on(msg) -> None:
            with self.lock:
                self.controller_msgs += 1
                self.last_msg[arm] = msg
        return on

    def arrays(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        t, q, _ = self.series(arm)
        return t, q

    def series(self, arm: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stamps, positions and published velocities of one snapshot: the recorder spins on its
        own thread, so two calls can see different numbers of states."""
        with self.lock:
            data = list(self.states[arm])
        return np.array([d[0] for d in data]), np.array([d[1] for d in data]), np.array([d[2] for d in data])


@pytest.fixture
def cell_nodes(start_node, ros_node, tmp_path):
    """Start drivers, grippers and the streamer; returns (start(extra driver params, streamer params,
    gripper params by arm), recorder, plan_dir)."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    # the recorder (hundreds of joint states per second) spins on its own node and thread, so the
    # action client's responses on ros_node are not starved on a loaded machine
    record_node = Node(f"twinfit_test_recorder_{time.monotonic_ns()}")
    recorder = Recorder(record_node)
    executors = [SingleThreadedExecutor(), SingleThreadedExecutor()]
    executors[0].add_node(ros_node)
    executors[1].add_node(record_node)
    stop = threading.Event()

    def spin(executor) -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    threads = [threading.Thread(target=spin, args=(ex,), daemon=True) for ex in executors]
    for thread in threads:
        thread.start()

    def start(left: dict | None = None, right: dict | None = None, streamer: dict | None = None,
              grippers: dict[str, dict] | None = None):
        """Start the nodes; returns the streamer's process."""
        for arm, extra, q0 in (("left", left, HOME[:6]), ("right", right, HOME[6:])):
            args = ["--ros-args", "--params-file", PARAMS, "-p", f"arm:={arm}", "-p", f"initial_positions:={q0}", "-r",
                    f"__node:=fake_ur_{arm}"]
            for k, v in (extra or {}).items():
                args += ["-p", f"{k}:={v}"]
            start_node("twinfit_ros", "fake_ur_driver", *args)
            gripper = [a for k, v in ((grippers or {}).get(arm) or {}).items() for a in ("-p", f"{k}:={v}")]
            start_node("twinfit_ros", "fake_robotiq", "--ros-args", "--params-file", PARAMS, "-p", f"arm:={arm}", "-r",
                       f"__node:=fake_robotiq_{arm}", *gripper)
        params = {"home": HOME, "gripper_wait_s": 0.3, "plan_dir": tmp_path, "acceleration_limit": ACC,
                  "jerk_limit": JERK, "stale_s": 2.0,  # generous: a loaded machine delays joint states
                  # the stop is the running plan up to stop_lead_s ahead, so a stop message arriving
                  # that late still continues the motion (the default 0.2 s; 0.3 s for a loaded machine)
                  "stop_lead_s": 0.3,
                  # the gripper stubs hold no parts and close fully: their close is checked against the command
                  "gripper_closes_on_part": False, **(streamer or {})}
        return start_node("twinfit_ros", "trajectory_streamer", "--ros-args", "--params-file", PARAMS,
                          *[a for k, v in params.items() for a in ("-p", f"{k}:={v}")])

    yield start, recorder, tmp_path
    stop.set()
    for thread in threads:
        thread.join(2)
    record_node.destroy_node()


def send_goal(node, plan_id: str, *, cancel_after: float | None = None, timeout: float = 40.0, inline=None,
              speed_scale: float = 1.0):
    handle, feedback = start_goal(node, plan_id, inline=inline, speed_scale=speed_scale)
    res_fut = handle.get_result_async()
    if cancel_after is not None:
        t_cancel = time.monotonic() + 60
        while time.monotonic() < t_cancel:
            if any(f.phase == "assembly" for f in feedback) or any(f.phase == "transfer" and
                                                                    f.time_from_start_s > cancel_after
                                                                    for f in feedback):
                break
            time.sleep(0.01)
        handle.cancel_goal_async()
    t_end = time.monotonic() + timeout
    while not res_fut.done() and time.monotonic() < t_end:
        time.sleep(0.05)
    assert res_fut.done(), "no result from execute_plan"
    return res_fut.result().result, feedback


def start_goal(node, plan_id: str, *, inline=None, speed_scale: float = 1.0):
    """Send an ExecutePlan goal once the server and the arms are up; returns (accepted goal
    handle, the list its feedback is appended to)."""
    import rclpy  # noqa: F401
    from rclpy.action import ActionClient
    from twinfit_interfaces.action import ExecutePlan

    client = ActionClient(node, ExecutePlan, "/twinfit/execute_plan")
    assert client.wait_for_server(timeout_sec=20.0), "no /twinfit/execute_plan action server"
    time.sleep(1.0)  # the server may see this client a little after the client saw it (lost requests)
    # the arms are up: their joint states reach this process (and so the streamer's subscription)
    t_up = time.monotonic() + 20
    while time.monotonic() < t_up and not all(len(RECORDERS[-1].states[a]) >= 5 for a in ("left", "right")):
        time.sleep(0.05)
    feedback: list = []
    goal = ExecutePlan.Goal(plan_id=plan_id, speed_scale=speed_scale)
    if inline is not None:  # the plan itself in the goal (twinfit_interfaces/Plan), no id
        goal = ExecutePlan.Goal(plan_id="", plan=inline, speed_scale=speed_scale)
    for _attempt in range(3):
        # DDS may drop a goal request sent before the server matched this client (on a loaded
        # machine): no response at all, not a rejection. Send again with a fresh client then.
        fut = client.send_goal_async(goal, feedback_callback=lambda f: feedback.append(f.feedback))
        t_end = time.monotonic() + 15
        while not fut.done() and time.monotonic() < t_end:
            time.sleep(0.02)
        if fut.done():
            break
        client.destroy()
        client = ActionClient(node, ExecutePlan, "/twinfit/execute_plan")
        assert client.wait_for_server(timeout_sec=20.0), "no /twinfit/execute_plan action server"
        time.sleep(1.0)
    handle = fut.result() if fut.done() else None
    assert handle is not None and handle.accepted
    return handle, feedback


def motion_start(t: np.ndarray, q: np.ndarray, tol: float = 1e-4) -> float:
    moved = np.max(np.abs(q - q[0]), axis=1) > tol
    assert np.any(moved), "the arm never moved"
    return float(t[int(np.argmax(moved))])


def velocity_profile(t: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.diff(q, axis=0) / np.diff(t)[:, None]
    return 0.5 * (t[1:] + t[:-1]), v


def test_plan_executes_synchronized_and_follows_the_plan(cell_nodes, ros_node):
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.execution.interpolation import controller_spline
    from twinfit_core.execution.operation import OperationConfig, build_operation
    from twinfit_core.execution.timing import ur5e_limits
    from twinfit_core.plan import AssemblyPlan

    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    # long phases go out in several messages (each replaced 0.3 s before its stop tail begins); the
    # right arm's messages arrive 30 ms late, which the common start stamp lead_s = 0.1 s absorbs
    start(right={"latency_s": 0.03}, streamer={"max_points_per_message": 60, "chunk_refresh_s": 0.3})
    result, feedback = send_goal(ros_node, plan_id)
    assert result.success, result.reason
    assert result.final_error_rad < 0.01
    phases = [f.phase for f in feedback]
    for name in ("open", "transfer", "close", "assembly", "release", "retreat", "return"):
        assert name in phases, (name, sorted(set(phases)))
    tl, ql, vl = rec.series("left")
    tr, qr, vr = rec.series("right")
    # between samples the states are interpolated with their published velocities (the cubic
    # Hermite spline a controller builds): a sample gap where a stub or this process stalled is
    # bridged without a chord's error
    spline_l = controller_spline(tl, ql, vl)
    spline_r = controller_spline(tr, qr, vr)

    # both arms start together: the transfer is one phase-synchronized 12-joint line, so both
    # arms reach each fraction of their move at the same instant -- within one control period
    # (10 ms joint-state publishing, 2 ms integration)
    home, goal = np.array(HOME), np.array(Q_START)
    for cols, t, q, spline in ((slice(0, 6), tl, ql, spline_l), (slice(6, 12), tr, qr, spline_r)):
        d = goal[cols] - home[cols]
        t_start = motion_start(t, q)
        dense = np.arange(t[0], min(t_start + 3.0, t[-1]), 0.001)  # the first transfer only
        f = (spline.evaluate(dense)[0] - home[cols]) @ d / (d @ d)
        crossings = [float(np.interp(x, np.maximum.accumulate(f), dense)) for x in (0.05, 0.5, 0.95)]
        if cols.start == 0:
            left_crossings = crossings
    assert np.max(np.abs(np.subtract(left_crossings, crossings))) <= 0.012, (left_crossings, crossings)
    # the recorded states follow the planned operation (nearest planned state, time-free)
    plan = AssemblyPlan.load(plan_dir / f"{plan_id}.npz")
    op = build_operation(plan.joint_path, ur5e_limits(acceleration=ACC, jerk=JERK), start=np.array(HOME),
                         config=OperationConfig(home=tuple(HOME), gripper_wait_s=0.3), cell=default_cell_config())
    planned = np.concatenate([p.trajectory.sample(np.linspace(0, p.trajectory.duration, 400))[0]
                              for p in op.phases if p.trajectory.positions.shape[0] > 1])
    for cols, q in ((slice(0, 6), ql), (slice(6, 12), qr)):
        d = np.min(np.max(np.abs(q[:, None, :] - planned[None, :, cols]), axis=2), axis=1)
        assert d.max() < 0.01, d.max()
    # left and right at the same instants are on the same planned 12-joint state (one time base)
    t_common = np.linspace(max(tl[0], tr[0]), min(tl[-1], tr[-1]), 400)
    both = np.hstack([spline_l.evaluate(t_common)[0], spline_r.evaluate(t_common)[0]])
    d12 = np.min(np.max(np.abs(both[:, None, :] - planned[None]), axis=2), axis=1)
    assert d12.max() < 0.02, d12.max()


def settled_arrays(rec: Recorder, arm: str, timeout: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """The arm's recorded states once the stop has ended: the result of the action may arrive
    before the last states of the deceleration reach this process (loaded machine)."""
    t_end = time.monotonic() + timeout
    while True:
        t, q = rec.arrays(arm)
        if q.shape[0] > 8 and np.max(np.abs(np.diff(q[-6:], axis=0))) < 1e-6:
            return t, q
        if time.monotonic() > t_end:
            return t, q  # the assertions below then say what is wrong
        time.sleep(0.1)


#: the result reason of a stop that stayed on the planned motion (along it, or its own end)
ON_PLAN_STOP = "controlled stop a"


def assert_on_planned_motion(rec: Recorder, plan_dir, plan_id: str, tol: float = 0.01) -> None:
    """Every recorded state of both arms is near a state of the planned operation (time-free)."""
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.execution.operation import OperationConfig, build_operation
    from twinfit_core.execution.timing import ur5e_limits
    from twinfit_core.plan import AssemblyPlan

    plan = AssemblyPlan.load(plan_dir / f"{plan_id}.npz")
    op = build_operation(plan.joint_path, ur5e_limits(acceleration=ACC, jerk=JERK), start=np.array(HOME),
                         config=OperationConfig(home=tuple(HOME), gripper_wait_s=0.3), cell=default_cell_config())
    planned = np.concatenate([p.trajectory.sample(np.linspace(0, p.trajectory.duration, 400))[0]
                              for p in op.phases if p.trajectory.positions.shape[0] > 1])
    for cols, arm in ((slice(0, 6), "left"), (slice(6, 12), "right")):
        _, q = rec.arrays(arm)
        d = np.min(np.max(np.abs(q[:, None, :] - planned[None, :, cols]), axis=2), axis=1)
        assert d.max() < tol, (arm, d.max())


def assert_arms_stopped(rec: Recorder, arms: tuple[str, ...] = ("left", "right")) -> None:
    """Each arm's recorded motion ended in a controlled stop (see :func:`assert_controlled_stop`)."""
    for arm in arms:
        t, q = settled_arrays(rec, arm)
        assert_controlled_stop(t, q)


def assert_controlled_stop(t: np.ndarray, q: np.ndarray, joints=slice(None)) -> None:
    tv, v = velocity_profile(t, q[:, joints])
    assert np.max(np.abs(v[-5:])) < 1e-3, "still moving at the end"
    ta, a = velocity_profile(tv, v)
    i, j = np.unravel_index(int(np.argmax(np.abs(a))), a.shape)
    # finite differences of 100 Hz samples; the message says where (a late message jumps)
    assert abs(a[i, j]) < ACC * 1.3, (f"{a[i, j]:.2f} rad/s^2 at joint {j}, {ta[i] - motion_start(t, q):.3f} s "
                                      f"after the motion started (samples {np.diff(t)[max(i - 2, 0):i + 3]} s apart)")
    # it was moving and came to rest gradually, not by a jump
    assert np.max(np.abs(v)) > 0.05


def test_stalled_joint_triggers_a_controlled_abort(cell_nodes, ros_node):
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    start(right={"stall_joint": 0, "stall_after_s": 0.25})
    result, _ = send_goal(ros_node, plan_id)
    assert not result.success
    assert "tracking error" in result.reason, result.reason
    assert "transfer" in result.reason
    assert ON_PLAN_STOP in result.reason, result.reason
    tl, ql = settled_arrays(rec, "left")
    assert_controlled_stop(tl, ql)
    tr, qr = settled_arrays(rec, "right")
    assert_controlled_stop(tr, qr, slice(1, 6))


def test_cancel_stops_within_limits(cell_nodes, ros_node):
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    start()
    result, _ = send_goal(ros_node, plan_id, cancel_after=0.2)
    assert not result.success
    assert "cancel" in result.reason, result.reason
    # the cancel is sent during the transfer; on a loaded machine it may land in a gripper hold,
    # where the arms are already at rest
    if "holding still" not in result.reason:
        assert ON_PLAN_STOP in result.reason, result.reason
    assert_arms_stopped(rec)
    # the stop did not leave the planned (collision-checked) motion
    assert_on_planned_motion(rec, plan_dir, plan_id)


def test_stale_joint_states_abort(cell_nodes, ros_node):
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    start(left={"stop_publishing_after_s": 0.3})
    result, _ = send_goal(ros_node, plan_id)
    assert not result.success
    assert "stale" in result.reason, result.reason
    assert_arms_stopped(rec, ("right",))


def refused_inline(cell_nodes, ros_node, **plan_options) -> str:
    """Send a plan made with ``plan_options`` inline; it must be refused with nothing sent."""
    start, rec, plan_dir = cell_nodes
    from twinfit_core.plan import AssemblyPlan
    from twinfit_ros.plan_msgs import plan_to_msg

    plan_id = make_plan(plan_dir, **plan_options)
    inline = plan_to_msg(AssemblyPlan.load(plan_dir / f"{plan_id}.npz"))
    start()
    result, _ = send_goal(ros_node, "", inline=inline)
    assert not result.success
    assert result.reason.startswith("refused"), result.reason
    time.sleep(0.3)
    assert rec.controller_msgs == 0
    return result.reason


def test_plan_breaking_a_limit_is_refused_before_anything_is_sent(cell_nodes, ros_node):
    assert "joint position range" in refused_inline(cell_nodes, ros_node, break_limits=True)


def test_plan_with_a_colliding_transfer_is_refused(cell_nodes, ros_node):
    start, rec, plan_dir = cell_nodes
    # this start of the assembly motion puts the left arm into the table
    plan_id = make_plan(plan_dir, start=[0.3, -1.2, 1.5, -1.9, -1.57, 0.2, -0.3, -1.3, 1.6, -1.8, -1.57, -0.1])
    start()
    result, _ = send_goal(ros_node, plan_id)
    assert not result.success
    assert result.reason.startswith("refused") and "collides" in result.reason, result.reason
    time.sleep(0.3)
    assert rec.controller_msgs == 0


def test_unequal_speed_scaling_aborts_with_a_controlled_stop(cell_nodes, ros_node):
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    # the right controller is slowed down (e.g. by the teach pendant) during the first transfer
    # (to 0.8 over the stub's 0.3 s ramp: a steeper slider move adds s'·v to the stop's deceleration,
    # which no streamer can prevent on a real UR either)
    start(right={"speed_scaling_after": 0.8, "speed_scaling_change_s": 0.3})
    result, _ = send_goal(ros_node, plan_id)
    assert not result.success
    assert "speed scaling differs" in result.reason, result.reason
    assert_arms_stopped(rec)


def test_dropped_trajectory_message_is_noticed_and_aborts(cell_nodes, ros_node):
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    start(right={"drop_every": 1})  # the right controller never gets a trajectory
    result, _ = send_goal(ros_node, plan_id)
    assert not result.success
    assert "tracking error" in result.reason and "transfer" in result.reason, result.reason
    tr, qr = settled_arrays(rec, "right")
    assert np.max(np.abs(qr - np.array(HOME[6:]))) < 1e-9  # it never moved
    tl, ql = settled_arrays(rec, "left")
    assert_controlled_stop(tl, ql)  # the other arm was stopped, not left running


def test_tracking_lag_beyond_the_threshold_aborts_with_a_controlled_stop(cell_nodes, ros_node):
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    start(left={"lag_tau_s": 0.2}, right={"lag_tau_s": 0.2})  # error ~ speed x 0.2 s >> 0.05 rad
    result, _ = send_goal(ros_node, plan_id)
    assert not result.success
    assert "tracking error" in result.reason and "transfer" in result.reason, result.reason
    assert ON_PLAN_STOP in result.reason, result.reason
    assert_arms_stopped(rec)


def test_tracking_lag_below_the_threshold_succeeds(cell_nodes, ros_node):
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    # error ~ speed x 0.01 s ~ 0.03 rad; the threshold 0.1 rad (the default is 0.05) leaves room for
    # the stubs' timing on a loaded machine
    start(left={"lag_tau_s": 0.01}, right={"lag_tau_s": 0.01}, streamer={"tracking_error_rad": 0.1})
    result, feedback = send_goal(ros_node, plan_id)
    assert result.success, result.reason
    assert result.final_error_rad < 0.01
    lagging = max(f.tracking_error_rad for f in feedback)
    assert 1e-3 < lagging < 0.1, lagging  # the lag was there, and the monitor saw it


def test_a_stop_delivered_late_still_stops_on_the_planned_motion(cell_nodes, ros_node):
    """Every message reaches both controllers 0.15 s late (inside stop_lead_s, with room for a loaded
    machine): the stop repeats the running plan up to its deceleration, so the arms never leave the
    planned motion."""
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    # a message taken up after its own lead (lead_s for a phase, stop_lead_s for the stop) jumps onto
    # its trajectory, as a joint_trajectory_controller does: both leads leave 0.45 s of room beyond
    # the latency here, for a loaded machine
    start(left={"latency_s": 0.15}, right={"latency_s": 0.15}, streamer={"lead_s": 0.6, "stop_lead_s": 0.6})
    result, _ = send_goal(ros_node, plan_id, cancel_after=0.3)
    assert not result.success
    assert "cancel" in result.reason and ON_PLAN_STOP in result.reason, result.reason
    assert_arms_stopped(rec)
    assert_on_planned_motion(rec, plan_dir, plan_id)


def test_slow_message_building_still_starts_both_arms_on_their_common_stamp(cell_nodes, ros_node):
    """Building each controller message takes 0.3 s longer than the start stamp's lead (a loaded
    machine): both arms still start every phase at its header stamp on one time base and the monitor
    follows them there, so the plan executes on the planned 12-joint motion."""
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.execution.interpolation import controller_spline
    from twinfit_core.execution.operation import OperationConfig, build_operation
    from twinfit_core.execution.timing import ur5e_limits
    from twinfit_core.plan import AssemblyPlan

    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    # several messages per phase, so the hand-over between them is exercised too
    start(streamer={"fault_injection_build_delay_s": 0.3, "max_points_per_message": 150, "chunk_refresh_s": 0.5})
    result, _ = send_goal(ros_node, plan_id, timeout=90.0)
    assert result.success, result.reason
    assert result.final_error_rad < 0.01
    assert_on_planned_motion(rec, plan_dir, plan_id)
    # left and right at the same instants are on the same planned 12-joint state (one time base)
    plan = AssemblyPlan.load(plan_dir / f"{plan_id}.npz")
    op = build_operation(plan.joint_path, ur5e_limits(acceleration=ACC, jerk=JERK), start=np.array(HOME),
                         config=OperationConfig(home=tuple(HOME), gripper_wait_s=0.3), cell=default_cell_config())
    planned = np.concatenate([p.trajectory.sample(np.linspace(0, p.trajectory.duration, 400))[0]
                              for p in op.phases if p.trajectory.positions.shape[0] > 1])
    tl, ql, vl = rec.series("left")
    tr, qr, vr = rec.series("right")
    t_common = np.linspace(max(tl[0], tr[0]), min(tl[-1], tr[-1]), 400)
    both = np.hstack([controller_spline(tl, ql, vl).evaluate(t_common)[0],
                      controller_spline(tr, qr, vr).evaluate(t_common)[0]])
    d12 = np.min(np.max(np.abs(both[:, None, :] - planned[None]), axis=2), axis=1)
    assert d12.max() < 0.02, d12.max()


def test_the_plan_message_carries_the_plans_gripper_events():
    from twinfit_core.plan import AssemblyPlan, GripperEvent
    from twinfit_ros.plan_msgs import plan_from_msg, plan_to_msg

    path = np.linspace(np.array(Q_START), np.array(Q_START) + 0.1, 9)
    rel = np.repeat(np.eye(4)[None], 9, axis=0)
    events = [GripperEvent("left", 0.6, 0), GripperEvent("right", 0.5, 0), GripperEvent("right", 0.01, 8)]
    plan = AssemblyPlan(plan_id="", assembly="test", algorithm="gpw", objective="minmax", joint_path=path,
                        relative_path=rel, static_pose=np.eye(4), moving_pose=np.eye(4), left_grasp=np.eye(4),
                        right_grasp=np.eye(4), gripper_events=events)
    msg = plan_to_msg(plan)
    times = [e.time_from_start.sec + 1e-9 * e.time_from_start.nanosec for e in msg.gripper_events]
    end = msg.left_trajectory.points[-1].time_from_start
    assert times[:2] == [0.0, 0.0] and times[2] == pytest.approx(end.sec + 1e-9 * end.nanosec)
    assert plan_from_msg(msg).gripper_events == events
    msg.gripper_events = []  # a message without events: the default ones
    assert plan_from_msg(msg).gripper_events == AssemblyPlan.from_dict(
        {k: v for k, v in plan.to_dict().items() if k != "gripper_events"}).gripper_events


@pytest.mark.parametrize("plan_id", ["../plans/x", "/etc/hostname", "a.b", "x" * 65])
def test_a_plan_id_that_could_name_another_file_is_refused_before_any_file_access(cell_nodes, ros_node, plan_id):
    start, rec, plan_dir = cell_nodes
    start()
    result, _ = send_goal(ros_node, plan_id)
    assert not result.success and "not a valid id" in result.reason, result.reason
    assert "\n" not in result.reason
    time.sleep(0.3)
    assert rec.controller_msgs == 0


def test_plan_of_an_unknown_assembly_is_refused_before_anything_is_sent(cell_nodes, ros_node):
    """Its parts cannot be checked after the release: refused with one line, nothing sent."""
    reason = refused_inline(cell_nodes, ros_node, assembly="no-such-assembly")
    assert "'no-such-assembly' is not in the assembly registry" in reason
    assert "\n" not in reason


def test_a_home_where_the_held_pair_would_touch_the_table_ends_with_the_pair_put_down_above_it(cell_nodes, ros_node):
    """Home with R1's TCP 4 cm above the table: free for the open, empty gripper, but the assembled
    pair reaches 5 cm beyond R1's TCP. R1 does not carry it there: it puts the pair down with its
    lowest point at least put_down_clearance_m above the table, and R2 returns home."""
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.execution.operation import OperationConfig
    from twinfit_core.execution.operation_end import pair_bottom
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly
    from twinfit_core.grasps import assembly_grasps
    from twinfit_core.pipeline import _part, held_pair_mesh, relative_poses

    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    start(streamer={"home": LOW_HOME + HOME[6:]})
    result, feedback = send_goal(ros_node, plan_id, timeout=80.0)
    assert result.success, result.reason
    assert {"put_down", "return"} <= {f.phase for f in feedback}
    _, ql = settled_arrays(rec, "left")
    _, qr = settled_arrays(rec, "right")
    np.testing.assert_allclose(qr[-1], HOME[6:], atol=0.01)  # R2 at home
    assert np.max(np.abs(ql[-1] - np.array(LOW_HOME))) > 0.1  # R1 elsewhere, holding the pair
    parts = builtin_assembly()
    V, _ = held_pair_mesh(_part(parts.static), _part(parts.moving), relative_poses(parts)[0])
    left_grasp = assembly_grasps(parts)[0]
    pair = (left_grasp[:3, :3] @ V.T).T + left_grasp[:3, 3]
    assert pair_bottom(default_cell_config(), ql[-1], pair)[0] >= OperationConfig().put_down_clearance_m - 0.005


def test_a_bad_cell_config_stops_the_streamer_at_start_with_one_line(start_node, tmp_path):
    """The cell (and its collision world) is loaded when the node starts, not per goal."""
    bad = tmp_path / "cell.yaml"
    bad.write_text("cell: [1, 2\n")
    node = start_node("twinfit_ros", "trajectory_streamer", "--ros-args", "-p", f"cell_config:={bad}")
    code = node.proc.wait(30)
    out = node.output()
    assert code == 2, out
    assert "TrajectoryStreamer: error: cell config" in out and "is not valid YAML" in out, out
    assert "Traceback" not in out, out
