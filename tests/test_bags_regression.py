"""Regression against the committed bags ``bags/reference*/`` (e.g. ``bags/reference/rosbag``).

For every bag: each recorded ``/twinfit/plan_request`` is sent again to a fresh planner node; the
plan must be the same (joint path within ``JOINT_TOL`` rad, same placement) with metrics no worse
than the recorded plan's. Then the bag's controller trajectories and gripper commands are replayed
(``replay`` node, original timing, restamped) against fresh driver stubs, and the executed
``/joint_states`` must match the recorded ones (time-aligned at the first trajectory message).
Regenerate the reference bag with ``python scripts/make_reference_bag.py``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, NodeProcess, call_service
from twinfit_core.bags import bag_info, read_messages
from twinfit_core.execution.interpolation import controller_spline

JOINT_TOL = 1e-6  # rad: same request + seed = same plan
METRIC_TOL = 1e-9
STATE_TOL = 0.005  # rad: executed arm joint states vs the recorded ones (after the best common time shift)
GRIPPER_TOL = 0.05  # rad: gripper commands carry no stamp, so their start depends on delivery (1.6 rad/s)
FINAL_TOL = 2e-3  # rad: where the arms end up
RECORDED_GAP_S = 0.1  # s: the recording is interpolated across gaps up to this
LIVE_COVERAGE = 0.5  # live samples compared, at least this fraction of the recorded ones
# regression bags: bags/reference*/ (committed); demo runs (bags/demo-*) are not replayed
BAGS = sorted(p.parent for p in (REPO / "bags").glob("reference*/**/metadata.yaml"))
REPLAYED_SUFFIXES = ("/joint_trajectory", "/robotiq_gripper/command")


def test_a_small_reference_bag_is_committed():
    ref = REPO / "bags" / "reference" / "rosbag"
    assert (ref / "metadata.yaml").is_file(), "run scripts/make_reference_bag.py"
    size = sum(f.stat().st_size for f in ref.rglob("*") if f.is_file())
    assert size < 5e6, f"reference bag is {size / 1e6:.1f} MB"
    info = bag_info(ref)
    for topic in ("/twinfit/plan", "/twinfit/plan_request", "/joint_states"):
        assert info["topics"].get(topic, {}).get("count", 0) > 0, topic


def _recorded(bag: Path) -> dict:
    requests, plans, states, first_traj_ns = [], {}, [], None
    for topic, _t_ns, msg in read_messages(bag):
        if topic == "/twinfit/plan_request":
            requests.append(msg.data)
        elif topic == "/twinfit/plan":
            plans[msg.plan_id] = msg
        elif topic == "/joint_states":  # the stubs stamp a state with the instant it was integrated to
            velocity = np.array(msg.velocity, dtype=float) if len(msg.velocity) == len(msg.name) else None
            states.append((_stamp_ns(msg.header.stamp), list(msg.name), np.array(msg.position, dtype=float),
                           velocity))
        elif topic.endswith("/joint_trajectory") and first_traj_ns is None:
            first_traj_ns = _stamp_ns(msg.header.stamp)  # where the first motion starts
    return {"requests": requests, "plans": plans, "states": states, "first_traj_ns": first_traj_ns}


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _series(states, t0_ns):
    """{joint name: (times s since t0, positions, velocities or None)} from (t_ns, names, positions[, velocities])."""
    out: dict[str, tuple[list, list, list]] = {}
    for t_ns, names, pos, *rest in states:
        vel = rest[0] if rest else None
        for i, (name, p) in enumerate(zip(names, pos, strict=False)):
            ts, ps, vs = out.setdefault(name, ([], [], []))
            ts.append((t_ns - t0_ns) * 1e-9)
            ps.append(p)
            vs.append(np.nan if vel is None else vel[i])
    series = {}
    for k, (t, p, v) in out.items():
        order = np.argsort(t, kind="stable")
        v_arr = np.array(v)[order]
        series[k] = (np.array(t)[order], np.array(p)[order], None if np.isnan(v_arr).any() else v_arr)
    return series


def _plan_array(msg):
    return np.hstack([np.array([p.positions for p in msg.left_trajectory.points]),
                      np.array([p.positions for p in msg.right_trajectory.points])])


def _planner(tmp_path: Path, check_collisions: bool) -> NodeProcess:
    return NodeProcess("twinfit_ros", "planner_node",
                       ["--ros-args", "--params-file", str(REPO / "config" / "planner.yaml"),
                        "-p", f"registry_path:={REPO / 'config' / 'assemblies.yaml'}",
                        "-p", f"execution_params:={REPO / 'config' / 'execution.yaml'}",
                        "-p", f"plan_dir:={tmp_path / 'plans'}", "-p", "publish_markers:=false",
                        "-p", f"check_collisions:={str(check_collisions).lower()}"], tmp_path)


@pytest.mark.parametrize("bag", BAGS, ids=[str(b.relative_to(REPO)) for b in BAGS])
def test_same_request_gives_the_same_plan(bag, tmp_path, ros_node):
    from twinfit_interfaces.srv import PlanAssembly
    from twinfit_ros.planner_node import request_from_json

    rec = _recorded(bag)
    assert rec["requests"], f"{bag} has no /twinfit/plan_request"
    flags = {json.loads(t).get("check_collisions", True) for t in rec["requests"]}
    assert len(flags) == 1, "the bag's plans were made with different check_collisions"
    planner = _planner(tmp_path, flags.pop())
    try:
        _compare_plans(rec, ros_node, PlanAssembly, request_from_json)
    finally:
        assert planner.stop() == 0, planner.output()


def _compare_plans(rec, ros_node, PlanAssembly, request_from_json) -> None:
    for text in rec["requests"]:
        want_id = json.loads(text)["plan_id"]
        want = rec["plans"][want_id]
        resp = call_service(ros_node, PlanAssembly, "/twinfit/plan_assembly", request_from_json(text), timeout=300,
                             resend_after=None)
        assert resp.success, resp.message
        got = resp.plan
        a, b = _plan_array(got), _plan_array(want)
        assert a.shape == b.shape
        assert np.max(np.abs(a - b)) <= JOINT_TOL, f"joint paths differ by {np.max(np.abs(a - b)):.3g} rad"
        for f in ("x", "y", "z"):
            assert getattr(got.static_part_pose.position, f) == pytest.approx(
                getattr(want.static_part_pose.position, f), abs=1e-9)
        gm, wm = got.metrics, want.metrics
        assert gm.makespan_deg <= wm.makespan_deg + METRIC_TOL
        assert gm.path_error_m <= wm.path_error_m + METRIC_TOL
        assert gm.valid >= wm.valid
        # the id hashes the request and the motion's exact bits: the same on the machine that recorded
        # the bag, and on another one only where it rounds alike; the plan is compared by value above
        assert len(got.plan_id) == len(want_id) and int(got.plan_id, 16) >= 0


@pytest.mark.slow  # the stubs execute the recorded run in real time
@pytest.mark.parametrize("bag", BAGS, ids=[str(b.relative_to(REPO)) for b in BAGS])
def test_replayed_trajectories_give_the_recorded_joint_states(bag, tmp_path, ros_node):
    import rclpy
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    rec = _recorded(bag)
    if rec["first_traj_ns"] is None:
        pytest.fail(f"{bag} has no controller trajectories to replay")
    info = bag_info(bag)
    topics = [t for t in info["topics"] if t.endswith(REPLAYED_SUFFIXES) and info["topics"][t]["count"]]
    params = str(REPO / "config" / "execution.yaml")  # the stubs as the suite starts them
    drivers = [NodeProcess("twinfit_ros", exe, ["--ros-args", "--params-file", params, "-r", f"__node:={name}_{arm}"],
                           tmp_path)
               for exe, name in (("fake_ur_driver", "fake_ur"), ("fake_robotiq", "fake_robotiq"))
               for arm in ("left", "right")]
    grippers: list = []
    live: list = []
    first_traj: list[int] = []
    ros_node.create_subscription(JointState, "/joint_states",
                                 lambda m: live.append((_stamp_ns(m.header.stamp), list(m.name),
                                                        np.array(m.position, dtype=float))), 1000)
    for t in topics:
        if t.endswith("/joint_trajectory"):
            ros_node.create_subscription(JointTrajectory, t, lambda m: first_traj.append(
                _stamp_ns(m.header.stamp)), 10)
    try:
        deadline = time.monotonic() + 20
        names_needed = {n for _, names, *_ in rec["states"] for n in names}
        while time.monotonic() < deadline and not names_needed <= {n for _, names, _ in live for n in names}:
            rclpy.spin_once(ros_node, timeout_sec=0.05)
        replay = NodeProcess("twinfit_ros", "replay",
                             ["--ros-args", "-p", f"bag:={bag}", "-p", "rate:=1.0", "-p", "wait_for_subscribers_s:=10.0",
                              "-p", f"topics:=[{','.join(topics)}]", "-p", "allow_hardware_topics:=true"], tmp_path)
        end = time.monotonic() + info["duration_s"] + 60
        while replay.alive() and time.monotonic() < end:
            rclpy.spin_once(ros_node, timeout_sec=0.01)
        assert replay.stop() == 0, replay.output()
        # keep the stubs running until they have executed as long as the recorded run lasted
        t_rec = max(t for t, *_ in rec["states"]) - rec["first_traj_ns"]
        settle = time.monotonic() + info["duration_s"] + 10
        while time.monotonic() < settle and not (first_traj and live and live[-1][0] - min(first_traj) >= t_rec):
            rclpy.spin_once(ros_node, timeout_sec=0.01)
    finally:
        for n in drivers + grippers:
            n.stop()
    assert first_traj, "no trajectory was replayed"
    want = _series(rec["states"], rec["first_traj_ns"])
    got = _series(live, min(first_traj))
    t_end = (max(t for t, *_ in rec["states"]) - rec["first_traj_ns"]) * 1e-9
    first_traj.sort()
    assert set(want) <= set(got), f"no live joint states for {sorted(set(want) - set(got))}"

    # Compared at the live samples (exact states of the stubs), against the committed recording
    # between its samples. The other way round, a gap in the live series (a stub or this process
    # stalled on a loaded machine) would be bridged by interpolation and read as an error; the
    # recording's own gaps are fixed (at most RECORDED_GAP_S are used). Between its samples the
    # recording is the cubic Hermite spline of its positions and velocities (the controller's,
    # exact on the cubic pieces of a jerk-limited motion); the grippers publish no velocities.
    splines = {name: None if vw is None else controller_spline(tw, pw[:, None], vw[:, None])
               for name, (tw, pw, vw) in want.items()}

    def worst(shift: float) -> tuple[float, str, float, float, int]:
        errors = []
        for name, (tw, pw, _) in want.items():
            tg, pg, _ = got[name]
            sel = (tg >= max(tw[0], 0.0)) & (tg <= min(t_end, tw[-1]))
            k = np.clip(np.searchsorted(tw, tg[sel] - shift, side="right"), 1, len(tw) - 1)
            sel[sel] = (tw[k] - tw[k - 1]) <= RECORDED_GAP_S
            want_n = int(np.count_nonzero((tw >= 0.0) & (tw <= t_end)))
            assert sel.sum() >= LIVE_COVERAGE * want_n, (
                f"{name}: only {sel.sum()} live samples to compare against {want_n} recorded ones")
            tq = tg[sel] - shift
            recorded = np.interp(tq, tw, pw) if splines[name] is None else splines[name].evaluate(tq)[0][:, 0]
            e = np.abs(recorded - pg[sel])
            if "robotiq" in name:
                e = e * (STATE_TOL / GRIPPER_TOL)  # compared on the arm scale
            j = int(np.argmax(e))
            errors.append((float(e[j]), name, float(tg[sel][j]), float(np.percentile(e, 95)),
                           int(sel.sum())))
        return max(errors)

    # both runs are aligned at the header stamp of their first trajectory (where the motion starts;
    # the replay restamps it) and compared by the states' own stamps; a small common shift absorbs
    # when the stubs happened to receive the later trajectory chunks
    shifts = np.arange(-0.02, 0.0201, 0.001)
    results = [(worst(float(dt)), float(dt)) for dt in shifts]
    (err, joint, at, p95, n), shift = min(results)
    tg = got[joint][0]
    gap = float(np.max(np.diff(tg[(tg >= at - 0.5) & (tg <= at + 0.5)]), initial=0.0))
    assert err <= STATE_TOL, (f"executed joint states differ by up to {err:.4f} rad (gripper errors scaled by "
                              f"{STATE_TOL / GRIPPER_TOL:g}; {joint} at t = {at:.2f} s; 95th percentile "
                              f"{p95:.4f} over {n} live samples, largest live gap within 0.5 s {gap:.3f} s; "
                              f"best common shift {shift:+.4f} s)")
    for name, (_, pw, _) in want.items():
        pg = got[name][1]
        assert abs(pg[-1] - pw[-1]) <= FINAL_TOL, f"{name}: ends at {pg[-1]:.4f}, recorded {pw[-1]:.4f}"
