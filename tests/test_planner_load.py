"""The planner node under load and with a damaged plan store (real node in a subprocess).

While a long plan runs (a placement search that cannot reach its target before its budget), 20
clients ask to plan at once: past one running and ``max_queued_requests`` waiting requests each is
refused at once with "busy" (a retry of the running request too), while get_info, compute_ik and
the parameter services keep answering. A dangling link, a truncated and an empty file in the plan
store are skipped with a warning; a custom assembly name that is a path is refused.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, NodeProcess, call_service

CLIENTS = 20
LONG_BUDGET_S = 30.0
BUSY_BOUND_S = 15.0  # a refusal, resent once after 5 s if DDS dropped it, far within the long plan
GET_INFO_BOUND_S = 5.0


def _planner(tmp: Path, plan_dir: Path, *extra: str) -> NodeProcess:
    return NodeProcess(
        "twinfit_ros", "planner_node",
        ["--ros-args", "--params-file", str(REPO / "config" / "planner.yaml"),
         "-p", f"registry_path:={REPO / 'config' / 'assemblies.yaml'}",
         "-p", f"execution_params:={REPO / 'config' / 'execution.yaml'}", "-p", f"plan_dir:={plan_dir}",
         "-p", "publish_markers:=false", *extra],
        tmp)


def _request(seed: int, valid: int, budget: float):
    from twinfit_interfaces.srv import PlanAssembly

    req = PlanAssembly.Request()
    req.assembly.name = "builtin"
    req.algorithm, req.objective = "gpw", ""
    req.time_budget_s, req.valid_placements, req.seed = budget, valid, seed
    return req


class Calls:
    """Asynchronous calls of one node's clients, with send and answer times (monotonic s)."""

    def __init__(self, node) -> None:
        self.node = node
        self.pending: list[dict] = []

    def send(self, client, request, tag: str, resend_after: float | None = 5.0) -> dict:
        call = {"client": client, "request": request, "tag": tag, "sent": time.monotonic(), "done": None,
                "futures": [client.call_async(request)], "resend_after": resend_after}
        self.pending.append(call)
        return call

    def spin(self, until, timeout: float) -> None:
        import rclpy

        deadline = time.monotonic() + timeout
        while not until() and time.monotonic() < deadline:
            rclpy.spin_once(self.node, timeout_sec=0.02)
            now = time.monotonic()
            for call in self.pending:
                if call["done"] is None:
                    done = [f for f in call["futures"] if f.done()]
                    if done:
                        call["done"], call["result"] = now, done[0].result()
                    elif (call["resend_after"] is not None and len(call["futures"]) == 1
                          and now - call["sent"] > call["resend_after"]):
                        call["futures"].append(call["client"].call_async(call["request"]))


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.array(values), q))


def test_a_full_queue_refuses_at_once_and_quick_services_answer_during_planning(ros_node, tmp_path):
    from rcl_interfaces.srv import GetParameters
    from twinfit_interfaces.srv import ComputeIK, GetInfo, PlanAssembly

    planner = _planner(tmp_path, tmp_path / "plans", "-p", "max_queued_requests:=1")
    try:
        call_service(ros_node, GetInfo, "/twinfit/get_info", GetInfo.Request(), timeout=60)
        plan_clients = [ros_node.create_client(PlanAssembly, "/twinfit/plan_assembly") for _ in range(CLIENTS + 2)]
        info_client = ros_node.create_client(GetInfo, "/twinfit/get_info")
        ik_client = ros_node.create_client(ComputeIK, "/twinfit/compute_ik")
        param_client = ros_node.create_client(GetParameters, "/twinfit_planner/get_parameters")
        for c in (*plan_clients, info_client, ik_client, param_client):
            assert c.wait_for_service(timeout_sec=30)
        time.sleep(1.0)  # let the servers match every client's response reader
        calls = Calls(ros_node)
        # the long plan: 1000 valid placements cannot be found, so it searches for its whole budget
        long_request = _request(seed=21, valid=1000, budget=LONG_BUDGET_S)
        long = calls.send(plan_clients[0], long_request, "long", resend_after=None)
        calls.spin(lambda: False, 2.0)  # it reaches the worker first
        queued = calls.send(plan_clients[1], _request(seed=22, valid=1, budget=20.0), "queued", resend_after=None)
        calls.spin(lambda: False, 1.0)
        t_burst = time.monotonic()
        burst = [calls.send(plan_clients[2 + i],
                            long_request if i % 5 == 0 else _request(seed=100 + i, valid=1, budget=20.0), f"c{i}")
                 for i in range(CLIENTS)]
        calls.spin(lambda: all(c["done"] is not None for c in burst), 60.0)
        assert all(c["done"] is not None for c in burst), "some plan requests got no answer"
        busy_latency = [c["done"] - c["sent"] for c in burst]
        for c in burst:
            assert not c["result"].success and c["result"].message.startswith("busy"), c["result"].message
        assert long["done"] is None, "the long plan ended before the burst was answered"
        assert max(busy_latency) < BUSY_BOUND_S
        duplicates = [c for i, c in enumerate(burst) if i % 5 == 0]
        assert all("same request" in c["result"].message for c in duplicates)

        # quick services while the long plan runs
        info_latency: list[float] = []
        ik = ComputeIK.Request()
        ik.arm, ik.flange = "left", True
        ik.pose.position.x, ik.pose.position.y, ik.pose.position.z = 0.3, 0.2, 0.4
        ik.pose.orientation.x, ik.pose.orientation.w = 1.0, 0.0
        ik_call = calls.send(ik_client, ik, "ik")
        param_call = calls.send(param_client, GetParameters.Request(names=["max_queued_requests"]), "param")
        while long["done"] is None and len(info_latency) < 60:
            c = calls.send(info_client, GetInfo.Request(), "info")
            calls.spin(lambda c=c: c["done"] is not None, 30.0)
            assert c["done"] is not None, "get_info did not answer during planning"
            if long["done"] is None:
                info_latency.append(c["done"] - c["sent"])
            calls.spin(lambda: False, 0.1)
        calls.spin(lambda: ik_call["done"] is not None and param_call["done"] is not None, 30.0)
        assert ik_call["result"].success and len(ik_call["result"].solutions) >= 1
        assert param_call["result"].values[0].integer_value == 1
        assert len(info_latency) >= 10, f"only {len(info_latency)} get_info calls while planning"
        assert max(info_latency) < GET_INFO_BOUND_S
        print(f"\nbusy refusals of {CLIENTS} concurrent plan requests: p50 {_percentile(busy_latency, 50) * 1e3:.0f} ms, "
              f"p99 {_percentile(busy_latency, 99) * 1e3:.0f} ms, all answered "
              f"{max(c['done'] for c in burst) - t_burst:.2f} s after the burst")
        print(f"get_info during planning ({len(info_latency)} calls): p50 {_percentile(info_latency, 50) * 1e3:.1f} ms, "
              f"p99 {_percentile(info_latency, 99) * 1e3:.1f} ms, max {max(info_latency) * 1e3:.1f} ms")

        calls.spin(lambda: long["done"] is not None and queued["done"] is not None, LONG_BUDGET_S + 120.0)
        assert long["done"] is not None and long["result"].success, long.get("result")
        assert queued["done"] is not None and queued["result"].success, queued.get("result")
        again = call_service(ros_node, PlanAssembly, "/twinfit/plan_assembly", _request(seed=23, valid=1, budget=20.0),
                             timeout=120, resend_after=None)
        assert again.success, again.message  # the queue frees again
    finally:
        assert planner.stop(signal.SIGINT, timeout=30) == 0, planner.output()
    assert "Traceback" not in planner.output()


def _valid_plan_file(path: Path) -> str:
    from twinfit_core.plan import AssemblyPlan

    jp = np.zeros((3, 12))
    jp[:, 0] = [0.0, 0.1, 0.2]
    plan = AssemblyPlan(plan_id="", assembly="builtin", algorithm="gpw", objective="minmax", joint_path=jp,
                        relative_path=np.repeat(np.eye(4)[None], 3, axis=0), static_pose=np.eye(4),
                        moving_pose=np.eye(4), left_grasp=np.eye(4), right_grasp=np.eye(4))
    plan.save(path / f"{plan.plan_id}.npz")
    return plan.plan_id


def test_a_damaged_plan_store_and_a_path_as_assembly_name_never_take_the_node_down(ros_node, tmp_path):
    from twinfit_interfaces.srv import GetInfo, PlanFreeFlying

    plans = tmp_path / "plans"
    plans.mkdir()
    good = _valid_plan_file(plans)
    os.symlink(tmp_path / "gone.npz", plans / "dangling.npz")
    whole = (plans / f"{good}.npz").read_bytes()
    (plans / "truncated.npz").write_bytes(whole[: len(whole) // 2])
    (plans / "empty.npz").write_bytes(b"")
    (plans / "folder.npz").mkdir()
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    for name in ("a.obj", "b.obj"):
        (meshes / name).write_text("v 0 0 0\nv 10 0 0\nv 0 10 0\nv 0 0 10\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    planner = _planner(tmp_path, plans, "-p", f"allowed_mesh_dirs:=[{meshes}]")
    try:
        for _ in range(2):  # warned once, answered every time
            info = call_service(ros_node, GetInfo, "/twinfit/get_info", GetInfo.Request(), timeout=60)
            assert list(info.plan_ids) == [good]
        req = PlanFreeFlying.Request()
        req.assembly.static_mesh, req.assembly.moving_mesh = str(meshes / "a.obj"), str(meshes / "b.obj")
        req.time_budget_s = 5.0
        for name in ("../../evil", "/tmp/evil", "a/b", "..", "x" * 65):
            req.assembly.name = name
            resp = call_service(ros_node, PlanFreeFlying, "/twinfit/plan_free_flying", req, timeout=30)
            assert not resp.success and "assembly.name" in resp.message and "not a valid id" in resp.message, \
                resp.message
        assert planner.alive()
    finally:
        assert planner.stop(signal.SIGINT, timeout=30) == 0, planner.output()
    out = planner.output()
    assert "Traceback" not in out
    for name, reason in (("dangling.npz", "dangling link"), ("truncated.npz", "truncated"),
                         ("empty.npz", "empty file"), ("folder.npz", "not a regular file")):
        assert out.count(f"skipping {name} ({reason}") == 1, out


@pytest.mark.parametrize("plan_id", ["../secret", "/tmp/secret", "a/b", "..", "", "a.b", "x" * 65, "a\0b"])
def test_plan_ids_that_could_name_another_file_are_refused_before_any_file_access(tmp_path, plan_id):
    from twinfit_core.errors import InputError
    from twinfit_core.plan_store import PlanStore

    secret = _valid_plan_file(tmp_path)
    (tmp_path / f"{secret}.npz").rename(tmp_path / "secret.npz")
    store = PlanStore(tmp_path / "store")
    with pytest.raises(InputError, match="not a valid id"):
        store.load(plan_id)
    with pytest.raises(InputError, match="not a valid id"):
        store.path(plan_id)
