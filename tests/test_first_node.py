"""The workspace works end to end: an installed node serves a custom twinfit_interfaces service."""

from __future__ import annotations

import signal

from conftest import call_service
from twinfit_core import __version__


def test_planner_node_serves_get_info_and_stops_on_sigint(start_node, ros_node):
    from twinfit_interfaces.srv import GetInfo

    node = start_node("twinfit_ros", "planner_node")
    response = call_service(ros_node, GetInfo, "/twinfit/get_info", GetInfo.Request())
    assert response.version == __version__
    assert "builtin" in response.assemblies
    assert set(response.algorithms) == {"single_cpw", "dual_cpw", "gpw"}
    assert node.alive()
    code = node.stop(signal.SIGINT)
    assert code == 0, f"planner_node exit code {code} on SIGINT; output:\n{node.output()}"
    assert "Traceback" not in node.output()
