"""The workspace works end to end: an installed node serves a custom twinfit_interfaces service."""

from __future__ import annotations

import signal

from conftest import call_service
from twinfit_core import __version__
from twinfit_core.algorithms import ALGORITHMS


def test_planner_node_serves_get_info_and_stops_on_sigint(start_node, ros_node):
    from twinfit_interfaces.srv import GetInfo

    node = start_node("twinfit_ros", "planner_node")
    response = call_service(ros_node, GetInfo, "/twinfit/get_info", GetInfo.Request())
    assert response.version == __version__
    assert "builtin" in response.assemblies
    assert list(response.algorithms) == list(ALGORITHMS)
    assert {"single_cpw", "dual_cpw", "gpw"} <= set(response.algorithms)  # the paper's three
    assert node.alive()
    code = node.stop(signal.SIGINT)
    assert code == 0, f"planner_node exit code {code} on SIGINT; output:\n{node.output()}"
    assert "Traceback" not in node.output()


def test_sigint_during_a_search_ends_the_goal_and_the_node_cleanly(start_node, ros_node):
    # the executor spins on its own thread; on SIGINT the main thread winds down while it still
    # runs, so the running goal ends with its status published before the node exits
    import time

    import rclpy
    from action_msgs.msg import GoalStatus
    from rclpy.action import ActionClient
    from twinfit_interfaces.action import SearchPlacement

    node = start_node("twinfit_ros", "planner_node")
    client = ActionClient(ros_node, SearchPlacement, "/twinfit/search_placement")
    assert client.wait_for_server(timeout_sec=30)
    time.sleep(1.0)  # the server's response readers may match a little after (conftest.call_service)
    goal = SearchPlacement.Goal()
    goal.assembly.name = "builtin"
    goal.algorithm = "gpw"
    goal.valid_placements = 10_000  # never reached
    goal.time_budget_s = 110.0
    feedback: list = []
    send = client.send_goal_async(goal, feedback_callback=feedback.append)
    rclpy.spin_until_future_complete(ros_node, send, timeout_sec=20)
    handle = send.result()
    assert handle is not None and handle.accepted
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not feedback:
        rclpy.spin_once(ros_node, timeout_sec=0.1)
    assert feedback, "no feedback from the running search"
    result_future = handle.get_result_async()
    node.proc.send_signal(signal.SIGINT)
    rclpy.spin_until_future_complete(ros_node, result_future, timeout_sec=15)
    assert result_future.done(), f"no result after SIGINT; output:\n{node.output()}"
    assert result_future.result().status in (GoalStatus.STATUS_ABORTED, GoalStatus.STATUS_CANCELED)
    code = node.stop(signal.SIGINT, timeout=15)
    assert code == 0, f"planner_node exit code {code} on SIGINT; output:\n{node.output()}"
    assert "Traceback" not in node.output(), node.output()
    client.destroy()


def test_a_bad_free_flying_depth_stops_the_planner_at_start_with_one_line(start_node):
    node = start_node("twinfit_ros", "planner_node", "--ros-args", "-p", "free_flying_depth:=coal")
    code = node.proc.wait(timeout=60)
    assert code == 2, node.output()
    assert "free_flying_depth must be one of field, points, got 'coal'" in node.output()
    assert "Traceback" not in node.output()


def test_a_missing_execution_params_file_stops_the_planner_at_start_with_one_line(start_node, tmp_path):
    node = start_node("twinfit_ros", "planner_node", "--ros-args", "-p",
                      f"execution_params:={tmp_path / 'no-such.yaml'}")
    code = node.proc.wait(timeout=60)
    assert code == 2, node.output()
    assert "cannot read the execution parameters" in node.output() and "no-such.yaml" in node.output()
    assert "Traceback" not in node.output()


def test_plans_are_checked_against_the_operation_in_the_streamers_file(start_node, ros_node, tmp_path):
    """The planner reads the streamer's parameter file (``execution_params``): with R1's home there
    so low that its open gripper touches the table, no operation can start, so the planner refuses
    at once with the reason, stores nothing and keeps serving."""
    from conftest import REPO
    from twinfit_interfaces.srv import PlanAssembly

    text = (REPO / "config" / "execution.yaml").read_text()
    home = "home: [0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0, 0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0]"
    low = text.replace(home, "home: [0.0, -1.75, 2.72, -2.21, -1.5708, 0.0, 0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0]")
    assert low != text
    # and the streamer in a cell file of its own: the planner (built-in cell) warns at start
    cell = 'cell_config: ""                   # "" = built-in default cell; else e.g. config/cell.yaml'
    assert cell in low
    low = low.replace(cell, f"cell_config: {REPO / 'config' / 'cell.yaml'}")
    (tmp_path / "execution.yaml").write_text(low)
    plans = tmp_path / "plans"
    node = start_node("twinfit_ros", "planner_node", "--ros-args", "--params-file", str(REPO / "config" / "planner.yaml"),
                      "-p", f"registry_path:={REPO / 'config' / 'assemblies.yaml'}",
                      "-p", f"execution_params:={tmp_path / 'execution.yaml'}", "-p", f"plan_dir:={plans}",
                      "-p", "publish_markers:=false")
    req = PlanAssembly.Request()
    req.assembly.name = "builtin"
    req.algorithm = "gpw"
    req.time_budget_s = 30.0
    req.valid_placements = 1
    resp = call_service(ros_node, PlanAssembly, "/twinfit/plan_assembly", req, timeout=120, resend_after=None)
    assert not resp.success
    assert ("no plan of 'builtin' can be executed: the home configuration with open, empty grippers is in "
            "collision (left/") in resp.message and "with table)" in resp.message, resp.message
    assert not list(plans.glob("*.npz"))
    assert "plans are checked in another cell than they run in" in node.output()
    assert node.alive()
    code = node.stop(signal.SIGINT)
    assert code == 0 and "Traceback" not in node.output(), node.output()
