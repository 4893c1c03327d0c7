"""Linked wire loops taken apart: the *coupled ride*.

Two linked hooks (each part's loop pierced by the other part's wire, the loops' gaps narrower than
the wires; :mod:`~twinfit_core.freeflying.geometry.loops`) hold each other by two links. Neither
comes undone alone; they come undone together, in these steps (:mod:`.rides` has the moves):

1. *Coupled ride* (:func:`coupled_ride`): the relative pose is carried along both wires'
   rotation-minimizing frames at once, one centre-line index a step, each step pushed out by the
   clearance LP (:func:`~twinfit_core.freeflying.search.clearance.maximize_clearance`) with both
   *section rows* held (each wire's current point kept in the other part's loop plane, to first
   order). It steers by the measured piercing indices: the second link's index follows the line
   from its start to the *waypoint* (on each wire, where its own loop's span ends in the ride's
   direction), held back or hurried a step where it runs ahead or behind; a step that makes the
   first wire pierce the moving loop twice gives way to the first of a few alternative steps
   (``ALTERNATIVES``) that does not. It ends where both links are undone, at the crux (a step
   deeper than the tolerance), or where it stalls.
2. *Past the crux* (:func:`past_the_crux`): the last clear pose carried on by fixed index offsets
   (``PAST``) along both wires, pushed out freely and joined by a short RRT-Connect;
3. the *second ride* alone (:meth:`~.rides.Rider.ride`) off the moving wire's far end;
4. RRT-Connect to the goal.

Which ride goes to which end (each wire has two): :func:`ride_pairs` gives the four pairs, the
*crossed* ones first (one ride towards its wire's loop tip, the other away from it).
:func:`plan_linked` rides both crossed pairs first (a ride that undoes both links goes straight to
the goal), then tries past their cruxes, then the other two pairs. The poses of step 1 are not
joined pose to pose: post-processing re-interpolates the path and checks it exactly.
Deterministic (no random draws outside the seeded joins; iteration caps), within the budget.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twinfit_core.freeflying.geometry.loops import LinkedLoops, assembly_linked_loops
from twinfit_core.freeflying.geometry.protocol import Engine
from twinfit_core.freeflying.geometry.twists import TwistFrame
from twinfit_core.freeflying.search.clearance import maximize_clearance
from twinfit_core.freeflying.search.result import SearchOutcome
from twinfit_core.freeflying.search.rides import Ride, RideConfig, Rider, linked_rides

FloatArray = NDArray[np.float64]


ALTERNATIVES = ((1, 0), (1, 2), (0, 1), (0, 2), (1, 3))  # (first-rail, second-rail) steps tried in turn
PAST = ((50, 40), (50, 10), (35, 40), (35, 25), (20, 25), (20, 40))  # index offsets past the crux


@dataclass(frozen=True)
class LinkedConfig:
    """Settings of :func:`plan_linked`."""

    seed: int = 0
    time_budget_s: float = 60.0
    lp_iterations: int = 8  # clearance LP iterations per coupled step
    max_steps: int = 2000  # coupled steps at most
    stall_steps: int = 60  # ... and in a row without a centre-line index gained
    past: tuple[tuple[int, int], ...] = PAST
    past_iterations: int = 2000  # RRT-Connect iterations of a join past the crux
    goal_iterations: int = 2000  # ... from the second ride's end to the goal
    rides: RideConfig = field(default_factory=RideConfig)


LinkedResult = SearchOutcome


def _nearest(hits: list[int], k: int) -> int | None:
    return min(hits, key=lambda h: abs(h - k)) if hits else None


def _nearest_hit(ride: Ride, q: FloatArray, k: int) -> int | None:
    return _nearest(ride.threaded_at(q), k)


def coupled_ride(search: Engine, frame: TwistFrame, q_start: FloatArray, first: tuple[Ride, int],
                 second: tuple[Ride, int], waypoint: tuple[int, int], tolerance: float, lp_iterations: int = 8,
                 max_steps: int = 2000, stall_steps: int = 60,
                 stopped: Callable[[], bool] | None = None) -> tuple[FloatArray, list[list[int]], str]:
    """The poses of the coupled ride (module doc, step 1) from ``q_start``, threaded at the two
    rides' first indices, where the first rail pierces the hoop at each of them
    (:meth:`Ride.threaded_at`), and why it ended. ``waypoint``: (first rail's index, second
    rail's index), centre-line indices."""
    (r1, s), (r2, m) = first, second
    s0, m0 = s, m
    sw, mw = waypoint[0] + r1.pad, waypoint[1] + r2.pad
    q = np.asarray(q_start, dtype=float)
    poses, hits = [q], [r1.threaded_at(q)]
    best_progress, since_best = 0, 0

    def step_by(ds: int, dm: int) -> tuple[bool, float, FloatArray, int, int, list[int]]:
        s1 = s + r1.direction * ds
        m1 = m + r2.direction * dm
        m1 = min(m1, r2.last) if r2.direction > 0 else max(m1, r2.last)
        p = q
        if s1 != s:
            p = r1.carry(p, s, s1)
        if m1 != m:
            p = r2.carry(p, m, m1)
        rows = [r.section_row(p, k, frame) for r, k in ((r1, s1), (r2, m1)) if not r.past_end(k)]
        opt = maximize_clearance(search, p, frame, fixed=np.array(rows) if rows else None, iterations=lp_iterations)
        pierced = r1.threaded_at(opt.pose)
        return len(pierced) <= 1, float(opt.signed_distance), opt.pose, s1, m1, pierced

    sd = math.inf
    for _ in range(max_steps):
        second_hits = r2.threaded_at(q)
        if not hits[-1] and not second_hits and sd >= 0.5 * tolerance:
            return np.array(poses), hits, "both links undone"
        if s == r1.last and m == r2.last:
            return np.array(poses), hits, "both rides past their ends"
        if stopped is not None and stopped():
            return np.array(poses), hits, "time budget"
        sa, ma = _nearest(hits[-1], s), _nearest(second_hits, m)
        ds = 0 if s == r1.last else 1
        dm = 1
        if sa is not None and ma is not None and sw != s0:
            want = m0 + (sa - s0) / (sw - s0) * (mw - m0)  # the second index on the line to the waypoint
            ahead = (ma - want) * r2.direction
            dm = 0 if ahead > 2 else (2 if ahead < -2 else 1)
        best = None
        for a, b in [(ds, dm), *((a * ds, b) for a, b in ALTERNATIVES if (a * ds, b) != (ds, dm))]:
            tried = step_by(a, b)
            if tried[0] and tried[1] >= -tolerance:
                best = tried
                break
            if best is None or (tried[0], tried[1]) > (best[0], best[1]):
                best = tried
        assert best is not None
        _, sd, q, s, m, pierced = best
        poses.append(q)
        hits.append(pierced)
        progress = (s - s0) * r1.direction + (m - m0) * r2.direction
        best_progress, since_best = (progress, 0) if progress > best_progress else (best_progress, since_best + 1)
        if since_best >= stall_steps:
            return np.array(poses), hits, f"stalled: no index gained in {stall_steps} steps"
        if sd < -tolerance:
            return np.array(poses), hits, f"the crux: a step penetrates {-sd:.3g} (tolerance {tolerance:.3g})"
    return np.array(poses), hits, f"{max_steps} steps"


def past_the_crux(rider: Rider, q_goal: FloatArray, first: tuple[Ride, int], second: tuple[Ride, int],
                  q0: FloatArray, config: LinkedConfig,
                  tried: list[dict[str, Any]]) -> FloatArray | None:
    """From the coupled ride's last clear pose ``q0``: carried on by each of ``config.past``
    (both rails' frames), pushed out freely and joined by a short RRT-Connect; from the first that
    joins, the second ride alone off its rail's end and RRT-Connect to the goal (module doc,
    steps 2-4). The path from ``q0`` to the goal, or None; ``tried`` gets a line per offset."""
    (r1, _), (r2, _) = first, second
    hits1, hits2 = r1.threaded_at(q0), r2.threaded_at(q0)
    if not hits1 or not hits2:
        return None  # not at a crux of the two rides
    s, m = min(hits1), min(hits2)
    for ds, dm in config.past:
        if rider.stopped():
            return None
        s1 = s + r1.direction * ds
        s1 = s1 if (s1 - r1.last) * r1.direction <= 0 else r1.last
        q = maximize_clearance(rider.search, r2.carry(r1.carry(q0, s, s1), m, m + r2.direction * dm), rider.frame,
                               iterations=20).pose
        hits = r2.threaded_at(q)
        entry: dict[str, Any] = {"past": [ds, dm], "joined": False}
        tried.append(entry)
        if not hits:
            continue
        rider.report("past the crux", s1 - r1.pad)
        piece = rider.join(q0, q, config.past_iterations)
        entry["joined"] = piece is not None
        if piece is None:
            continue
        done = rider.ride(r2, q, min(hits, key=lambda h: abs(h - m - r2.direction * dm)))
        entry["second_ride"] = done is not None
        if done is None:
            continue
        rider.report("to the goal", -1)
        tail = rider.join(done[0][-1], q_goal, config.goal_iterations)
        entry["goal"] = tail is not None
        if tail is not None:
            return np.concatenate([piece, done[0][1:], tail[1:]])
    return None


@dataclass
class CoupledRide:
    """One coupled ride (module doc, step 1) of a pair of rides, and where it ended."""

    first: tuple[Ride, int]
    second: tuple[Ride, int]
    waypoint: tuple[int, int]
    poses: FloatArray
    ended: str
    clear: int  # the last pose clear by half the tolerance with the first rail through the hoop at most once
    undone: bool  # both links undone at the last pose (neither wire through the other's loop), clear
    seconds: float

    def describe(self) -> str:
        return f"static wire to its end {self.first[0].end}, moving wire to its end {self.second[0].end}"

    def stats(self) -> dict[str, Any]:
        return {"rides": [self.first[0].end, self.second[0].end], "waypoint": list(self.waypoint),
                "steps": len(self.poses) - 1, "ended": self.ended, "undone": self.undone, "seconds": self.seconds}


def ride_pairs(rides: list[tuple[Ride, int]], linked: LinkedLoops) -> list[tuple[tuple[Ride, int], tuple[Ride, int],
                                                                               tuple[int, int]]]:
    """The (first, second, waypoint) pairs of rides to try, in order: the first ride the moving
    loop along the static wire, the second the static loop along the moving wire, to either end
    each. The waypoint: each wire's index where its own loop's span ends in the ride's
    direction (its tip riding towards the tip, its body point riding away). *Crossed* pairs
    first (one ride towards its wire's loop tip, the other away from it, either way round), then
    the other two."""
    sl, ml = linked.static_loop, linked.moving_loop
    static = [(r, k) for r, k in rides if r.rail_part == "static"]
    moving = [(r, k) for r, k in rides if r.rail_part == "moving"]
    pairs = []
    for to_static_tip, to_moving_tip in ((True, False), (False, True), (False, False), (True, True)):
        first = next(((r, k) for r, k in static if (r.end == sl.tip) == to_static_tip), None)
        second = next(((r, k) for r, k in moving if (r.end == ml.tip) == to_moving_tip), None)
        if first is not None and second is not None:
            pairs.append((first, second, (sl.tip if to_static_tip else sl.body, ml.tip if to_moving_tip else ml.body)))
    return pairs


def _ride_pair(rider: Rider, search: Engine, q_start: FloatArray, first: tuple[Ride, int], second: tuple[Ride, int],
               waypoint: tuple[int, int], config: LinkedConfig) -> CoupledRide:
    t = time.perf_counter()
    rider.report(f"coupled ride (static to {first[0].end}, moving to {second[0].end})", first[1] - first[0].pad)
    poses, pierced, ended = coupled_ride(search, rider.frame, q_start, first, second, waypoint, rider.tolerance,
                                         config.lp_iterations, config.max_steps, config.stall_steps, rider.stopped)
    sd = np.asarray(search.signed_distance(poses), dtype=float)
    clear = max((i for i in range(len(poses)) if sd[i] >= 0.5 * rider.tolerance and len(pierced[i]) <= 1), default=0)
    last = poses[-1]
    undone = bool(sd[-1] >= 0.5 * rider.tolerance and not pierced[-1] and not second[0].threaded_at(last)
                  and not first[0].other_linked(last))
    # undone: the last pose is clear and pierced nowhere, so it is the last clear one too
    return CoupledRide(first, second, waypoint, poses, ended, clear, undone, time.perf_counter() - t)


def plan_linked(engine: Engine, q_start: FloatArray, q_goal: FloatArray, frame: TwistFrame,
                config: LinkedConfig | None = None, search: Engine | None = None, tolerance: float | None = None,
                linked: LinkedLoops | None = None, should_stop: Callable[[], bool] | None = None,
                progress: Callable[[dict[str, Any]], None] | None = None) -> LinkedResult:
    """Takes linked wire loops apart (module doc). ``engine`` gives the exact checks (the joins),
    ``search`` (default ``engine``) the signed distances of the LP steps; ``linked`` (default:
    found from the parts' centre lines) the loops. The pairs of rides (:func:`ride_pairs`): the
    crossed pairs' coupled rides first, a ride that undoes both links straight to the goal; then
    past the crossed pairs' cruxes; then the other pairs, each ride and past its crux."""
    config = config or LinkedConfig()
    t0 = time.perf_counter()
    q_start = np.asarray(q_start, dtype=float)
    q_goal = np.asarray(q_goal, dtype=float)
    search = engine if search is None else search
    tol = float(tolerance) if tolerance is not None else 0.001 * float(engine.scale)
    stats: dict[str, Any] = {"algorithm": "linked"}
    linked = linked if linked is not None else assembly_linked_loops(engine, q_start)
    if linked is None:
        return LinkedResult(False, "the parts are not linked wire loops", q_start[None].copy(), stats)
    rides, why = linked_rides(engine, q_start, config.rides.past_end)
    pairs = ride_pairs(rides, linked)
    if not pairs:
        return LinkedResult(False, f"no coupled ride applies ({why or 'the loops are not threaded once each'})",
                            q_start[None].copy(), stats)
    rider = Rider(engine, search, frame, config.rides, tol, t0 + config.time_budget_s, should_stop, progress, t0)
    done: list[CoupledRide] = []
    tried: list[dict[str, Any]] = []

    def finish(ride: CoupledRide, rest: FloatArray) -> LinkedResult:
        path = np.concatenate([ride.poses[:ride.clear + 1], rest[1:]])
        path[0], path[-1] = q_start, q_goal
        record(ride)
        return LinkedResult(True, f"the linked loops slid apart together ({ride.describe()}; {len(path)} poses)",
                            path, stats)

    def record(ride: CoupledRide | None = None) -> None:
        stats.update({"coupled": [r.stats() for r in done], "past_the_crux": tried, "joins": rider.joins,
                      "connect_iterations": rider.iterations, "seconds": time.perf_counter() - t0})
        if ride is not None:
            stats.update({"rides": ride.stats()["rides"], "coupled_steps": len(ride.poses) - 1,
                          "coupled_ended": ride.ended, "crux": _crux(ride)})

    def ride(pair: tuple[tuple[Ride, int], tuple[Ride, int], tuple[int, int]]) -> CoupledRide:
        found = _ride_pair(rider, search, q_start, *pair, config)
        done.append(found)
        return found

    def onwards(ride: CoupledRide) -> FloatArray | None:
        """From the ride's end: to the goal when both links are undone, else past its crux."""
        q = ride.poses[ride.clear]
        if ride.undone:
            rider.report("to the goal", -1)
            return rider.join(q, q_goal, config.goal_iterations)
        if ride.clear == 0:
            return None
        return past_the_crux(rider, q_goal, ride.first, ride.second, q, config, tried)

    crossed, others = pairs[:2], pairs[2:]
    cruxes = []
    for pair in crossed:
        if rider.stopped():
            break
        found = ride(pair)
        if found.undone:
            rest = onwards(found)
            if rest is not None:
                return finish(found, rest)
        else:
            cruxes.append(found)
    for found in cruxes:
        rest = None if rider.stopped() else onwards(found)
        if rest is not None:
            return finish(found, rest)
    for pair in others:
        if rider.stopped():
            break
        found = ride(pair)
        rest = onwards(found)
        if rest is not None:
            return finish(found, rest)
    best = max(done, key=lambda r: r.clear) if done else None  # the partial best: the longest clear ride
    record(best)
    budget = " (time budget)" if rider.stopped() else ""
    ends = "; ".join(f"{r.describe()}: {r.ended}" for r in done)
    partial = best.poses[:best.clear + 1].copy() if best is not None else q_start[None].copy()
    return LinkedResult(False, f"no coupled ride took the loops apart{budget} ({ends or 'none ridden'})",
                        partial, stats)


def _crux(ride: CoupledRide) -> dict[str, int | None]:
    """Where the ride's last clear pose is threaded: centre-line indices of both rails."""
    (r1, s), (r2, m) = ride.first, ride.second
    q = ride.poses[ride.clear]
    out = {"static_index": _nearest(r1.threaded_at(q), s), "moving_index": _nearest_hit(r2, q, m)}
    for key, r in (("static_index", r1), ("moving_index", r2)):
        value = out[key]
        out[key] = None if value is None else value - r.pad
    return out
