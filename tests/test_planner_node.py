"""The planner node as a real subprocess: PlanAssembly, bad requests, the SearchPlacement action.

One planner node serves the whole module (the built-in assembly's relative path comes from the
registry's checked path file); plans go to a temporary plan directory.

CHECK_COLLISIONS: the path-wise IK runs with the cell's collision world (arms, grippers, table,
both parts held), as in production. The built-in bayonet's grasps keep each gripper at least the
1 cm margin plus 5 mm from the other part and the other gripper (test_builtin_assembly.py), so
many placements of the default region are valid. Set it to false only to test the node without
the collision world.
"""

from __future__ import annotations

import contextlib
import math
import signal
import time
from pathlib import Path

import pytest
from conftest import REPO, NodeProcess, call_service
from twinfit_core.plan import AssemblyPlan

PLAN_TIMEOUT = 240.0
CHECK_COLLISIONS = True


@pytest.fixture(scope="module")
def planner(tmp_path_factory) -> NodeProcess:
    logs = tmp_path_factory.mktemp("planner")
    plan_dir = logs / "plans"
    meshes = logs / "meshes"
    meshes.mkdir()
    for name in ("a.obj", "b.obj"):  # a unit tetrahedron (outward winding), in mm
        (meshes / name).write_text("v 0 0 0\nv 10 0 0\nv 0 10 0\nv 0 0 10\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    node = NodeProcess(
        "twinfit_ros", "planner_node",
        ["--ros-args", "--params-file", str(REPO / "config" / "planner.yaml"),
         "-p", f"registry_path:={REPO / 'config' / 'assemblies.yaml'}",
         "-p", f"execution_params:={REPO / 'config' / 'execution.yaml'}", "-p", f"plan_dir:={plan_dir}",
         "-p", "max_time_budget_s:=120.0", "-p", f"check_collisions:={str(CHECK_COLLISIONS).lower()}",
         "-p", f"allowed_mesh_dirs:=[{meshes}]"],
        logs,
    )
    node.plan_dir = plan_dir  # type: ignore[attr-defined]
    node.meshes = meshes  # type: ignore[attr-defined]
    yield node
    code = node.stop(signal.SIGINT, timeout=20)
    assert code == 0, f"planner exit code {code}:\n{node.output()}"
    assert "Traceback" not in node.output(), node.output()


def _request(**kw):
    from twinfit_interfaces.srv import PlanAssembly

    req = PlanAssembly.Request()
    req.assembly.name = kw.pop("name", "builtin")
    req.algorithm = kw.pop("algorithm", "gpw")
    req.objective = kw.pop("objective", "")
    req.time_budget_s = kw.pop("time_budget_s", 30.0)
    req.valid_placements = kw.pop("valid_placements", 1)
    req.seed = kw.pop("seed", 0)
    for key, value in kw.items():
        setattr(req.assembly, key, value)
    return req


def _get_info(ros_node):
    from twinfit_interfaces.srv import GetInfo

    return call_service(ros_node, GetInfo, "/twinfit/get_info", GetInfo.Request(), timeout=15)


def test_plan_assembly_returns_a_stored_plan(planner, ros_node):
    from twinfit_interfaces.srv import PlanAssembly

    resp = call_service(ros_node, PlanAssembly, "/twinfit/plan_assembly", _request(algorithm="gpw", seed=3),
                        timeout=PLAN_TIMEOUT, resend_after=None)
    assert resp.success, resp.message
    assert "path: 161 poses; largest step" in resp.message and "no part-part contact" in resp.message
    plan = resp.plan
    assert plan.assembly == "builtin" and plan.algorithm == "gpw" and plan.objective == "makespan"
    n = len(plan.left_trajectory.points)
    assert n >= 2 and n == len(plan.right_trajectory.points) == len(plan.relative_path.poses)
    assert plan.left_trajectory.joint_names[0] == "left_shoulder_pan_joint"
    assert plan.right_trajectory.joint_names[5] == "right_wrist_3_joint"
    assert plan.metrics.valid >= 1 and plan.metrics.trials >= plan.metrics.valid
    assert math.isfinite(plan.metrics.makespan_deg) and plan.metrics.makespan_deg > 0
    assert plan.metrics.waypoints == n
    t_end = plan.left_trajectory.points[-1].time_from_start
    assert t_end.sec + t_end.nanosec * 1e-9 == pytest.approx(plan.metrics.makespan_s, rel=0.05)
    stored = AssemblyPlan.load(Path(planner.plan_dir) / f"{plan.plan_id}.npz")
    assert stored.joint_path.shape == (n, 12)
    assert stored.joint_path[0, 0] == pytest.approx(plan.left_trajectory.points[0].positions[0])
    assert plan.plan_id in _get_info(ros_node).plan_ids


BAD_REQUESTS = [
    (dict(name="no_such_assembly"), "unknown assembly 'no_such_assembly'"),
    (dict(name="", static_mesh="/etc/passwd", moving_mesh="/etc/passwd"), "outside the allowed mesh"),
    (dict(name="", static_mesh=f"{REPO}/config" + "/.." * 12 + "/etc/passwd", moving_mesh="/etc/passwd"),
     "outside the allowed mesh"),
    (dict(name="", static_mesh="config/assemblies.yaml", moving_mesh="config/assemblies.yaml"), "absolute path"),
    (dict(algorithm="rrt"), "unknown algorithm 'rrt'"),
    (dict(objective="fastest"), "unknown objective 'fastest'"),
    (dict(time_budget_s=0.0), "time_budget_s must be > 0"),
    (dict(time_budget_s=math.nan), "time_budget_s must be > 0"),
    (dict(time_budget_s=1e6), "exceeds the planner's max_time_budget_s"),
    (dict(valid_placements=0), "valid_placements must be >= 1"),
    (dict(scale=-1.0), "assembly.scale"),
    (dict(name=""), "give a registry name"),
]


@pytest.mark.parametrize("fields, message", BAD_REQUESTS, ids=[m for _, m in BAD_REQUESTS])
def test_bad_request_gets_clear_error_and_node_keeps_serving(planner, ros_node, fields, message):
    from twinfit_interfaces.srv import PlanAssembly

    resp = call_service(ros_node, PlanAssembly, "/twinfit/plan_assembly", _request(**fields), timeout=30)
    assert not resp.success
    assert message in resp.message
    assert "Traceback" not in resp.message and "\n" not in resp.message
    assert "builtin" in _get_info(ros_node).assemblies
    assert planner.alive()


def test_nan_pose_is_refused(planner, ros_node):
    from twinfit_interfaces.srv import PlanAssembly, PlanFreeFlying

    req = _request(use_poses=True)
    req.assembly.goal_pose.orientation.w = 1.0
    req.assembly.assembled_pose.orientation.w = 1.0
    req.assembly.static_pose.orientation.w = 1.0
    req.assembly.goal_pose.position.z = math.nan
    resp = call_service(ros_node, PlanAssembly, "/twinfit/plan_assembly", req, timeout=30)
    assert not resp.success and "assembly.goal_pose contains NaN" in resp.message
    ff = PlanFreeFlying.Request()
    ff.assembly = req.assembly
    ff.time_budget_s = 5.0
    resp = call_service(ros_node, PlanFreeFlying, "/twinfit/plan_free_flying", ff, timeout=30)
    assert not resp.success and "NaN" in resp.message
    assert _get_info(ros_node).version


def test_compute_ik_solutions_reproduce_the_pose(planner, ros_node):
    import numpy as np
    from twinfit_core.kinematics.ur5e import T_BASE_LINK_BASE, fk
    from twinfit_interfaces.srv import ComputeIK

    req = ComputeIK.Request()
    req.arm, req.flange = "right", True
    req.pose.position.x, req.pose.position.y, req.pose.position.z = 0.3, 0.2, 0.4
    req.pose.orientation.x, req.pose.orientation.w = 1.0, 0.0
    resp = call_service(ros_node, ComputeIK, "/twinfit/compute_ik", req)
    assert resp.success and 1 <= len(resp.solutions) <= 8
    for s in resp.solutions:
        T = T_BASE_LINK_BASE @ fk(np.array(s.positions)[None])[0]
        assert np.allclose(T[:3, 3], [0.3, 0.2, 0.4], atol=1e-6)
        assert np.allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-6)
    req.arm = "middle"
    resp = call_service(ros_node, ComputeIK, "/twinfit/compute_ik", req)
    assert not resp.success and "arm must be" in resp.message
    req.arm, req.pose.position.x = "left", 5.0
    resp = call_service(ros_node, ComputeIK, "/twinfit/compute_ik", req)
    assert not resp.success and "out of reach" in resp.message


def test_search_placement_feedback_cancel_best_and_responsiveness(planner, ros_node):
    import rclpy
    from action_msgs.msg import GoalStatus
    from rcl_interfaces.srv import GetParameters
    from rclpy.action import ActionClient
    from twinfit_interfaces.action import SearchPlacement

    client = ActionClient(ros_node, SearchPlacement, "/twinfit/search_placement")
    assert client.wait_for_server(timeout_sec=20)
    # the server may match this client's response readers a little after the client saw the
    # server (see conftest.call_service); a goal cannot simply be sent twice (one at a time)
    time.sleep(1.0)
    goal = SearchPlacement.Goal()
    goal.assembly.name = "builtin"
    goal.algorithm = "gpw"  # objective makespan: makespans_deg is sorted ascending
    goal.valid_placements = 10_000  # never reached: the search runs until cancelled
    goal.time_budget_s = 110.0
    goal.seed = 7
    feedback: list[tuple[float, SearchPlacement.Feedback]] = []
    send = client.send_goal_async(goal, feedback_callback=lambda f: feedback.append((time.monotonic(), f.feedback)))
    rclpy.spin_until_future_complete(ros_node, send, timeout_sec=20)
    handle = send.result()
    assert handle is not None and handle.accepted

    # a second goal while the first runs is rejected (documented: one goal at a time)
    second = client.send_goal_async(goal)
    rclpy.spin_until_future_complete(ros_node, second, timeout_sec=20)
    assert second.result() is not None and not second.result().accepted

    # wait until at least one valid placement has been found (feedback says so) and the feedback
    # has come a few times (to measure its rate; the first valid one may come at once), or 90 s
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and not (len(feedback) >= 5 and feedback[-1][1].valid >= 1):
        rclpy.spin_once(ros_node, timeout_sec=0.1)
    assert feedback, "no feedback at all"
    # the node answers get_info and a parameter request while the search runs
    t0 = time.monotonic()
    assert "builtin" in _get_info(ros_node).assemblies
    params = call_service(ros_node, GetParameters, "/twinfit_planner/get_parameters",
                          GetParameters.Request(names=["workers"]), timeout=10)
    assert params.values[0].integer_value == 1
    assert time.monotonic() - t0 < 5.0

    cancel = handle.cancel_goal_async()
    rclpy.spin_until_future_complete(ros_node, cancel, timeout_sec=20)
    t_cancel = time.monotonic()
    result_future = handle.get_result_async()
    rclpy.spin_until_future_complete(ros_node, result_future, timeout_sec=60)
    wrapped = result_future.result()
    assert wrapped is not None
    assert time.monotonic() - t_cancel < 30.0, "cancel took too long"
    assert wrapped.status == GoalStatus.STATUS_CANCELED
    result = wrapped.result
    last = feedback[-1][1]
    assert last.valid >= 1, f"no valid placement before cancelling ({last.trials} trials)"
    assert result.valid >= last.valid and result.trials >= last.trials
    assert result.success and result.best_plan_id and result.message.startswith("cancelled")
    assert result.makespans_deg[0] == pytest.approx(result.best_metrics.makespan_deg)
    assert list(result.makespans_deg) == sorted(result.makespans_deg)
    assert (Path(planner.plan_dir) / f"{result.best_plan_id}.npz").is_file()
    # feedback rate >= 2 Hz while the search ran
    times = [t for t, _ in feedback]
    gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
    assert len(times) >= 3, f"only {len(times)} feedback messages"
    assert max(gaps) < 0.75, f"feedback gaps {max(gaps):.2f} s"
    # the node accepts a new goal afterwards
    goal.valid_placements, goal.time_budget_s = 1, 30.0
    again = client.send_goal_async(goal)
    rclpy.spin_until_future_complete(ros_node, again, timeout_sec=20)
    assert again.result().accepted
    res = again.result().get_result_async()
    rclpy.spin_until_future_complete(ros_node, res, timeout_sec=90)
    assert res.result().status == GoalStatus.STATUS_SUCCEEDED and res.result().result.valid == 1
    client.destroy()


def test_latched_plan_and_markers_reach_a_late_subscriber(planner, ros_node):
    import rclpy
    from geometry_msgs.msg import TransformStamped
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from twinfit_interfaces.msg import Plan
    from visualization_msgs.msg import Marker, MarkerArray

    qos = QoSProfile(depth=16, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    got: dict[str, list] = {"plan": [], "markers": [], "frames": []}
    ros_node.create_subscription(Plan, "/twinfit/plan", got["plan"].append, qos)
    ros_node.create_subscription(MarkerArray, "/twinfit/markers", got["markers"].append, qos)
    ros_node.create_subscription(TransformStamped, "/twinfit/frames", got["frames"].append, qos)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and not (got["plan"] and got["markers"] and len(got["frames"]) >= 4):
        rclpy.spin_once(ros_node, timeout_sec=0.1)
    assert got["plan"] and got["plan"][-1].plan_id in _get_info(ros_node).plan_ids
    markers = got["markers"][-1].markers
    assert markers[0].action == Marker.DELETEALL
    parts = [m for m in markers if m.ns == "parts"]
    assert len(parts) == 2 and all(m.type == Marker.TRIANGLE_LIST and len(m.points) % 3 == 0 for m in parts)
    assert len(parts[0].points) > 0
    assert {m.type for m in markers if m.ns == "cell"} >= {Marker.CUBE, Marker.CYLINDER}
    children = {f.child_frame_id for f in got["frames"]}
    assert {"left_base_link", "right_base_link", "twinfit_static_part", "twinfit_moving_part"} <= children


def test_plan_free_flying_answers_within_its_budget_and_node_keeps_serving(planner, ros_node):
    from twinfit_interfaces.srv import PlanFreeFlying

    req = PlanFreeFlying.Request()
    req.assembly.name = "builtin"
    req.time_budget_s = 2.0
    req.seed = 1
    t0 = time.monotonic()
    resp = call_service(ros_node, PlanFreeFlying, "/twinfit/plan_free_flying", req, timeout=120,
                        resend_after=None)
    # the built-in bayonet needs far more than 2 s here: a partial result with a reason, not an error
    assert resp.message and "internal error" not in resp.message
    assert resp.planning_s <= 2.0 + 5.0 and resp.tree_size >= 1
    assert len(resp.relative_path.poses) >= 1  # the path found, or the partial one towards the goal
    if resp.success:
        assert resp.length_translation_m > 0
    else:
        # no path in the budget, or a path whose post-processing the budget cut short (said so)
        assert ((resp.message.startswith("no path found") and "from the goal" in resp.message)
                or (resp.message.startswith("path found") and "time budget cut short" in resp.message)
                or (resp.message.startswith("path found") and "the path is unchecked" in resp.message)), \
            resp.message
    assert time.monotonic() - t0 < 110
    req.time_budget_s = -1.0
    bad = call_service(ros_node, PlanFreeFlying, "/twinfit/plan_free_flying", req, timeout=30)
    assert not bad.success and "time_budget_s must be > 0" in bad.message
    assert "builtin" in _get_info(ros_node).assemblies


def test_request_meshes_inside_an_allowed_dir_are_planned(planner, ros_node):
    from twinfit_interfaces.srv import PlanFreeFlying

    req = PlanFreeFlying.Request()
    req.assembly.static_mesh = str(planner.meshes / "a.obj")
    req.assembly.moving_mesh = str(planner.meshes / "b.obj")
    req.assembly.scale = 0.001
    req.assembly.use_poses = True
    for pose in (req.assembly.static_pose, req.assembly.assembled_pose, req.assembly.goal_pose):
        pose.orientation.w = 1.0
    req.assembly.assembled_pose.position.z = 0.02  # apart: the "assembled" pose is free already
    req.assembly.goal_pose.position.z = 0.05
    req.time_budget_s = 5.0
    resp = call_service(ros_node, PlanFreeFlying, "/twinfit/plan_free_flying", req, timeout=60,
                        resend_after=None)
    assert resp.success, resp.message
    poses = resp.relative_path.poses
    assert poses[0].position.z == pytest.approx(0.02, abs=1e-6) and poses[-1].position.z == pytest.approx(0.05, abs=1e-6)
    assert "warning" not in resp.message
    # an open mesh is planned, and the loader's warning reaches the caller in the message
    (planner.meshes / "open.obj").write_text("v 0 0 0\nv 10 0 0\nv 0 10 0\nv 0 0 10\nf 1 3 2\nf 1 2 4\nf 1 4 3\n")
    req.assembly.static_mesh = str(planner.meshes / "open.obj")
    resp = call_service(ros_node, PlanFreeFlying, "/twinfit/plan_free_flying", req, timeout=60,
                        resend_after=None)
    assert "; warning: mesh" in resp.message and "open.obj is not watertight" in resp.message, resp.message
    req.assembly.use_poses = False  # meshes by path need their poses
    resp = call_service(ros_node, PlanFreeFlying, "/twinfit/plan_free_flying", req, timeout=30)
    assert not resp.success and "need assembled_pose and goal_pose" in resp.message


def _set_planner_parameter(ros_node, name: str, value: int | str) -> None:
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    req = SetParameters.Request()
    if isinstance(value, str):
        as_value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    else:
        as_value = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    req.parameters = [Parameter(name=name, value=as_value)]
    resp = call_service(ros_node, SetParameters, "/twinfit_planner/set_parameters", req, timeout=15)
    assert all(r.successful for r in resp.results), resp.results


@contextlib.contextmanager
def _free_flying_workers(ros_node, value: int):
    """The module's planner with ``free_flying_workers`` = ``value``, back to 1 afterwards."""
    _set_planner_parameter(ros_node, "free_flying_workers", value)
    try:
        yield
    finally:
        _set_planner_parameter(ros_node, "free_flying_workers", 1)


def test_plan_free_flying_with_two_searches_gives_the_winning_seeds_own_path(planner, ros_node):
    """The node runs threads, so its extra search is a fresh process that builds the engine from the
    disk cache; the answer is still exactly the winning seed's path alone (built-in seed 5: worker
    1's seed needs fewer iterations than worker 0's), which the message names."""
    import numpy as np
    from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly
    from twinfit_core.freeflying.geometry.engine import TightFitEngine
    from twinfit_core.freeflying.search.parallel import worker_seed
    from twinfit_interfaces.srv import PlanFreeFlying
    from twinfit_ros.plan_msgs import pose_from_msg

    req = PlanFreeFlying.Request()
    req.assembly.name = "builtin"
    req.time_budget_s = 60.0
    req.seed = 5
    with _free_flying_workers(ros_node, 2):
        resp = call_service(ros_node, PlanFreeFlying, "/twinfit/plan_free_flying", req, timeout=120,
                            resend_after=None)
    assert resp.success, resp.message
    assert f"2 searches: worker 1's, seed {worker_seed(5, 1)}" in resp.message, resp.message
    assert resp.searches == 2 and resp.result_seed == worker_seed(5, 1)
    assert "forkserver" in resp.message or "spawn" in resp.message, resp.message
    assembly = builtin_assembly()
    engine = TightFitEngine(assembly.static, assembly.moving, exact_depth="points")  # the node's default check
    alone = plan_free_flying(engine, assembly.q_start, assembly.q_goal,
                             PlannerConfig(seed=worker_seed(5, 1), time_budget_s=60.0))
    assert alone.success and resp.iterations == alone.iterations
    got = np.array([pose_from_msg(p) for p in resp.relative_path.poses])
    assert got.shape == alone.path.shape
    np.testing.assert_allclose(got, alone.path, atol=1e-12)
    req.seed = 1
    with _free_flying_workers(ros_node, 0):
        bad = call_service(ros_node, PlanFreeFlying, "/twinfit/plan_free_flying", req, timeout=30)
    assert not bad.success and "workers must be a positive integer" in bad.message, bad.message


def test_plan_free_flying_stops_at_its_iteration_budget(planner, ros_node):
    from twinfit_interfaces.srv import PlanFreeFlying

    req = PlanFreeFlying.Request()
    req.assembly.name = "builtin"
    req.time_budget_s = 60.0
    req.seed = 0
    req.max_iterations = 3  # the built-in seed 0 needs many more
    resp = call_service(ros_node, PlanFreeFlying, "/twinfit/plan_free_flying", req, timeout=120,
                        resend_after=None)
    assert not resp.success and resp.iterations == 3, (resp.iterations, resp.message)
    assert "iteration limit" in resp.message, resp.message
    assert resp.searches == 1 and resp.result_seed == 0


def test_plan_free_flying_by_point_depths_checks_and_reports_exact_point_depths(planner, ros_node):
    """``free_flying_depth: points`` (the default): the node's exact check measures depth by exact
    point-mesh distances, so the answer is the path the core planner gives with such an engine,
    with its depth (built-in seed 2's path touches); ``field`` plans with the fields'
    check; a bad value is a one-line error."""
    import numpy as np
    from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly
    from twinfit_core.freeflying.geometry.engine import TightFitEngine
    from twinfit_interfaces.srv import PlanFreeFlying
    from twinfit_ros.plan_msgs import pose_from_msg

    req = PlanFreeFlying.Request()
    req.assembly.name = "builtin"
    req.time_budget_s = 60.0
    req.seed = 2
    resp = call_service(ros_node, PlanFreeFlying, "/twinfit/plan_free_flying", req, timeout=120,
                        resend_after=None)
    try:
        _set_planner_parameter(ros_node, "free_flying_depth", "field")
        by_field = call_service(ros_node, PlanFreeFlying, "/twinfit/plan_free_flying", req, timeout=120,
                                resend_after=None)
        _set_planner_parameter(ros_node, "free_flying_depth", "coal")
        bad = call_service(ros_node, PlanFreeFlying, "/twinfit/plan_free_flying", req, timeout=30)
    finally:
        _set_planner_parameter(ros_node, "free_flying_depth", "points")
    assert not bad.success and "free_flying_depth must be one of field, points, got 'coal'" in bad.message
    assert resp.success, resp.message
    assembly = builtin_assembly()
    engine = TightFitEngine(assembly.static, assembly.moving, exact_depth="points")
    alone = plan_free_flying(engine, assembly.q_start, assembly.q_goal, PlannerConfig(seed=2, time_budget_s=60.0))
    assert alone.success and resp.iterations == alone.iterations
    # seed 2's path touches here (the measure matters); where another machine's rounding takes the
    # search elsewhere it may not, and the answer must still be the core planner's
    touches = alone.stats["max_penetration"] > 0.0
    assert resp.max_penetration_m == alone.stats["max_penetration"]
    got = np.array([pose_from_msg(p) for p in resp.relative_path.poses])
    assert got.shape == alone.path.shape
    np.testing.assert_allclose(got, alone.path, atol=1e-12)
    by_points = engine.penetration_exact(got)
    assert float(by_points[1:].max()) == pytest.approx(resp.max_penetration_m, abs=1e-8)
    field_engine = TightFitEngine(assembly.static, assembly.moving)
    alone_field = plan_free_flying(field_engine, assembly.q_start, assembly.q_goal,
                                   PlannerConfig(seed=2, time_budget_s=60.0))
    assert by_field.success and by_field.max_penetration_m == alone_field.stats["max_penetration"]
    if touches:
        assert by_field.max_penetration_m != resp.max_penetration_m  # the two measures differ here
