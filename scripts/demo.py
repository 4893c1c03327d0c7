#!/usr/bin/env python3
"""``make demo``: the whole twinfit suite on driver stubs, end to end.

1. starts the suite (planner, trajectory streamer, two fake UR5e drivers, two fake Robotiq 2F-85,
   recorder) as child processes, the recorder writing ``bags/demo-<UTC time>/rosbag``;
2. plans the built-in assembly with single-arm CPW-IK, dual CPW-IK and GPW-IK through
   ``/twinfit/plan_assembly``;
3. executes the GPW-IK plan through the ``/twinfit/execute_plan`` action on the stubs; the streamer
   moves the arms from home to the plan's start on a collision-free joint-space route (the straight
   line, or one arm at a time, via a ready pose, or a searched route) and refuses a plan for which
   none is free (or whose retreat collides): the demo then fails with the streamer's reason, or, with
   ``--replan N``, plans again with the next seed at most N times (the table names the seed of the
   executed plan);
4. stops the suite (the recorder closes the bag), checks the bag, prints a table and writes
   ``report.json`` and ``report.md`` next to the bag.

Exit code 0 on success; 1 with a one-line reason naming the stage that failed; 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from twinfit_core.algorithms import ALGORITHMS as ALGORITHM_NAMES
from twinfit_core.algorithms import LABELS

REPO = Path(__file__).resolve().parents[1]
ALGORITHMS = tuple((a, LABELS[a]) for a in ALGORITHM_NAMES)
EXECUTED_LAST = (*(a for a in ALGORITHM_NAMES if a != "gpw"), "gpw")  # every algorithm planned, GPW-IK executed


class StageError(Exception):
    """A demo stage failed; the message names it."""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="", help="output directory (default bags/demo-<UTC time>)")
    p.add_argument("--assembly", default="builtin")
    p.add_argument("--budget", type=float, default=20.0, help="placement-search budget per algorithm (s)")
    p.add_argument("--valid", type=int, default=3, help="valid placements per algorithm")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--replan", type=int, default=0,
                   help="plan the executed algorithm again with the next seed (at most N times) when the "
                        "streamer refuses its plan because a motion collides (default 0: the first plan)")
    p.add_argument("--speed-scale", type=float, default=1.0)
    p.add_argument("--suite", default="", help="suite file (default twinfit_bringup/config/suite_stubs.yaml)")
    p.add_argument("--algorithms", default=",".join(EXECUTED_LAST),
                   help="comma-separated; the last one's plan is executed (default: GPW-IK's)")
    p.add_argument("--execute-all", action="store_true",
                   help="execute every algorithm's plan, one after the other, in the same bag")
    p.add_argument("--no-collisions", action="store_true",
                   help="path-wise IK without collision checks (planner check_collisions:=false; debugging)")
    p.add_argument("--marker-triangles", type=int, default=0,
                   help="triangles per part in /twinfit/markers (0 = the planner's default)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from twinfit_core.bags import timestamped_dir

    out = Path(args.out) if args.out else timestamped_dir(REPO / "bags", "demo")
    if out.exists():
        print(f"demo: error: {out} already exists", file=sys.stderr)
        return 2
    out.mkdir(parents=True)
    try:
        report = run(args, out)
    except StageError as exc:
        print(f"demo: FAILED: {exc}", file=sys.stderr)
        print(f"demo: logs in {out / 'logs'}", file=sys.stderr)
        return 1
    print_report(report)
    return 0


def run(args: argparse.Namespace, out: Path) -> dict[str, Any]:
    import rclpy
    from rclpy.node import Node
    from twinfit_core.errors import InputError
    from twinfit_ros.suite import Suite, default_suite_file, load_suite

    os.environ.setdefault("TWINFIT_PLAN_DIR", str(out / "plans"))
    suite_file = Path(args.suite) if args.suite else default_suite_file()
    if suite_file is None:
        raise StageError("start: no suite file found (is the workspace built? run `make build`)")
    bag = out / "rosbag"
    try:
        specs = load_suite(suite_file)
        extra = {s.name: ["-p", f"output:={bag}"] for s in specs if s.role == "recorder"}
        planner_args = []
        if args.marker_triangles > 0:
            planner_args += ["-p", f"marker_max_triangles:={args.marker_triangles}"]
        if args.no_collisions:
            planner_args += ["-p", "check_collisions:=false"]
        extra.update({s.name: planner_args for s in specs if s.executable == "planner_node"})
        if args.no_collisions:  # the streamer's transfers are collision-checked with the cell model
            extra.update({s.name: ["-p", "check_collisions:=false"] for s in specs
                          if s.executable == "trajectory_streamer"})
        suite = Suite(specs, out / "logs", extra, env={"TWINFIT_PLAN_DIR": os.environ["TWINFIT_PLAN_DIR"]},
                      echo=sys.stdout)
        t0 = time.monotonic()
        suite.start()
    except InputError as exc:
        raise StageError(f"start: {exc}") from None
    report: dict[str, Any] = {"assembly": args.assembly, "seed": args.seed, "budget_s": args.budget,
                              "check_collisions": not args.no_collisions,
                              "bag": str(bag), "rows": []}
    rclpy.init()
    node = Node("twinfit_demo")
    try:
        rows = report["rows"]
        wait_for_suite(node, suite)
        algorithms = selected_algorithms(args.algorithms)
        executed = algorithms if args.execute_all else algorithms[-1:]
        for algorithm in algorithms:
            if algorithm in executed:
                rows.append(plan_and_execute(node, suite, args, algorithm))
            else:
                rows.append(plan(node, suite, args, algorithm, dict(ALGORITHMS)[algorithm]))
        report["total_s"] = time.monotonic() - t0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        codes = suite.stop()
        report["exit_codes"] = codes
    check_bag(bag, report)
    saved = {**report, "bag": bag.name}  # relative to the report's directory (it may be moved)
    (out / "report.json").write_text(json.dumps(_jsonable(saved), indent=2))
    (out / "report.md").write_text(markdown(saved))
    report["report_json"] = str(out / "report.json")
    report["report_md"] = str(out / "report.md")
    return report


def selected_algorithms(text: str) -> list[str]:
    names = [a.strip() for a in text.split(",") if a.strip()]
    unknown = [a for a in names if a not in dict(ALGORITHMS)]
    if unknown or not names:
        raise StageError(f"arguments: unknown algorithms {unknown}; choose from {', '.join(dict(ALGORITHMS))}")
    return names


def _check_alive(suite: Any, stage: str) -> None:
    dead = suite.exited()
    if dead:
        name, code = next(iter(dead.items()))
        raise StageError(f"{stage}: {name} exited with code {code} (log {suite.logs[name]})")


def wait_for_suite(node: Any, suite: Any, timeout: float = 60.0) -> None:
    from rclpy.action import ActionClient
    from twinfit_interfaces.action import ExecutePlan
    from twinfit_interfaces.srv import PlanAssembly

    client = node.create_client(PlanAssembly, "/twinfit/plan_assembly")
    action = ActionClient(node, ExecutePlan, "/twinfit/execute_plan")
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        _check_alive(suite, "start")
        if client.wait_for_service(timeout_sec=0.5) and action.wait_for_server(timeout_sec=0.5):
            break
    else:
        raise StageError(f"start: /twinfit/plan_assembly or /twinfit/execute_plan not up after {timeout:g} s")
    node.destroy_client(client)
    action.destroy()
    print("demo: suite is up", flush=True)


def _spin_until(node: Any, future: Any, suite: Any, stage: str, timeout: float) -> Any:
    import rclpy

    deadline = time.monotonic() + timeout
    while not future.done():
        if time.monotonic() > deadline:
            raise StageError(f"{stage}: no answer within {timeout:g} s")
        _check_alive(suite, stage)
        rclpy.spin_once(node, timeout_sec=0.1)
    return future.result()


def plan_and_execute(node: Any, suite: Any, args: argparse.Namespace, algorithm: str) -> dict[str, Any]:
    """Plan ``algorithm`` and execute its plan; with ``--replan N``, re-plan with the next seed (at
    most N times) while the streamer refuses the plan because a transfer/retreat motion collides."""
    label = dict(ALGORITHMS)[algorithm]
    for attempt in range(max(args.replan, 0) + 1):
        seed = args.seed + attempt
        row = plan(node, suite, args, algorithm, label if attempt == 0 else f"{label} (seed {seed})", seed)
        try:
            row.update(execute(node, suite, row["plan_id"], args.speed_scale))
            return row
        except StageError as exc:
            if attempt >= args.replan or "refused:" not in str(exc) or "motion collides" not in str(exc):
                if "refused:" in str(exc) and "motion collides" in str(exc):
                    raise StageError(f"{exc} (seed {seed}; try --replan N to plan again with the next seeds)"
                                     ) from None
                raise
            print(f"demo: {exc}; planning again with seed {seed + 1}", flush=True)
    raise AssertionError("unreachable")


def plan(node: Any, suite: Any, args: argparse.Namespace, algorithm: str, label: str,
         seed: int | None = None) -> dict[str, Any]:
    from twinfit_interfaces.srv import PlanAssembly

    stage = f"plan {label}"
    print(f"demo: planning with {label} (budget {args.budget:g} s) ...", flush=True)
    req = PlanAssembly.Request()
    req.assembly.name = args.assembly
    req.algorithm = algorithm
    req.time_budget_s = float(args.budget)
    req.valid_placements = int(args.valid)
    req.seed = int(args.seed if seed is None else seed)
    client = node.create_client(PlanAssembly, "/twinfit/plan_assembly")
    t0 = time.monotonic()
    resp = _spin_until(node, client.call_async(req), suite, stage, timeout=args.budget + 300.0)
    wall = time.monotonic() - t0
    node.destroy_client(client)
    if not resp.success:
        raise StageError(f"{stage}: {resp.message}")
    m = resp.plan.metrics
    return {"algorithm": algorithm, "label": label, "seed": int(req.seed), "plan_id": resp.plan.plan_id,
            "trials": int(m.trials),
            "valid": int(m.valid), "makespan_deg": float(m.makespan_deg), "path_error_m": float(m.path_error_m),
            "planning_s": float(m.planning_s), "call_s": wall, "execution_s": math.nan}


def execute(node: Any, suite: Any, plan_id: str, speed_scale: float) -> dict[str, Any]:
    from rclpy.action import ActionClient
    from twinfit_interfaces.action import ExecutePlan

    stage = f"execute plan {plan_id}"
    print(f"demo: executing plan {plan_id} on the driver stubs ...", flush=True)
    client = ActionClient(node, ExecutePlan, "/twinfit/execute_plan")
    goal = ExecutePlan.Goal()
    goal.plan_id = plan_id
    goal.speed_scale = float(speed_scale)
    phases: list[str] = []

    def on_feedback(msg: Any) -> None:
        if not phases or phases[-1] != msg.feedback.phase:
            phases.append(msg.feedback.phase)
            print(f"demo:   phase {msg.feedback.phase}", flush=True)

    t0 = time.monotonic()
    handle = _spin_until(node, client.send_goal_async(goal, feedback_callback=on_feedback), suite, stage, 30.0)
    if handle is None or not handle.accepted:
        raise StageError(f"{stage}: the goal was rejected")
    wrapped = _spin_until(node, handle.get_result_async(), suite, stage, timeout=240.0)
    wall = time.monotonic() - t0
    client.destroy()
    result = wrapped.result
    if not result.success:
        raise StageError(f"{stage}: {result.reason}")
    return {"execution_s": float(result.execution_s), "execution_wall_s": wall,
            "final_error_rad": float(result.final_error_rad), "phases": phases}


def check_bag(bag: Path, report: dict[str, Any]) -> None:
    from twinfit_core.bags import bag_info
    from twinfit_core.errors import InputError

    try:
        info = bag_info(bag)
    except InputError as exc:
        raise StageError(f"record: {exc}") from None
    counts = {t: v["count"] for t, v in info["topics"].items()}
    report["bag_topics"] = counts
    for topic in ("/twinfit/plan", "/joint_states"):
        if not counts.get(topic):
            raise StageError(f"record: the bag {bag} has no {topic} messages")


def _fmt(v: Any, digits: int = 2) -> str:
    if isinstance(v, float):
        return "-" if not math.isfinite(v) else f"{v:.{digits}f}"
    return str(v)


def table_rows(report: dict[str, Any]) -> list[list[str]]:
    rows = [["algorithm", "trials/valid", "makespan (deg)", "path error (mm)", "planning (s)", "execution (s)"]]
    for r in report["rows"]:
        rows.append([r["label"], f"{r['trials']}/{r['valid']}", _fmt(r["makespan_deg"], 1),
                     _fmt(r["path_error_m"] * 1e3, 3), _fmt(r["planning_s"]), _fmt(r["execution_s"])])
    return rows


def markdown(report: dict[str, Any]) -> str:
    rows = table_rows(report)
    lines = [f"# twinfit demo: assembly `{report['assembly']}`, seed {report['seed']}"
             + ("" if report.get("check_collisions", True) else " (collision checks OFF)"), "",
             "| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    lines += ["", f"Bag: `{report['bag']}`", ""]
    lines += [f"- `{t}`: {n} messages" for t, n in sorted(report.get("bag_topics", {}).items())]
    return "\n".join(lines) + "\n"


def print_report(report: dict[str, Any]) -> None:
    rows = table_rows(report)
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for k, r in enumerate(rows):
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))
        if k == 0:
            print("  ".join("-" * w for w in widths))
    print(f"\nbag:    {report['bag']}")
    print(f"report: {report['report_json']}\n        {report['report_md']}")
    print(f"total:  {report.get('total_s', math.nan):.1f} s")
    run_dir = Path(report["bag"]).parent
    with_slash = f"{run_dir.relative_to(Path.cwd()) if run_dir.is_relative_to(Path.cwd()) else run_dir}/"
    print(f"view:   twinfit view {with_slash}   (the plan and the executed motion in the browser)")


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


if __name__ == "__main__":
    sys.exit(main())
