"""Loops of wire parts, and whether two wires' loops are linked.

A wire (a part with a centre line, :mod:`twinfit_core.freeflying.geometry.centerline`) whose free end
comes back near its own body closes a *loop* (a hook, the letter alpha). Two such wires are
*linked* at a relative pose when each one's loop is pierced by the other's wire; where the loops'
gaps are also narrower than the other wire, the parts come apart only round the loops' ends.
Only the coupled ride of :mod:`twinfit_core.freeflying.search.linked` takes such parts apart;
:func:`linked_loops` says when an assembly is one, so the planner tries it first and a failed
plan can say why.

A loop's spanning surface is the fan of triangles from the centroid of its polygon: the centre
line from the body point to the end, the end's stretch continued straight to where the wire's
surface ends (the centre line stops about three radii short of it), closed by the chord across
the gap. A segment of the other centre line crossing that fan pierces the loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from twinfit_core import se3
from twinfit_core.freeflying.geometry.centerline import Centerline, cached_centerline, extend_straight

FloatArray = NDArray[np.float64]
LOOP_RADII = 6.0  # an end closes a loop when it comes back this near (wire radii) to its own body
AWAY_RADII = 10.0  # ... to a body point at least this far along the wire
END_RADII = 3.0  # the centre line stops this many radii short of the wire's ends (centerline's trim)


@dataclass(frozen=True)
class WireLoop:
    """A loop of a centre line: its free end ``tip`` (0 or the last index), the ``body`` index
    it comes back nearest to and the distance of their centre points."""

    tip: int
    body: int
    centre_gap: float


def wire_loops(curve: Centerline) -> list[WireLoop]:
    """The loops the centre line's free ends close: for each end, the body point more than
    ``AWAY_RADII`` radii along the wire that it comes back nearest to, when that is within
    ``LOOP_RADII`` radii (none for a closed ring)."""
    if curve.closed:
        return []
    k = len(curve.points)
    away = int(np.ceil(AWAY_RADII * curve.radius / curve.step))
    out = []
    for end in (0, k - 1):
        far = np.abs(np.arange(k) - end) > away
        if not np.any(far):
            continue
        d = np.linalg.norm(curve.points - curve.points[end], axis=1)
        body = int(np.argmin(np.where(far, d, np.inf)))
        if d[body] <= LOOP_RADII * curve.radius:
            out.append(WireLoop(end, body, float(d[body])))
    return out


def extended_points(curve: Centerline, length: float | None = None) -> tuple[FloatArray, int]:
    """The centre line continued straight past both ends by ``length`` (default: to the wire's
    surface ends, ``END_RADII`` radii) and the number of points added at each end."""
    length = END_RADII * curve.radius if length is None else float(length)
    frames = extend_straight(curve.frames, length, curve.step)
    return frames[:, :3, 3].copy(), (len(frames) - len(curve.frames)) // 2


def loop_polygon(curve: Centerline, loop: WireLoop) -> FloatArray:
    """The loop's polygon (open: :func:`piercings` closes it) from the body point to the wire's
    end, the end's stretch continued to where its surface ends."""
    points, pad = extended_points(curve)
    lo, hi = sorted((loop.body + pad, loop.tip + pad + (pad if loop.tip > loop.body else -pad)))
    return points[lo:hi + 1]


def piercings(polygon: FloatArray, curve: FloatArray) -> list[int]:
    """Indices of the segments ``curve[i] -> curve[i + 1]`` that cross the fan of triangles from
    the centroid of the closed ``polygon`` (Moller-Trumbore, both sides; all triangles and
    segments at once)."""
    polygon = np.asarray(polygon, dtype=float)
    curve = np.asarray(curve, dtype=float)
    c = polygon.mean(axis=0)
    # only segments that come within the fan's bounding sphere can cross it
    radius = float(np.max(np.linalg.norm(polygon - c, axis=1)))
    p0, d_all = curve[:-1] - c, np.diff(curve, axis=0)
    along = np.clip(-np.sum(p0 * d_all, axis=1) / np.maximum(np.sum(d_all * d_all, axis=1), 1e-300), 0.0, 1.0)
    # ... and reach the slab about the polygon's best-fit plane that holds the whole fan
    normal = np.linalg.svd(polygon - c, full_matrices=False)[2][2]
    heights = (polygon - c) @ normal
    lo, hi = 1.0001 * float(heights.min()) - 1e-12, 1.0001 * float(heights.max()) + 1e-12
    h0, h1 = p0 @ normal, (p0 + d_all) @ normal
    near = np.flatnonzero((np.linalg.norm(p0 + along[:, None] * d_all, axis=1) <= radius * (1.0 + 1e-9))
                          & (np.minimum(h0, h1) <= hi) & (np.maximum(h0, h1) >= lo))
    if len(near) == 0:
        return []
    e1 = (polygon - c)[:, None, :]  # (T, 1, 3): the fan's triangles (c, a, b)
    e2 = (np.roll(polygon, -1, axis=0) - c)[:, None, :]
    d = d_all[near][None]  # (1, S, 3)
    s = p0[near][None]
    h = np.cross(d, e2)
    det = np.sum(h * e1, axis=-1)
    ok = np.abs(det) > 1e-12
    f = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    u = f * np.sum(s * h, axis=-1)
    qv = np.cross(s, e1)
    v = f * np.sum(d * qv, axis=-1)
    t = f * np.sum(qv * e2, axis=-1)
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)
    return [int(i) for i in near[np.any(hit, axis=0)]]


@dataclass(frozen=True)
class LinkedLoops:
    """Two wires' loops linked at a relative pose: the static part's loop is pierced by the
    moving part's wire at its centre-line indices ``static_pierced_by`` and the moving part's
    loop by the static wire at ``moving_pierced_by`` (indices of the centre lines continued to
    the wires' surface ends, minus the points added: so 0 is the centre line's first point)."""

    static_loop: WireLoop
    moving_loop: WireLoop
    static_pierced_by: tuple[int, ...]
    moving_pierced_by: tuple[int, ...]

    def describe(self) -> str:
        return ("the parts are linked wire loops (each part's loop is pierced by the other part's wire; "
                f"the loops' ends come back {self.static_loop.centre_gap:.3g} (static) and "
                f"{self.moving_loop.centre_gap:.3g} (moving) from their bodies, centre to centre)")


def linked_loops(static: Centerline | None, moving: Centerline | None, q: FloatArray) -> LinkedLoops | None:
    """The first loop of each wire pierced by the other wire at the relative pose ``q`` (moving
    in static), or None: a part is not a wire, has no loop, or no loop of one is pierced."""
    if static is None or moving is None:
        return None
    static_loops, moving_loops = wire_loops(static), wire_loops(moving)
    if not static_loops or not moving_loops:
        return None
    (static_wire, static_pad), (moving_wire, moving_pad) = extended_points(static), extended_points(moving)
    moving_placed = se3.transform_points(q, moving_wire)
    static_hit = [(loop, piercings(loop_polygon(static, loop), moving_placed)) for loop in static_loops]
    # the moving loop in the static frame: its polygon placed, against the static wire
    moving_hit = [(loop, piercings(se3.transform_points(q, loop_polygon(moving, loop)), static_wire))
                  for loop in moving_loops]
    static_hit = [(loop, hits) for loop, hits in static_hit if hits]
    moving_hit = [(loop, hits) for loop, hits in moving_hit if hits]
    if not static_hit or not moving_hit:
        return None
    return LinkedLoops(static_hit[0][0], moving_hit[0][0], tuple(h - moving_pad for h in static_hit[0][1]),
                       tuple(h - static_pad for h in moving_hit[0][1]))


def assembly_linked_loops(engine: object, q: FloatArray,
                          should_stop: Callable[[], bool] | None = None) -> LinkedLoops | None:
    """:func:`linked_loops` of an engine's parts (``engine.static``, ``engine.moving``: vertices
    and faces; their centre lines cached in ``engine.cache_dir`` when it has one); ``should_stop``
    as for :func:`~twinfit_core.freeflying.geometry.centerline.cached_centerline`."""
    cache: Path | None = getattr(engine, "cache_dir", None)
    parts = (getattr(engine, "static", None), getattr(engine, "moving", None))
    if any(p is None or not hasattr(p, "vertices") for p in parts):
        return None
    static, moving = (cached_centerline(p.vertices, p.faces, cache, should_stop=should_stop) for p in parts)
    return linked_loops(static, moving, np.asarray(q, dtype=float))
