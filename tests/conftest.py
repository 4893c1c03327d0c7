"""System-test fixtures: ROS isolation and nodes started as real subprocesses.

Every pytest session gets its own ROS_DOMAIN_ID (derived from the pid, so parallel
runs on one machine do not see each other) and localhost-only discovery. Nodes are
started with :func:`start_node` (the installed console script, exactly what
``ros2 run <pkg> <exe>`` would run) and stopped with SIGINT at the end of the test.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
INSTALL = REPO / "ros2_ws" / "install"
DATASETS = Path(os.environ.get("TWINFIT_DATASETS", REPO.parent / "shared" / "datasets" / "tight-assemblies"))

# Isolate this test session before anything imports rclpy.
os.environ["ROS_DOMAIN_ID"] = str(os.environ.get("TWINFIT_TEST_DOMAIN_ID", 1 + os.getpid() % 200))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")


def executable(package: str, name: str) -> Path:
    """Path of an installed node (what `ros2 run package name` finds)."""
    path = INSTALL / package / "lib" / package / name
    if not path.exists():
        pytest.fail(f"{path} is not installed: run `make build`")
    return path


class NodeProcess:
    """A node running in a subprocess, its output collected in a log file."""

    def __init__(self, package: str, name: str, args: list[str], log_dir: Path,
                 env: dict[str, str] | None = None) -> None:
        self.name = name
        self.log_path = log_dir / f"{name}-{time.monotonic_ns()}.log"
        self._log = open(self.log_path, "w")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, str(executable(package, name)), *args],
            stdout=self._log, stderr=subprocess.STDOUT, env={**os.environ, **(env or {})},
            start_new_session=True,
        )

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        """Send ``sig`` and wait; kill after ``timeout``. Returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self._log.close()
        return self.proc.returncode


@pytest.fixture
def start_node(tmp_path: Path) -> Iterator[Callable[..., NodeProcess]]:
    """``start_node(package, executable, *ros_args, env=None)``; all are stopped after the test."""
    started: list[NodeProcess] = []

    def _start(package: str, name: str, *args: str, env: dict[str, str] | None = None) -> NodeProcess:
        node = NodeProcess(package, name, list(args), tmp_path, env)
        started.append(node)
        return node

    yield _start
    for node in reversed(started):
        node.stop()


@pytest.fixture
def ros_node() -> Iterator[object]:
    """An rclpy node in this (test) process, for clients and subscriptions."""
    import rclpy
    from rclpy.node import Node

    rclpy.init()
    node = Node(f"twinfit_test_{os.getpid()}")
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.shutdown()


def call_service(node, srv_type, name: str, request, timeout: float = 30.0,
                 resend_after: float | None = 5.0):
    """Call a service synchronously from a test; fails the test on timeout.

    DDS discovery is asymmetric: ``wait_for_service`` can return before the server has
    matched this client's response reader, and rmw_fastrtps then drops the response after
    waiting 100 ms. On a loaded machine that happens to a call made right after a node
    starts, so a request that gets no answer within
    ``resend_after`` seconds is sent again (the first answer wins). Pass
    ``resend_after=None`` for long, non-idempotent work (planning), which outlasts discovery.
    """
    import rclpy

    client = node.create_client(srv_type, name)
    try:
        if not client.wait_for_service(timeout_sec=timeout):
            pytest.fail(f"service {name} not available after {timeout} s")
        deadline = time.monotonic() + timeout
        futures = [client.call_async(request)]
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                pytest.fail(f"service {name} did not answer within {timeout} s ({len(futures)} requests sent)")
            wait = left if resend_after is None else min(left, resend_after)
            end = time.monotonic() + wait
            while time.monotonic() < end and not any(f.done() for f in futures):
                rclpy.spin_once(node, timeout_sec=min(0.1, max(0.0, end - time.monotonic())))
            done = [f for f in futures if f.done()]
            if done:
                return done[0].result()
            if resend_after is not None and time.monotonic() < deadline:
                print(f"[call_service] no answer from {name} after {resend_after} s: sending again", file=sys.stderr)
                futures.append(client.call_async(request))
    finally:
        node.destroy_client(client)
