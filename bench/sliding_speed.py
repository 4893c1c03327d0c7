"""How fast the sliding search runs a fixed number of iterations, and which tree it grows.

    python bench/sliding_speed.py puzzle/abc_light --seeds 4,1 --iterations 1500

For each seed: the search alone (``postprocess=False``, the planner's own search engine) for
exactly ``--iterations`` iterations, after one 20-iteration warm-up search (compiled loops
loaded); one JSON line with the wall time of the search call and a SHA-1 of the tree (every
node's pose and signed distance). Run it alternately on two checkouts
(``PYTHONPATH=<checkout>/ros2_ws/src/twinfit_core``) to compare their speed: the same hash says
both grew the same tree, pose for pose, so the times compare the same work. ASSEMBLY is a name
``twinfit bench freeflying --assemblies`` takes (``builtin``, ``puzzle/abc_light``, ``abc_light@0.1``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from typing import Any

from twinfit_core.bench.freeflying import _load
from twinfit_core.commands.plan_free import relative_problem
from twinfit_core.freeflying import planner
from twinfit_core.freeflying.engine import TightFitEngine


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("assembly")
    parser.add_argument("--seeds", default="0", help="comma-separated seeds (default 0)")
    parser.add_argument("--iterations", type=int, default=1500)
    args = parser.parse_args(argv)
    assembly = _load(args.assembly)
    engine = TightFitEngine(assembly.static, assembly.moving)
    q_start, q_goal = relative_problem(assembly)
    trees: list[Any] = []

    class RecordedTree(planner.PoseTree):  # the search's tree, kept for its hash
        def __init__(self, *a: Any, **k: Any) -> None:
            super().__init__(*a, **k)
            trees.append(self)

    planner.PoseTree = RecordedTree  # type: ignore[misc]
    planner.plan_free_flying(engine, q_start, q_goal, planner.PlannerConfig(seed=99, max_iterations=20,
                                                                            postprocess=False))
    for seed in (int(s) for s in args.seeds.split(",")):
        trees.clear()
        config = planner.PlannerConfig(seed=seed, time_budget_s=3600.0, max_iterations=args.iterations,
                                       postprocess=False)
        t0 = time.perf_counter()
        result = planner.plan_free_flying(engine, q_start, q_goal, config)
        seconds = time.perf_counter() - t0
        tree = trees[-1]
        digest = hashlib.sha1(tree.poses[: tree.size].tobytes() + tree.sd[: tree.size].tobytes()).hexdigest()
        print(json.dumps({"assembly": args.assembly, "seed": seed, "found": result.success,
                          "iterations": result.iterations, "nodes": result.tree_size, "s": round(seconds, 2),
                          "iterations_per_s": round(result.iterations / seconds, 1), "tree_sha1": digest[:12]}),
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
