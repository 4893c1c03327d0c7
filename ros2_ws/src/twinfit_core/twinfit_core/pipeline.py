"""The whole planning pipeline: free-flying path -> placement search -> an :class:`AssemblyPlan`.

:func:`plan_assembly` is what the ROS planner node, ``twinfit plan`` and ``make demo`` call:

1. the relative path of B2 in B1's frame (disassembled -> assembled): the caller's, else the
   free-flying planner's, cached in memory and on disk (:func:`free_flying_path`);
2. the grasps (:func:`twinfit_core.grasps.choose_grasps`) and the placement search with the
   chosen algorithm until ``valid_target`` valid placements or ``time_budget_s``;
3. the best valid placement that the trajectory streamer will execute, as an :class:`AssemblyPlan`
   with the search's metrics and the cell bounds. The search checks the assembly motion with the
   grippers fitted to the parts; the whole operation from home (transfers with open grippers, the
   release, R2's retreat, R1 carrying the assembled pair to its put-down pose and R2's return:
   :func:`operation_end`) is checked as the streamer checks it (:func:`execution_problem`) and
   placements it refuses are skipped (``metrics["skipped_not_executable"]``). When none is
   executable, the search continues from its next trial for as many again (at most
   ``MAX_SEARCH_EXTENSIONS`` times, within the one budget), so the planner never returns a plan the
   streamer refuses. What no placement can change (the home configuration, a put-down pose for the
   pair: :func:`home_problem`) is checked first: :class:`NotExecutableError` says why at once. The
   search's statistics (valid, success rate) stay those of path-wise IK.

Objectives: see :mod:`twinfit_core.algorithms` (``None`` or "" picks the algorithm's default).
"""

from __future__ import annotations

import hashlib
import math
import os
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.algorithms import ALGORITHMS, OBJECTIVES, default_objective
from twinfit_core.cell.choice import cell_record
from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.exact_depth import DEFAULT_EXACT_DEPTH
from twinfit_core.grasps import (
    RELEASE_SLACK_M,
    RETREAT_DIRECTIONS,
    choose_grasps,
    grip_opening,
    release_opening,
    retreat_distance,
    surface_points,
)
from twinfit_core.pathwise.placement import PlacementSearch, SearchConfig, SearchResult, default_workers
from twinfit_core.pathwise.problem import PathwiseConfig, PathwiseProblem
from twinfit_core.pathwise.region import PlacementRegion
from twinfit_core.plan import AssemblyPlan
from twinfit_core.plan_store import PLAN_ID_PATTERN
from twinfit_core.progress import ProgressCallback

FREEFLYING_BUDGET_S = 120.0
"""Default time budget of the free-flying planner (not part of the search budget)."""
MAX_SEARCH_EXTENSIONS = 2
"""When none of the valid placements is executable, search on for as many again (at most this often)."""
MIN_EXTENSION_S = 1.0
"""A search extension needs at least this much of the budget left to start."""


class NotExecutableError(TwinfitError):
    """No placement of this assembly can be executed in this cell with this operation: something
    every plan passes through (the home configuration) collides. The message says what."""

_PATH_CACHE: dict[str, np.ndarray] = {}


def fitted_world(problem: PathwiseProblem) -> Any:
    """The cell's collision world with both parts attached and each gripper closed to its part
    (:func:`twinfit_core.pathwise.make_world`, "fitted"). A pool-picklable world factory."""
    from twinfit_core.pathwise import make_world

    return make_world(problem, "fitted")


def held_pair_mesh(static_part: tuple[np.ndarray, np.ndarray], moving_part: tuple[np.ndarray, np.ndarray],
                   assembled_relative: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One mesh ``(V, F)`` in B1's frame of the assembled pair: B1 plus B2 at ``assembled_relative``
    (B2's pose in B1's frame, the last pose of the plan's relative path)."""
    V1, F1 = np.asarray(static_part[0], dtype=float), np.asarray(static_part[1], dtype=np.int64)
    V2 = se3.transform_points(np.asarray(assembled_relative, dtype=float), np.asarray(moving_part[0], dtype=float))
    F2 = np.asarray(moving_part[1], dtype=np.int64) + len(V1)
    return np.vstack([V1, V2]), np.vstack([F1, F2])


def after_release_world(cell: Any, static_part: tuple[np.ndarray, np.ndarray],
                        moving_part: tuple[np.ndarray, np.ndarray], left_grasp: np.ndarray,
                        assembled_relative: np.ndarray, right_grasp: np.ndarray | None = None) -> Any:
    """The cell's collision world of the operation after R2 released B2 (its ``retreat``,
    ``put_down`` and ``return``): R1 (left) holds the assembled pair (:func:`held_pair_mesh`, part
    ``"B1+B2"``) at ``left_grasp`` with its gripper closed on B1 as in the plan (:func:`grip_opening`);
    the pair may touch only R1's fingers. R2's gripper is open and empty, so its fingers count
    against B2 like any other body (within the world's margin): opened to its release opening
    (:func:`twinfit_core.grasps.release_opening`) at ``right_grasp``, else the cell's default opening."""
    opening = None if right_grasp is None else _release_opening(cell, static_part, moving_part, right_grasp,
                                                                assembled_relative)
    return _after_release_world(cell, static_part, moving_part, left_grasp, assembled_relative, opening)


def _after_release_world(cell: Any, static_part: tuple[np.ndarray, np.ndarray],
                         moving_part: tuple[np.ndarray, np.ndarray], left_grasp: np.ndarray,
                         assembled_relative: np.ndarray, right_opening: float | None) -> Any:
    from twinfit_core.collision.world import CellCollisionWorld

    world = CellCollisionWorld(cell)
    V, F = held_pair_mesh(static_part, moving_part, assembled_relative)
    grasp = np.asarray(left_grasp, dtype=float)
    world.set_part("left", V, F, grasp, name="B1+B2",
                   opening=grip_opening(np.asarray(static_part[0], dtype=float), grasp, float(cell.gripper.stroke)))
    if right_opening is not None:
        world.set_gripper_opening("right", right_opening)
    return world


def _release_opening(cell: Any, static_part: tuple[np.ndarray, np.ndarray], moving_part: tuple[np.ndarray, np.ndarray],
                     right_grasp: np.ndarray, assembled_relative: np.ndarray) -> float:
    """R2's opening at the release (:func:`twinfit_core.grasps.release_opening`, the cell's margin)."""
    return release_opening(static_part[0], moving_part[0], assembled_relative, right_grasp,
                           float(cell.gripper.stroke), _release_clearance(cell))


def _release_clearance(cell: Any) -> float:
    return float(cell.safety_margin) + RELEASE_SLACK_M


def operation_end(cell: Any, static_part: tuple[np.ndarray, np.ndarray], moving_part: tuple[np.ndarray, np.ndarray],
                  left_grasp: np.ndarray, right_grasp: np.ndarray, assembled_relative: np.ndarray,
                  operation: Any = None) -> Any:
    """The end of the operation for these parts and grasps
    (:class:`~twinfit_core.execution.operation_end.OperationEnd`), the same for every placement: the
    world after the release (:func:`after_release_world`, R2 at its release opening), R2's release
    knuckle angle, its retreat moves (:data:`twinfit_core.grasps.RETREAT_DIRECTIONS`, each as far as
    its fingers need to clear the pair, :func:`twinfit_core.grasps.retreat_distance`; directions
    that do not clear within reach are left out) and R1's put-down poses
    (:func:`~twinfit_core.execution.operation_end.put_down_candidates`, R2 at ``operation``'s home;
    an ``OperationConfig``, default its default)."""
    from twinfit_core.execution.operation import OperationConfig
    from twinfit_core.execution.operation_end import OperationEnd, RetreatMove, put_down_candidates

    cfg = operation or OperationConfig()
    opening = _release_opening(cell, static_part, moving_part, right_grasp, assembled_relative)
    world = _after_release_world(cell, static_part, moving_part, left_grasp, assembled_relative, opening)
    clearance = _release_clearance(cell)
    V, F = held_pair_mesh(static_part, moving_part, assembled_relative)
    # the pair in R2's TCP frame at the release (B1's frame -> B2's -> R2's TCP)
    in_b2 = se3.inverse(np.asarray(assembled_relative, dtype=float))
    pair_r2 = se3.transform_points(np.asarray(right_grasp, dtype=float) @ in_b2, surface_points(V, F))
    retreats = []
    for label, direction in RETREAT_DIRECTIONS:
        d = retreat_distance(pair_r2, opening, np.asarray(direction), clearance, tool=cell.tool)
        if d is not None:
            retreats.append(RetreatMove(label, direction, d))
    pair_r1 = se3.transform_points(np.asarray(left_grasp, dtype=float), V)
    put_down, home_first, why = put_down_candidates(cell, lambda q: world.check(q).colliding, pair_r1,
                                                    np.asarray(cfg.home, dtype=float), cfg.put_down_clearance_m)
    return OperationEnd(collision_free=world.check_edges, release_opening_m=opening,
                        release_position=float(cell.gripper.knuckle_angle(opening)), retreats=tuple(retreats),
                        put_down=put_down, home_first=home_first, no_put_down=why,
                        clearance_m=float(cfg.put_down_clearance_m), world=world)


def plan_after_release_world(plan: AssemblyPlan, assembly: Any, cell: Any) -> Any:
    """:func:`after_release_world` of a plan: its grasps and the last pose of its relative path,
    with the meshes of ``assembly`` (the plan's, e.g. from :func:`plan_assembly_parts`)."""
    return after_release_world(cell, _part(assembly.static), _part(assembly.moving), plan.left_grasp,
                               plan.relative_path[-1], plan.right_grasp)


def plan_operation_end(plan: AssemblyPlan, assembly: Any, cell: Any, operation: Any = None) -> Any:
    """:func:`operation_end` of a plan (its grasps and assembled pose, the meshes of ``assembly``)."""
    return operation_end(cell, _part(assembly.static), _part(assembly.moving), plan.left_grasp, plan.right_grasp,
                         plan.relative_path[-1], operation)


def plan_assembly_parts(plan: AssemblyPlan, registry: Any = None) -> Any:
    """The assembly (meshes) a plan was made for: the registry's (``twinfit_core.registry``; default:
    the built-in assembly only) entry named ``plan.assembly``, or the built-in assembly under its own
    name (a plan of :func:`plan_assembly` called with ``builtin_assembly()``). InputError with one
    line when it cannot be loaded."""
    from twinfit_core.registry import build_assembly, builtin_registry

    reg = registry if registry is not None else builtin_registry()
    name = str(plan.assembly)
    if name not in reg.entries:
        from twinfit_core.freeflying.builtin_assembly import builtin_assembly

        if name == builtin_assembly().name:  # planned from the core directly ("bayonet"): the built-in one
            return builtin_assembly()
        known = ", ".join(sorted(reg.names(available_only=True))) or "none"
        raise InputError(f"the plan's assembly {name!r} is not in the assembly registry (known: {known}): "
                         f"its parts cannot be checked after the release")
    try:
        return build_assembly(reg.get(name))
    except InputError as exc:
        raise InputError(f"the plan's assembly {name!r} cannot be loaded ({exc}): its parts cannot be "
                         f"checked after the release") from None


def relative_poses(assembly: Any) -> tuple[np.ndarray, np.ndarray]:
    """(assembled, disassembled goal) relative poses ``q = p1^-1 p2`` of an Assembly."""
    p1 = np.asarray(assembly.static_pose, dtype=float)
    inv = se3.inverse(p1)
    return inv @ np.asarray(assembly.assembled_pose, dtype=float), inv @ np.asarray(assembly.goal_pose, dtype=float)


def _part(part: Any) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(part.vertices, dtype=float), np.asarray(part.faces, dtype=np.int64)


def _assembly_key(assembly: Any, seed: int, budget_s: float, workers: int = 1,
                  depth: str = DEFAULT_EXACT_DEPTH) -> str:
    h = hashlib.sha256()
    for part in (assembly.static, assembly.moving):
        V, F = _part(part)
        h.update(np.ascontiguousarray(V).tobytes())
        h.update(np.ascontiguousarray(F).tobytes())
    for pose in (assembly.static_pose, assembly.assembled_pose, assembly.goal_pose):
        h.update(np.ascontiguousarray(pose, dtype=float).tobytes())
    # more than one search, or a depth other than the field's, enters the key: one search checked
    # by the field keeps the plain key, so that the cache files written under it stay valid
    h.update((f"{seed}:{budget_s}" if workers == 1 else f"{seed}:{budget_s}:{workers} searches").encode())
    if depth != "field":
        h.update(f":depth {depth}".encode())
    # the file is named by the hash of the content; the name is only a label, kept when it is a
    # plain id (never a path: a request's name for its own meshes may be anything)
    label = str(assembly.name) if PLAN_ID_PATTERN.fullmatch(str(assembly.name)) else "assembly"
    return f"{label}-{h.hexdigest()[:16]}"


def cache_dir() -> Path:
    """``$TWINFIT_CACHE/freeflying``, default ``~/.cache/twinfit/freeflying``."""
    env = os.environ.get("TWINFIT_CACHE")
    base = Path(env).expanduser() if env else Path.home() / ".cache" / "twinfit"
    return base / "freeflying"


def free_flying_path(assembly: Any, *, seed: int = 0, time_budget_s: float = FREEFLYING_BUDGET_S,
                     use_cache: bool = True, progress: ProgressCallback | None = None,
                     should_stop: Callable[[], bool] | None = None, workers: int = 1,
                     depth: str = DEFAULT_EXACT_DEPTH) -> np.ndarray:
    """The assembly-direction relative path (disassembled -> assembled), planned or cached in memory
    and in :func:`cache_dir` (keyed by a hash of the meshes, the poses and the planner's settings).
    ``workers``: free-flying searches at once; ``depth``: how the exact check measures a colliding
    pose's depth (:attr:`TightFitEngine.exact_depth`)."""
    key = _assembly_key(assembly, seed, time_budget_s, workers, depth)
    if use_cache and key in _PATH_CACHE:
        return _PATH_CACHE[key]
    from twinfit_core.freeflying import read_path, write_path

    cached = cache_dir() / f"{key}.npz"
    if use_cache and cached.is_file():
        try:
            path = np.asarray(_read_path(read_path, cached), dtype=float)
            _PATH_CACHE[key] = path
            return path
        except InputError:
            pass  # a damaged cache entry: plan again and overwrite it
    from twinfit_core.freeflying import PlannerConfig, TightFitEngine, plan_free_flying

    engine = TightFitEngine(assembly.static, assembly.moving, exact_depth=depth)
    q_start, q_goal = relative_poses(assembly)
    result = plan_free_flying(engine, q_start, q_goal,
                              PlannerConfig(seed=seed, time_budget_s=time_budget_s, workers=workers),
                              progress=progress, should_stop=should_stop)
    if not result.success and result.stats.get("found"):
        # a budget cannot help a path that was found: post-processing could not bring it within
        # the tolerance
        raise InputError(f"the free-flying path of assembly {assembly.name!r} was found but fails the exact "
                         f"check ({result.message}); give a relative path file instead")
    if not result.success:
        raise InputError(f"no free-flying path for assembly {assembly.name!r} within {time_budget_s:g} s "
                         f"({result.message}); give a path file or a larger free-flying budget")
    path = np.asarray(result.assembly_path(), dtype=float)
    _PATH_CACHE[key] = path
    if use_cache:
        try:
            cached.parent.mkdir(parents=True, exist_ok=True)
            write_path(cached, path)
        except OSError:
            pass  # a read-only home: the in-memory cache still works
    return path


def _read_path(read_path: Callable[[Path], Any], file: Path) -> np.ndarray:
    data = read_path(file)
    return data[0] if isinstance(data, tuple) else getattr(data, "path", data)


def plan_assembly(assembly: Any, algorithm: str, *, objective: str | None = None, valid_target: int = 1,
                  time_budget_s: float = 60.0, seed: int = 0, workers: int | None = None, cell: Any = None,
                  relative_path: np.ndarray | None = None, progress: ProgressCallback | None = None,
                  should_stop: Callable[[], bool] | None = None, pathwise: PathwiseConfig | None = None,
                  region: PlacementRegion | None = None, left_grasp: np.ndarray | None = None,
                  right_grasp: np.ndarray | None = None, max_trials: int | None = None,
                  freeflying_budget_s: float = FREEFLYING_BUDGET_S, check_execution: bool | None = None,
                  operation: Any = None, freeflying_workers: int = 1,
                  freeflying_depth: str = DEFAULT_EXACT_DEPTH) -> tuple[AssemblyPlan | None, SearchResult]:
    """Plan ``assembly`` with ``algorithm``; the plan of the best valid placement (None if none).
    Without ``relative_path``, the free-flying planner gives it first (``freeflying_budget_s``,
    ``freeflying_workers`` searches at once, its exact check measuring depth by
    ``freeflying_depth``: "field" or "points").

    ``check_execution`` (default: when the search checks collisions): skip valid placements the
    trajectory streamer would refuse (:func:`execution_problem` with ``operation``, an
    ``OperationConfig``; default home and pick step; the release, retreat, put-down and return with
    R1 holding the assembled pair, :func:`operation_end`)."""
    t0 = time.monotonic()
    if algorithm not in ALGORITHMS:
        raise InputError(f"unknown algorithm {algorithm!r}; expected one of {', '.join(ALGORITHMS)}")
    objective = objective or default_objective(algorithm)
    if objective not in OBJECTIVES:
        raise InputError(f"unknown objective {objective!r}; expected one of {', '.join(OBJECTIVES)}")
    if cell is None:
        from twinfit_core.cell.config import default_cell_config

        cell = default_cell_config()
    if relative_path is None:
        def ff_progress(info: Any) -> None:
            if progress is not None:
                progress({"stage": "free_flying", **dict(info)})

        relative_path = free_flying_path(assembly, seed=seed, time_budget_s=freeflying_budget_s,
                                         progress=ff_progress, should_stop=should_stop, workers=freeflying_workers,
                                         depth=freeflying_depth)
    problem = build_problem(assembly, relative_path, cell, left_grasp, right_grasp)
    pathwise = replace(pathwise or PathwiseConfig(), objective=objective)
    config = SearchConfig(algorithm=algorithm, pathwise=pathwise, valid_target=int(valid_target),
                          time_budget_s=float(time_budget_s), seed=int(seed),
                          workers=int(workers or default_workers()), max_trials=max_trials, region=region,
                          objective=objective)
    world_factory = fitted_world if pathwise.check_collisions else None
    check = check_execution if check_execution is not None else pathwise.check_collisions
    after_release = None
    if check and problem.static_part is not None and problem.moving_part is not None:
        after_release = operation_end(cell, problem.static_part, problem.moving_part, problem.left_grasp,
                                      problem.right_grasp, problem.relative_path[-1], operation)
    if check:
        why = home_problem(cell, operation, after_release)
        if why:
            raise NotExecutableError(f"no plan of {getattr(assembly, 'name', 'this assembly')!r} can be executed: "
                                     f"{why}")
    search_t0 = time.monotonic()
    search = PlacementSearch(problem, config, world_factory=world_factory).run(progress=progress,
                                                                              should_stop=should_stop)
    checked: dict[int, str] = {}  # trial -> why the streamer would refuse it ('' = executable)
    chosen = 0
    for extension in range(MAX_SEARCH_EXTENSIONS + 1):
        if not search.placements or not check:
            break
        chosen = -1
        for i, vp in enumerate(search.placements):
            if vp.trial not in checked:
                checked[vp.trial] = execution_problem(vp.result.joint_path, cell, operation=operation,
                                                      after_release=after_release)
            if not checked[vp.trial]:
                chosen = i
                break
        stopped_early = search.stopped_reason != "target" or (should_stop is not None and should_stop())
        left_s = float(time_budget_s) - (time.monotonic() - search_t0)
        if chosen >= 0 or stopped_early or extension == MAX_SEARCH_EXTENSIONS:
            break
        if left_s < MIN_EXTENSION_S:  # the budget bounds the searches and checks together
            search.stopped_reason = "budget"
            break
        # none of the valid placements is executable: as many again, from the next trial on
        config = replace(config, valid_target=search.valid, first_trial=search.trials,
                         time_budget_s=left_s)
        if progress is not None:
            progress({"stage": "execution_check", "extending_to": 2 * search.valid,
                      "reason": next(iter(checked.values()))})
        later = PlacementSearch(problem, config, world_factory=world_factory).run(
            progress=progress, should_stop=should_stop, continuing=search)
        search = search.followed_by(later, config.ranking)
    if not search.placements:
        return None, search
    refused = [why for why in checked.values() if why]
    if refused:
        search.failures["not executable"] = search.failures.get("not executable", 0) + len(refused)
    if chosen < 0:
        search.stopped_reason = (f"{search.stopped_reason}; none of the {len(search.placements)} valid placements "
                                 f"is executable (first: {refused[0]})")
        return None, search
    plan = plan_from_search(assembly, problem, config, search, planning_s=time.monotonic() - t0, index=chosen)
    if check:
        plan.metrics["skipped_not_executable"] = float(chosen)
    return plan, search


def home_problem(cell: Any, operation: Any = None, end: Any = None) -> str:
    """Why no operation of this assembly can run ('' if one can), whatever the placement: every
    operation starts at home with open, empty grippers, and (with ``end``, :func:`operation_end`)
    ends with R1 holding the assembled pair at one of its put-down poses and R2 at home: none of
    those may be missing. ``operation``: an ``OperationConfig`` (default: its default home)."""
    from twinfit_core.collision.world import CellCollisionWorld
    from twinfit_core.execution.operation import OperationConfig

    home = np.asarray((operation or OperationConfig()).home, dtype=float)
    result = CellCollisionWorld(cell).check(home, report_pairs=True)
    if bool(result.colliding[0]):
        pair = result.pairs[0] if result.pairs else None
        what = f" ({pair[0]} with {pair[1]})" if pair else ""
        return (f"the home configuration with open, empty grippers is in collision{what}, and every operation "
                f"passes through home (another home is needed)")
    if end is not None and end.no_put_down:
        return f"{end.no_put_down} (another grasp of the parts or a smaller put-down clearance is needed)"
    return ""


def execution_problem(joint_path: np.ndarray, cell: Any, limits: Any = None, operation: Any = None,
                      after_release: Any = None) -> str:
    """Why the trajectory streamer would refuse to execute ``joint_path`` (N, 12) from home ('' if
    it would not): the operation (:func:`twinfit_core.execution.operation.build_operation`, config
    ``operation``) with the transfers and the approach checked against the cell's collision world
    with open grippers and no parts, and what follows the release as ``after_release`` decides and
    checks it -- the streamer's own check: an ``OperationEnd`` (:func:`operation_end` /
    :func:`plan_operation_end`: R2's release and retreat, R1's put-down pose), or only a collision
    world (:func:`after_release_world`; R1's put-down pose is then its home). Without it those are
    checked without the parts. ``limits``: default the cell's joint limits."""
    from twinfit_core.collision.world import CellCollisionWorld
    from twinfit_core.errors import TwinfitError
    from twinfit_core.execution.operation import build_operation
    from twinfit_core.execution.operation_end import OperationEnd
    from twinfit_core.execution.timing import ur5e_limits

    if limits is None:
        lim = cell.limits
        limits = ur5e_limits(velocity=float(lim.velocity[0]), acceleration=float(lim.acceleration[0]),
                             jerk=float(lim.jerk[0]))
    end = after_release if isinstance(after_release, OperationEnd) else None
    world = None if after_release is None or end is not None else after_release
    try:
        build_operation(np.asarray(joint_path, dtype=float), limits, config=operation, cell=cell,
                        collision_free=CellCollisionWorld(cell).check_edges, after_release=end,
                        collision_free_after_release=None if world is None else world.check_edges)
    except TwinfitError as exc:  # InputError included
        return str(exc)
    return ""


def build_problem(assembly: Any, relative_path: np.ndarray, cell: Any, left_grasp: np.ndarray | None = None,
                  right_grasp: np.ndarray | None = None) -> PathwiseProblem:
    """The path-wise problem of an assembly: grasps from the caller, the assembly or the default."""
    static, moving = _part(assembly.static), _part(assembly.moving)
    lg, rg = choose_grasps(assembly, relative_path, cell, left_grasp, right_grasp)
    return PathwiseProblem(relative_path=np.asarray(relative_path, dtype=float), cell=cell, left_grasp=lg,
                           right_grasp=rg, static_part=static, moving_part=moving)


def assembly_cell_bounds(assembly: Any, cell: Any) -> dict[str, float]:
    """The cell bounds (m) of :func:`twinfit_core.cell.bounds.cell_bounds`; NaN values when B < D (parts do not fit)."""
    from twinfit_core.cell.bounds import cell_bounds, part_diameter

    d1 = part_diameter(np.asarray(assembly.static.vertices, dtype=float))
    d2 = part_diameter(np.asarray(assembly.moving.vertices, dtype=float))
    base_distance = float(cell.base_distance)
    try:
        b = cell_bounds(base_distance, d1, d2)
    except InputError:
        return {"base_distance": base_distance, "parts_diameter": d1 + d2, "cell_size": math.nan,
                "cell_size_min": math.nan, "single_side_deviation": math.nan}
    return {"base_distance": b.base_distance, "parts_diameter": b.D, "cell_size": b.C,
            "cell_size_min": b.C_min, "single_side_deviation": b.SSD}


def plan_from_search(assembly: Any, problem: PathwiseProblem, config: SearchConfig, search: SearchResult,
                     planning_s: float, index: int = 0) -> AssemblyPlan:
    """The plan of ``search.placements[index]`` (0 = the best by the objective)."""
    best = search.placements[index]
    res = best.result
    q0 = problem.relative_path[0]
    static_pose = res.static_poses[0] if res.static_poses is not None else best.placement.static_pose
    moving_pose = res.moving_poses[0] if res.moving_poses is not None else static_pose @ q0
    metrics = {k: float(res.metrics.get(k, math.nan)) for k in
               ("makespan_deg", "makespan_s", "path_error_m", "path_error_bound_m")}
    metrics.update(trials=search.trials, valid=search.valid, success_rate=search.success_rate,
                   planning_s=planning_s, waypoints=problem.waypoints, trial=best.trial)
    return AssemblyPlan(plan_id="", assembly=str(assembly.name), algorithm=config.algorithm,
                        objective=config.ranking, joint_path=res.joint_path, relative_path=problem.relative_path,
                        static_pose=static_pose, moving_pose=moving_pose, left_grasp=problem.left_grasp,
                        right_grasp=problem.right_grasp, metrics=metrics,
                        cell_bounds=assembly_cell_bounds(assembly, problem.cell), seed=config.seed,
                        cell=cell_record(problem.cell))
