"""``twinfit experiment``: one published placement-search experiment (assembly x algorithm).

Searches until ``--valid`` valid placements (or ``--time-budget``), each valid placement checked
for executability by the search process that found it, prints a summary (``--json``: the record
with ``trials``, ``valid``, ``success_rate``, ``executable``, ``executable_rate`` and their 95 %
intervals, ``refusals``, ``seconds``, ``seconds_per_valid``, ``makespan_deg`` and ``path_error_m``
as ``{best, median, mean}``, ``budget_s`` and ``wall_s``), and updates the JSON/CSV, markdown table
and plots in ``--out-dir`` (runs of other assemblies/algorithms are kept there).

``--sweep FILE`` runs a whole table instead (:mod:`twinfit_core.sweep`), ``--workers`` cells at a
time or on Ray (``--ray local|auto|HOST:PORT``), into ``--out-dir`` (default ``bench/results/sweep``).

``--time-budget`` bounds the whole command from the process's start: reading and checking ``--path``, the
search and the executability checks (a trial or a check under way is finished; see
:mod:`twinfit_core.experiment`). A free-flying path planned here has its own ``--free-flying-budget``.
"""

from __future__ import annotations

import argparse
import sys
import time

from twinfit_core.algorithms import ALGORITHMS, OBJECTIVES
from twinfit_core.commands._output import dumps, format_table
from twinfit_core.commands._search_args import add_search_arguments, check_search_arguments, resolve_cell
from twinfit_core.progress import StderrProgress


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sweep", default=None, metavar="FILE",
                        help="run the table of a sweep file (assemblies x algorithms x seeds x options, "
                             "twinfit_core.sweep) instead of one experiment; --workers cells at a time")
    parser.add_argument("--ray", default=None, metavar="ADDRESS",
                        help="--sweep on Ray: local (a private instance), auto or HOST:PORT (a cluster)")
    parser.add_argument("--assembly", default=None, help="a registry name (twinfit assemblies list) or a dataset folder")
    parser.add_argument("--path", default=None, help="relative path file (default: plan the free-flying path)")
    parser.add_argument("--densify", action="store_true",
                        help="re-interpolate --path in SE(3) so that every step is within the path-wise IK's bounds")
    parser.add_argument("--scale", type=float, default=None,
                        help="mesh units -> m (default: the registry's scale)")
    parser.add_argument("--algorithm", default=None, choices=ALGORITHMS)
    parser.add_argument("--objective", choices=OBJECTIVES, default=None,
                        help="default: minmax for CPW-IK, makespan for GPW-IK")
    parser.add_argument("--valid", type=int, default=None, help="stop after this many valid placements")
    parser.add_argument("--time-budget", type=float, default=600.0,
                        help="budget in s of the whole command: path check, search and executability checks "
                             "(default 600)")
    parser.add_argument("--max-trials", type=int, default=None, help="stop after this many trials")
    parser.add_argument("--region", choices=("default", "toward_moving_arm"), default="default",
                        help="placement region: the default box with uniform rotations, or the same box "
                             "with B2 arriving from the moving arm's half-space")
    add_search_arguments(parser)
    parser.add_argument("--out-dir", default=None,
                        help="tables and plots go here (default bench/results/experiment, --sweep: bench/results/sweep)")
    parser.add_argument("--no-report", action="store_true", help="do not write into --out-dir")
    parser.add_argument("--json", action="store_true", help="print the record as JSON on stdout")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def _process_age_s() -> float | None:
    """Seconds since this process started (None where unknown)."""
    try:
        from twinfit_core.freeflying.budget import process_age_s
    except ImportError:
        return None
    return process_age_s()


def run(args: argparse.Namespace) -> int:
    # on the command line the budget counts from the process's start (start-up and imports are part
    # of the command); called in-process (``cli.main([...])``) from the call
    age = _process_age_s() if sys.argv[1:2] == ["experiment"] else None
    started = time.monotonic() - (age or 0.0)
    from twinfit_core.errors import InputError
    from twinfit_core.experiment import FINISH_RESERVE_S, REPORT_RESERVE_S, resolve_assembly, run_experiment

    if args.sweep is not None:
        return run_sweep_command(args)
    if args.ray is not None:
        raise InputError("--ray applies to --sweep")
    missing = [f"--{k}" for k in ("assembly", "algorithm", "valid") if getattr(args, k) is None]
    if missing:
        raise InputError(f"{', '.join(missing)} required (or --sweep FILE)")
    args.out_dir = args.out_dir or "bench/results/experiment"
    check_search_arguments(args)
    assembly = resolve_assembly(args.assembly, args.scale)
    cell, cell_info = resolve_cell(args, assembly)
    progress = None if args.quiet else StderrProgress(f"experiment {args.assembly}/{args.algorithm}")
    from twinfit_core.pathwise.problem import PathwiseConfig

    record = run_experiment(assembly, args.algorithm, valid=args.valid, time_budget_s=args.time_budget,
                            seed=args.seed, workers=args.workers, path_file=args.path, scale=args.scale,
                            objective=args.objective, max_trials=args.max_trials, progress=progress,
                            pathwise=PathwiseConfig(check_collisions=not args.no_collisions),
                            freeflying_budget_s=args.free_flying_budget, region=args.region,
                            densify=args.densify, started=started, cell=cell,
                            reserve_s=FINISH_RESERVE_S + (0.0 if args.no_report else REPORT_RESERVE_S))
    record["budget_from"] = "process start" if age is not None else "command start"
    record["cell"] = cell_info
    files = {}
    if not args.no_report:
        from twinfit_core.experiment_report import update_report

        files = {k: str(v) for k, v in update_report(args.out_dir, record)[1].items()}
    if args.json:
        print(dumps(dict(record, files=files, command_wall_s=time.monotonic() - started)))
    else:
        row = {"assembly": record["assembly"], "algorithm": record["algorithm"], "trials": record["trials"],
               "valid": record["valid"], "success_rate": record["success_rate"],
               "published": record["published_success_rate"],
               "executable": _executable_cell(record), "s/valid": record["seconds_per_valid"],
               "trials/s": record["trials_per_s"], "makespan_best": record["makespan_deg"]["best"],
               "makespan_median": record["makespan_deg"]["median"],
               "path_error_mm": record["path_error_m"]["median"] * 1e3, "stop": record["stopped_reason"],
               "wall_s": f"{record['wall_s']:.1f} of {record['budget_s']:g}"}
        if record.get("path_check"):
            from twinfit_core.path_import import summary_line

            print(summary_line(record["path_check"]))
        print(format_table([row]))
        if record.get("not_executable"):
            print(f"not executable: {record['not_executable']}", file=sys.stderr)
        for reason, n in (record.get("refusals") or {}).items():
            print(f"  refused x{n}: {reason}", file=sys.stderr)
        if files:
            print(f"report: {files.get('markdown')}", file=sys.stderr)
    return 0 if record["valid"] else 1


def run_sweep_command(args: argparse.Namespace) -> int:
    """``--sweep FILE``: every cell, then ``results.json``, ``table.md`` and the plots in ``--out-dir``."""
    from twinfit_core.errors import InputError
    from twinfit_core.sweep import load_sweep, pooled_rows, print_progress, run_sweep, write_sweep_report

    given = [f"--{k.replace('_', '-')}" for k in ("assembly", "algorithm", "valid", "path", "max_trials")
             if getattr(args, k) is not None]
    if given:
        raise InputError(f"{', '.join(given)}: not with --sweep (the sweep file says what to run)")
    if args.workers is not None and args.workers < 1:
        raise InputError("--workers must be >= 1")
    sweep = load_sweep(args.sweep)
    t0 = time.monotonic()
    records = run_sweep(sweep, workers=args.workers or 1, ray_address=args.ray,
                        progress=None if args.quiet else print_progress)
    meta = {"sweep": str(args.sweep), "cells": len(records), "ray": args.ray, "workers": args.workers or 1,
            "wall_s": time.monotonic() - t0}
    files = {k: str(v) for k, v in write_sweep_report(args.out_dir or "bench/results/sweep", records, meta).items()}
    rows = pooled_rows(records)
    if args.json:
        print(dumps({"meta": meta, "rows": rows, "files": files}))
    else:
        print(format_table([{"variant": r["variant"], "assembly": r["assembly"], "algorithm": r["algorithm"],
                             "valid": r["valid"], "trials": r["trials"], "success_rate": r["success_rate"],
                             "published": r["published_success_rate"], "executable_rate": r["executable_rate"],
                             "makespan_mean": r["makespan_deg_mean"]} for r in rows]))
        print(f"report: {files['markdown']}", file=sys.stderr)
    return 0 if all(r["valid"] for r in rows) else 1


def _executable_cell(record: dict) -> str:
    """``executable/checked (rate [low, high])``, or why there is no rate."""
    if record.get("executable") is None:
        return "not checked"
    text = f"{record['executable']}/{record['checked']}"
    rate, ci = record.get("executable_rate"), record.get("executable_rate_ci95")
    if rate is not None and ci:
        text += f" ({100 * rate:.0f}% [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}])"
    if record.get("not_checked"):
        text += f", {record['not_checked']} not checked"
    return text
