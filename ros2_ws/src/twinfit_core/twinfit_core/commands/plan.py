"""``twinfit plan``: a whole dual-arm plan (free-flying path + path-wise IK + placement search)."""

from __future__ import annotations

import argparse
import math

from twinfit_core.algorithms import ALGORITHMS, OBJECTIVES
from twinfit_core.commands._output import dumps
from twinfit_core.commands._search_args import add_search_arguments, check_search_arguments, resolve_cell
from twinfit_core.errors import InputError
from twinfit_core.progress import StderrProgress


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--assembly", default="builtin", help="builtin, a dataset name or folder (default builtin)")
    parser.add_argument("--path", default=None, help="relative path file (default: plan the free-flying path)")
    parser.add_argument("--densify", action="store_true",
                        help="re-interpolate --path in SE(3) so that every step is within the path-wise IK's bounds")
    parser.add_argument("--scale", type=float, default=None, help="mesh units -> m of a dataset folder")
    parser.add_argument("--algorithm", choices=ALGORITHMS, default="dual_cpw")
    parser.add_argument("--objective", choices=OBJECTIVES, default=None,
                        help="default: minmax for CPW-IK, makespan for GPW-IK")
    parser.add_argument("--valid", type=int, default=1, help="valid placements to collect (best one is kept)")
    parser.add_argument("--time-budget", type=float, default=60.0, help="placement-search budget in s")
    add_search_arguments(parser)
    parser.add_argument("--out", default=None, help="write the plan here (.npz or .json)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args: argparse.Namespace) -> int:
    from twinfit_core.experiment import read_relative_path, resolve_assembly
    from twinfit_core.pathwise.problem import PathwiseConfig
    from twinfit_core.pipeline import plan_assembly

    check_search_arguments(args)
    if args.densify and not args.path:
        raise InputError("--densify applies to an imported path: give --path FILE")
    assembly = resolve_assembly(args.assembly, args.scale)
    cell, cell_info = resolve_cell(args, assembly)
    path, path_check = None, None
    if args.path:
        from twinfit_core.path_import import check_imported_path

        path, path_check = check_imported_path(read_relative_path(args.path), assembly, cell=cell,
                                               densify_path=args.densify, where=args.path)
        if not args.json:
            print(path_check.summary())
    progress = None if args.quiet else StderrProgress(f"plan {args.algorithm}")
    plan, search = plan_assembly(assembly, args.algorithm, objective=args.objective, valid_target=args.valid,
                                 time_budget_s=args.time_budget, seed=args.seed, workers=args.workers,
                                 cell=cell, relative_path=path, progress=progress,
                                 freeflying_budget_s=args.free_flying_budget,
                                 pathwise=PathwiseConfig(check_collisions=not args.no_collisions))
    summary = {"success": plan is not None, **search.summary(), "failures": search.failures, "cell": cell_info}
    if path_check is not None:
        summary["path_check"] = path_check.to_dict()
    if plan is not None:
        summary.update(plan_id=plan.plan_id, assembly=plan.assembly, algorithm=plan.algorithm,
                       objective=plan.objective, metrics=plan.metrics, cell_bounds=plan.cell_bounds)
        if args.out:
            summary["file"] = str(plan.save(args.out))
    if args.json:
        print(dumps(summary))
    elif plan is None:
        print(f"no valid placement: {search.trials} trials in {search.seconds:.1f} s "
              f"(stopped: {search.stopped_reason}; failures: {search.failures})")
    else:
        m = plan.metrics
        print(f"plan {plan.plan_id}: {plan.assembly} with {plan.algorithm} ({plan.objective})")
        print(f"  cell model: {cell_info['name']} ({cell_info['model']}, collision model {cell_info['collision_model']}, "
              f"gripper {cell_info['gripper']}, TCP {cell_info['tcp_xyz'][2]:.4f} m beyond the flange)")
        print(f"  placements: {search.valid} valid of {search.trials} trials "
              f"({100 * search.success_rate:.1f}%) in {search.seconds:.1f} s, stopped: {search.stopped_reason}")
        print(f"  makespan: {m['makespan_deg']:.1f} deg = {m['makespan_s']:.2f} s; path error "
              f"{1e3 * m['path_error_m']:.3f} mm (bound {1e3 * m['path_error_bound_m']:.3f} mm); "
              f"{plan.waypoints} waypoints")
        cb = plan.cell_bounds
        if math.isfinite(cb.get("cell_size", math.nan)):
            print(f"  cell: B={cb['base_distance']:.3f} m, D={cb['parts_diameter']:.3f} m, "
                  f"C={cb['cell_size']:.3f} m, C_min={cb['cell_size_min']:.3f} m, "
                  f"SSD={cb['single_side_deviation']:.3f} m")
        if args.out:
            print(f"  written: {summary['file']}")
    return 0 if plan is not None else 1
