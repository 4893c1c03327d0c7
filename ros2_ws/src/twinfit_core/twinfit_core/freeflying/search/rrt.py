"""The sliding RRT: a TR-RRT-style tree grown in contact from the assembled pose towards the goal.

Assembly by disassembly: one tree grows from the assembled relative pose ``q_start`` towards the
disassembled ``q_goal``. Each iteration picks a node and a target, and slides
(:class:`~.context.SlidingContext`) from the node towards it, adding every step as a node:

- targets: uniform SE(3) samples (the moving part's centre in the box around start and goal grown
  by ``sample_margin``), the nearest node in the weighted metric ``|delta centre| + rho * angle``;
  ``random_direction_rate`` of the extensions go in a random direction from a uniformly chosen
  node (the nearest-neighbour rule keeps picking the outermost, often wedged node);
- goal bias: from one of the ``frontier_size`` nodes nearest the goal, the whole twist or two
  phases (turn to the goal orientation, then translate, the way bayonets and keys come apart);
  frontier re-orientations; decoupled extensions (``1 - coupled_rate`` of them move only the
  translation or only the rotation). The goal bias and frontier rate fade (:func:`goal_fade`)
  once ``goal_stall_iterations`` pass without a node closer to the goal: in a maze the nodes
  nearest the goal can sit in a dead end;
- channel following (``follow_rate``): the slide continues a node's own motion and bends it
  towards the step actually made (``follow_inertia``), trying ``follow_feelers`` candidate steps
  in one batched query, so a part threaded on a bent channel follows it round its bends;
- after every extension the straight segment to the goal, certified by conservative advancement.

Deterministic for a given seed (one ``numpy`` generator drives every random choice; only the time
budget, the iteration limit or ``should_stop`` can cut a run short).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twinfit_core import se3
from twinfit_core.freeflying.budget import stop_reason
from twinfit_core.freeflying.geometry.twists import TwistFrame, pose_distance, twist_between
from twinfit_core.freeflying.search.context import SlidingContext
from twinfit_core.freeflying.search.tree import PoseTree
from twinfit_core.progress import ProgressCallback

FloatArray = NDArray[np.float64]

GOAL_PROGRESS = 0.001  # a node at least this much closer to the goal, in L, is progress (goal_fade)


@dataclass(frozen=True)
class SlidingConfig:
    """The settings of one sliding search (:class:`~twinfit_core.freeflying.auto.PlannerConfig`
    documents them); lengths are resolved, in the parts' units."""

    time_budget_s: float  # from the plan's start ``t0``
    max_iterations: int | None
    max_slide_steps: int
    goal_bias: float
    random_direction_rate: float
    frontier_rate: float
    frontier_size: int
    goal_stall_iterations: int
    stalled_goal_scale: float
    follow_rate: float
    follow_steps: int
    follow_inertia: float
    follow_feelers: int
    coupled_rate: float
    sample_margin: float  # growth of the sampling box
    progress_hz: float


@dataclass
class SlidingResult:
    """Outcome of :func:`plan_sliding`: ``path`` runs from the start to the goal when found, else to
    the node nearest the goal (``best_distance_to_goal`` from it)."""

    success: bool
    message: str
    path: FloatArray
    iterations: int
    tree_size: int
    best_distance_to_goal: float


def plan_sliding(ctx: SlidingContext, q_start: FloatArray, q_goal: FloatArray, sd_start: float, sd_goal: float,
                 config: SlidingConfig, rng: np.random.Generator, t0: float, stats: dict[str, Any],
                 progress: ProgressCallback | None = None, should_stop: Callable[[], bool] | None = None,
                 iteration_limit: Callable[[], int | None] | None = None,
                 seed_path: FloatArray | None = None) -> SlidingResult:
    """Grows the sliding RRT (module doc) from ``q_start`` (signed distance ``sd_start``) until a
    certified segment reaches ``q_goal``, the budget (from ``t0``) passes, ``should_stop()`` or
    ``iteration_limit()`` (:func:`~twinfit_core.freeflying.budget.stop_reason`) ends it. ``stats``
    gets the goal fade.

    ``seed_path``: poses from ``q_start`` (its first) an earlier stage reached, added as a chain of
    nodes from the root before the first iteration, so the tree grows on from where that stage
    got (its end is the node nearest the goal and farthest from the start the picks favour).
    ``stats["seeded_nodes"]`` counts them and, when found, ``stats["path_seeded_poses"]`` counts
    the found path's poses from the chain (the root included) and ``stats["path_goal_poses"]``
    those of the final segment to the goal (the goal included)."""
    frame, eta, L = ctx.frame, ctx.eta, float(ctx.engine.scale)
    max_t_check, max_r_check = eta, eta / frame.rho
    tree = PoseTree(q_start, frame, capacity=4096, sd=sd_start)
    best_i, best_d = 0, float(pose_distance(q_start, q_goal, frame))
    seeded = _seed_chain(ctx, tree, seed_path)
    stats["seeded_nodes"] = seeded
    if seeded:
        d_seed = tree.distances(q_goal)
        best_i = int(np.argmin(d_seed))
        best_d = float(d_seed[best_i])
    c_start, c_goal = frame.world_center(q_start), frame.world_center(q_goal)
    lo = np.minimum(c_start, c_goal) - config.sample_margin
    hi = np.maximum(c_start, c_goal) + config.sample_margin
    period = 1.0 / config.progress_hz if config.progress_hz > 0 else math.inf
    last_report = -math.inf
    iterations = 0

    def report(force: bool = False) -> None:
        nonlocal last_report
        now = time.perf_counter()
        if progress is not None and (force or now - last_report >= period):
            last_report = now
            progress({"iterations": iterations, "tree_size": tree.size,
                      "best_distance_to_goal": best_d, "elapsed_s": now - t0})

    def extend(near: int, target: FloatArray | None, keep: slice,
               direction: FloatArray | None, follow: bool = False) -> tuple[int, FloatArray, float]:
        """Slides from node ``near`` towards ``target`` (components ``keep`` of the twist) or
        along ``direction``; adds every step as a node; returns the last node. ``follow``: the
        direction bends after every step towards the step just made (channel following)."""
        nonlocal best_i, best_d
        q = tree.poses[near]
        sd_q = float(tree.sd[near])
        parent = near
        ctx.begin_extension(q, sd_q)
        steps = config.follow_steps if follow else config.max_slide_steps
        budget_left = steps * eta  # length of one extension
        for _ in range(steps):
            if direction is not None:
                unit, remaining = direction, budget_left
            else:
                xs = np.zeros(6)
                xs[keep] = frame.scale(twist_between(q, target, frame))[keep]
                n = float(np.linalg.norm(xs))
                if n < 0.5 * eta:
                    break
                unit, remaining = xs / n, min(n, budget_left)
            moved = None
            if follow and config.follow_feelers > 0 and sd_q <= ctx.threshold:  # in contact
                felt = ctx.feel_step(q, unit, min(eta, remaining), config.follow_feelers)
                if felt is not None:
                    moved = (*felt, float(pose_distance(q, felt[0], frame)))
            if moved is None:
                moved = ctx.slide_step(q, sd_q, unit, remaining)
            if moved is None:
                break
            budget_left -= moved[2]
            if follow and direction is not None:
                direction = follow_direction(q, moved[0], direction, frame, config.follow_inertia)
            q, sd_q, _ = moved
            parent = tree.add(q, parent, sd=sd_q)
            d = float(pose_distance(q, q_goal, frame))
            if d < best_d:
                best_i, best_d = parent, d
            if budget_left <= 0.5 * eta or time.perf_counter() - t0 >= config.time_budget_s:
                break
        return parent, q, sd_q

    full, translation, rotation = slice(0, 6), slice(0, 3), slice(3, 6)
    closest_d, closer_at = best_d, 0  # progress towards the goal, for goal_fade
    while True:
        stopped = stop_reason(t0, config.time_budget_s, iterations, config.max_iterations, should_stop,
                              iteration_limit)
        if stopped is not None:
            break
        iterations += 1
        if best_d < closest_d - GOAL_PROGRESS * L:
            closest_d, closer_at = best_d, iterations
        # in a maze the nodes nearest the goal sit in a dead end: stop feeding it
        fade = goal_fade(iterations - closer_at, config.goal_stall_iterations, config.stalled_goal_scale)
        goal_bias, frontier_rate = config.goal_bias * fade, config.frontier_rate * fade
        stats["goal_fade"], stats["goal_stalled_iterations"] = fade, iterations - closer_at
        r = rng.random()
        # Decoupled variants: narrow passages often need a rotation held while translating.
        v = rng.random()
        keep = full if v < config.coupled_rate else (translation if v < 0.5 * (1.0 + config.coupled_rate)
                                                     else rotation)
        if r < goal_bias:
            # Goal: slide towards it with the whole twist, or in two phases (first turn to the
            # goal's orientation, then translate), the way bayonets and keys come apart.
            near = _pick_near_goal(tree, q_goal, frame, config.frontier_size, rng, translation_only=False)
            if keep == full:
                last, q, sd_q = extend(near, q_goal, full, None)
            else:
                last, q, sd_q = extend(near, q_goal, rotation, None)
                last, q, sd_q = extend(last, q_goal, translation, None)
        elif r < goal_bias + frontier_rate:
            # Frontier: re-orient one of the nodes nearest the goal (in translation) towards a
            # random rotation, so that held alignments can later be pulled through a passage.
            near = _pick_near_goal(tree, q_goal, frame, config.frontier_size, rng, translation_only=True)
            target = se3.make(_random_rotation(rng), np.zeros(3))
            target[:3, 3] = frame.world_center(tree.poses[near]) - target[:3, :3] @ frame.center
            last, q, sd_q = extend(near, target, rotation, None)
        elif r < goal_bias + frontier_rate + config.follow_rate:
            # Channel following: continue a node's own motion (the twist from its parent) and
            # let the contacts bend it, for long parts threaded on a curved channel or wire.
            u = rng.random()
            if u < 0.5:  # the channel's far ends: nodes farthest from the start
                near = _pick_far_from(tree, q_start, frame, config.frontier_size, rng)
            elif u < 0.75:
                near = _pick_near_goal(tree, q_goal, frame, config.frontier_size, rng, translation_only=True)
            else:
                near = int(rng.integers(tree.size))
            direction = _momentum(tree, near, frame, rng)
            last, q, sd_q = extend(near, None, full, direction, follow=True)
        elif r < goal_bias + frontier_rate + config.follow_rate + config.random_direction_rate:
            # random direction from a uniformly chosen node: nearest-neighbour (Voronoi) bias
            # keeps extending the outermost, often wedged, node of a tight passage
            near = int(rng.integers(tree.size))
            direction = rng.normal(size=6)
            last, q, sd_q = extend(near, None, full, direction / np.linalg.norm(direction))
        else:
            target = se3.make(_random_rotation(rng), np.zeros(3))
            target[:3, 3] = rng.uniform(lo, hi) - target[:3, :3] @ frame.center
            near = tree.nearest(target)
            last, q, sd_q = extend(near, target, keep, None)
        if last != near:
            ok, seg, _ = ctx.segment_valid(q, q_goal, max_t_check, max_r_check, -ctx.tolerance, sd0=sd_q,
                                           sd1=sd_goal)
            if ok:
                chain = tree.chain(last)
                path = np.concatenate([tree.poses[chain], seg[1:]])
                stats["path_seeded_poses"] = int(np.count_nonzero(np.asarray(chain) <= seeded))
                stats["path_goal_poses"] = len(seg) - 1
                best_d = 0.0
                report(force=True)
                return SlidingResult(True, f"path found after {iterations} iterations", path, iterations, tree.size,
                                     best_d)
        report()
    report(force=True)
    budget = f"{config.time_budget_s:g} s" if stopped == "time budget" else stopped
    return SlidingResult(False, f"no path found ({budget}, {iterations} iterations, {tree.size} nodes); "
                                f"partial path ends {best_d:.3g} from the goal", tree.path_to(best_i), iterations,
                         tree.size, best_d)


def _seed_chain(ctx: SlidingContext, tree: PoseTree, seed_path: FloatArray | None) -> int:
    """Adds the poses of ``seed_path`` after its first (the tree's root) as a chain of nodes from
    the root, their signed distances in one batched query; the number added."""
    if seed_path is None or len(seed_path) < 2:
        return 0
    poses = np.asarray(seed_path, dtype=float)[1:]
    sds = ctx.signed_distance(poses)
    parent = 0
    for q, sd in zip(poses, sds, strict=True):
        parent = tree.add(q, parent, sd=float(sd))
    return len(poses)


def goal_fade(stalled: int, stall_iterations: int, floor: float) -> float:
    """Scale of the goal bias and frontier rate after ``stalled`` iterations without a node closer
    to the goal: 1 up to ``stall_iterations``, then ``stall_iterations / stalled``, at least
    ``floor`` (``stall_iterations`` 0: always 1)."""
    if stall_iterations <= 0 or stalled <= stall_iterations:
        return 1.0
    return max(float(floor), stall_iterations / stalled)


def _pick_near_goal(tree: PoseTree, q_goal: FloatArray, frame: TwistFrame, k: int, rng: np.random.Generator,
                    translation_only: bool) -> int:
    """A random one of the ``k`` nodes nearest to the goal (full metric or centre distance)."""
    if translation_only:
        d = se3.norm3(tree.centers[: tree.size] - frame.world_center(q_goal))
    else:
        d = tree.distances(q_goal)
    k = min(k, tree.size)
    candidates = np.arange(tree.size) if k == tree.size else np.argpartition(d, k - 1)[:k]
    candidates = candidates[np.argsort(d[candidates], kind="stable")]
    # favour the nearest: geometric over the sorted candidates
    i = min(int(rng.geometric(0.3)) - 1, k - 1)
    return int(candidates[i])


def _pick_far_from(tree: PoseTree, q_ref: FloatArray, frame: TwistFrame, k: int, rng: np.random.Generator) -> int:
    """A random one of the ``k`` nodes whose centres are farthest from that of ``q_ref``."""
    d = se3.norm3(tree.centers[: tree.size] - frame.world_center(q_ref))
    k = min(k, tree.size)
    candidates = np.arange(tree.size) if k == tree.size else np.argpartition(-d, k - 1)[:k]
    candidates = candidates[np.argsort(-d[candidates], kind="stable")]
    i = min(int(rng.geometric(0.3)) - 1, k - 1)
    return int(candidates[i])


def follow_direction(q0: FloatArray, q1: FloatArray, previous: FloatArray, frame: TwistFrame,
                     inertia: float) -> FloatArray:
    """Unit scaled twist for the next channel-following step: ``inertia`` of the previous
    direction plus the rest of the step actually made from ``q0`` to ``q1`` (after projection
    and retract, it shows where the channel goes)."""
    made = frame.scale(twist_between(q0, q1, frame))
    n = float(np.linalg.norm(made))
    if n < 1e-15:
        return previous
    mix = inertia * previous + (1.0 - inertia) * made / n
    m = float(np.linalg.norm(mix))
    return mix / m if m > 1e-12 else previous


def _momentum(tree: PoseTree, i: int, frame: TwistFrame, rng: np.random.Generator) -> FloatArray:
    """Unit scaled twist of the move that reached node ``i`` (random for the root), slightly
    perturbed so repeated follows from one node differ."""
    parent = int(tree.parents[i])
    noise = rng.normal(size=6)
    noise /= np.linalg.norm(noise)
    if parent < 0:
        return noise
    made = frame.scale(twist_between(tree.poses[parent], tree.poses[i], frame))
    n = float(np.linalg.norm(made))
    if n < 1e-15:
        return noise
    mix = made / n + 0.3 * noise
    return mix / np.linalg.norm(mix)


def _random_rotation(rng: np.random.Generator) -> FloatArray:
    q = rng.normal(size=4)
    return se3.quat_to_matrix(q / np.linalg.norm(q))
