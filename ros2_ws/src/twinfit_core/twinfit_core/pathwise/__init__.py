"""Path-wise IK for one and two arms: turn a relative path of B2 in B1's frame into joint paths.

Built descartes_light-style from small pieces -- :mod:`.samplers` (IK layers, one batch per path),
:mod:`.evaluators` (joint-step edges, the delta bound, lazy collision queries), :mod:`.solvers`
(min-max / min-sum DP, brute force) -- and four algorithms: :mod:`.single_cpw` (R1 holds B1 still),
:mod:`.dual_cpw` (both arms do half of every segment), :mod:`.gpw` (greedy split by solo effort) and
:mod:`.global_split` (the split of every segment chosen over the whole path, GPW-IK as fallback).
:mod:`.metrics` measures the results. Entry point: :func:`solve`.
"""

from __future__ import annotations

import time
from typing import Any

from twinfit_core.algorithms import ALGORITHMS
from twinfit_core.collision.world import CellCollisionWorld
from twinfit_core.errors import InputError
from twinfit_core.grasps import grip_opening
from twinfit_core.pathwise.dual_cpw import solve_dual_cpw
from twinfit_core.pathwise.global_split import solve_global_split
from twinfit_core.pathwise.gpw import solve_gpw
from twinfit_core.pathwise.problem import PathwiseConfig, PathwiseProblem, PathwiseResult, Placement
from twinfit_core.pathwise.single_cpw import solve_single_cpw

GRIPPERS = ("fitted", "open")


def make_world(problem: PathwiseProblem, grippers: str = "fitted") -> Any:
    """The cell's collision world with the problem's parts attached to their grippers.

    ``grippers``: "fitted" (default) closes each gripper to its part as the assembly motion holds it
    (:func:`twinfit_core.grasps.grip_opening`; the world the placement search of the pipeline
    checks with, so :func:`solve` without a world and the planner agree); "open" leaves both at the
    cell's default opening (wide open on the 2F-85), the conservative model of the transfers.
    Build it once per process and pass it to :func:`solve` for every placement.
    """
    if grippers not in GRIPPERS:
        raise InputError(f"grippers must be one of {', '.join(GRIPPERS)}, got {grippers!r}")
    world = CellCollisionWorld(problem.cell)
    stroke = float(problem.cell.gripper.stroke)
    for arm, part, grasp in (("left", problem.static_part, problem.left_grasp),
                             ("right", problem.moving_part, problem.right_grasp)):
        if part is None:
            continue
        opening = None
        if grippers == "fitted":
            opening = grip_opening(part[0], grasp, stroke)
        world.set_part(arm, part[0], part[1], grasp, opening=opening)
    return world


_SOLVERS = {"single_cpw": solve_single_cpw, "dual_cpw": solve_dual_cpw, "gpw": solve_gpw,
            "global_split": solve_global_split}


def solve(algorithm: str, problem: PathwiseProblem, placement: Placement, config: PathwiseConfig,
          world: Any | None = None) -> PathwiseResult:
    """Run one algorithm at one placement. ``world=None`` builds one from the problem when collisions
    are checked (``config.check_collisions``); pass a reused world in loops.

    ``result.metrics`` always has ``seconds`` (wall time of the algorithm) and ``waypoints``; a
    success also has ``makespan_deg``, ``makespan_s``, ``max_joint_step_rad``, ``path_error_m`` and
    ``path_error_bound_m`` (unless ``config.path_error_points == 0``), ``joint_step_limit_rad`` (the
    delta used), ``objective_value`` (CPW) or ``predicted_makespan_deg`` (GPW), and collision counters
    ``states_checked`` / ``edges_checked``.
    """
    if algorithm not in ALGORITHMS:
        raise InputError(f"algorithm must be one of {', '.join(ALGORITHMS)}, got {algorithm!r}")
    if world is None and config.check_collisions:
        world = make_world(problem)
    t0 = time.perf_counter()
    result = _SOLVERS[algorithm](problem, placement, config, world)
    result.metrics["seconds"] = time.perf_counter() - t0
    result.metrics.setdefault("waypoints", problem.waypoints)
    return result


__all__ = ["ALGORITHMS", "GRIPPERS", "PathwiseConfig", "PathwiseProblem", "PathwiseResult", "Placement", "make_world", "solve"]
