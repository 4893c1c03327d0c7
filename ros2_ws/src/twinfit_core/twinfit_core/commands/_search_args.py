"""Options and checks shared by the subcommands that run a placement search (plan, experiment)."""

from __future__ import annotations

import argparse

from twinfit_core.commands._types import check_count, check_positive, check_seconds, check_seed
from twinfit_core.errors import InputError


def add_search_arguments(parser: argparse.ArgumentParser) -> None:
    """``--seed``, ``--free-flying-budget``, ``--no-collisions``, ``--workers``."""
    parser.add_argument("--seed", type=int, default=0, help="random seed, an integer >= 0 (default 0)")
    parser.add_argument("--free-flying-budget", type=float, default=120.0,
                        help="budget (s) of the free-flying planner when --path is not given (default 120)")
    parser.add_argument("--no-collisions", action="store_true",
                        help="kinematics only (IK, limits, joint jumps): no collision checks at all")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")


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
