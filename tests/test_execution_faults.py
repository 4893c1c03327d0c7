"""Execution faults on real nodes (streamer + fake UR5e drivers + fake Robotiq grippers): speed
scaling in the UR driver's percent, pauses, NaN and future-stamped joint states, the parts'
relative pose during the assembly motion, the grippers' close, an inline plan whose assembly
motion collides with the parts held, and a streamer that dies (SIGTERM, SIGKILL, an exception)
or is canceled before it sends anything."""

from __future__ import annotations

import re
import threading
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from test_execution_nodes import (  # noqa: E402  (after the importorskip)
    ACC,
    HOME,
    JERK,
    LOW_HOME,
    ON_PLAN_STOP,
    Q_START,
    assert_controlled_stop,
    assert_on_planned_motion,
    cell_nodes,  # noqa: F401  (the fixture)
    make_plan,
    send_goal,
    settled_arrays,
    start_goal,
)


def planned_operation(plan_dir, plan_id: str):
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.execution.operation import OperationConfig, build_operation
    from twinfit_core.execution.timing import ur5e_limits
    from twinfit_core.plan import AssemblyPlan

    plan = AssemblyPlan.load(plan_dir / f"{plan_id}.npz")
    return build_operation(plan.joint_path, ur5e_limits(acceleration=ACC, jerk=JERK), start=np.array(HOME),
                           config=OperationConfig(home=tuple(HOME), gripper_wait_s=0.3), cell=default_cell_config())


def move_duration(t: np.ndarray, q: np.ndarray, goal: np.ndarray, tol: float = 1e-3) -> float:
    """From the first sample that left the start by ``tol`` to the first within ``tol`` of ``goal``."""
    moved = np.max(np.abs(q - q[0]), axis=1) > tol
    there = np.max(np.abs(q - goal), axis=1) < tol
    assert np.any(moved) and np.any(there), "the move did not happen"
    i = int(np.argmax(moved))
    j = i + int(np.argmax(there[i:]))
    return float(t[j] - t[i])


def scaling_listener(node) -> dict[str, list[float]]:
    """The speed scalings the stubs publish, as the streamer receives them."""
    from std_msgs.msg import Float64

    seen: dict[str, list[float]] = {"left": [], "right": []}
    lock = threading.Lock()

    def on(arm):
        def cb(msg) -> None:
            with lock:
                seen[arm].append(float(msg.data))
        return cb

    for arm in ("left", "right"):
        node.create_subscription(Float64, f"/{arm}/speed_scaling_state_broadcaster/speed_scaling", on(arm), 10)
    return seen


def test_both_arms_at_half_speed_execute_the_plan_about_twice_as_slowly(cell_nodes, ros_node):  # noqa: F811
    """The stubs publish 50.0 (percent, as the UR driver): the streamer's clock follows both arms
    at half speed, the plan executes, and its first transfer takes about twice its planned time."""
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    seen = scaling_listener(ros_node)
    # below full speed the streamer's clock follows each arm's reported scaling, which reaches it a
    # few ms apart on loaded stubs (the parts' relative pose shows it): the bound here is the whole clearance
    start(left={"speed_scaling": 0.5}, right={"speed_scaling": 0.5},
          streamer={"relative_pose_clearance_fraction": 1.0})
    result, feedback = send_goal(ros_node, plan_id, timeout=80.0)
    assert result.success, result.reason
    assert result.final_error_rad < 0.01
    assert "assembly" in {f.phase for f in feedback}
    for arm in ("left", "right"):
        assert seen[arm] and set(seen[arm]) == {50.0}, (arm, sorted(set(seen[arm]))[:5])
    transfer = planned_operation(plan_dir, plan_id).phase("transfer").trajectory
    t_plan = move_duration(transfer.time, transfer.positions, transfer.positions[-1])
    for cols, arm in ((slice(0, 6), "left"), (slice(6, 12), "right")):
        t, q = rec.arrays(arm)
        first = t < t[0] + 60.0
        ratio = move_duration(t[first], q[first], np.array(Q_START[cols])) / t_plan
        assert 1.6 < ratio < 2.6, (arm, ratio)
    assert_on_planned_motion(rec, plan_dir, plan_id)


def test_one_arm_at_half_speed_the_other_at_full_speed_stops_both(cell_nodes, ros_node):  # noqa: F811
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    start(left={"speed_scaling": 0.5})
    # at a third of the planned speed the transfer lasts long enough that slowing down along it is
    # the quicker stop (at full speed the plan's own standstill at its end comes first)
    result, _ = send_goal(ros_node, plan_id, speed_scale=0.3, timeout=60.0)
    assert not result.success
    assert "speed scaling differs between the arms (50.0 % vs 100.0 %" in result.reason, result.reason
    assert "controlled stop" in result.reason, result.reason
    for arm, cols in (("left", slice(0, 6)), ("right", slice(6, 12))):
        t, q = settled_arrays(rec, arm)
        assert np.max(np.abs(np.diff(q[-6:], axis=0))) < 1e-6  # at rest
        # stopped at the start of the first transfer, along it (the planned motion's first quarter)
        goal, home = np.array(Q_START[cols]), np.array(HOME[cols])
        assert np.max(np.abs(q[-1] - home)) < 0.25 * np.max(np.abs(goal - home)), (arm, q[-1] - home)
    assert_on_planned_motion(rec, plan_dir, plan_id)


def test_a_pause_longer_than_the_timeout_aborts_cleanly(cell_nodes, ros_node):  # noqa: F811
    """Both speed sliders to 0 % during the first transfer: after pause_timeout_s the goal ends with
    the reason, the arms standing where the pause held them, on the planned motion."""
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    pause = {"speed_scaling_after": 0.0, "speed_scaling_change_s": 0.3}
    start(left=pause, right=pause, streamer={"pause_timeout_s": 2.0})
    t0 = time.monotonic()
    result, _ = send_goal(ros_node, plan_id, timeout=60.0)
    assert not result.success
    assert result.reason.startswith("aborted in phase transfer: paused for 2.0 s"), result.reason
    assert time.monotonic() - t0 < 40.0  # ended, not waiting for the pause to end
    for arm, cols in (("left", slice(0, 6)), ("right", slice(6, 12))):
        _, q = settled_arrays(rec, arm)
        assert np.max(np.abs(np.diff(q[-6:], axis=0))) < 1e-6
        assert np.max(np.abs(q[-1] - np.array(HOME[cols]))) > 1e-3  # paused mid-transfer
        assert np.max(np.abs(q[-1] - np.array(Q_START[cols]))) > 1e-3
    assert_on_planned_motion(rec, plan_dir, plan_id)


def test_nan_joint_states_end_in_a_controlled_stop(cell_nodes, ros_node):  # noqa: F811
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    start(right={"nan_joint": 2, "nan_after_s": 0.4})
    result, _ = send_goal(ros_node, plan_id)
    assert not result.success
    assert "aborted in phase transfer: joint states contain NaN or infinite values (index 8" in result.reason, \
        result.reason
    assert ON_PLAN_STOP in result.reason, result.reason
    tl, ql = settled_arrays(rec, "left")
    assert_controlled_stop(tl, ql)
    tr, qr = settled_arrays(rec, "right")
    assert np.all(np.isnan(qr[-5:, 2]))
    assert_controlled_stop(tr, qr, [0, 1, 3, 4, 5])  # the arm behind the NaN stopped as well


def test_joint_states_stamped_in_the_future_stop(cell_nodes, ros_node):  # noqa: F811
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    start(left={"stamp_offset_s": 1.0})
    result, _ = send_goal(ros_node, plan_id)
    assert not result.success
    # the stamp is 1 s ahead; the message has travelled a little before it is read
    ahead = re.search(r"stamped ([0-9.]+) s in the future", result.reason)
    assert ahead and 0.8 <= float(ahead.group(1)) <= 1.0, result.reason


def test_relative_pose_deviation_below_the_joint_tolerance_stops_the_assembly(cell_nodes, ros_node):  # noqa: F811
    """R2's shoulder pan reads 2 mrad off (a calibration error, 25x below the 0.05 rad joint
    tolerance): B2 is about a millimetre off in B1's frame, beyond half the 0.35 mm clearance."""
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    start(right={"offset_joint": 0, "offset_rad": 0.002})
    result, feedback = send_goal(ros_node, plan_id)
    assert not result.success
    assert result.reason.startswith("aborted in phase assembly: relative pose deviation of the parts"), result.reason
    assert "mm from the plan above 0.175 mm, 0.5 x the assembly's 0.350 mm clearance" in result.reason
    assert ON_PLAN_STOP in result.reason, result.reason
    assert max(f.tracking_error_rad for f in feedback) < 0.05  # the joint monitor alone saw nothing
    mm = float(result.reason.split("relative pose deviation of the parts ")[1].split(" mm")[0])
    assert 0.175 < mm < 5.0, mm


def knuckles_on_parts() -> dict[str, float]:
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.execution.grip_check import knuckle_on_part
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly
    from twinfit_core.grasps import assembly_grasps

    cell, parts = default_cell_config(), builtin_assembly()
    lg, rg = assembly_grasps(parts)
    return {"left": knuckle_on_part(cell, parts.static.vertices, lg, 0.7929),
            "right": knuckle_on_part(cell, parts.moving.vertices, rg, 0.7929)}


def test_a_gripper_that_closes_on_nothing_stops_before_the_assembly_motion(cell_nodes, ros_node):  # noqa: F811
    """R1's gripper stub stops on B1 (at the knuckle angle of B1's width), R2's closes all the way:
    B2 is missing, and the arms do not start the assembly motion."""
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    on_part = knuckles_on_parts()
    start(streamer={"gripper_closes_on_part": True, "gripper_timeout_s": 2.0},
          grippers={"left": {"object_knuckle_rad": on_part["left"]}})
    result, feedback = send_goal(ros_node, plan_id)
    assert not result.success
    assert result.reason.startswith("aborted in phase close: the right gripper closed past its part"), result.reason
    assert "part missing" in result.reason and "left gripper" not in result.reason, result.reason
    assert "assembly" not in {f.phase for f in feedback}
    for arm, cols in (("left", slice(0, 6)), ("right", slice(6, 12))):
        _, q = settled_arrays(rec, arm)
        assert np.max(np.abs(q[-1] - np.array(Q_START[cols]))) < 0.01  # still at the assembly motion's start


def test_grippers_closed_on_their_parts_go_on_to_the_assembly(cell_nodes, ros_node):  # noqa: F811
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    on_part = knuckles_on_parts()
    start(streamer={"gripper_closes_on_part": True},
          grippers={arm: {"object_knuckle_rad": on_part[arm]} for arm in ("left", "right")})
    result, _ = send_goal(ros_node, plan_id)
    assert result.success, result.reason


def test_a_stuck_gripper_stops_before_the_assembly_motion(cell_nodes, ros_node):  # noqa: F811
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    start(streamer={"gripper_timeout_s": 1.0}, grippers={"left": {"stuck": True}})
    result, feedback = send_goal(ros_node, plan_id)
    assert not result.success
    assert result.reason.startswith("aborted in phase close: the left gripper stopped short of its part"), \
        result.reason
    assert "assembly" not in {f.phase for f in feedback}


def test_an_inline_plan_whose_assembly_motion_collides_with_the_parts_is_refused(cell_nodes, ros_node):  # noqa: F811
    """R1's TCP dips to 4 cm above the table and back during the assembly motion: free for the arms
    (the transfers, release and return pass), but B1 reaches 5 cm beyond R1's TCP into the table."""
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.execution.operation import tool_z_line
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly
    from twinfit_core.grasps import assembly_grasps
    from twinfit_core.pipeline import relative_poses
    from twinfit_core.plan import AssemblyPlan
    from twinfit_ros.plan_msgs import plan_to_msg

    start, rec, _plan_dir = cell_nodes
    cell = default_cell_config()
    up = tool_z_line(np.array(LOW_HOME + Q_START[6:]), cell, -0.12, 1000, ("left",))
    path = np.vstack([up[::-1], up[1:]])
    parts = builtin_assembly()
    assembled, _ = relative_poses(parts)
    lg, rg = assembly_grasps(parts)
    plan = AssemblyPlan(plan_id="", assembly="builtin", algorithm="gpw", objective="minmax", joint_path=path,
                        relative_path=np.repeat(assembled[None], path.shape[0], axis=0), static_pose=np.eye(4),
                        moving_pose=np.eye(4), left_grasp=lg, right_grasp=rg)
    start()
    result, _ = send_goal(ros_node, "", inline=plan_to_msg(plan))
    assert not result.success
    assert result.reason.startswith("refused"), result.reason
    assert "the assembly motion collides with the parts held" in result.reason, result.reason
    time.sleep(0.3)
    assert rec.controller_msgs == 0


def wait_for_phase(feedback: list, phase: str, timeout: float = 60.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end and not any(f.phase == phase for f in feedback):
        time.sleep(0.01)
    assert any(f.phase == phase for f in feedback), f"phase {phase} never began"


def assert_last_messages_end_at_rest(rec) -> None:
    """What each controller holds last ends at rest: zero velocity and acceleration at its end."""
    for arm in ("left", "right"):
        msg = rec.last_msg.get(arm)
        assert msg is not None and msg.points, arm
        end = msg.points[-1]
        assert np.max(np.abs(end.velocities)) < 1e-9, (arm, list(end.velocities))
        if end.accelerations:
            assert np.max(np.abs(end.accelerations)) < 1e-6, (arm, list(end.accelerations))


def assert_stopped_in_the_assembly_on_plan(rec, plan_dir, plan_id) -> None:
    """Both arms at rest, decelerated within the limit, every state on the planned motion, and at
    rest on the assembly motion (slowed down along it, or at its end when that came sooner): the
    retreat never began."""
    assembly = planned_operation(plan_dir, plan_id).phase("assembly").trajectory
    on = assembly.sample(np.linspace(0.0, assembly.duration, 2000))[0]
    for arm, cols in (("left", slice(0, 6)), ("right", slice(6, 12))):
        t, q = settled_arrays(rec, arm)
        assert_controlled_stop(t, q)
        assert np.min(np.max(np.abs(on[:, cols] - q[-1]), axis=1)) < 1e-3, (arm, "not at rest on the assembly")
    assert_on_planned_motion(rec, plan_dir, plan_id)


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_a_streamer_killed_during_the_assembly_leaves_the_arms_at_rest_on_the_plan(cell_nodes, ros_node, sig):  # noqa: F811
    """1 s into the assembly motion the streamer gets SIGTERM (it stops the arms, ends the goal
    with the reason, exits) or SIGKILL (it cannot: the message the controllers hold ends in its
    own stop tail). Either way the arms come to rest on the planned motion within the limits."""
    import signal

    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    streamer = start()
    # at 30 % of the limits the assembly motion lasts a few seconds, as a tight fit's does
    handle, feedback = start_goal(ros_node, plan_id, speed_scale=0.3)
    res_fut = handle.get_result_async()
    wait_for_phase(feedback, "assembly")
    time.sleep(1.0)
    streamer.proc.send_signal(getattr(signal, sig))
    code = streamer.proc.wait(40)
    if sig == "SIGTERM":
        assert code == 0, streamer.output()[-2000:]
        t_end = time.monotonic() + 10
        while not res_fut.done() and time.monotonic() < t_end:
            time.sleep(0.05)
        assert res_fut.done(), "the goal did not end before the streamer exited"
        reason = res_fut.result().result.reason
        assert "the node received SIGTERM in phase assembly" in reason and "controlled stop" in reason, reason
    else:
        assert code == -signal.SIGKILL
    assert_stopped_in_the_assembly_on_plan(rec, plan_dir, plan_id)
    assert_last_messages_end_at_rest(rec)


def test_an_exception_in_the_feedback_loop_stops_the_arms_and_fails_the_goal(cell_nodes, ros_node):  # noqa: F811
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    start(streamer={"fault_injection_feedback_raise_after_s": 1.0})
    result, _ = send_goal(ros_node, plan_id)
    assert not result.success
    assert result.reason.startswith("failed in phase transfer: internal error RuntimeError: fault injection"), \
        result.reason
    assert "controlled stop" in result.reason, result.reason
    for arm in ("left", "right"):
        t, q = settled_arrays(rec, arm)
        assert_controlled_stop(t, q)
    assert_on_planned_motion(rec, plan_dir, plan_id)
    assert_last_messages_end_at_rest(rec)


def test_a_cancel_during_the_preflight_sends_nothing(cell_nodes, ros_node):  # noqa: F811
    start, rec, plan_dir = cell_nodes
    plan_id = make_plan(plan_dir)
    start()
    handle, _ = start_goal(ros_node, plan_id)
    handle.cancel_goal_async()  # the pre-flight (operation, collision checks, messages) is still running
    res_fut = handle.get_result_async()
    t_end = time.monotonic() + 60
    while not res_fut.done() and time.monotonic() < t_end:
        time.sleep(0.05)
    assert res_fut.done()
    result = res_fut.result().result
    assert not result.success
    assert result.reason == "canceled during the pre-flight: nothing was sent", result.reason
    time.sleep(1.0)
    assert rec.controller_msgs == 0
    for arm, cols in (("left", slice(0, 6)), ("right", slice(6, 12))):
        _, q = rec.arrays(arm)
        assert np.max(np.abs(q - np.array(HOME[cols]))) < 1e-9, arm
