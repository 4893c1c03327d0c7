"""The common main() of the nodes: init, spin until Ctrl-C/shutdown, clean up.

:func:`spin_node` is for nodes that may simply end. :func:`spin_node_until_exit` is for a node that
must act before it ends (the trajectory streamer stops the arms): rclpy's own SIGINT/SIGTERM
handlers would shut the context down at once, after which nothing can be published; here the
signals and an executor that ends by an exception in a callback only ask the node to finish
(``on_exit(node, reason)``, which returns when it is done), and the context is shut down after.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node


def _make(make_node: Callable[[], Node]) -> Node:
    """The node; a bad configuration ends the process with one line and exit 2 (no traceback)."""
    from twinfit_core.errors import TwinfitError

    try:
        return make_node()
    except TwinfitError as exc:
        print(f"{getattr(make_node, '__name__', 'node')}: error: {exc}", flush=True)
        rclpy.try_shutdown()
        raise SystemExit(2) from None


def spin_node(make_node: Callable[[], Node], args: list[str] | None = None, threads: int = 0) -> None:
    """Run one node; ``threads`` > 0 spins it on a MultiThreadedExecutor with that many threads."""
    rclpy.init(args=args)
    node = _make(make_node)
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


def spin_node_until_exit(make_node: Callable[[], Node], on_exit: Callable[[Node, str], None],
                         args: list[str] | None = None, threads: int = 4) -> None:
    """Run one node on a MultiThreadedExecutor until SIGINT, SIGTERM or an exception escapes the
    executor (a callback raised); then ``on_exit(node, reason)`` runs while the executor (if it
    still runs) keeps serving the node, and only then is the node destroyed and rclpy shut down."""
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = _make(make_node)
    reasons: list[str] = []
    executor = MultiThreadedExecutor(num_threads=threads)
    executor.add_node(node)

    def spin() -> None:
        try:
            executor.spin()
        except ExternalShutdownException:
            pass
        except Exception as exc:  # noqa: BLE001 - a callback raised: the node must still finish safely
            reasons.append(f"a callback raised {type(exc).__name__}: {exc}")

    def on_signal(signum: int, _frame) -> None:
        reasons.append(f"the node received {signal.Signals(signum).name}")

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    spinner = threading.Thread(target=spin, name="executor", daemon=True)
    spinner.start()
    try:
        while not reasons and spinner.is_alive():
            time.sleep(0.05)
        on_exit(node, reasons[0] if reasons else "the executor ended")
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        rclpy.try_shutdown()
