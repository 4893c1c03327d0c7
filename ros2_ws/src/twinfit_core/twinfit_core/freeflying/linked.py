"""Linked wire loops taken apart: the *coupled ride*.

Two linked hooks (the dataset's ``puzzle/az``: each part's loop pierced by the other part's wire,
the loops' gaps narrower than the wires; :mod:`twinfit_core.freeflying.loops`) hold each other by
two links: the static wire through the moving loop and the moving wire through the static loop.
Neither comes undone alone (ridden one after the other, the second stops where the moving loop's
end lies beside its body; ``bench/hoop_rides.py``). They come undone together, in the steps
below. Which ride goes to which end (each wire has two): :func:`ride_pairs` gives the four pairs, the
*crossed* ones first (one ride towards its wire's loop tip, the other away from it): az comes
apart with the moving loop riding to the static loop's tip and the static loop away from the
moving loop's tip, alpha the other way round.

1. *Coupled ride* (:func:`coupled_ride`): the relative pose is carried along both wires'
   rotation-minimizing frames at once, one centre-line index a step, each step pushed out by the
   clearance LP (:func:`~twinfit_core.freeflying.postprocess.maximize_clearance`) with both
   *section rows* held (each wire's current point kept in the other part's loop plane, first
   order). It steers by the measured piercing indices: the second link's index follows the line
   from its start to the *waypoint* (on each wire, where its own loop's span ends in the ride's
   direction: the tip riding towards it, the body point riding away; az: the moving loop passes
   the static loop's end just as the static loop passes the moving loop's closing point), held
   back or hurried a step where it runs ahead or behind; a step that makes the static wire
   pierce the moving loop twice (the loop slipping over a second strand) gives way to the first
   of a few alternative steps that does not. It ends where both links are undone (alpha: then
   step 4), at the crux, where a step penetrates more than the tolerance, or where it stalls.
2. *Past the crux* (:func:`past_the_crux`): the last clear pose carried on by a few fixed index
   offsets along both wires, pushed out freely (the LP without rows) and joined by a short
   RRT-Connect (:func:`~twinfit_core.freeflying.connect.plan_connect`, exact collision checks);
3. the *second ride* alone (:meth:`Rider.ride`: the static loop along the moving wire, section by
   section, carried and sampled poses joined by short RRT-Connects) off the moving wire's far end;
4. RRT-Connect to the goal.

:func:`plan_linked` rides both crossed pairs first (a ride that undoes both links goes straight
to the goal), then tries past their cruxes, then the other two pairs. The poses of step 1 are
not joined pose to pose (consecutive ones are one index and an LP step apart): the planner's
post-processing re-interpolates the path and checks it exactly. Deterministic (no random draws
outside the seeded joins; iteration caps), within the budget. Measured
(``bench/records/freeflying-points-1worker-ride-pairs.json``,
``freeflying-linked-registry-scales-1worker.json``): ``puzzle/az`` planned and checked exactly in
35-37 s in all (the crux at static index -7, moving 323; past it), the registry's az in metres
in 47-52 s; ``puzzle/alpha`` in 14-16 s (the second crossed pair undoes both links), in metres
too.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twinfit_core import se3
from twinfit_core.freeflying.centerline import Centerline, cached_centerline, extend_straight
from twinfit_core.freeflying.loops import (
    END_RADII,
    LinkedLoops,
    WireLoop,
    assembly_linked_loops,
    extended_points,
    loop_polygon,
    piercings,
    wire_loops,
)
from twinfit_core.freeflying.sliding import TwistFrame

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RideConfig:
    """Settings of a :class:`Rider`'s rides; lengths in units of the parts' size ``L`` (``engine.scale``)."""

    seed: int = 0
    section_spacing: float = 0.05  # rail length between sections, in L
    past_end: float = 5.0  # the ride continues this many wire radii past the rail's centre-line end
    samples: int = 3000  # poses sampled in a section when the carried pose will not do
    checked: int = 60  # of which the best this many are checked for their piercings
    candidates: int = 2  # sampled poses pushed out by the LP per section
    carry_iterations: int = 8  # LP iterations per carried index
    lp_iterations: int = 20  # ... per sampled pose
    max_tilt_deg: float = 80.0  # hoop axis against the rail's tangent
    hop_iterations: int = 400  # RRT-Connect iterations per join
    goal_iterations: int = 2000  # ... from the last ride's end to the goal
    backtracks: int = 4  # times a ride backs up to sampled poses where it got stuck
    bridges: int = 2  # longer joins per ride where the short ones fail
    bridge_iterations: int = 3000
    max_misses: int = 3  # sections in a row nothing joins (short of the rail's end): the ride is stuck
    verbose: bool = False  # a line per section on stdout



class Ride:
    """One ride: the ``hoop`` part's loop along the ``rail`` part's wire ("static" or "moving")
    to its end ``end`` (0 or the centre line's last index). Poses are relative (moving in static)."""

    def __init__(self, rail_part: str, rail: Centerline, hoop: Centerline, hoop_loop: WireLoop, end: int,
                 past_end: float, rail_loops: tuple[WireLoop, ...] = ()) -> None:
        self.rail_part = rail_part
        # the other link: the hoop part's wire through the rail part's loops (the goal has none)
        self.rail_loop_polygons = [loop_polygon(rail, loop) for loop in rail_loops]
        self.hoop_wire = extended_points(hoop)[0]
        self.rail = rail
        self.end = end
        self.direction = -1 if end == 0 else 1
        self.frames = extend_straight(rail.frames, past_end * rail.radius, rail.step)
        self.pad = (len(self.frames) - len(rail.frames)) // 2
        self.rail_points = self.frames[:, :3, 3]  # the piercing test sees past the end too
        self.hoop_polygon = loop_polygon(hoop, hoop_loop)
        self.centre = self.hoop_polygon.mean(axis=0)
        _, _, vt = np.linalg.svd(self.hoop_polygon - self.centre)
        self.basis = vt.T.copy()  # columns: in-plane, in-plane, axis (the hoop part's mesh frame)
        if np.linalg.det(self.basis) < 0:
            self.basis[:, 2] *= -1.0
        self.inner = float(np.median(np.linalg.norm(self.hoop_polygon - self.centre, axis=1))) - hoop.radius
        self.last = end + self.pad + self.direction * self.pad  # the extended frames' index past the end
        # where the rail's surface ends (the centre line stops END_RADII radii short of it)
        self.surface_end = end + self.pad + self.direction * int(round(END_RADII * rail.radius / rail.step))

    def describe(self) -> str:
        hoop_part = "moving" if self.rail_part == "static" else "static"
        return f"the {hoop_part} part's loop along the {self.rail_part} part's wire to its end {self.end}"

    # relative pose (moving in static) <-> the hoop part's pose in the rail part's frame
    def to_rail(self, q: FloatArray) -> FloatArray:
        return q if self.rail_part == "static" else se3.inverse(q)

    from_rail = to_rail  # an involution

    def threaded_at(self, q: FloatArray) -> list[int]:
        """Extended-frame indices where the rail's centre line pierces the hoop at pose ``q``."""
        X = self.to_rail(q)
        return piercings(se3.transform_points(X, self.hoop_polygon), self.rail_points)

    def other_linked(self, q: FloatArray) -> bool:
        """Whether the hoop part's wire passes through a loop of the rail part's at ``q``."""
        wire = se3.transform_points(self.to_rail(q), self.hoop_wire)
        return any(piercings(polygon, wire) for polygon in self.rail_loop_polygons)

    def past_end(self, k: int) -> bool:
        return (k - self.surface_end) * self.direction > 0

    def on_section(self, q: FloatArray, k: int, since: int | None = None) -> bool:
        """Whether the rail passes through the hoop at ``q`` once, at ``k`` (past the rail's end:
        anywhere past it, the hoop is off; with ``since``: anywhere after index ``since``, for a
        carried pose that lags behind its section)."""
        hits = self.threaded_at(q)
        if len(hits) > 1:
            return False
        if self.past_end(k):
            return not hits or self.past_end(hits[0])
        if len(hits) != 1:
            return False
        if since is not None:
            return (hits[0] - since) * self.direction > 0
        return abs(hits[0] - k) <= 3

    def carry(self, q: FloatArray, k: int, k_next: int) -> FloatArray:
        """``q`` moved along the rail by the frames from index ``k`` to ``k_next``."""
        G = self.frames[k_next] @ se3.inverse(self.frames[k])
        return self.from_rail(G @ self.to_rail(q))

    def section_row(self, q: FloatArray, k: int, frame: TwistFrame) -> FloatArray:
        """The scaled-twist row whose zero keeps the rail's point ``k`` in the hoop's plane (first order)."""
        X = self.to_rail(q)  # the hoop part in the rail part's frame
        if self.rail_part == "static":
            axis, p = X[:3, :3] @ self.basis[:, 2], self.frames[k, :3, 3]
        else:  # the hoop (static) is fixed; the rail point moves with the moving part
            axis, p = self.basis[:, 2], se3.transform_points(q, self.frames[k, :3, 3][None])[0]
        r = p - frame.world_center(q)
        return np.concatenate([axis, np.cross(r, axis) / frame.rho])

    def samples(self, k: int, count: int, max_tilt: float, rng: np.random.Generator) -> FloatArray:
        """``count`` relative poses with the hoop's plane through the rail's centre point ``k``
        (random tilt of the hoop's axis against the rail's tangent up to ``max_tilt`` rad, spin,
        offset in the plane)."""
        p, t = self.frames[k, :3, 3], self.frames[k, :3, 0]
        n1 = _perpendicular(t[None])[0]
        n2 = np.cross(t, n1)
        tilt = np.arccos(1.0 - rng.uniform(0.0, 1.0 - math.cos(max_tilt), count))  # uniform on the cap
        azimuth = rng.uniform(0.0, 2.0 * math.pi, count)
        spin = rng.uniform(0.0, 2.0 * math.pi, count)
        axis = (np.cos(tilt)[:, None] * t + np.sin(tilt)[:, None]
                * (np.cos(azimuth)[:, None] * n1 + np.sin(azimuth)[:, None] * n2))
        e1 = _perpendicular(axis)
        e2 = np.cross(axis, e1)
        f1 = np.cos(spin)[:, None] * e1 + np.sin(spin)[:, None] * e2
        f2 = np.cross(axis, f1)
        R = np.stack([f1, f2, axis], axis=2) @ self.basis.T
        radius = self.inner * np.sqrt(rng.uniform(0.0, 1.0, count))
        angle = rng.uniform(0.0, 2.0 * math.pi, count)
        offset = radius[:, None] * (np.cos(angle)[:, None] * f1 + np.sin(angle)[:, None] * f2)
        X = se3.make(R, p - offset - np.einsum("nij,j->ni", R, self.centre))
        return self.from_rail(X)

    def sections(self, k_from: int, spacing: int) -> list[int]:
        """Section indices from past ``k_from`` to past the rail's end, ``spacing`` apart."""
        out = list(range(k_from + self.direction * spacing, self.last, self.direction * spacing))
        return out + [self.last]



def _unit(v: FloatArray) -> FloatArray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _perpendicular(v: FloatArray) -> FloatArray:
    """A unit vector perpendicular to each row of ``v``."""
    ref = np.eye(3)[np.argmin(np.abs(v), axis=-1)]
    return _unit(np.cross(v, ref))



def linked_rides(engine: Any, q_start: FloatArray, past_end: float) -> tuple[list[tuple[Ride, int]], str]:
    """The rides that apply at ``q_start`` (each with its first rail index), or why none does:
    both parts must be wires, each with a loop the other's wire pierces once."""
    cache = getattr(engine, "cache_dir", None)
    curves = {"static": cached_centerline(engine.static.vertices, engine.static.faces, cache),
              "moving": cached_centerline(engine.moving.vertices, engine.moving.faces, cache)}
    if curves["static"] is None or curves["moving"] is None:
        return [], "a part is not a wire"
    loops = {role: wire_loops(c) for role, c in curves.items() if c is not None}
    if not loops["static"] or not loops["moving"]:
        return [], "a wire has no loop"
    rides: list[tuple[Ride, int]] = []
    for rail_part, hoop_part in (("static", "moving"), ("moving", "static")):
        rail, hoop = curves[rail_part], curves[hoop_part]
        assert rail is not None and hoop is not None
        for hoop_loop in loops[hoop_part]:
            for end in (0, len(rail.points) - 1):
                ride = Ride(rail_part, rail, hoop, hoop_loop, end, past_end, tuple(loops[rail_part]))
                hits = ride.threaded_at(q_start)
                inner = [h for h in hits if ride.pad <= h < ride.pad + len(rail.points)]
                if len(hits) == 1 and inner:
                    rides.append((ride, inner[0]))
    if not rides:
        return [], "neither part's loop is threaded on the other's wire at the assembled pose"
    return rides, ""



class Rider:
    """Rides with shared joins, budget and counters."""

    def __init__(self, engine: Any, search: Any, frame: TwistFrame, config: RideConfig, tolerance: float,
                 deadline: float, should_stop: Callable[[], bool] | None,
                 progress: Callable[[dict[str, Any]], None] | None, t0: float) -> None:
        self.engine, self.search, self.frame, self.config = engine, search, frame, config
        self.tolerance, self.deadline, self.should_stop, self.progress, self.t0 = (
            tolerance, deadline, should_stop, progress, t0)
        self.joins = self.joined = self.iterations = self.sampled = self.carried = 0
        self.history: list[tuple[int, FloatArray, FloatArray]] = []  # the last ride's sections
        self.back: list[tuple[int, FloatArray, FloatArray]] = []  # the last backward ride's

    def stopped(self) -> bool:
        return time.perf_counter() >= self.deadline or (self.should_stop is not None and self.should_stop())

    def report(self, phase: str, index: int) -> None:
        if self.progress is not None:
            self.progress({"iterations": self.iterations, "tree_size": self.sampled, "phase": f"hoop {phase}",
                           "best_distance_to_goal": math.nan, "elapsed_s": time.perf_counter() - self.t0,
                           "rail_index": index})

    def join(self, a: FloatArray, b: FloatArray, iterations: int) -> FloatArray | None:
        from twinfit_core.freeflying.connect import ConnectConfig, plan_connect

        left = self.deadline - time.perf_counter()
        if left <= 0.0:
            return None
        cfg = ConnectConfig(seed=self.config.seed + self.joins, time_budget_s=left, max_iterations=iterations)
        self.joins += 1
        found = plan_connect(self.engine, a, b, self.frame, cfg, search=self.search, tolerance=self.tolerance,
                             should_stop=self.should_stop)
        self.iterations += found.iterations
        if not found.success:
            return None
        self.joined += 1
        return found.path

    def push_out(self, ride: Ride, q: FloatArray, k: int, iterations: int) -> tuple[FloatArray, float]:
        from twinfit_core.freeflying.postprocess import maximize_clearance

        opt = maximize_clearance(self.engine, q, self.frame, fixed=ride.section_row(q, k, self.frame)[None],
                                 iterations=iterations)
        return opt.pose, float(opt.signed_distance)

    def carry_to(self, ride: Ride, q: FloatArray, k: int, target: int) -> tuple[FloatArray, float]:
        """``q`` (threaded at ``k``) carried index by index to ``target`` (either way along the
        rail), each step pushed out in its section; the pose and its signed distance (inf when
        ``target == k``)."""
        step = 1 if target > k else -1
        carried, sd = q, math.inf
        for j in range(k, target, step):
            carried = ride.carry(carried, j, j + step)
            carried, sd = self.push_out(ride, carried, j + step, self.config.carry_iterations)
            self.carried += 1
        return carried, sd

    def sampled_poses(self, ride: Ride, k: int, unlinked: bool = False) -> list[FloatArray]:
        """Poses sampled in section ``k``, the best pushed out by the LP (clearest first);
        ``unlinked``: only those where the hoop part's wire is out of the rail part's loops."""
        cfg = self.config
        out = []
        rng = np.random.default_rng([cfg.seed, k, ride.direction + 1, 0 if ride.rail_part == "static" else 1])
        Q = ride.samples(k, cfg.samples, math.radians(cfg.max_tilt_deg), rng)
        sd_all = np.asarray(self.search.signed_distance(Q), dtype=float)
        self.sampled += len(Q)
        kept = 0
        for i in np.argsort(-sd_all)[:cfg.checked]:
            if kept >= cfg.candidates:
                break
            if not ride.on_section(Q[i], k) or (unlinked and ride.other_linked(Q[i])):
                continue
            kept += 1
            pose, sd = self.push_out(ride, Q[i], k, cfg.lp_iterations)
            if sd >= -self.tolerance and ride.on_section(pose, k) and not (unlinked and ride.other_linked(pose)):
                out.append((sd, pose))
        return [pose for _, pose in sorted(out, key=lambda x: -x[0])]

    def ride(self, ride: Ride, q: FloatArray, k: int) -> tuple[FloatArray, int] | None:
        """Rides from pose ``q`` (threaded at ``k``) to past the rail's end: the path, or None.

        Section by section: the carried pose first, sampled ones where it does not join; a
        section nothing joins is skipped. A ride that ends short of the rail's end backs up (one
        section more each time, at most ``backtracks`` times) and takes the sampled poses there
        instead of the carried one:
        the LP's carried tilt can lead into a corner a section or two before the way narrows
        (az: the other part's wire crossing over its own body)."""
        cfg = self.config
        spacing = max(1, int(round(cfg.section_spacing * float(self.engine.scale) / ride.rail.step)))
        targets = ride.sections(k, spacing)
        history: list[tuple[int, FloatArray, FloatArray]] = [(k, q, q[None].copy())]  # (index, pose, path)
        i, backs, misses, bridges, sampled_only = 0, 0, 0, 0, False
        while i < len(targets):
            if self.stopped():
                return None
            target = targets[i]
            k, q, path = history[-1]
            self.report(ride.describe(), target - ride.pad)
            piece, pose = None, q
            if not sampled_only:  # carried index by index, each step pushed out in its section
                carried, sd = self.carry_to(ride, q, k, target)
                if sd >= -self.tolerance and ride.on_section(carried, target, since=k):
                    piece, pose = self.join(q, carried, cfg.hop_iterations), carried
                if cfg.verbose and piece is None:
                    print("  carry to", target - ride.pad, f"sd {sd:.4f}", "hits",
                          [h - ride.pad for h in ride.threaded_at(carried)], "other linked",
                          ride.other_linked(q), "->", ride.other_linked(carried), flush=True)
            if piece is None:
                sampled = self.sampled_poses(ride, target)
                for pose in sampled:
                    piece = self.join(q, pose, cfg.hop_iterations)
                    if piece is not None:
                        break
                if piece is None and sampled and bridges < cfg.bridges:
                    # where the way changes its class (the rail's free end or a strand passing a
                    # loop's gap), a longer search: once or twice per ride
                    bridges += 1
                    pose = sampled[0]
                    piece = self.join(q, pose, cfg.bridge_iterations)
            if cfg.verbose:
                print("ride", ride.rail_part, "target", target - ride.pad, "from", k - ride.pad, "sampled only",
                      sampled_only, "joined", piece is not None, "%.1f" % (time.perf_counter() - self.t0), flush=True)
            sampled_only = False
            i += 1
            if piece is not None:
                history.append((target, pose, np.concatenate([path, piece[1:]])))
                misses = 0
            else:
                misses += 1
            if misses >= cfg.max_misses and not ride.past_end(target):
                i = len(targets)  # too long a gap: this branch is stuck
            if i == len(targets) and history[-1][0] != ride.last and backs < cfg.backtracks and len(history) > 1:
                # stuck short of the end: back up (further each time) and take sampled poses there
                backs += 1
                del history[max(1, len(history) - backs):]
                i = next(n for n, t in enumerate(targets) if (t - history[-1][0]) * ride.direction > 0)
                sampled_only, misses = True, 0
        k, _, path = history[-1]
        self.history = history
        if k != ride.last:
            return None
        return path, k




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
    past_iterations: int = 2000  # RRT-Connect iterations of a join past the crux (az in metres: ~1,000)
    goal_iterations: int = 2000  # ... from the second ride's end to the goal
    rides: RideConfig = field(default_factory=RideConfig)


@dataclass
class LinkedResult:
    success: bool
    message: str
    path: FloatArray  # (N, 4, 4) from q_start (to q_goal when successful)
    stats: dict[str, Any] = field(default_factory=dict)


def _nearest(hits: list[int], k: int) -> int | None:
    return min(hits, key=lambda h: abs(h - k)) if hits else None


def _nearest_hit(ride: Ride, q: FloatArray, k: int) -> int | None:
    return _nearest(ride.threaded_at(q), k)


def coupled_ride(search: Any, frame: TwistFrame, q_start: FloatArray, first: tuple[Ride, int],
                 second: tuple[Ride, int], waypoint: tuple[int, int], tolerance: float, lp_iterations: int = 8,
                 max_steps: int = 2000, stall_steps: int = 60,
                 stopped: Callable[[], bool] | None = None) -> tuple[FloatArray, list[list[int]], str]:
    """The poses of the coupled ride (module doc, step 1) from ``q_start``, threaded at the two
    rides' first indices, where the first rail pierces the hoop at each of them
    (:meth:`Ride.threaded_at`), and why it ended. ``waypoint``: (first rail's index, second
    rail's index), centre-line indices."""
    from twinfit_core.freeflying.postprocess import maximize_clearance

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
    from twinfit_core.freeflying.postprocess import maximize_clearance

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
    first (one ride towards its wire's loop tip, the other away from it; az comes apart that way
    with the first ride towards the tip, alpha the other way round), then the other two."""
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


def _ride_pair(rider: Rider, search: Any, q_start: FloatArray, first: tuple[Ride, int], second: tuple[Ride, int],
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


def plan_linked(engine: Any, q_start: FloatArray, q_goal: FloatArray, frame: TwistFrame,
                config: LinkedConfig | None = None, search: Any = None, tolerance: float | None = None,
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
