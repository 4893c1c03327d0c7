"""``twinfit bench pathwise``: placement search with the three path-wise IK algorithms.

For the built-in assembly and, without ``--quick``, the dataset assemblies whose relative path
exists as a file ``<name>.npy`` (an ``(N+1, 4, 4)`` array) or a path file (``.npz``, ``.json``,
``.csv``, :mod:`twinfit_core.freeflying.paths`) under ``$TWINFIT_PATHS`` or ``config/paths/``
(first found), or that the free-flying planner solves within its budget, each algorithm searches
until ``K`` valid placements or a time budget, on all cores. Rows: trials/s, success rate, seconds
per valid placement, makespan best and median, path error; the summary holds the reductions
against single-arm CPW-IK measured in the same run. The built-in assembly also runs without
collision checks (``collisions: none``): the algorithms' own speed. ``--quick``: built-in only,
3 valid placements, 10 s budget per search. ``--assemblies a,b``: only those. ``--seeds N`` repeats each search with seeds
``0..N-1`` (rows per seed).
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
from typing import Any

COLUMNS = ["assembly", "algorithm", "collisions", "seed", "waypoints", "workers", "trials", "valid", "success_rate",
           "trials_per_s", "seconds", "seconds_per_valid", "makespan_best_deg", "makespan_median_deg",
           "path_error_median_mm", "stopped"]


def path_dirs() -> list[Path]:
    dirs = [Path(p) for p in os.environ.get("TWINFIT_PATHS", "").split(os.pathsep) if p]
    return [*dirs, Path("config/paths")]


def path_file(name: str) -> Path | None:
    """The first ``NAME.npy|npz|json|csv|txt`` under :func:`path_dirs`, or None."""
    for d in path_dirs():
        for suffix in (".npy", ".npz", ".json", ".csv", ".txt"):
            f = d / f"{name}{suffix}"
            if f.is_file():
                return f
    return None


def run(args: argparse.Namespace) -> dict[str, Any]:
    from twinfit_core.algorithms import ALGORITHMS
    from twinfit_core.errors import TwinfitError
    from twinfit_core.experiment import (
        PUBLISHED_ASSEMBLIES,
        read_relative_path,
        resolve_assembly,
        run_experiment,
    )
    from twinfit_core.experiment_report import reductions
    from twinfit_core.pathwise.problem import PathwiseConfig
    from twinfit_core.pipeline import free_flying_path

    quick = bool(getattr(args, "quick", False))
    seeds = int(getattr(args, "seeds", None) or 1)
    valid = 3 if quick else 20
    budget = 10.0 if quick else 150.0
    names = ["builtin"] if quick else ["builtin", *PUBLISHED_ASSEMBLIES]
    if getattr(args, "assemblies", None):
        names = list(args.assemblies)
    rows: list[dict[str, Any]] = []
    records: list[dict[str, Any]] = []
    skipped: dict[str, str] = {}
    for name in names:
        try:
            asm = resolve_assembly(name)
            f = path_file(name)
            if f is not None:
                path, source = read_relative_path(f), str(f)
            else:
                path = free_flying_path(asm, seed=0, time_budget_s=60.0 if name == "builtin" else 300.0)
                source = "free_flying"
        except TwinfitError as exc:
            skipped[name] = str(exc)
            continue
        # the built-in also kinematics-only: the algorithms' own speed without the collision model
        models = (True, False) if name == "builtin" else (True,)
        for collisions in models:
            for algorithm in ALGORITHMS:
                for seed in range(seeds):
                    rec = run_experiment(asm, algorithm, valid=valid, time_budget_s=budget, seed=seed,
                                         relative_path=path,
                                         pathwise=PathwiseConfig(check_collisions=collisions))
                    rec["assembly"] = name
                    rec["path_source"] = source
                    records.append(rec)
                    rows.append(_row(rec))
    summary: dict[str, Any] = {"valid_target": valid, "time_budget_s": budget}
    for r in rows:
        key = f"{r['assembly']}_{r['algorithm']}" + ("" if r["collisions"] == "full" else "_kinematics")
        if r["seed"] == 0:
            summary[f"{key}_trials_per_s"] = r["trials_per_s"]
            summary[f"{key}_success_rate"] = r["success_rate"]
            summary[f"{key}_seconds_per_valid"] = r["seconds_per_valid"]
    for assembly, algs in reductions([r for r in records if r["seed"] == 0]).items():
        for alg, red in algs.items():
            for k, v in red.items():
                summary[f"{assembly.replace(' (kinematics only)', '_kinematics')}_{alg}_{k}_reduction_pct"] = v
    if skipped:
        summary["skipped"] = skipped
    return {"summary": summary, "rows": rows, "columns": COLUMNS}


def _row(rec: dict[str, Any]) -> dict[str, Any]:
    pe = rec["path_error_m"]["median"]
    return {"assembly": rec["assembly"], "algorithm": rec["algorithm"],
            "collisions": "full" if rec.get("collisions", True) else "none", "seed": rec["seed"],
            "waypoints": rec["waypoints"], "workers": rec["workers"], "trials": rec["trials"],
            "valid": rec["valid"], "success_rate": rec["success_rate"], "trials_per_s": rec["trials_per_s"],
            "seconds": rec["seconds"],
            "seconds_per_valid": rec["seconds_per_valid"] if rec["seconds_per_valid"] is not None else math.inf,
            "makespan_best_deg": rec["makespan_deg"]["best"], "makespan_median_deg": rec["makespan_deg"]["median"],
            "path_error_median_mm": pe * 1e3 if math.isfinite(pe) else math.nan,
            "stopped": rec["stopped_reason"]}
