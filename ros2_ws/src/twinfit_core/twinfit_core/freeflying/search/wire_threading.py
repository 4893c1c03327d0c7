"""Threading: a ring slid off a wire like a bead, along the wire's centre line.

The search space is two-dimensional: the arc length ``s`` along the wire's centre line
(:mod:`twinfit_core.freeflying.geometry.centerline`, continued straight past the wire's ends) and a roll
``phi`` about its tangent. The ring keeps the offset it has from the wire at the assembled pose,
carried by the rotation-minimizing frames ``C(s)``:

    X(s, phi) = C(s) · Rx(phi) · C(s0)^-1 · X0

where ``X0`` is the ring's pose in the wire's frame at the start. Either part can be the wire
(the static part's pose in the moving part's frame is the inverse relative pose), and the ring
can leave by either end. ``s0`` is chosen where the carried ring collides least a little way
along the wire (where the wire passes through the ring's hole). A best-first search over the
``(s, phi)`` grid, evaluating signed distances lazily in batches, finds a chain of cells no
deeper than the search tolerance from ``s0`` to a pose past the wire's end with clearance;
the rest of the way to the goal is a straight move (or RRT-Connect in free space, by the caller).
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core import se3
from twinfit_core.freeflying.budget import OutOfTime
from twinfit_core.freeflying.geometry.centerline import Centerline, cached_centerline, extend_straight
from twinfit_core.freeflying.geometry.protocol import Engine
from twinfit_core.freeflying.geometry.twists import pose_distance
from twinfit_core.freeflying.search.context import SlidingContext, sliding_context
from twinfit_core.freeflying.search.result import SearchOutcome

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ThreadingConfig:
    """Grid and search settings; lengths ``None`` derive from the engine's size ``L``."""

    roll_step_deg: float = 3.0
    max_roll_deg: float = 180.0
    free_clearance: float | None = None  # past the end, poses this clear try the escape (default 0.02 L)
    max_escapes: int = 12  # failed escapes before a route is given up
    clear_floor: float = 0.0  # the first search keeps this clearance, in L (or the start's, if less)
    s0_candidates: int = 8
    time_budget_s: float = 30.0
    max_spread: float = 1.2  # a part is a wire when its medial points lie this close to its centre line (radii)
    greed: float = 0.25  # weight of the steps taken against the steps left (1: plain A*)
    slices_s: tuple[float, ...] = (1.5, 6.0)  # time per route in the first rounds; then what is left
    max_jump: float = 4.0  # longest move between neighbouring nodes, in slide steps (pose_distance)
    roll_cost: float = 1.5  # a roll step against one step along the wire


ThreadingResult = SearchOutcome


@dataclass(frozen=True)
class _Route:
    """One way to thread: which part is the wire, from where, towards which end."""

    wire: str  # "static" or "moving"
    frames: FloatArray  # (K, 4, 4) along the wire, index 0 at s0, increasing towards the end
    end_index: int  # first index past the wire's free end
    x0: FloatArray  # the ring's pose in the wire's frame at the start


def _swap(wire: str, X: FloatArray) -> FloatArray:
    """Relative poses (moving in static) <-> the ring's poses in the wire's frame: the same
    poses when the static part is the wire, their inverses when the moving part is (an involution)."""
    return X.copy() if wire == "static" else se3.inverse(X)


ROUTE_CHUNK = 512  # poses per signed-distance query while scoring the routes' starts


def _routes(curve: Centerline, wire: str, q_start: FloatArray, signed_distance: Callable[[FloatArray], FloatArray],
            extension: float, candidates: int, ring_centre: FloatArray,
            should_stop: Callable[[], bool] | None = None) -> list[tuple[float, _Route]]:
    """Candidate routes: for every centre-line sample as ``s0``, how deep the ring carried a few
    steps either way goes; the best ``candidates`` starts, each towards both ends, the sample
    nearest the ring's centre (``ring_centre`` in the ring's mesh frame) first whatever its score:
    the carried ring is modelled as sitting at its start. The poses are
    queried in chunks (seconds in all on large parts), ``should_stop()`` looked at between them
    (:class:`~twinfit_core.freeflying.budget.OutOfTime`)."""
    frames = extend_straight(curve.frames, extension, curve.step)
    pad = (len(frames) - len(curve.frames)) // 2
    K = len(frames)
    x0 = _swap(wire, q_start)
    inner = np.arange(pad, K - pad)
    offsets = np.array([3, 6, -3, -6])  # two steps each way: forward routes, backward routes
    ks = np.clip(inner[:, None] + offsets[None, :], 0, K - 1)
    X = frames[ks] @ (se3.inverse(frames[inner]) @ x0)[:, None]
    X = _swap(wire, X.reshape(-1, 4, 4))
    sd = np.empty(len(X))
    for c in range(0, len(X), ROUTE_CHUNK):  # each pose's value alone: the same values as one query
        if should_stop is not None and should_stop():
            raise OutOfTime("the time budget ended while scoring the threading routes")
        sd[c:c + ROUTE_CHUNK] = np.asarray(signed_distance(X[c:c + ROUTE_CHUNK]), dtype=float)
    sd = sd.reshape(len(inner), len(offsets))
    scores = (sd[:, :2].min(axis=1), sd[:, 2:].min(axis=1))  # forward, backward
    centre = se3.transform_points(x0, np.asarray(ring_centre, dtype=float)[None])[0]
    nearest = int(inner[np.argmin(np.linalg.norm(frames[inner, :3, 3] - centre, axis=1))])
    out: list[tuple[float, _Route]] = []
    for direction, score in enumerate(scores):
        chosen: list[int] = [nearest]
        for i in np.argsort(-score):
            if len(chosen) >= candidates:
                break
            if all(abs(int(inner[i]) - c) > 10 for c in chosen):
                chosen.append(int(inner[i]))
        for k0 in chosen:
            s = math.inf if k0 == nearest else float(score[k0 - pad])
            if direction == 0:
                out.append((s, _Route(wire, frames[k0:], K - pad - k0, x0)))
            else:
                backward = frames[: k0 + 1][::-1].copy()
                backward[:, :3, 0] *= -1.0  # keep the frames right-handed after reversing the tangent
                backward[:, :3, 2] *= -1.0
                out.append((s, _Route(wire, backward, k0 - pad + 1, x0)))
    return out


class RouteSearch:
    """Best-first search along one route, resumable (:meth:`run` continues where it stopped).

    A node is the ring's pose at a grid cell ``(k, roll)``; a child carries the node's pose one
    step along the wire (``C(k+1) C(k)^-1``, the roll changed by -1, 0 or +1 steps) or rolls it
    in place. A child deeper than ``floor`` is pushed out along the field's gradient, so an
    offset the ring needed is carried on; a child further than ``max_jump`` slide steps from
    its parent (a sharp bend of the centre line) is dropped."""

    def __init__(self, route: _Route, ctx: SlidingContext, floor: float, free: float, config: ThreadingConfig) -> None:
        self.route, self.ctx, self.floor, self.free, self.config = route, ctx, floor, free, config
        # a roll step moves no point of the moving part much further than two slide steps
        self.d_phi = min(math.radians(config.roll_step_deg), 2.0 * ctx.eta / ctx.frame.rho)
        self.J = int(round(math.radians(config.max_roll_deg) / self.d_phi))
        self.K = len(route.frames)
        self.max_jump = config.max_jump * ctx.eta
        self.inv_frames = se3.inverse(route.frames)
        self.poses = [route.x0.copy()]
        self.parents = [-1]
        self.cells = [(0, 0)]  # (k along the route, roll steps)
        self.sds = [math.inf]
        self.seen = {(0, 0)}
        self.heap: list[tuple[float, float, int]] = [(float(self.K), 0.0, 0)]
        self.goal: int | None = None
        self.expanded = self.retracted = self.escapes = 0
        self.seconds = 0.0

    @property
    def exhausted(self) -> bool:
        return not self.heap and self.goal is None

    def stats(self) -> dict[str, Any]:
        return {"nodes": len(self.poses), "expanded": self.expanded, "retracted": self.retracted,
                "wire": self.route.wire, "exhausted": self.exhausted, "seconds": round(self.seconds, 2),
                "furthest": max(c[0] for c in self.cells) / max(self.route.end_index, 1)}

    def _push_out(self, q: FloatArray) -> tuple[FloatArray, float]:
        """Newton steps on the field's gradient (the sliding planner's gradient retract)."""
        self.retracted += 1
        self.ctx.memory = []
        sd_q, row = self.ctx.sd_grad(q)
        return self.ctx.retract_grad(q, sd_q, row)

    def run(self, deadline: float, tick: Callable[[], None] | None = None) -> FloatArray | None:
        """Searches until ``deadline``; the relative poses from the start to the first node past
        the wire's end with ``free`` clearance, or None (not yet, or :attr:`exhausted`).
        ``tick()`` is called after every expansion (progress reports)."""
        started = time.perf_counter()
        route, ctx, K = self.route, self.ctx, self.K
        while self.goal is None and self.heap and time.perf_counter() < deadline:
            if tick is not None:
                tick()
            _, g, i = heapq.heappop(self.heap)
            k, j = self.cells[i]
            self.expanded += 1
            if k >= route.end_index and self.sds[i] >= self.free:
                self.goal = i
                break
            # carried by the frame one step on (rolled by -1, 0, +1 steps) or rolled in place
            moves = [(k + 1, j + dj, dj) for dj in (0, -1, 1)] + [(k, j - 1, -1), (k, j + 1, 1)]
            moves = [m for m in moves if m[0] < K and abs(m[1]) <= self.J and m[:2] not in self.seen]
            if not moves:
                continue
            X = self.poses[i]
            children = []
            for kk, _, dj in moves:
                roll = np.eye(4)
                roll[:3, :3] = se3.rot_x(dj * self.d_phi)
                children.append(route.frames[kk] @ roll @ self.inv_frames[k] @ X)
            Xc = np.array(children)
            qc = _swap(route.wire, Xc)
            sd = np.asarray(ctx.signed_distance(qc), dtype=float)
            q_parent = _swap(route.wire, X)
            for (kk, jj, _), x, q, v in zip(moves, Xc, qc, sd, strict=True):
                self.seen.add((kk, jj))
                if float(pose_distance(q_parent, q, ctx.frame)) > self.max_jump:
                    continue  # the centre line bends too sharply here for the grid
                if v < self.floor:
                    q2, v2 = self._push_out(q)
                    if v2 < self.floor or float(pose_distance(q_parent, q2, ctx.frame)) > self.max_jump:
                        continue
                    x, v = _swap(route.wire, q2), v2
                # rolls cost more than moving on (the ring should not spin about the wire)
                step = 1.0 if (kk > k and jj == j) else self.config.roll_cost
                self.poses.append(x)
                self.parents.append(i)
                self.cells.append((kk, jj))
                self.sds.append(float(v))
                # weighted A*: go deep along the wire first; a wedged ring then tries rolls nearby
                heapq.heappush(self.heap, (self.config.greed * (g + step) + (K - 1 - kk), g + step,
                                           len(self.poses) - 1))
        self.seconds += time.perf_counter() - started
        if self.goal is None:
            return None
        chain = [self.goal]
        while self.parents[chain[-1]] >= 0:
            chain.append(self.parents[chain[-1]])
        chain.reverse()
        return _swap(route.wire, np.array([self.poses[c] for c in chain]))


def _escape(ctx: SlidingContext, q: FloatArray, floor: float, radii: float) -> FloatArray | None:
    """A straight translation from ``q`` that separates the parts' bounding spheres (``radii``:
    the sum of their radii about their vertex centroids), certified no deeper than ``floor``;
    tried away from the static part first, then along the axes and diagonals."""
    centre_s = ctx.engine.static.vertices.mean(axis=0)
    centre_m = se3.transform_points(q, ctx.engine.moving.vertices.mean(axis=0)[None])[0]
    away = centre_m - centre_s
    dirs = [away / max(float(np.linalg.norm(away)), 1e-12)]
    axes = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)],
                    dtype=float)
    dirs += list(axes / np.linalg.norm(axes, axis=1, keepdims=True))
    sd_q = float(ctx.signed_distance(q[None])[0])
    # far enough that the spheres are apart wherever the moving part's centre started
    length = 1.1 * radii + float(np.linalg.norm(away))
    for d in dirs:
        q1 = q.copy()
        q1[:3, 3] += length * d
        ok, poses, _ = ctx.segment_valid(q, q1, ctx.eta, ctx.eta / ctx.frame.rho, floor, sd0=sd_q,
                                         sd1=float(ctx.signed_distance(q1[None])[0]))
        if ok:
            return poses
    return None


def plan_threading(engine: Engine, q_start: ArrayLike, config: ThreadingConfig | None = None,
                   tolerance: float | None = None,
                   should_stop: Callable[[], bool] | None = None, context: SlidingContext | None = None,
                   progress: Callable[[dict[str, Any]], None] | None = None,
                   q_goal: ArrayLike | None = None, progress_hz: float = 2.0) -> ThreadingResult:
    """Slides the ring off the wire (either part as the wire, either end); the path ends at a
    pose past the wire's end with ``free_clearance``. ``engine`` gives ``signed_distance`` for
    batches of relative poses, ``static``/``moving`` parts and ``scale``."""
    config = config or ThreadingConfig()
    t0 = time.perf_counter()
    q_start = np.asarray(q_start, dtype=float)
    L = float(engine.scale)
    tol = float(tolerance) if tolerance is not None else 0.001 * L
    free = float(config.free_clearance) if config.free_clearance is not None else 0.02 * L
    sd_start = float(np.asarray(engine.signed_distance(q_start[None]))[0])
    floor = min(-tol, sd_start - 0.5 * tol)
    stats: dict[str, Any] = {"algorithm": "threading", "tolerance": -floor, "routes": []}
    ctx = context
    if ctx is None:  # retracts like the sliding planner's
        ctx = sliding_context(engine, np.random.default_rng(0), tolerance=-floor)
    routes: list[tuple[float, float, _Route]] = []
    deadline = t0 + config.time_budget_s

    def out_of_time() -> bool:
        """The threading's deadline or a stop request; ``progress`` told (the centre lines and the
        routes' scores take seconds on large parts)."""
        if progress is not None:  # the searches' counters, none yet
            progress({"iterations": 0, "tree_size": 0, "best_distance_to_goal": math.inf,
                      "elapsed_s": time.perf_counter() - t0, "phase": "threading routes"})
        return (should_stop is not None and should_stop()) or time.perf_counter() >= deadline
    try:
        for wire, part, other in (("static", engine.static, engine.moving), ("moving", engine.moving, engine.static)):
            curve = cached_centerline(part.vertices, part.faces, getattr(engine, "cache_dir", None),
                                      should_stop=out_of_time)
            if curve is None or curve.closed or curve.spread > config.max_spread:
                continue  # not a wire with free ends
            extension = float(np.max(other.vertices.max(axis=0) - other.vertices.min(axis=0)))
            found = _routes(curve, wire, q_start, engine.signed_distance, extension, config.s0_candidates,
                            other.vertices.mean(axis=0), should_stop=out_of_time)
            routes += [(curve.spread, -score, route) for score, route in found]
            stats[f"{wire}_spread"] = curve.spread
    except OutOfTime as exc:
        stats["seconds"] = stats["centerline_s"] = time.perf_counter() - t0
        return ThreadingResult(False, f"no threading route: {exc}", q_start[None].copy(), stats)
    stats["centerline_s"] = time.perf_counter() - t0
    radii = sum(float(np.max(np.linalg.norm(p.vertices - p.vertices.mean(axis=0), axis=1)))
                for p in (engine.static, engine.moving))
    routes.sort(key=lambda r: r[:2])  # the most tube-like wire first, then the freest start
    # A loose ring is threaded with clearance first (no post-processing work, a safer path);
    # a route that needs the ring in contact is searched again at the tight floor.
    floors = [floor]
    clear = min(sd_start, float(config.clear_floor) * L)
    if clear > floor + 0.001 * L:
        floors.insert(0, clear)
    # rounds over all routes with growing time slices (each search resumes where it stopped):
    # a dead end does not starve the others
    searches: dict[tuple[float, int], RouteSearch] = {}
    goal = None if q_goal is None else np.asarray(q_goal, dtype=float)
    period = 1.0 / progress_hz if progress_hz > 0 else math.inf
    last = [-math.inf]

    def tick() -> None:
        now = time.perf_counter()
        if progress is None or now - last[0] < period:
            return
        last[0] = now
        # the goal distance of each search's deepest node along its wire
        best = math.inf
        if goal is not None:
            for search in searches.values():
                i = int(np.argmax([c[0] for c in search.cells]))
                best = min(best, float(pose_distance(_swap(search.route.wire, search.poses[i]), goal, ctx.frame)))
        progress({"iterations": sum(v.expanded for v in searches.values()),
                  "tree_size": sum(len(v.poses) for v in searches.values()),
                  "best_distance_to_goal": best, "elapsed_s": now - t0, "phase": "threading"})
    for level in floors:
        for cap in (*config.slices_s, math.inf):
            for index, (_, neg_score, route) in enumerate(routes):
                if (should_stop is not None and should_stop()) or time.perf_counter() >= deadline:
                    break
                if -neg_score < level:
                    continue
                search = searches.setdefault((level, index), RouteSearch(route, ctx, level, max(free, level), config))
                if search.exhausted:
                    continue
                left = deadline - time.perf_counter()
                until = time.perf_counter() + min(cap, max(1.0, left / 2.0))
                escape = None
                while escape is None and time.perf_counter() < until:
                    path = search.run(until, tick)
                    if path is None:
                        break
                    # past the wire's end with clearance is not enough (a ring that was never on
                    # this stretch of wire, or is still caught by a curl of it, gets there too): it
                    # must get fully clear in a straight line; else the search goes on
                    escape = _escape(ctx, path[-1], level, radii)
                    if escape is None:
                        search.goal = None
                        search.escapes += 1
                        if search.escapes >= config.max_escapes:
                            search.heap.clear()  # this route leads nowhere
                if escape is None:
                    continue
                path = np.concatenate([path, escape[1:]])
                path[0] = q_start
                stats["routes"] = [dict(v.stats(), floor=k[0]) for k, v in searches.items()]
                stats["seconds"] = time.perf_counter() - t0
                stats["floor"] = level
                return ThreadingResult(True, f"threaded off the {route.wire} part's wire "
                                             f"({len(path)} poses, clearance >= {level:.3g})", path, stats)
    stats["routes"] = [dict(v.stats(), floor=k[0]) for k, v in searches.items()]
    stats["seconds"] = time.perf_counter() - t0
    return ThreadingResult(False, f"no threading route ({len(searches)} searches on {len(routes)} routes)",
                           q_start[None].copy(), stats)
