"""``twinfit experiment``: one published placement-search experiment (assembly x algorithm).

Searches until ``--valid`` valid placements (or ``--time-budget``), prints a summary (``--json``:
the record with ``trials``, ``valid``, ``success_rate``, ``seconds``, ``seconds_per_valid``,
``makespan_deg`` and ``path_error_m`` as ``{best, median, mean}``), and updates the JSON/CSV,
markdown table and plots in ``--out-dir`` (runs of other assemblies/algorithms are kept there).
"""

from __future__ import annotations

import argparse
import sys

from twinfit_core.algorithms import ALGORITHMS, OBJECTIVES
from twinfit_core.commands._output import dumps, format_table
from twinfit_core.commands._search_args import add_search_arguments, check_search_arguments
from twinfit_core.progress import StderrProgress


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--assembly", required=True, help="a registry name (twinfit assemblies list) or a dataset folder")
    parser.add_argument("--path", default=None, help="relative path file (default: plan the free-flying path)")
    parser.add_argument("--densify", action="store_true",
                        help="re-interpolate --path in SE(3) so that every step is within the path-wise IK's bounds")
    parser.add_argument("--scale", type=float, default=None,
                        help="mesh units -> m (default: the registry's scale)")
    parser.add_argument("--algorithm", required=True, choices=ALGORITHMS)
    parser.add_argument("--objective", choices=OBJECTIVES, default=None,
                        help="default: minmax for CPW-IK, makespan for GPW-IK")
    parser.add_argument("--valid", type=int, required=True, help="stop after this many valid placements")
    parser.add_argument("--time-budget", type=float, default=600.0, help="search budget in s (default 600)")
    parser.add_argument("--max-trials", type=int, default=None, help="stop after this many trials")
    parser.add_argument("--region", choices=("default", "toward_moving_arm"), default="default",
                        help="placement region: the default box with uniform rotations, or the same box "
                             "with B2 arriving from the moving arm's half-space")
    add_search_arguments(parser)
    parser.add_argument("--out-dir", default="bench/results/experiment", help="tables and plots go here")
    parser.add_argument("--no-report", action="store_true", help="do not write into --out-dir")
    parser.add_argument("--json", action="store_true", help="print the record as JSON on stdout")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args: argparse.Namespace) -> int:
    from twinfit_core.experiment import run_experiment

    check_search_arguments(args)
    progress = None if args.quiet else StderrProgress(f"experiment {args.assembly}/{args.algorithm}")
    from twinfit_core.pathwise.problem import PathwiseConfig

    record = run_experiment(args.assembly, args.algorithm, valid=args.valid, time_budget_s=args.time_budget,
                            seed=args.seed, workers=args.workers, path_file=args.path, scale=args.scale,
                            objective=args.objective, max_trials=args.max_trials, progress=progress,
                            pathwise=PathwiseConfig(check_collisions=not args.no_collisions),
                            freeflying_budget_s=args.free_flying_budget, region=args.region,
                            densify=args.densify)
    files = {}
    if not args.no_report:
        from twinfit_core.experiment_report import update_runs, write_report

        runs = update_runs(args.out_dir, record)
        files = {k: str(v) for k, v in write_report(args.out_dir, runs).items()}
    if args.json:
        print(dumps(dict(record, files=files)))
    else:
        row = {"assembly": record["assembly"], "algorithm": record["algorithm"], "trials": record["trials"],
               "valid": record["valid"], "success_rate": record["success_rate"],
               "published": record["published_success_rate"], "s/valid": record["seconds_per_valid"],
               "trials/s": record["trials_per_s"], "makespan_best": record["makespan_deg"]["best"],
               "makespan_median": record["makespan_deg"]["median"],
               "path_error_mm": record["path_error_m"]["median"] * 1e3, "stop": record["stopped_reason"]}
        if record.get("path_check"):
            from twinfit_core.path_import import summary_line

            print(summary_line(record["path_check"]))
        print(format_table([row]))
        if record.get("not_executable"):
            print(f"not executable: {record['not_executable']}", file=sys.stderr)
        if files:
            print(f"report: {files.get('markdown')}", file=sys.stderr)
    return 0 if record["valid"] else 1
