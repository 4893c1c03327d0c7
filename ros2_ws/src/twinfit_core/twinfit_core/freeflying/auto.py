"""Free-flying planning: chooses the searches for an assembly and chains them, then post-processes.

:func:`plan_free_flying` plans a relative path from the assembled pose ``q_start`` (moving part in
the static part's frame) to the disassembled ``q_goal``; :meth:`FreeFlyingResult.assembly_path`
reverses it. In order: a straight segment when it is certified; under ``algorithm="auto"`` the
coupled ride (:mod:`.search.linked`) when the parts are linked wire loops; in a fit tighter than
``connect_clearance`` L the escape along the contacts' free motions (:mod:`.search.contact_escape`:
a pull, a screw; with at most ``ESCAPE_SHARE`` of the budget, up to ``ESCAPE_MAX_S``, then
straight or RRT-Connect to the goal; where it gets stuck, or finds no way on from its free pose,
the sliding RRT below grows on from the poses it got along, ``stats["chain_*"]`` telling each
stage's share of the path); threading
(:mod:`.search.wire_threading`, then straight or RRT-Connect to the goal) when a part is a wire and
the assembled pose is less than ``threading_clearance`` L clear (with at most ``THREADING_SHARE``
of the budget, up to ``THREADING_MAX_S``); then RRT-Connect (:mod:`.search.connect`) when the
assembled pose has ``connect_clearance`` L of clearance, else the sliding RRT (:mod:`.search.rrt`).
A path found is post-processed (:mod:`.postprocess`) and checked exactly on the engine given; the
searches run on a copy with ``search_samples`` surface samples per part (cheaper queries).
``config.workers > 1`` runs several seeds at once (:mod:`.search.parallel`).

One deadline (:class:`~twinfit_core.freeflying.budget.RunClock`) bounds the run: the searches
(and the wire analysis before them) stop ``postprocess_share`` of the time left before it, which
post-processing and its exact check get at least (all that the search leaves, when it ends
sooner); post-processing stops there too, with the last path it checked in full, or the search's
path marked unchecked when it could check none (``stats["exact_check"]``).

Deterministic for a given seed (one ``numpy`` generator drives every random choice of the sliding
search; only the time budget, the iteration limit or ``should_stop`` can cut a run short).

One module because the order of the searches, their shares of the one deadline and the hand-over
of one search's end to the next are one decision, read in one place.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core import se3
from twinfit_core.errors import InputError
from twinfit_core.exact_depth import EXACT_TOLERANCE_FRACTION
from twinfit_core.freeflying.budget import Deadline, OutOfTime, RunClock
from twinfit_core.freeflying.geometry.engine import search_engine
from twinfit_core.freeflying.geometry.loops import LinkedLoops, assembly_linked_loops
from twinfit_core.freeflying.geometry.protocol import Engine, SearchEngine
from twinfit_core.freeflying.geometry.twists import TwistFrame, pose_distance
from twinfit_core.freeflying.postprocess import (
    PostprocessConfig,
    PostprocessResult,
    polish_by_points,
    postprocess_path,
    reinterpolate,
)
from twinfit_core.freeflying.postprocess.process import CHECK_MARGIN
from twinfit_core.freeflying.search.connect import ConnectConfig, plan_connect
from twinfit_core.freeflying.search.contact_escape import EscapeConfig, contact_escape
from twinfit_core.freeflying.search.context import (
    CONTACT_FACTOR,
    MAX_CLUSTER_K,
    RETRACT_ITERATIONS,
    SlidingContext,
    moving_twist_frame,
    sliding_context,
)
from twinfit_core.freeflying.search.linked import LinkedConfig, plan_linked
from twinfit_core.freeflying.search.parallel import plan_in_parallel
from twinfit_core.freeflying.search.rrt import SlidingConfig, plan_sliding
from twinfit_core.freeflying.search.wire_threading import ThreadingConfig, plan_threading
from twinfit_core.progress import ProgressCallback

FloatArray = NDArray[np.float64]

ALGORITHMS = ("auto", "connect", "linked", "sliding", "threading")
AUTO_FOLLOW_RATE = 0.5  # channel-following rate where the parts start in contact (follow_rate None)
THREADING_SHARE = 0.5  # of the budget for threading under "auto" (it ends early when it applies)
THREADING_MAX_S = 30.0  # and at most this: the rest goes to the search that follows where threading fails
ESCAPE_SHARE = 0.5  # of the search budget for the escape along the contacts under "auto" (in a tight fit)
ESCAPE_MAX_S = 30.0  # and at most this: the searches that follow get the rest where it fails
POINTS_PROBE = 4  # poses of a found path whose exact point depths estimate the points check's time
# the field pass before a points polish stops after this many optimizing rounds in a row without
# progress: the polish optimizes the same poses again on exact values, and needs the time
FIELD_PASS_STALL_ROUNDS = 1


@dataclass(frozen=True)
class PlannerConfig:
    """Planner settings; ``None`` lengths are derived from ``engine.scale`` (``L``)."""

    seed: int = 0
    # the whole run of plan_free_flying: search, post-processing and the exact check (module doc)
    time_budget_s: float = 60.0
    # of the time left when the search starts, what it leaves for post-processing and the exact
    # check (they also get what the search does not use)
    postprocess_share: float = 0.25
    max_iterations: int | None = None
    step: float | None = None  # eta, scaled-twist length of one slide step (default 0.005 L)
    max_slide_steps: int = 50  # longest extension, in slide steps
    contact_factor: float = CONTACT_FACTOR  # contacts: signed distance <= contact_factor * eta
    goal_bias: float = 0.1  # extensions towards the goal
    random_direction_rate: float = 0.1  # extensions in a random direction from a random node
    frontier_rate: float = 0.1  # rotations of nodes nearest to the goal
    frontier_size: int = 20  # nodes nearest to the goal the goal bias and frontier pick from
    # the goal bias and frontier rate fade when they stop paying: after this many iterations
    # without a node closer to the goal they are scaled by goal_stall_iterations / stalled
    # iterations, down to stalled_goal_scale (0 iterations: never)
    goal_stall_iterations: int = 500
    stalled_goal_scale: float = 0.2
    # "sliding" (:mod:`.search.rrt`), "connect" (:mod:`.search.connect`), "threading"
    # (:mod:`.search.wire_threading`), "linked" (:mod:`.search.linked`) or "auto" (module doc)
    algorithm: str = "auto"
    # "auto": RRT-Connect when the assembled pose is at least this clear (L); tighter fits need
    # the sliding search, which moves in contact
    connect_clearance: float = 0.02
    # "auto" threads first only when the assembled pose is less clear than this (L): the bead
    # model keeps the ring's offset from the wire, which holds a tight ring; a looser ring has
    # room the fixed offset does not use
    threading_clearance: float = 0.005
    follow_rate: float | None = None  # channel-following extensions (None: AUTO_FOLLOW_RATE when
    # the parts start in contact, else 0)
    follow_steps: int = 150  # longest channel-following extension, in slide steps
    follow_inertia: float = 0.5  # weight of the previous direction against the step just made
    follow_feelers: int = 16  # candidate steps per channel-following step, one batched query (0: slide only)
    coupled_rate: float = 0.5  # extensions moving rotation and translation together; the rest
    # move only the translation or only the rotation towards the target (half each)
    penetration_tolerance: float | None = None  # accepted depth during search (default 0.001 L)
    rotation_length: float | None = None  # rho, length per radian (default: radius of the moving part)
    sample_margin: float | None = None  # growth of the sampling box (default 0.5 L)
    retract_iterations: int = RETRACT_ITERATIONS
    # "sampled", "gradient" or "hybrid" (:mod:`.search.context`)
    contact_model: str = "gradient"
    max_cluster_k: int = MAX_CLUSTER_K
    progress_hz: float = 2.0
    search_samples: int | None = 2048  # surface samples per part of the search engine (None: as given)
    # post-processing
    postprocess: bool = True
    max_step_translation: float | None = None  # final path step bound (default 0.005 L)
    max_step_rotation: float | None = None  # rad (default: max_step_translation / rho)
    exact_tolerance: float | None = None  # exact depth allowed beyond the start's (default EXACT_TOLERANCE_FRACTION L)
    greedy_shortcut: bool = True  # post-processing's greedy pass of farthest certified jumps
    shortcut_attempts: int = 40
    smooth_iterations: int = 2
    # searches with different seeds at once, one process each: of the paths that pass the exact check, the one
    # found in the fewest iterations wins (:mod:`.search.parallel`); 1: this process only
    workers: int = 1


@dataclass
class FreeFlyingResult:
    """Outcome of :func:`plan_free_flying`; ``path`` runs from the assembled pose to the goal."""

    success: bool
    message: str
    path: FloatArray  # (N, 4, 4) relative poses; the partial best when not found
    iterations: int
    tree_size: int
    planning_s: float
    best_distance_to_goal: float
    stats: dict[str, Any] = field(default_factory=dict)
    raw_path: FloatArray | None = None  # planner path before post-processing

    def assembly_path(self) -> FloatArray:
        """The assembly direction: goal (disassembled) -> assembled pose."""
        return self.path[::-1].copy()


def resolve_algorithm(config: PlannerConfig, start_signed_distance: float, scale: float) -> str:
    """The search ``config.algorithm`` names ("auto": connect when the assembled pose is at least
    ``connect_clearance * scale`` clear, else sliding)."""
    if config.algorithm not in ALGORITHMS:
        raise InputError(f"algorithm must be one of {', '.join(ALGORITHMS)}, got {config.algorithm!r}")
    if config.algorithm != "auto":
        return config.algorithm
    return "connect" if start_signed_distance >= config.connect_clearance * scale else "sliding"


def threads_first(config: PlannerConfig, start_signed_distance: float, scale: float) -> bool:
    """Whether the plan tries threading before the search :func:`resolve_algorithm` names:
    always for "threading", for "auto" when the assembled pose is less than
    ``threading_clearance * scale`` clear."""
    return config.algorithm == "threading" or (config.algorithm == "auto"
                                               and start_signed_distance < config.threading_clearance * scale)


def _connect_config(config: PlannerConfig, t0: float, max_iterations: int | None) -> ConnectConfig:
    """The RRT-Connect settings for what is left of ``config``'s budget (the search's, from ``t0``)."""
    return ConnectConfig(seed=config.seed, time_budget_s=max(0.0, config.time_budget_s - (time.perf_counter() - t0)),
                         max_iterations=max_iterations, progress_hz=config.progress_hz,
                         sample_margin=config.sample_margin)


def _thread_then_connect(exact_engine: Engine, engine: Engine, ctx: SlidingContext, q_start: FloatArray,
                         q_goal: FloatArray, sd_goal: float, frame: TwistFrame, config: PlannerConfig,
                         t0: float, tol: float, progress: ProgressCallback | None,
                         should_stop: Callable[[], bool] | None,
                         stats: dict[str, Any]) -> tuple[FloatArray, str] | None:
    """Threading (:mod:`twinfit_core.freeflying.search.wire_threading`) off the wire, then a straight move
    or RRT-Connect (free space) to the goal; the path and a message, or None."""
    budget = config.time_budget_s - (time.perf_counter() - t0)
    share = budget if config.algorithm == "threading" else min(THREADING_SHARE * budget, THREADING_MAX_S)
    threaded = plan_threading(engine, q_start, ThreadingConfig(time_budget_s=max(0.0, share)),
                              tolerance=ctx.tolerance, should_stop=should_stop, context=ctx, progress=progress,
                              q_goal=q_goal, progress_hz=config.progress_hz)
    stats.update({f"threading_{k}": v for k, v in threaded.stats.items() if k != "routes"})
    stats["threading_routes"] = len(threaded.stats.get("routes", []))
    stats["threading_message"] = threaded.message
    if not threaded.success:
        return None
    joined = _join_goal(exact_engine, engine, ctx, threaded.path, q_goal, sd_goal, frame, config, t0, tol, progress,
                        should_stop, stats, "threading_connect_s")
    if isinstance(joined, str):
        stats["threading_message"] = f"{threaded.message}, but no way from there to the goal: {joined}"
        return None
    return np.concatenate([threaded.path, joined[0][1:]]), f"{threaded.message}, then {joined[1]}"


def _join_goal(exact_engine: Engine, engine: Engine, ctx: SlidingContext, path: FloatArray, q_goal: FloatArray,
               sd_goal: float, frame: TwistFrame, config: PlannerConfig, t0: float, tol: float,
               progress: ProgressCallback | None, should_stop: Callable[[], bool] | None, stats: dict[str, Any],
               seconds_key: str, budget_s: float | None = None) -> tuple[FloatArray, str] | str:
    """From the end of ``path`` (a free pose) to the goal: a certified straight move, else RRT-Connect
    (``budget_s``, default what is left of ``config``'s budget from ``t0``). The joining poses (from
    that end) and how, or why not."""
    end = path[-1]
    max_t, max_r = ctx.eta, ctx.eta / frame.rho
    sd_end = float(ctx.signed_distance(end[None])[0])
    ok, seg, _ = ctx.segment_valid(end, q_goal, max_t, max_r, -ctx.tolerance, sd0=sd_end, sd1=sd_goal)
    if ok:
        return seg, "straight to the goal"
    connect_config = _connect_config(config, t0, max_iterations=None)
    if budget_s is not None:
        connect_config = replace(connect_config, time_budget_s=max(0.0, min(budget_s, connect_config.time_budget_s)))
    found = plan_connect(exact_engine, end, q_goal, frame, connect_config, search=engine, tolerance=tol,
                         progress=progress, should_stop=should_stop)
    stats[seconds_key] = found.seconds
    if not found.success:
        return found.message
    return found.path, f"RRT-Connect to the goal ({found.seconds:.1f} s)"


@dataclass(frozen=True)
class _Escaped:
    """What the escape stage leaves: a path to the goal (``reached``) or the poses from the start
    it certified on its way (the furthest toward the goal), for the sliding RRT to grow on from."""

    reached: bool
    path: FloatArray
    message: str


def _escape_then_connect(exact_engine: Engine, engine: Engine, ctx: SlidingContext, q_start: FloatArray,
                         q_goal: FloatArray, sd_start: float, sd_goal: float, frame: TwistFrame,
                         config: PlannerConfig, t0: float, tol: float, progress: ProgressCallback | None,
                         should_stop: Callable[[], bool] | None,
                         stats: dict[str, Any]) -> _Escaped:
    """The escape along the contacts (:mod:`twinfit_core.freeflying.search.contact_escape`) with
    ``ESCAPE_SHARE`` of the search budget (up to ``ESCAPE_MAX_S``), then the way to the goal from
    the free pose it reaches with at most ``ESCAPE_SHARE`` of what is left. Where it gets stuck,
    or finds no way from its free pose, the poses it got along are kept for the search after it."""
    budget = max(0.0, config.time_budget_s - (time.perf_counter() - t0))
    escape_config = EscapeConfig(free_distance=config.connect_clearance * float(engine.scale),
                                 time_budget_s=min(ESCAPE_SHARE * budget, ESCAPE_MAX_S),
                                 progress_hz=config.progress_hz)
    escaped = contact_escape(ctx, q_start, q_goal, escape_config, sd_start=sd_start, should_stop=should_stop,
                             progress=progress)
    stats["escape_message"] = escaped.message
    stats.update({f"escape_{k}": v for k, v in escaped.stats.items()})
    if not escaped.success:
        return _Escaped(False, escaped.path, escaped.message)
    left = max(0.0, config.time_budget_s - (time.perf_counter() - t0))
    joined = _join_goal(exact_engine, engine, ctx, escaped.path, q_goal, sd_goal, frame, config, t0, tol, progress,
                        should_stop, stats, "escape_connect_s", budget_s=ESCAPE_SHARE * left)
    if isinstance(joined, str):
        stats["escape_message"] = f"{escaped.message}, but no way from there to the goal: {joined}"
        return _Escaped(False, escaped.path, stats["escape_message"])
    return _Escaped(True, np.concatenate([escaped.path, joined[0][1:]]), f"{escaped.message}, then {joined[1]}")


def _chain_stats(path: FloatArray, escape_poses: int, goal_poses: int, frame: TwistFrame,
                 stats: dict[str, Any]) -> None:
    """How much of a chained path (start, escape part, sliding RRT part, final segment to the
    goal) each stage made: poses after the start and the centre's travel (parts' units)."""
    centres = frame.world_center(path)
    steps = np.linalg.norm(np.diff(centres, axis=0), axis=1)  # steps[i]: from pose i to i + 1
    ends = {"escape": escape_poses, "rrt": len(path) - 1 - goal_poses, "goal": len(path) - 1}
    begin = 0
    for stage, end in ends.items():
        stats[f"chain_{stage}_poses"] = end - begin
        stats[f"chain_{stage}_travel"] = float(np.sum(steps[begin:end]))
        begin = end


def _linked_plan(exact_engine: Engine, engine: Engine, loops: LinkedLoops, q_start: FloatArray, q_goal: FloatArray,
                 frame: TwistFrame, config: PlannerConfig, t0: float, tol: float,
                 should_stop: Callable[[], bool] | None, progress: ProgressCallback | None,
                 stats: dict[str, Any]) -> tuple[FloatArray, str] | None:
    """The coupled ride of :mod:`twinfit_core.freeflying.search.linked` on the linked wire loops
    ``loops``: the path and a message, or None."""
    budget = max(0.0, config.time_budget_s - (time.perf_counter() - t0))
    found = plan_linked(exact_engine, q_start, q_goal, frame, LinkedConfig(seed=config.seed, time_budget_s=budget),
                        search=engine, tolerance=tol, linked=loops, should_stop=should_stop, progress=progress)
    stats.update({f"linked_{k}": v for k, v in found.stats.items() if k != "algorithm"})
    stats["linked_message"] = found.message
    return (found.path, found.message) if found.success else None


def postprocess_config(config: PlannerConfig, L: float, frame: TwistFrame, clearance_floor: float) -> PostprocessConfig:
    """The :class:`~twinfit_core.freeflying.postprocess.PostprocessConfig` the planner uses for a
    path of parts of size ``L`` (``None`` step bounds and tolerance derive from ``L``)."""
    max_t = config.max_step_translation if config.max_step_translation is not None else 0.005 * L
    max_r = config.max_step_rotation if config.max_step_rotation is not None else max_t / frame.rho
    exact_tol = config.exact_tolerance if config.exact_tolerance is not None else EXACT_TOLERANCE_FRACTION * L
    return PostprocessConfig(max_step_translation=max_t, max_step_rotation=max_r, exact_tolerance=exact_tol,
                             clearance_floor=clearance_floor, greedy_shortcut=config.greedy_shortcut,
                             shortcut_attempts=config.shortcut_attempts,
                             smooth_iterations=config.smooth_iterations, seed=config.seed)


def mesh_warnings(engine: SearchEngine) -> list[str]:
    """The warnings the parts' loading left (:class:`~twinfit_core.freeflying.geometry.meshes.MeshReport`)."""
    out: list[str] = []
    for part in (getattr(engine, "static", None), getattr(engine, "moving", None)):
        report = getattr(part, "report", None)
        out += [str(w) for w in getattr(report, "warnings", ())]
    return out


def _check_pose(name: str, q: ArrayLike) -> FloatArray:
    q = np.asarray(q, dtype=float)
    if q.shape != (4, 4) or not bool(se3.is_rigid(q, tol=1e-6)):
        raise InputError(f"{name} must be a 4x4 rigid transform")
    return q


def plan_free_flying(engine: Engine, q_start: ArrayLike, q_goal: ArrayLike, config: PlannerConfig | None = None,
                     progress: ProgressCallback | None = None,
                     should_stop: Callable[[], bool] | None = None,
                     on_found: Callable[[int], bool] | None = None,
                     iteration_limit: Callable[[], int | None] | None = None,
                     on_checked: Callable[[int, bool], None] | None = None,
                     clock: RunClock | None = None) -> FreeFlyingResult:
    """Plans a relative path from the assembled pose ``q_start`` to the disassembled ``q_goal`` (module doc).

    ``engine`` is a :class:`~twinfit_core.freeflying.geometry.engine.TightFitEngine` (or anything
    with the members of :class:`~twinfit_core.freeflying.geometry.protocol.Engine`).
    Returns a :class:`FreeFlyingResult`; when no path is found within the time budget (or
    ``should_stop()`` turns true) ``success`` is False and ``path`` leads to the node closest
    to the goal. ``config.workers > 1``: :func:`~twinfit_core.freeflying.search.parallel.plan_in_parallel`.
    ``on_found(iterations)`` is asked when the search has found a path (after ``iterations``
    iterations), before post-processing: False drops it (another worker's path is taken);
    ``on_checked(iterations, ok)`` is told after post-processing whether the path passed the
    exact check; ``iteration_limit()`` can end the search early
    (:func:`~twinfit_core.freeflying.budget.stop_reason`). All three are for
    :mod:`~twinfit_core.freeflying.search.parallel`. ``clock``: the run's budget (default one of
    ``config.time_budget_s`` from now): its deadline bounds the run (module doc), and the stages
    "search", "post-processing" and "exact check" are booked on it.
    """
    config = config or PlannerConfig()
    if not (math.isfinite(config.time_budget_s) and config.time_budget_s >= 0):
        raise InputError(f"time_budget_s must be a finite number of seconds >= 0, got {config.time_budget_s!r}")
    if not (isinstance(config.workers, int) and config.workers >= 1):
        raise InputError(f"workers must be a positive integer, got {config.workers!r}")
    if config.goal_stall_iterations < 0 or not 0.0 <= config.stalled_goal_scale <= 1.0:
        raise InputError(f"goal_stall_iterations must be >= 0 and stalled_goal_scale in [0, 1], got "
                         f"{config.goal_stall_iterations!r} and {config.stalled_goal_scale!r}")
    if not 0.0 <= config.postprocess_share < 1.0:
        raise InputError(f"postprocess_share must be in [0, 1), got {config.postprocess_share!r}")
    if config.workers > 1:
        return plan_in_parallel(plan_free_flying, engine, q_start, q_goal, config, progress=progress,
                                should_stop=should_stop, clock=clock)
    q_start = _check_pose("q_start", q_start)
    q_goal = _check_pose("q_goal", q_goal)
    t0 = time.perf_counter()
    clock = clock if clock is not None else RunClock(config.time_budget_s)
    deadline = clock.deadline
    clock.enter("search")
    left = max(0.0, deadline.left())
    reserve = config.postprocess_share * left if config.postprocess else 0.0  # post-processing's at least
    search_config = replace(config, time_budget_s=max(0.0, left - reserve))
    search_deadline = t0 + search_config.time_budget_s

    def search_over() -> bool:
        return time.perf_counter() >= search_deadline or (should_stop is not None and bool(should_stop()))

    def wire_analysis_over() -> bool:  # the centre lines take seconds on large parts: progress
        if progress is not None:
            progress({"iterations": 0, "tree_size": 1, "best_distance_to_goal": best_d,
                      "elapsed_s": time.perf_counter() - t0, "phase": "centre lines"})
        return search_over()
    L = float(engine.scale)
    frame = moving_twist_frame(engine, config.rotation_length)
    exact_engine = engine
    engine = search_engine(engine, config.search_samples)
    margin = float(config.sample_margin) if config.sample_margin is not None else 0.5 * L
    rng = np.random.default_rng(config.seed)
    ctx = sliding_context(engine, rng, frame=frame, step=config.step, contact_factor=config.contact_factor,
                          tolerance=config.penetration_tolerance, retract_iterations=config.retract_iterations,
                          max_cluster_k=config.max_cluster_k, contact_model=config.contact_model)
    eta, tol = ctx.eta, ctx.tolerance
    max_t_check, max_r_check = eta, eta / frame.rho

    sd_start, sd_goal = (float(v) for v in ctx.signed_distance(np.stack([q_start, q_goal])))
    # An assembly that already touches may start slightly deeper than the tolerance.
    ctx.tolerance = max(tol, -sd_start + 0.5 * tol)
    stats: dict[str, Any] = {"step": eta, "penetration_tolerance": ctx.tolerance, "rho": frame.rho,
                             "start_signed_distance": sd_start, "goal_signed_distance": sd_goal}
    best_d = float(pose_distance(q_start, q_goal, frame))  # the partial best until a search improves on it
    start_only = q_start[None].copy()  # the path of a plan that found nothing: the assembled pose

    found_loops: list[LinkedLoops | None] = []

    def start_loops(stop: Callable[[], bool]) -> LinkedLoops | None:
        """The parts' linked wire loops at the assembled pose, or None (found once: the coupled
        ride's dispatch and a failure's diagnosis share it; centre lines from the cache).
        :class:`~twinfit_core.freeflying.budget.OutOfTime` when ``stop()`` ends the centre lines."""
        if not found_loops:
            found_loops.append(assembly_linked_loops(exact_engine, q_start, should_stop=stop))
        return found_loops[0]

    def finish(success: bool, message: str, path: FloatArray, iterations: int,
               nodes: int = 1) -> FreeFlyingResult:
        result = _finish(success, message, path, iterations, nodes)
        result.stats["time_budget_s"] = config.time_budget_s
        result.stats["search_budget_s"] = search_config.time_budget_s
        if not result.success and not stats.get("found") and search_config.time_budget_s < config.time_budget_s:
            result.message = (f"{result.message}; the search had {search_config.time_budget_s:.3g} s of the "
                              f"{config.time_budget_s:g} s budget, the rest was kept for post-processing")
        result.stats["run_s"] = time.perf_counter() - t0  # search, post-processing and the exact check
        warnings = mesh_warnings(exact_engine)
        if warnings:  # the parts' own caveats (an open mesh): the user sees them with the outcome
            result.stats["warnings"] = warnings
            result.message = f"{result.message}; warning: {'; '.join(warnings)}"
        return result

    def _finish(success: bool, message: str, path: FloatArray, iterations: int, nodes: int) -> FreeFlyingResult:
        stats["engine_calls"] = ctx.engine_calls
        stats["found"] = success  # the search found a path (before the exact check of post-processing)
        if not success:
            try:
                loops = start_loops(deadline.passed)
            except Exception:  # noqa: BLE001 - a diagnosis must not turn "not found" into an error (nor the budget)
                loops = None
            if loops is not None:
                linked = loops.describe()
                stats["linked_loops"] = linked
                if "linked_message" in stats:
                    why = f"the coupled ride, the search for linked loops, found no way ({stats['linked_message']})"
                else:
                    why = "only the coupled ride (algorithm auto or linked) takes linked loops apart"
                message = f"{message}. {linked[0].upper()}{linked[1:]}: {why}"
        result = FreeFlyingResult(success, message, path, iterations, nodes, time.perf_counter() - t0,
                                  best_d if not success else 0.0, stats, raw_path=path.copy())
        if success and on_found is not None and not on_found(iterations):
            result.success = stats["found"] = False  # this path is dropped: another worker's is taken
            result.message = "another worker's path, found in fewer iterations, passed the exact check"
            return result
        if success and config.postprocess:
            clock.enter("post-processing")
            post = _postprocess(exact_engine, engine, ctx, path, config, L, frame, rng, clock, progress, stats)
            result.path = post.path
            stats.update(post.stats)
            if not post.ok:
                result.success = False
                result.message = f"{message}, but {post.message}"
            elif post.stats["budget_cut"]:
                result.message = f"{message}; {post.message}"
        if success and on_checked is not None:
            on_checked(iterations, result.success)
        return result

    if sd_goal < -tol:
        return finish(False, f"the goal pose penetrates the static part by {-sd_goal:.3g} "
                             f"(tolerance {tol:.3g}): no path can end there", start_only, 0)

    # Direct try first: many disassemblies are a straight pull.
    ok, seg, _ = ctx.segment_valid(q_start, q_goal, max_t_check, max_r_check, -ctx.tolerance, sd0=sd_start,
                                   sd1=sd_goal)
    if ok:
        return finish(True, "straight segment from the assembled pose to the goal", seg, 0)

    algorithm = resolve_algorithm(config, sd_start, L)
    if config.algorithm in ("auto", "linked"):
        # linked wire loops come apart only by the coupled ride: try it first
        try:
            loops = start_loops(wire_analysis_over)
        except OutOfTime as exc:  # unknown: not tried again (a failure's diagnosis would redo the same work)
            loops, stats["wire_analysis"] = None, str(exc)
            found_loops.append(None)
        linked = None if loops is None else _linked_plan(exact_engine, engine, loops, q_start, q_goal, frame,
                                                         search_config, t0, tol, should_stop, progress, stats)
        if linked is not None:
            stats["algorithm"] = "linked"
            return finish(True, linked[1], linked[0], 0)
        if config.algorithm == "linked":
            why = "the parts are not linked wire loops" if loops is None else stats["linked_message"]
            return finish(False, f"no path found: {why}", start_only, 0)
    escape_seed: FloatArray | None = None
    if config.algorithm == "auto" and algorithm == "sliding":
        # most parts in a tight fit leave along a motion the contacts allow (a pull, a screw): after
        # the coupled ride (linked loops come apart only by it), before the searches of any fit
        escaped = _escape_then_connect(exact_engine, engine, ctx, q_start, q_goal, sd_start, sd_goal, frame,
                                       search_config, t0, tol, progress, should_stop, stats)
        if escaped.reached:
            stats["algorithm"] = "escape"
            return finish(True, escaped.message, escaped.path, 0)
        if len(escaped.path) > 1:  # the sliding RRT grows on from where the escape got
            escape_seed = escaped.path
    if threads_first(config, sd_start, L):
        # a ring tight on a wire comes off like a bead: try that first (it ends soon where it applies)
        threaded = _thread_then_connect(exact_engine, engine, ctx, q_start, q_goal, sd_goal, frame, search_config,
                                        t0, tol, progress, should_stop, stats)
        if threaded is not None:
            stats["algorithm"] = "threading"
            return finish(True, threaded[1], threaded[0], 0)
        if config.algorithm == "threading":
            return finish(False, f"no path found: {stats['threading_message']}", start_only, 0)
    stats["algorithm"] = algorithm
    follow_rate = config.follow_rate
    if follow_rate is None:  # channel following where the parts start in contact
        follow_rate = AUTO_FOLLOW_RATE if sd_start <= ctx.threshold else 0.0
    stats["follow_rate"] = follow_rate
    if algorithm == "connect":
        found = plan_connect(exact_engine, q_start, q_goal, frame,
                             _connect_config(search_config, t0, max_iterations=config.max_iterations), search=engine,
                             tolerance=tol, progress=progress, should_stop=should_stop,
                             iteration_limit=iteration_limit)
        stats.update({f"connect_{k}": v for k, v in found.stats.items()})
        best_d = found.best_distance_to_goal
        return finish(found.success, found.message, found.path, found.iterations, sum(found.tree_sizes))

    slid = plan_sliding(ctx, q_start, q_goal, sd_start, sd_goal, _sliding_config(search_config, follow_rate, margin), rng,
                        t0, stats, progress=progress, should_stop=should_stop, iteration_limit=iteration_limit,
                        seed_path=escape_seed)
    best_d = slid.best_distance_to_goal
    message = slid.message
    if escape_seed is not None:
        stats["chained_from"] = "escape"
        if slid.success:
            _chain_stats(slid.path, stats["path_seeded_poses"] - 1, stats["path_goal_poses"], frame, stats)
            message = (f"{message}, grown on from the escape along the contacts "
                       f"({stats['chain_escape_poses']} of its {len(escape_seed) - 1} steps kept)")
        else:
            message = f"{message}, grown on from the escape along the contacts ({len(escape_seed) - 1} steps)"
    return finish(slid.success, message, slid.path, slid.iterations, slid.tree_size)


def _sliding_config(config: PlannerConfig, follow_rate: float, sample_margin: float) -> SlidingConfig:
    """The sliding RRT's settings of this plan (its follow rate and sampling margin resolved)."""
    return SlidingConfig(time_budget_s=config.time_budget_s, max_iterations=config.max_iterations,
                         max_slide_steps=config.max_slide_steps, goal_bias=config.goal_bias,
                         random_direction_rate=config.random_direction_rate, frontier_rate=config.frontier_rate,
                         frontier_size=config.frontier_size, goal_stall_iterations=config.goal_stall_iterations,
                         stalled_goal_scale=config.stalled_goal_scale, follow_rate=follow_rate,
                         follow_steps=config.follow_steps, follow_inertia=config.follow_inertia,
                         follow_feelers=config.follow_feelers, coupled_rate=config.coupled_rate,
                         sample_margin=sample_margin, progress_hz=config.progress_hz)


def _postprocess(exact_engine: Engine, engine: Engine, ctx: SlidingContext, path: FloatArray, config: PlannerConfig,
                 L: float, frame: TwistFrame, rng: np.random.Generator, clock: RunClock,
                 progress: ProgressCallback | None, stats: dict[str, Any]) -> PostprocessResult:
    """Post-processing of a path found, on the full-resolution engine, until ``clock``'s deadline;
    with depth measured by points, the field's rounds first (cheap), then exact point depths where
    still too deep. The field's pass stops early enough for the points' check of the path (its
    seconds per pose measured on a few poses), by at most half of the time left, and after
    ``FIELD_PASS_STALL_ROUNDS`` optimizing rounds without progress. ``stats`` gets the field
    rounds' numbers in that case."""
    deadline = clock.deadline
    post_cfg = postprocess_config(config, L, frame, ctx.threshold)
    post_ctx = ctx
    if exact_engine is not engine:  # post-processing works on the full-resolution engine
        post_ctx = sliding_context(exact_engine, rng, frame=frame, step=ctx.eta, contact_factor=config.contact_factor,
                                   tolerance=ctx.tolerance, retract_iterations=config.retract_iterations,
                                   max_cluster_k=config.max_cluster_k, contact_model="sampled")
    if getattr(exact_engine, "exact_depth", "field") != "points":
        return postprocess_path(exact_engine, path, post_cfg, frame=frame, context=post_ctx, deadline=deadline,
                                progress=progress, clock=clock)
    poses = reinterpolate(path, post_cfg.max_step_translation, post_cfg.max_step_rotation).shape[0]
    probe = path[:: max(1, len(path) // POINTS_PROBE)][:POINTS_PROBE]
    prepare = getattr(exact_engine, "prepare_exact", None)
    if callable(prepare):  # built once (the command line builds it before the search)
        with clock.stage("exact check"):
            prepare()
    t = time.perf_counter()
    with clock.stage("exact check"):
        exact_engine.penetration_exact(probe, "points")
    # at most half of what is left: skipped, the field's pass would leave the points the raw path
    points_check_s = min(CHECK_MARGIN * poses * (time.perf_counter() - t) / len(probe), 0.5 * max(0.0, deadline.left()))
    field_cfg = replace(post_cfg, stall_rounds=FIELD_PASS_STALL_ROUNDS)
    by_field = postprocess_path(exact_engine, path, field_cfg, frame=frame, context=post_ctx, depth="field",
                                clearance=False, deadline=Deadline(deadline.at - points_check_s), progress=progress,
                                clock=clock)
    post = polish_by_points(exact_engine, by_field.path, post_cfg, frame=frame, context=post_ctx,
                            deadline=deadline, progress=progress, clock=clock)
    post.stats["budget_cut"] = list(dict.fromkeys(by_field.stats["budget_cut"] + post.stats["budget_cut"]))
    stats.update({f"{k}_field": v for k, v in by_field.stats.items()
                  if k in ("max_penetration", "allowed_penetration", "postprocess_s", "retract_rounds",
                           "stopped_stalled", "worst_by_round", "bad_by_round")})
    post.stats["postprocess_s"] += by_field.stats["postprocess_s"]
    post.stats["exact_check_s"] += by_field.stats["exact_check_s"]
    post.stats["max_penetration_before"] = by_field.stats["max_penetration_before"]
    return post
