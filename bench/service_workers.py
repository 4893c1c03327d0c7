"""/twinfit/plan_free_flying through a real planner node, with 1 and with 2 searches at once.

Starts the installed planner node (``config/planner.yaml``, the repository's registry), then for
each ``free_flying_workers`` value and seed calls the service with a 60 s budget and records what
the answer says (success, planning time, iterations, depth, the winning worker from the message)
and the wall time of the call. The node runs threads, so its extra searches start from a fresh
interpreter and build the engine from the disk cache (:mod:`twinfit_core.freeflying.parallel`).

    source ./env.sh
    python bench/service_workers.py --assembly abc --seeds 5 --json bench/records/service-abc.json

With ``--max-iterations N`` every search does a fixed amount of work: the node's planning times
then compare with ``twinfit bench freeflying --assemblies abc_light@0.1 --max-iterations N``
(the same searches in a script; the registry's ``abc`` is the dataset's abc_light at 0.1).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def start_planner(log: Path) -> subprocess.Popen:
    exe = REPO / "ros2_ws" / "install" / "twinfit_ros" / "lib" / "twinfit_ros" / "planner_node"
    args = [sys.executable, str(exe), "--ros-args", "--params-file", str(REPO / "config" / "planner.yaml"),
            "-p", f"registry_path:={REPO / 'config' / 'assemblies.yaml'}", "-p", "max_time_budget_s:=600.0"]
    return subprocess.Popen(args, stdout=log.open("w"), stderr=subprocess.STDOUT, start_new_session=True)


def call(node, client, request, timeout: float):
    import rclpy

    future = client.call_async(request)
    end = time.monotonic() + timeout
    while not future.done() and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    if not future.done():
        raise SystemExit(f"no answer within {timeout} s")
    return future.result()


def set_workers(node, n: int) -> None:
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    client = node.create_client(SetParameters, "/twinfit_planner/set_parameters")
    client.wait_for_service(timeout_sec=30)
    req = SetParameters.Request(parameters=[Parameter(
        name="free_flying_workers", value=ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=n))])
    resp = call(node, client, req, 30)
    if not all(r.successful for r in resp.results):
        raise SystemExit(f"could not set free_flying_workers: {resp.results}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--assembly", default="abc", help="a registry name (config/assemblies.yaml)")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--budget", type=float, default=60.0)
    parser.add_argument("--max-iterations", type=int, default=0, metavar="N",
                        help="also stop each search after N iterations (0: the budget only); with the same N, "
                             "`twinfit bench freeflying --assemblies abc_light@0.1 --max-iterations N` runs "
                             "the same searches outside ROS, so their times compare the node with a script")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    import rclpy
    from twinfit_interfaces.srv import PlanFreeFlying

    log = Path("/tmp") / f"twinfit-service-bench-{os.getpid()}.log"
    planner = start_planner(log)
    rclpy.init()
    node = rclpy.create_node("twinfit_service_bench")
    client = node.create_client(PlanFreeFlying, "/twinfit/plan_free_flying")
    rows = []
    try:
        if not client.wait_for_service(timeout_sec=60):
            raise SystemExit(f"no planner service (log: {log})")
        print(f"{'workers':>7} {'seed':>4} {'ok':>3} {'planning s':>10} {'call s':>7} {'iterations':>10} "
              f"{'depth':>9}  winner")
        for workers in args.workers:
            set_workers(node, workers)
            for seed in range(args.seeds):
                req = PlanFreeFlying.Request(time_budget_s=args.budget, seed=seed, max_iterations=args.max_iterations)
                req.assembly.name = args.assembly
                t0 = time.monotonic()
                resp = call(node, client, req, args.budget * 3 + 120)
                wall = time.monotonic() - t0
                winner = resp.message.split("[", 1)[1].rstrip("]") if "[" in resp.message else "worker 0 (alone)"
                row = {"assembly": args.assembly, "workers": workers, "seed": seed, "success": bool(resp.success),
                       "planning_s": resp.planning_s, "call_s": wall, "iterations": resp.iterations,
                       "tree_size": resp.tree_size, "poses": len(resp.relative_path.poses),
                       "max_penetration_m": resp.max_penetration_m, "message": resp.message}
                rows.append(row)
                print(f"{workers:>7} {seed:>4} {'yes' if resp.success else 'no':>3} {resp.planning_s:>10.1f} "
                      f"{wall:>7.1f} {resp.iterations:>10} {resp.max_penetration_m:>9.6f}  {winner}", flush=True)
    finally:
        node.destroy_node()
        rclpy.shutdown()
        planner.send_signal(signal.SIGINT)
        planner.wait(30)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"budget_s": args.budget, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
