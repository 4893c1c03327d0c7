"""twinfit planner node: serves /twinfit/get_info (more services land with the node-suite issue)."""

from __future__ import annotations

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from twinfit_core import __version__
from twinfit_interfaces.srv import GetInfo

ALGORITHMS = ("single_cpw", "dual_cpw", "gpw")


class PlannerNode(Node):
    def __init__(self) -> None:
        super().__init__("twinfit_planner")
        self.declare_parameter("assemblies", ["builtin"])
        self.create_service(GetInfo, "/twinfit/get_info", self.on_get_info)
        self.get_logger().info("twinfit planner ready")

    def on_get_info(self, _request: GetInfo.Request, response: GetInfo.Response) -> GetInfo.Response:
        response.version = __version__
        response.assemblies = list(self.get_parameter("assemblies").value)
        response.algorithms = list(ALGORITHMS)
        response.plan_ids = []
        return response


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    node = PlannerNode()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
