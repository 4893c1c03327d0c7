"""Rides of one wire loop along the other part's wire: the moves the coupled ride of :mod:`.linked` is made of.

A :class:`Ride` is the ``hoop`` part's loop carried along the ``rail`` part's wire to one of its ends
(the rail's rotation-minimizing frames, :mod:`~twinfit_core.freeflying.geometry.centerline`); it
knows where the rail pierces the hoop (:meth:`Ride.threaded_at`) and the first-order row that
keeps a rail point in the hoop's plane (:meth:`Ride.section_row`). A :class:`Rider` rides one
alone, section by section: carried poses pushed out by the clearance LP, sampled poses where the
carried one will not do, joined by short RRT-Connects, with a shared budget and counters.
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
from twinfit_core.freeflying.geometry.centerline import Centerline, cached_centerline, extend_straight
from twinfit_core.freeflying.geometry.loops import (
    END_RADII,
    WireLoop,
    extended_points,
    loop_polygon,
    piercings,
    wire_loops,
)
from twinfit_core.freeflying.geometry.protocol import Engine
from twinfit_core.freeflying.geometry.twists import TwistFrame
from twinfit_core.freeflying.search.clearance import maximize_clearance
from twinfit_core.freeflying.search.connect import ConnectConfig, plan_connect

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


def linked_rides(engine: Engine, q_start: FloatArray, past_end: float) -> tuple[list[tuple[Ride, int]], str]:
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

    def __init__(self, engine: Engine, search: Engine, frame: TwistFrame, config: RideConfig, tolerance: float,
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
        """A short RRT-Connect from ``a`` to ``b`` (at most ``iterations``): its path, or None."""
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
        """``q`` pushed out by the clearance LP with the rail's point ``k`` held in the hoop's plane."""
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
        (the other part's wire crossing over its own body)."""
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
