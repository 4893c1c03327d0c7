"""The common main() of the simple nodes: init, spin until Ctrl-C/shutdown, clean up."""

from __future__ import annotations

from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node


def spin_node(make_node: Callable[[], Node], args: list[str] | None = None, threads: int = 0) -> None:
    """Run one node; ``threads`` > 0 spins it on a MultiThreadedExecutor with that many threads."""
    from twinfit_core.errors import TwinfitError

    rclpy.init(args=args)
    try:
        node = make_node()
    except TwinfitError as exc:  # bad configuration: say what, no traceback
        print(f"{getattr(make_node, '__name__', 'node')}: error: {exc}", flush=True)
        rclpy.try_shutdown()
        raise SystemExit(2) from None
    try:
        if threads > 0:
            executor = MultiThreadedExecutor(num_threads=threads)
            executor.add_node(node)
            executor.spin()
        else:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
