#!/usr/bin/env python3
"""How many valid placements of the built-in assembly the trajectory streamer would execute.

Searches ``--valid`` valid placements (path-wise IK with the planner's collision model: grippers
fitted to the parts) on the stored built-in path, then builds the streamer's operation for each
one's joint path exactly as the streamer does (start at home, default cell, collision checks of
every transfer/approach against ``CellCollisionWorld``, the release pose, retreat and return with R1
holding the assembled pair, ``pipeline.after_release_world``) and counts the refusals by reason;
``--without-parts`` checks the retreat and return without the parts (the check before that).
It also reports what :func:`twinfit_core.pipeline.execution_problem` (the planner's own
executability check) says about each, so planner and execution can be compared one to one.

    PYTHONPATH=ros2_ws/src/twinfit_core .venv/bin/python scripts/measure_executable.py --valid 60
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--valid", type=int, default=60)
    p.add_argument("--algorithm", default="gpw")
    p.add_argument("--budget", type=float, default=300.0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default="", help="write the per-placement outcomes here")
    p.add_argument("--seeds", type=int, default=0, help="plan_assembly for this many seeds instead")
    p.add_argument("--without-parts", action="store_true", help="retreat/return checked without the parts")
    args = p.parse_args()
    if args.seeds:
        return per_seed(args)

    from twinfit_core import pipeline
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.collision.world import CellCollisionWorld
    from twinfit_core.errors import TwinfitError
    from twinfit_core.execution.operation import build_operation
    from twinfit_core.execution.timing import ur5e_limits
    from twinfit_core.freeflying import path_io
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly
    from twinfit_core.pathwise.placement import PlacementSearch, SearchConfig, default_workers
    from twinfit_core.pathwise.problem import PathwiseConfig

    cell = default_cell_config()
    assembly = builtin_assembly()
    relative_path = path_io.read_path(REPO / "config" / "paths" / "builtin.csv")[0]
    problem = pipeline.build_problem(assembly, relative_path, cell)
    config = SearchConfig(algorithm=args.algorithm,
                          pathwise=PathwiseConfig(objective=pipeline.default_objective(args.algorithm)),
                          valid_target=args.valid, time_budget_s=args.budget, seed=args.seed,
                          workers=args.workers or default_workers(),
                          objective=pipeline.default_objective(args.algorithm))
    t0 = time.perf_counter()
    search = PlacementSearch(problem, config, world_factory=pipeline.fitted_world).run()
    t_search = time.perf_counter() - t0
    limits = ur5e_limits(velocity=cell.limits.velocity[0], acceleration=cell.limits.acceleration[0],
                         jerk=cell.limits.jerk[0])
    world = CellCollisionWorld(cell)
    held = None if args.without_parts else pipeline.after_release_world(
        cell, problem.static_part, problem.moving_part, problem.left_grasp, problem.relative_path[-1])
    check = getattr(pipeline, "execution_problem", None)
    outcomes = []
    reasons: Counter[str] = Counter()
    t_ops = c_ops = 0.0
    ok_without = 0
    for vp in search.placements:
        path = vp.result.joint_path
        t1, c1 = time.perf_counter(), time.process_time()
        try:
            build_operation(path, limits, cell=cell, collision_free=world.check_edges,
                            collision_free_after_release=None if held is None else held.check_edges)
            reason = ""
        except TwinfitError as exc:
            reason = str(exc)
        t_ops += time.perf_counter() - t1
        c_ops += time.process_time() - c1
        if held is not None:  # the same placement with the retreat/return checked without the parts
            ok_without += check(path, cell, limits) == "" if check is not None else 0
        planner_says = check(path, cell, limits, after_release=held) if check is not None else None
        reasons[reason.split(":")[0] if reason else "executable"] += 1
        outcomes.append({"trial": vp.trial, "executable": not reason, "reason": reason,
                         "planner_check": planner_says})
    n = len(outcomes)
    ok = sum(o["executable"] for o in outcomes)
    print(f"valid placements: {n} (search {t_search:.1f} s, {search.trials} trials)")
    parts = "without the parts" if held is None else "R1 holding the assembled pair"
    print(f"executable by the streamer (retreat/return {parts}): {ok}/{n}  "
          f"(building the operations: {t_ops:.1f} s wall, {c_ops:.1f} s CPU)")
    if held is not None and check is not None:
        print(f"  the same placements with retreat/return checked without the parts: {ok_without}/{n}")
    for k, v in reasons.most_common():
        print(f"  {v:3d}  {k}")
    if check is not None:
        agree = sum((o["planner_check"] == "") == o["executable"] for o in outcomes)
        print(f"planner's executability check agrees with the streamer on {agree}/{n}")
    if args.json:
        Path(args.json).write_text(json.dumps({"valid": n, "executable": ok, "outcomes": outcomes}, indent=1))
    return 0 if n else 1


def per_seed(args: argparse.Namespace) -> int:
    from twinfit_core import pipeline
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.freeflying import path_io
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly

    cell = default_cell_config()
    assembly = builtin_assembly()
    relative_path = path_io.read_path(REPO / "config" / "paths" / "builtin.csv")[0]
    rows = []
    for check in (False, True):
        refused, returned, skipped, t_sum, cpu_sum = 0, 0, 0, 0.0, 0.0
        for seed in range(args.seeds):
            t0, c0 = time.perf_counter(), time.process_time()
            plan, _ = pipeline.plan_assembly(assembly, args.algorithm, valid_target=args.valid,
                                             time_budget_s=args.budget, seed=seed, workers=args.workers,
                                             cell=cell, relative_path=relative_path, check_execution=check)
            t_sum += time.perf_counter() - t0
            cpu_sum += time.process_time() - c0
            if plan is None:
                continue
            returned += 1
            skipped += int(plan.metrics.get("skipped_not_executable", 0))
            held = pipeline.plan_after_release_world(plan, assembly, cell)
            reason = pipeline.execution_problem(plan.joint_path, cell, after_release=held)
            refused += bool(reason)
        rows.append((check, returned, refused, skipped, t_sum, cpu_sum))
        print(f"execution check {'on ' if check else 'off'}: {returned} plans, {refused} refused by the streamer, "
              f"{skipped} placements skipped; plan_assembly {t_sum / args.seeds:.2f} s wall, "
              f"{cpu_sum / args.seeds:.2f} s CPU (main process) per request")
    return 0


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    raise SystemExit(main())
