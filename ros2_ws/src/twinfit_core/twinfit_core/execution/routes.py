"""Transfers between two 12-joint configurations: joint-space routes of ruckig point-to-point segments.

Every leg is a straight joint line timed rest to rest. With a collision checker,
:func:`transfer_route` tries the routes of :func:`route_candidates` in their documented order
(direct, one arm at a time, via ready poses), then a seeded route search (:func:`search_route`),
and returns the first whose sampled trajectory is collision-free; if none is, it refuses with
"the <phase> motion collides".

With the cell's collision world behind the checker (its ``check_edges``, or an
:class:`~twinfit_core.collision.edges.EdgeCache` that a caller keeps across transfers), the legs of
several candidate routes are checked in one batch, each edge once, and sampled trajectories with
:func:`~twinfit_core.collision.edges.first_colliding_edge`: the same samples, fewer world checks.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from twinfit_core.collision.edges import EdgeCache
from twinfit_core.collision.world import CellCollisionWorld
from twinfit_core.errors import TwinfitError
from twinfit_core.execution.timing import Limits, TimedTrajectory, concatenate, point_to_point
from twinfit_core.kinematics.ur5e import UR5E_LIMITS

#: ``collision_free(qa (N, 12), qb (N, 12)) -> (N,) bool`` (e.g. ``CellCollisionWorld.check_edges``)
EdgeChecker = Callable[[np.ndarray, np.ndarray], np.ndarray]

#: :func:`transfer_route` screens the legs of the candidate routes in these groups (candidate
#: indices where a group ends; the last group runs to the end): the direct line alone (usually
#: free), then the next few, then all the others at once
SCREEN_GROUPS = (1, 8)
#: :func:`search_route` checks the steps of up to this many iterations in one batch
SEARCH_BATCH = 8


def edge_cache(collision_free: EdgeChecker | None) -> EdgeCache | None:
    """The :class:`EdgeCache` behind an edge checker: the checker itself, a fresh cache of the world
    whose ``check_edges`` it is, or None for any other checker (then it is called as it is)."""
    if isinstance(collision_free, EdgeCache):
        return collision_free
    world = getattr(collision_free, "__self__", None)
    if isinstance(world, CellCollisionWorld) and getattr(collision_free, "__func__", None) is \
            CellCollisionWorld.check_edges:
        return EdgeCache(world)
    return None


def folded_like_home(q_arm: np.ndarray, home_arm: np.ndarray) -> tuple[float, float]:
    """Shoulder lift and elbow (rad) of one arm folded like at home, on the elbow side of ``q_arm``:
    home's own (lift, elbow), or its mirror ``(-pi - lift, -elbow)`` when the elbow signs differ (the
    same upper arm and forearm as home turned by pi in pan); the lift is shifted by a multiple of
    2 pi (same pose) to the one nearest ``q_arm``'s."""
    lift, elbow = float(home_arm[1]), float(home_arm[2])
    if elbow * float(q_arm[2]) < 0.0:
        lift, elbow = -np.pi - lift, -elbow
    lift += 2.0 * np.pi * round((float(q_arm[1]) - lift) / (2.0 * np.pi))
    if abs(lift) > 2.0 * np.pi:  # stay within the UR5e's +-2 pi
        lift -= np.sign(lift) * 2.0 * np.pi
    return lift, elbow


def ready_pose(q: np.ndarray, home: np.ndarray, keep: tuple[int, ...] = (0, 3, 4, 5)) -> np.ndarray:
    """Home (12,) with each arm's joints ``keep`` (indices 0..5) taken from ``q`` and the shoulder
    lift and elbow folded like at home on ``q``'s elbow side (:func:`folded_like_home`). Default: the
    arm turned (pan, wrists) as at ``q`` but folded -- the way into and out of a working pose;
    ``keep=(0,)``: home turned to the pan of ``q``."""
    r = np.array(home, dtype=np.float64).reshape(12)
    q = np.asarray(q, dtype=np.float64).reshape(12)
    for base in (0, 6):
        r[base + 1], r[base + 2] = folded_like_home(q[base:base + 6], r[base:base + 6])
        for j in keep:
            r[base + j] = q[base + j]
    return r


def _mix(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    return np.concatenate([left[:6], right[6:]])


#: ready poses tried by :func:`route_candidates`: (label, joints kept from the working end)
READY_KINDS = (("ready", (0, 3, 4, 5)), ("turned home", (0,)))


def route_candidates(qa: np.ndarray, qb: np.ndarray, home: np.ndarray) -> list[tuple[str, list[np.ndarray]]]:
    """Joint-space routes ``qa -> ... -> qb`` (name, waypoints incl. both ends), in the order tried:

    1. ``direct``: both arms together along the straight joint line;
    2. ``left first`` / ``right first``: one arm moves while the other waits, then the other;
    3. through an intermediate pose ``r``, for each of :data:`READY_KINDS` (``ready``: the pan and
       wrists of the working end with home's shoulder lift and elbow; ``turned home``: home with the
       working end's pan) and each end (the goal's, i.e. turn folded then reach out, then the
       start's, i.e. fold then turn; skipped where ``r`` equals an end, as for home itself), in this
       order: both arms ``qa -> r -> qb``; both to ``r``, then one arm to ``qb`` (left, then right
       first); one arm to ``r``, the other, then both to ``qb`` (left, right first); one arm all the
       way ``qa -> r -> qb``, then the other (left, right first).

    Every leg is a straight joint line. Consecutive duplicate waypoints are dropped and routes with
    the same waypoints appear once (the first name is kept).
    """
    qa = np.asarray(qa, dtype=np.float64).reshape(12)
    qb = np.asarray(qb, dtype=np.float64).reshape(12)
    out: list[tuple[str, list[np.ndarray]]] = [
        ("direct", [qa, qb]),
        ("left first", [qa, _mix(qb, qa), qb]),
        ("right first", [qa, _mix(qa, qb), qb]),
    ]
    for kind, keep in READY_KINDS:
        for end, q_end in (("goal", qb), ("start", qa)):
            r = ready_pose(q_end, home, keep)
            if min(np.max(np.abs(r - qa)), np.max(np.abs(r - qb))) < 1e-9:
                continue
            label = f"{kind} of the {end}"
            out += [
                (f"via {label}", [qa, r, qb]),
                (f"via {label}, then left first", [qa, r, _mix(qb, r), qb]),
                (f"via {label}, then right first", [qa, r, _mix(r, qb), qb]),
                (f"left first to {label}, then both", [qa, _mix(r, qa), r, qb]),
                (f"right first to {label}, then both", [qa, _mix(qa, r), r, qb]),
                (f"left first via {label}", [qa, _mix(r, qa), _mix(qb, qa), _mix(qb, r), qb]),
                (f"right first via {label}", [qa, _mix(qa, r), _mix(qa, qb), _mix(r, qb), qb]),
            ]
    seen: set[bytes] = set()
    unique: list[tuple[str, list[np.ndarray]]] = []
    for name, waypoints in out:
        kept = [waypoints[0]]
        for w in waypoints[1:]:
            if np.max(np.abs(w - kept[-1])) > 1e-9:
                kept.append(w)
        key = np.round(np.array(kept), 9).tobytes()
        if key not in seen:
            seen.add(key)
            unique.append((name, kept))
    return unique


def search_route(qa: np.ndarray, qb: np.ndarray, collision_free: EdgeChecker, *, iterations: int = 400,
                 step_rad: float = 0.6, seed: int = 0, lower: np.ndarray | None = None,
                 upper: np.ndarray | None = None, widen_rad: float = 1.0) -> list[np.ndarray] | None:
    """Waypoints ``qa -> ... -> qb`` (12-joint, straight collision-free legs) found by a seeded
    bidirectional RRT (RRT-connect) in joint space, then shortcut greedily; None if no route within
    ``iterations``. Samples are drawn from the box around both ends widened by 1 rad, within the UR5e
    joint range (default) or ``lower``/``upper`` (12,). Deterministic for a given seed."""
    lo = np.tile(UR5E_LIMITS.lower, 2) if lower is None else np.asarray(lower, dtype=np.float64)
    hi = np.tile(UR5E_LIMITS.upper, 2) if upper is None else np.asarray(upper, dtype=np.float64)
    box_lo = np.maximum(np.minimum(qa, qb) - widen_rad, lo)
    box_hi = np.minimum(np.maximum(qa, qb) + widen_rad, hi)
    rng = np.random.default_rng(seed)
    # the random targets, drawn in the order the loop below uses them (the draws do not depend on
    # what the checks find, so drawing them first gives the same numbers)
    targets: list[np.ndarray | None] = [None if rng.random() < 0.1 else rng.uniform(box_lo, box_hi)
                                        for _ in range(iterations)]

    def free(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.asarray(collision_free(np.atleast_2d(a), np.atleast_2d(b)), dtype=bool)

    nodes = [np.empty((iterations * 2 + 2, 12)), np.empty((iterations * 2 + 2, 12))]
    parent = [np.full(iterations * 2 + 2, -1), np.full(iterations * 2 + 2, -1)]
    count = [1, 1]
    nodes[0][0], nodes[1][0] = qa, qb

    def step(t: int, target: np.ndarray) -> tuple[int, np.ndarray, bool]:
        """Tree ``t``'s nearest node to ``target``, the new node one step toward it, and whether
        that reaches it."""
        dist = np.linalg.norm(nodes[t][:count[t]] - target, axis=1)
        i = int(np.argmin(dist))
        d = target - nodes[t][i]
        n = float(np.max(np.abs(d)))
        reached = n <= step_rad
        return i, (target if reached else nodes[t][i] + d * (step_rad / n)), reached

    def add(t: int, i: int, q_new: np.ndarray) -> int:
        k = count[t]
        nodes[t][k], parent[t][k] = q_new, i
        count[t] += 1
        return k

    def extend(t: int, target: np.ndarray) -> tuple[int, bool]:
        """One step of tree ``t`` toward ``target``: (index of the new node or -1, reached)."""
        i, q_new, reached = step(t, target)
        if not free(nodes[t][i], q_new)[0]:
            return -1, False
        return add(t, i, q_new), reached

    def branch(t: int, k: int) -> list[np.ndarray]:
        out = []
        while k >= 0:
            out.append(nodes[t][k].copy())
            k = int(parent[t][k])
        return out

    # Most steps toward a random target collide and leave both trees as they were, so the steps of
    # the next few iterations are proposed from the same trees and checked in one batch; the first
    # free one is taken as the loop one iteration at a time would take it (the later ones were
    # proposed from trees that this step changes, and are proposed again).
    it, batch = 0, 1
    while it < iterations:
        span = range(it, min(it + batch, iterations))
        proposals = []
        for j in span:
            t = j % 2
            goal = targets[j]
            proposals.append((t, *step(t, nodes[1 - t][0] if goal is None else goal)))
        ok = free(np.array([nodes[t][i] for t, i, _, _ in proposals]), np.array([q for _, _, q, _ in proposals]))
        if not ok.any():
            it, batch = span.stop, min(2 * batch, SEARCH_BATCH)
            continue
        m = int(np.argmax(ok))
        t, i, q_new, _ = proposals[m]
        k = add(t, i, q_new)
        it, batch = span[m] + 1, 1
        while True:  # connect the other tree to the new node
            j, reached = extend(1 - t, nodes[t][k])
            if j < 0:
                break
            if reached:  # node j of tree 1 - t equals node k of tree t
                k_a, k_b = (k, j) if t == 0 else (j, k)
                return _shortcut(branch(0, k_a)[::-1] + branch(1, k_b)[1:], free)
    return None


def _shortcut(path: list[np.ndarray], free: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> list[np.ndarray]:
    """From each kept waypoint, jump to the farthest later one joined by a free straight leg."""
    out = [path[0]]
    i = 0
    while i < len(path) - 1:
        later = np.array(path[i + 1:])
        ok = free(np.repeat(path[i][None], len(later), axis=0), later)
        i = i + 1 + int(np.flatnonzero(ok).max()) if ok.any() else i + 1
        out.append(path[i])
    return out


def transfer_route(name: str, qa: np.ndarray, qb: np.ndarray, limits: Limits,
                   collision_free: EdgeChecker | None, *, home: np.ndarray | None = None,
                   output_dt: float = 0.01, notes: list[str] | None = None,
                   search_iterations: int = 400) -> tuple[TimedTrajectory, str]:
    """The first collision-free route of :func:`route_candidates` from ``qa`` to ``qb`` as one
    trajectory (ruckig point-to-point segments joined at rest) and the route's name.

    Without ``collision_free`` the direct line is returned unchecked. A route is first screened by
    checking its straight legs, then its sampled trajectory is checked exactly like a single
    transfer. When none is free, a seeded route search (:func:`search_route`, ``search_iterations``;
    0 = off) is the last resort. Raises ``TwinfitError("the <name> motion collides ...")`` when no
    route is free."""
    qa = np.asarray(qa, dtype=np.float64).reshape(12)
    qb = np.asarray(qb, dtype=np.float64).reshape(12)
    h = qa if home is None else np.asarray(home, dtype=np.float64).reshape(12)
    if np.max(np.abs(qb - qa)) < 1e-12:
        return TimedTrajectory.hold(qa), "direct"
    if collision_free is None:
        tr = point_to_point(qa, qb, limits, output_dt=output_dt)
        require_collision_free(name, tr, None, notes if notes is not None else [])
        return tr, "direct"
    cache = edge_cache(collision_free)
    check: EdgeChecker = cache if cache is not None else collision_free
    ends = np.array([qa, qb])
    ends_free = np.asarray(check(ends, ends), dtype=bool)
    if not np.all(ends_free):
        where = "start" if not ends_free[0] else "goal"
        raise TwinfitError(f"the {name} motion collides: its {where} configuration is in collision")
    candidates = route_candidates(qa, qb, h)
    screened = 0
    for i, (route, waypoints) in enumerate(candidates):
        if cache is not None and i >= screened:
            screened = next((g for g in SCREEN_GROUPS if g > i), len(candidates))
            _screen_legs(cache, [w for _, w in candidates[i:screened]])
        tr = _route_trajectory(name, waypoints, limits, check, output_dt)
        if tr is not None:
            return tr, route
    if search_iterations > 0:
        waypoints = search_route(qa, qb, check, iterations=search_iterations, seed=0)
        if waypoints is not None:
            tr = _route_trajectory(name, waypoints, limits, check, output_dt)
            if tr is not None:
                return tr, f"searched ({len(waypoints) - 1} legs)"
    raise TwinfitError(f"the {name} motion collides: none of {len(candidates)} joint-space routes "
                       f"(direct, one arm at a time, via ready poses) is collision-free"
                       + (f", nor a route search of {search_iterations} iterations" if search_iterations else ""))


def _screen_legs(cache: EdgeCache, routes: list[list[np.ndarray]]) -> None:
    """Check the legs of ``routes`` (waypoint lists) in one batch (each edge once), so that the
    routes' own screening answers from ``cache``."""
    starts = [w for way in routes for w in way[:-1]]
    if starts:
        cache(np.array(starts), np.array([w for way in routes for w in way[1:]]))


def _route_trajectory(name: str, waypoints: list[np.ndarray], limits: Limits, collision_free: EdgeChecker,
                      output_dt: float) -> TimedTrajectory | None:
    """Point-to-point segments through ``waypoints`` joined at rest, or None if a leg or the
    sampled trajectory collides."""
    starts, ends = np.array(waypoints[:-1]), np.array(waypoints[1:])
    if not np.all(np.asarray(collision_free(starts, ends), dtype=bool)):
        return None
    tr = concatenate([point_to_point(a, b, limits, output_dt=output_dt) for a, b in zip(starts, ends, strict=True)])
    try:
        require_collision_free(name, tr, collision_free, [])
    except TwinfitError:
        return None
    return tr


def require_collision_free(name: str, tr: TimedTrajectory, collision_free: EdgeChecker | None,
                           notes: list[str]) -> None:
    """Raise ``TwinfitError("the <name> motion collides ...")`` when a step between consecutive
    points of ``tr`` collides; without a checker, note that the checks were skipped."""
    if collision_free is None:
        if "collision checks skipped (no collision world)" not in notes:
            notes.append("collision checks skipped (no collision world)")
        return
    q = tr.positions
    if q.shape[0] < 2:
        return
    cache = edge_cache(collision_free)
    if cache is not None:  # the same edges and samples, each point once, few batches
        k = cache.first_colliding_edge(q)
    else:
        free = np.asarray(collision_free(q[:-1], q[1:]), dtype=bool)
        k = -1 if np.all(free) else int(np.argmin(free))
    if k >= 0:
        raise TwinfitError(f"the {name} motion collides (at t = {tr.time[k]:.2f} s)")
