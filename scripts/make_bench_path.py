#!/usr/bin/env python3
"""Plan a dataset assembly's free-flying path and save it for the path-wise benchmarks.

Plans in the dataset's own units (where the free-flying goal of 0.0005 is stated), then scales
the translations to metres by the reference work's factor and writes the assembly direction
(disassembled -> assembled) as ``(N, 4, 4)`` ``.npy`` (what ``twinfit experiment --path`` and
``twinfit bench pathwise`` read from ``config/paths/``). Prints the planner's figures as JSON;
writes nothing unless a path was found (``--keep-unchecked`` also writes a found path that
post-processing could not bring within the tolerance, saying so).

    source env.sh && python scripts/make_bench_path.py general/NAME --seed 0 --out config/paths/NAME.npy
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from twinfit_core.experiment import DATASET_SCALES, canonical_name
from twinfit_core.freeflying import (
    PlannerConfig,
    TightFitEngine,
    datasets_root,
    load_dataset_assembly,
    plan_free_flying,
)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("assembly", help="dataset folder under the tight-assemblies root (CATEGORY/NAME)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--time-budget", type=float, default=60.0)
    parser.add_argument("--out", required=True)
    parser.add_argument("--keep-unchecked", action="store_true")
    args = parser.parse_args(argv)
    root = datasets_root()
    if root is None or not (root / args.assembly).is_dir():
        print(f"no dataset folder {args.assembly}", file=sys.stderr)
        return 2
    assembly = load_dataset_assembly(root / args.assembly)
    scale = DATASET_SCALES[canonical_name(args.assembly)]
    engine = TightFitEngine(assembly.static, assembly.moving)
    t0 = time.perf_counter()
    result = plan_free_flying(engine, assembly.q_start, assembly.q_goal,
                              PlannerConfig(seed=args.seed, time_budget_s=args.time_budget, exact_tolerance=0.0005))
    keys = ("algorithm", "poses", "start_penetration", "max_penetration", "allowed_penetration",
            "path_length_translation", "path_length_rotation", "threading_message")
    report = {"success": result.success, "found": bool(result.stats.get("found")), "message": result.message,
              "planning_s": round(result.planning_s, 2), "total_s": round(time.perf_counter() - t0, 2),
              "scale": scale, **{k: result.stats[k] for k in keys if k in result.stats}}
    print(json.dumps(report, indent=1, default=float))
    if not (result.success or (args.keep_unchecked and result.stats.get("found"))):
        return 1
    path = result.assembly_path()
    path[:, :3, 3] *= scale
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp.npy")
    np.save(tmp, path)
    tmp.replace(out)
    print(f"wrote {out} ({len(path)} poses, metres)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
