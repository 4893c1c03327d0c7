"""Options and checks shared by the subcommands that run a placement search (plan, experiment)."""

from __future__ import annotations

import argparse
from typing import Any

from twinfit_core.cell.config import COLLISION_MODELS
from twinfit_core.commands._types import check_count, check_positive, check_seconds, check_seed
from twinfit_core.errors import InputError


def add_search_arguments(parser: argparse.ArgumentParser) -> None:
    """``--seed``, ``--free-flying-budget``, ``--no-collisions``, ``--workers``, ``--cell``,
    ``--collision-model``."""
    parser.add_argument("--seed", type=int, default=0, help="random seed, an integer >= 0 (default 0)")
    parser.add_argument("--free-flying-budget", type=float, default=120.0,
                        help="budget (s) of the free-flying planner when --path is not given (default 120)")
    parser.add_argument("--no-collisions", action="store_true",
                        help="kinematics only (IK, limits, joint jumps): no collision checks at all")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    parser.add_argument("--cell", default="default",
                        help="default (two UR5e + Robotiq 2F-85, config/cell.yaml), paper (config/cell_paper.yaml: "
                             "the published numbers' simulated UR5, parts on the tool axis, no gripper) or a "
                             "cell YAML file")
    parser.add_argument("--collision-model", choices=COLLISION_MODELS, default=None,
                        help="full (arms, grippers, parts, table) or arms_only (the arm links only, as the paper); "
                             "default: the cell's (full, paper: arms_only)")


def resolve_cell(args: argparse.Namespace, assembly: Any) -> tuple[Any, dict[str, Any]]:
    """``(cell, record)`` of ``--cell`` / ``--collision-model`` for ``assembly`` (the TCP of a cell
    with per-assembly tool distances set for it); ``record`` goes into the plan / experiment record."""
    from twinfit_core.cell.choice import cell_for_assembly, cell_record, load_cell_choice

    cell, source = load_cell_choice(args.cell, args.collision_model)
    cell = cell_for_assembly(cell, assembly)
    return cell, cell_record(cell, args.cell, source)


def check_search_arguments(args: argparse.Namespace) -> None:
    """One-line errors for values a search cannot use."""
    if args.valid < 1:
        raise InputError("--valid must be >= 1")
    if args.workers is not None and args.workers < 1:
        raise InputError("--workers must be >= 1")
    check_seed(args.seed)
    check_seconds(args.free_flying_budget, "--free-flying-budget")
    check_seconds(args.time_budget, "--time-budget")
    check_positive(args.scale, "--scale")
    check_count(getattr(args, "max_trials", None), "--max-trials")
