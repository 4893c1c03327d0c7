"""The centre line of a wire-like part, with rotation-minimizing frames along it.

Many tight assemblies are a ring (a loop, a sleeve, a hook) on a wire or a rod: the wire
puzzles, a ring on a bent wire, a sleeve on a bent rod. The ring comes off by sliding along the
wire to one of its free ends, like a bead. This module finds the wire's centre line from its
mesh alone:

1. *Medial points*: from surface samples, march inwards along the face normal; the first
   point where another part of the surface is nearer than the distance marched lies on the
   medial axis (for a tube: on its centre line, at the tube's radius).
2. *Skeleton*: medial points averaged in voxels of about half the typical radius, joined to
   their neighbours, a minimum spanning tree, and its longest (weighted) path: the wire from
   one free end to the other.
3. *Curve*: the path smoothed (moving average) and resampled at a uniform arc length, with
   rotation-minimizing frames (the double-reflection method, Wang et al. 2008) so that a frame
   carried along the curve does not spin about the tangent.
4. *Cross-sections*: each point of the curve moved to the centroid of the part's cross-section
   in the plane normal to the curve there (the mesh cut exactly by that plane), twice. The
   medial points of a polygonal tube lie on the planes bisecting its faces, not on its axis, and
   a moving average cuts the corners of bends; the centroid of a section is on the axis of a
   round or regular polygonal tube whatever the plane's tilt. A tube's radius is then that of a
   disc of its sections' area (medial depths fall short of it on coarse tubes).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra, minimum_spanning_tree
from scipy.spatial import cKDTree

from twinfit_core.freeflying.budget import OutOfTime
from twinfit_core.freeflying.geometry.mesh_distance import face_normals_and_areas, surface_samples_with_faces
from twinfit_core.freeflying.geometry.meshes import mesh_digest

FloatArray = NDArray[np.float64]
MIN_MEDIAL_FRACTION = 0.5  # of the marches that must reach a medial axis within 0.1 of the extent
CACHE_FILES = 500  # centre lines kept on disk (a few kB each), the newest first
MARCH_CHUNK = 16_384  # probes per kd-tree query of the march (a stop request is looked at between them)
FORMAT_VERSION = 8  # bump when the centre line changes (part of the cache key)
SECTION_REACH = 4.0  # medial radii about a centre point within which its cross-section is cut (the
# medial depth of a coarse tube is short of its radius; half as far once the points are on the axis)
SECTION_PASSES = 2  # cuts per point: the second across the tangent of the first's centroids
MIN_SECTIONS = 0.5  # of the points whose cross-section must be one round loop for the curve to move
MAX_SECTION_RADII = 3.0  # a section wider than this (in medial radii) is a plate or a stop, not the wire
MAX_SECTION_ASPECT = 2.5  # a section's farthest point from its centroid, in its disc radii
MAX_SECTION_GROWTH = 1.5  # a section this much wider than the median one is not the wire's


@dataclass(frozen=True)
class Centerline:
    """A polyline from one free end of a part to the other, in the part's frame."""

    points: FloatArray  # (K, 3), uniform arc-length spacing ``step``
    frames: FloatArray  # (K, 4, 4): origin on the curve, x = tangent, rotation-minimizing
    step: float
    radius: float  # the wire's: of a disc of its cross-sections' area (else the medial points' depth)
    spread: float = 0.0  # median distance of the medial points from the curve, in radii (tube: ~0)
    closed: bool = False  # the ends meet (a ring: nothing slides off it)

    @property
    def length(self) -> float:
        return self.step * (len(self.points) - 1)


def medial_points(vertices: FloatArray, faces: NDArray[np.int64], spacing: float, max_depth: float,
                  seed: int = 0, marches: int = 6000,
                  should_stop: Callable[[], bool] | None = None) -> tuple[FloatArray, FloatArray, float]:
    """Points on the medial axis, their distance to the surface, and the fraction of marches that
    reached it: ``marches`` of the surface samples ``spacing`` apart march inwards (seconds on
    parts of 100k faces). ``should_stop()`` true between two queries of the march raises
    :class:`~twinfit_core.freeflying.budget.OutOfTime`."""
    V = np.asarray(vertices, dtype=float)
    F = np.asarray(faces, dtype=np.int64)
    normals, _ = face_normals_and_areas(V, F)
    samples, face = surface_samples_with_faces(V, F, spacing, seed)
    n = normals[face]
    ok = np.isfinite(n).all(axis=1) & (np.linalg.norm(n, axis=1) > 0.5)  # zero-area faces have no normal
    samples, n = samples[ok], n[ok]
    tree = cKDTree(samples)
    if len(samples) > marches:
        keep = np.random.default_rng(seed).choice(len(samples), marches, replace=False)
        samples, n = samples[keep], n[keep]
    dt = 0.5 * spacing
    steps = int(np.ceil(max_depth / dt))
    block = 8
    depth = np.full(len(samples), np.nan)
    active = np.arange(len(samples))
    # march in blocks, dropping the samples that have crossed the medial axis (most do early)
    for k0 in range(1, steps + 1, block):
        if active.size == 0:
            break
        depths = np.arange(k0, min(k0 + block, steps + 1)) * dt
        probes = (samples[active, None, :] - depths[None, :, None] * n[active, None, :]).reshape(-1, 3)
        # only whether a sample is nearer than the march matters: bound the search by it
        nearest = np.empty(len(probes))
        for c in range(0, len(probes), MARCH_CHUNK):  # chunks: the same distances, a stop between
            if should_stop is not None and should_stop():
                raise OutOfTime("the time budget ended while finding a part's centre line")
            nearest[c:c + MARCH_CHUNK] = tree.query(probes[c:c + MARCH_CHUNK], distance_upper_bound=float(depths[-1]))[0]
        crossed = nearest.reshape(len(active), len(depths)) < depths[None, :] - spacing
        hit = crossed.any(axis=1)
        first = np.argmax(crossed, axis=1)[hit]
        depth[active[hit]] = np.maximum(depths[first] - dt, dt)
        if k0 > 2 * block and hit.sum() < 0.01 * len(active):
            break  # the rest march through a thick body (not a wire) or out of a flipped face
        active = active[~hit]
    has = np.isfinite(depth)
    return samples[has] - depth[has, None] * n[has], depth[has], float(np.mean(has)) if has.size else 0.0


def _longest_tree_path(points: FloatArray, link: float) -> NDArray[np.int64]:
    """Indices of the longest path of the minimum spanning tree of points joined within ``link``."""
    tree = cKDTree(points)
    pairs = np.array(sorted(tree.query_pairs(link)), dtype=np.int64).reshape(-1, 2)
    if len(pairs) == 0:
        return np.arange(min(1, len(points)))
    w = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1) + 1e-12
    n = len(points)
    graph = coo_matrix((w, (pairs[:, 0], pairs[:, 1])), shape=(n, n)).tocsr()
    # keep the largest connected piece (stray medial points of small features drop out)
    _, label = connected_components(graph, directed=False)
    main = np.flatnonzero(label == np.bincount(label).argmax())
    sub = graph[main][:, main]
    mst = minimum_spanning_tree(sub)
    mst = mst + mst.T
    d0 = dijkstra(mst, indices=0)
    a = int(np.argmax(np.where(np.isfinite(d0), d0, -1.0)))
    da, pred = dijkstra(mst, indices=a, return_predecessors=True)
    b = int(np.argmax(np.where(np.isfinite(da), da, -1.0)))
    path = [b]
    while path[-1] != a:
        path.append(int(pred[path[-1]]))
    return main[np.array(path[::-1], dtype=np.int64)]


def _resample(points: FloatArray, step: float) -> FloatArray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    count = max(2, int(round(s[-1] / step)) + 1)
    u = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(u, s, points[:, i]) for i in range(3)], axis=1)


def _smooth(points: FloatArray, window: int) -> FloatArray:
    """Moving average with the ends held (and the window shrinking towards them)."""
    if window <= 1 or len(points) < 3:
        return points
    out = points.copy()
    c = np.concatenate([np.zeros((1, 3)), np.cumsum(points, axis=0)])
    n = len(points)
    i = np.arange(1, n - 1)
    h = np.minimum(window // 2, np.minimum(i, n - 1 - i))
    out[i] = (c[i + h + 1] - c[i - h]) / (2 * h + 1)[:, None]
    return out


def rotation_minimizing_frames(points: FloatArray) -> FloatArray:
    """Frames along a polyline (x = tangent) that do not twist about it (double reflection)."""
    P = np.asarray(points, dtype=float)
    T = np.gradient(P, axis=0)
    T /= np.maximum(np.linalg.norm(T, axis=1, keepdims=True), 1e-300)
    # any normal to the first tangent
    a = np.eye(3)[int(np.argmin(np.abs(T[0])))]
    r = np.cross(T[0], a)
    r /= np.linalg.norm(r)
    frames = np.zeros((len(P), 4, 4))
    frames[:, 3, 3] = 1.0
    for i in range(len(P)):
        if i > 0:
            v1 = P[i] - P[i - 1]
            c1 = float(v1 @ v1)
            if c1 > 1e-300:
                rL = r - (2.0 / c1) * float(v1 @ r) * v1
                tL = T[i - 1] - (2.0 / c1) * float(v1 @ T[i - 1]) * v1
            else:
                rL, tL = r, T[i - 1]
            v2 = T[i] - tL
            c2 = float(v2 @ v2)
            r = rL - (2.0 / c2) * float(v2 @ rL) * v2 if c2 > 1e-300 else rL
            r -= float(r @ T[i]) * T[i]
            r /= np.linalg.norm(r)
        frames[i, :3, 0] = T[i]
        frames[i, :3, 1] = r
        frames[i, :3, 2] = np.cross(T[i], r)
        frames[i, :3, 3] = P[i]
    return frames


def extend_straight(frames: FloatArray, length: float, step: float) -> FloatArray:
    """The frames continued straight past both ends by ``length`` (tangent and roll held)."""
    count = int(np.ceil(length / step))
    if count <= 0:
        return frames
    k = np.arange(1, count + 1) * step
    head = np.repeat(frames[:1], count, axis=0)
    head[:, :3, 3] = frames[0, :3, 3] - k[::-1, None] * frames[0, :3, 0]
    tail = np.repeat(frames[-1:], count, axis=0)
    tail[:, :3, 3] = frames[-1, :3, 3] + k[:, None] * frames[-1, :3, 0]
    return np.concatenate([head, frames, tail])


def _section(V: FloatArray, F: NDArray[np.int64], tris: NDArray[np.int64], p: FloatArray,
             t: FloatArray) -> tuple[FloatArray, float, float] | None:
    """The part's cross-section around ``p`` in the plane through ``p`` normal to the unit ``t``,
    cut from the triangles ``tris``: its centroid, the radius of a disc of its area and its
    farthest point from the centroid. ``None`` unless the cut has one closed loop around ``p``
    with no other closed loop inside it (a hollow section) among those triangles.

    Each triangle the plane crosses gives a segment, oriented by the triangle's winding (from
    the edge it leaves the plane's positive side by to the edge it comes back by), which on a
    closed, consistently oriented mesh chains into loops through the shared edges; the loops'
    areas and centroids are sums over their segments (Green's theorem), in any order."""
    T = F[tris]
    s = (V[T] - p) @ t  # (M, 3) signed heights over the plane
    pos = s >= 0.0
    cut = pos.any(axis=1) & ~pos.all(axis=1)
    if not np.any(cut):
        return None
    T, s, pos = T[cut], s[cut], pos[cut]
    a_k, b_k = np.array([0, 1, 2]), np.array([1, 2, 0])
    leave = pos[:, a_k] & ~pos[:, b_k]  # (M, 3): edge k goes from the positive side to the other
    back = ~pos[:, a_k] & pos[:, b_k]
    rows = np.arange(len(T))
    ends = []
    for which in (np.argmax(leave, axis=1), np.argmax(back, axis=1)):
        i, j = T[rows, a_k[which]], T[rows, b_k[which]]
        si, sj = s[rows, a_k[which]], s[rows, b_k[which]]
        lam = si / (si - sj)
        point = V[i] + lam[:, None] * (V[j] - V[i])
        ends.append((np.minimum(i, j) * len(V) + np.maximum(i, j), point))
    (k0, p0), (k1, p1) = ends
    keys, ids = np.unique(np.concatenate([k0, k1]), return_inverse=True)
    start, end = ids[: len(T)], ids[len(T):]
    n = len(keys)
    # a closed loop enters and leaves each of its edges once; an edge seen otherwise is where
    # the chosen triangles end (or the mesh is open or inconsistently oriented)
    good_node = (np.bincount(start, minlength=n) == 1) & (np.bincount(end, minlength=n) == 1)
    graph = coo_matrix((np.ones(len(T)), (start, end)), shape=(n, n))
    count, label = connected_components(graph, directed=False)
    closed = np.ones(count, dtype=bool)
    np.logical_and.at(closed, label, good_node)
    loop = label[start]  # the loop of each segment
    # 2-D coordinates in the plane (u, v, t right-handed), about p
    u = np.cross(t, np.eye(3)[int(np.argmin(np.abs(t)))])
    u /= np.linalg.norm(u)
    v = np.cross(t, u)
    a2 = np.stack([(p0 - p) @ u, (p0 - p) @ v], axis=1)
    b2 = np.stack([(p1 - p) @ u, (p1 - p) @ v], axis=1)
    cross = a2[:, 0] * b2[:, 1] - a2[:, 1] * b2[:, 0]
    area = np.bincount(loop, 0.5 * cross, minlength=count)
    moment = np.stack([np.bincount(loop, (a2[:, d] + b2[:, d]) * cross, minlength=count) for d in (0, 1)], axis=1) / 6.0
    # winding number of p about each loop: the angles its segments subtend
    turn = np.bincount(loop, np.arctan2(cross, np.einsum("ij,ij->i", a2, b2)), minlength=count) / (2.0 * np.pi)
    around = np.flatnonzero(closed & (np.abs(turn) > 0.5) & (np.abs(area) > 0.0))
    if len(around) != 1:
        return None
    c = int(around[0])
    centre2 = moment[c] / area[c]
    # another closed loop inside this one (its first point within it) makes the section hollow
    seg = loop == c
    for other in np.flatnonzero(closed & (np.arange(count) != c)):
        q = a2[int(np.argmax(loop == other))] - centre2
        aa, bb = a2[seg] - centre2 - q, b2[seg] - centre2 - q
        w = np.sum(np.arctan2(aa[:, 0] * bb[:, 1] - aa[:, 1] * bb[:, 0], np.einsum("ij,ij->i", aa, bb)))
        if abs(w) > np.pi:
            return None
    far = float(np.max(np.linalg.norm(a2[seg] - centre2, axis=1)))
    return p + centre2[0] * u + centre2[1] * v, float(np.sqrt(abs(area[c]) / np.pi)), far


def _to_sections(V: FloatArray, F: NDArray[np.int64], curve: FloatArray, radius: float,
                 step: float) -> tuple[FloatArray, float | None]:
    """The curve's points moved to the centroids of the part's cross-sections normal to it
    (:func:`_section`, :data:`SECTION_PASSES` times), and the median radius of a disc of their
    area; the curve unchanged and ``None`` unless at least :data:`MIN_SECTIONS` of the sections
    are round loops about the wire's size (the part is a tube there). ``step``: the curve's
    spacing. A point whose section is not moves by the displacement interpolated from its
    neighbours'; the ends where the sections stop being the wire's (caps, stops) are cut off."""
    centroid = V[F].mean(axis=1)
    reach = np.max(np.linalg.norm(V[F] - centroid[:, None], axis=2), axis=1)
    tree = cKDTree(centroid)
    ball = SECTION_REACH * radius
    widest = float(reach.max())
    out, sizes = curve, np.empty(0)
    for _ in range(SECTION_PASSES):
        T = np.gradient(out, axis=0)
        T /= np.maximum(np.linalg.norm(T, axis=1, keepdims=True), 1e-300)
        moved = np.full(out.shape, np.nan)
        sizes = np.full(len(out), np.nan)
        fars = np.full(len(out), np.nan)
        for k, (p, t) in enumerate(zip(out, T, strict=True)):
            near = np.asarray(tree.query_ball_point(p, ball + widest), dtype=np.int64)
            # the triangles within the ball that can reach the plane
            off = centroid[near] - p
            near = near[(np.linalg.norm(off, axis=1) - reach[near] <= ball) & (np.abs(off @ t) <= reach[near])]
            cut = _section(V, F, near, p, t) if len(near) else None
            if cut is None:
                continue
            c, size, far = cut
            # a skeleton point lies inside the wire: its section's centroid is less than the
            # section's size away
            if (size <= MAX_SECTION_RADII * radius and far <= MAX_SECTION_ASPECT * size
                    and float(np.linalg.norm(c - p)) <= far):
                moved[k], sizes[k], fars[k] = c, size, far
        ok = np.isfinite(sizes)
        if np.mean(ok) < MIN_SECTIONS:
            return curve, None
        # sections much wider or longer than the wire's are where it joins a stop or a plate,
        # or planes cut askew through an end cap
        ok &= (sizes <= MAX_SECTION_GROWTH * float(np.nanmedian(sizes))) & (fars <= MAX_SECTION_GROWTH * float(np.nanmedian(fars)))
        sizes[~ok] = np.nan
        # the curve's ends run into the end caps, where the planes cut them or miss the wire: it
        # ends where a run of round sections a wire radius long begins (the caller trims further)
        run = max(2, int(np.ceil(float(np.nanmedian(sizes)) / max(step, 1e-300))))
        lead = np.convolve(ok, np.ones(run), mode="valid") >= run  # a run of `run` starts here
        if not np.any(lead):
            return curve, None
        first, last = int(np.argmax(lead)), len(lead) - 1 - int(np.argmax(lead[::-1])) + run - 1
        out, moved, sizes, ok = out[first:last + 1], moved[first:last + 1], sizes[first:last + 1], ok[first:last + 1]
        shift = moved - out
        idx = np.arange(len(out))
        shift = np.stack([np.interp(idx, idx[ok], shift[ok, d]) for d in range(3)], axis=1)
        out = out + shift
        # the points are near the axis now: a section lies within its radius of them
        ball = min(ball, SECTION_REACH * 0.5 * float(np.nanmedian(sizes)))
    # a plane cut askew (a kink of the first curve's tangent) can leave one centroid off: a
    # three-point median of each coordinate removes it and keeps a smooth curve
    if len(out) >= 3:
        out = out.copy()
        out[1:-1] = np.median(np.stack([out[:-2], out[1:-1], out[2:]]), axis=0)
    return out, float(np.nanmedian(sizes))


def _joined(V: FloatArray, F: NDArray[np.int64], end: FloatArray, out: FloatArray, radius: float) -> bool:
    """Whether the wire runs on past its centre line's ``end`` (outward unit tangent ``out``)
    into a wider body about its axis: a cross-section up to a wire radius further on, normal
    to ``out``, wider than the wire's, its centroid within a radius of the axis (a free end's
    are the wire's, then none). No further: across a hook's gap lies the wire's other end."""
    centroid = V[F].mean(axis=1)
    reach = np.max(np.linalg.norm(V[F] - centroid[:, None], axis=2), axis=1)
    for f in (0.5, 1.0):
        p = end + f * radius * out
        cut = _section(V, F, np.flatnonzero(np.abs((centroid - p) @ out) <= reach), p, out)
        if cut is not None and cut[1] > MAX_SECTION_GROWTH * radius and float(np.linalg.norm(cut[0] - p)) <= radius:
            return True
    return False


def _alongside(curve: FloatArray, points: FloatArray) -> FloatArray:
    """The points that lie alongside the curve: not beyond its end points along its end
    tangents (all of them when none does)."""
    keep = np.ones(len(points), dtype=bool)
    if len(curve) >= 2:
        for end, inner in ((curve[0], curve[1]), (curve[-1], curve[-2])):
            keep &= (points - end) @ (end - inner) <= 0.0
    return points[keep] if np.any(keep) else points


def _ends_meet(curve: FloatArray, medial: FloatArray, radius: float) -> bool:
    """Whether the curve's ends are joined through the wire: close, or the chord between them
    runs inside the tube (every point of it within a radius of a medial point). A ring's
    longest tree path leaves out a corner or so, its chord inside the tube; an open wire's
    chord crosses free space."""
    gap = float(np.linalg.norm(curve[-1] - curve[0]))
    if gap < 2.0 * radius:
        return True
    chord = curve[0] + np.linspace(0.0, 1.0, max(3, int(np.ceil(2.0 * gap / radius))))[:, None] * (curve[-1] - curve[0])
    return bool(np.max(cKDTree(medial).query(chord)[0]) <= radius)


def centerline(vertices: FloatArray, faces: NDArray[np.int64], step: float | None = None,
               seed: int = 0, should_stop: Callable[[], bool] | None = None) -> Centerline | None:
    """The centre line of a wire-like part (``None`` when the part has no elongated skeleton);
    ``should_stop`` as for :func:`medial_points`, the one step that takes long."""
    V = np.asarray(vertices, dtype=float)
    extent = float(np.max(V.max(axis=0) - V.min(axis=0)))
    spacing = 0.006 * extent
    medial, depth, reached = medial_points(V, faces, spacing, 0.1 * extent, seed,  # wires are thinner
                                           should_stop=should_stop)
    if len(medial) < 10 or reached < MIN_MEDIAL_FRACTION:
        return None  # most of the surface is far from any medial axis: a thick body, not a wire
    radius = float(np.median(depth))
    cell = max(0.5 * radius, 2.0 * spacing)
    keys = np.floor(medial / cell).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    centroids = np.zeros((len(counts), 3))
    np.add.at(centroids, inverse, medial)
    centroids /= counts[:, None]
    order = _longest_tree_path(centroids, 1.8 * cell)
    if len(order) < 3:
        return None
    curve = centroids[order]
    step = float(step) if step is not None else 0.005 * extent
    # average over about one wire diameter: the skeleton of a flat section meanders inside it
    curve = _resample(curve, 0.5 * cell)
    curve = _smooth(_smooth(curve, max(3, int(round(4.0 * radius / (0.5 * cell))) | 1)), 5)
    curve = _resample(curve, step)
    closed = _ends_meet(curve, medial, radius)  # a loop cut open by the tree
    curve, section_radius = _to_sections(V, np.asarray(faces, dtype=np.int64), curve, radius, step)
    if section_radius is not None:
        radius = section_radius
        curve = _resample(curve, step)
    # the medial points of the end caps bend the last wire radius or so: cut them off (the
    # search continues straight past the ends anyway). Sections end the curve where the wire
    # does; where it runs on into a wider body (a stop) the curve is kept up to it: a ring held
    # next to the stop sits on it
    trim = int(np.ceil(3.0 * radius / step))
    if len(curve) > 2 * trim + 3:
        keep = [trim, trim]
        if section_radius is not None:
            for i, (end, inner) in enumerate(((curve[0], curve[1]), (curve[-1], curve[-2]))):
                out = (end - inner) / max(float(np.linalg.norm(end - inner)), 1e-300)
                if _joined(V, np.asarray(faces, dtype=np.int64), end, out, radius):
                    keep[i] = 0
        curve = curve[keep[0]:len(curve) - keep[1]]
    # how tube-like: the medial points of a wire lie on its centre line, those of a sleeve or a
    # flat ring spread over a surface around it
    # (the medial points beyond its ends, of the end caps and of any stop, are not the wire's)
    spread = float(np.median(cKDTree(curve).query(_alongside(curve, medial))[0])) / radius
    return Centerline(points=curve, frames=rotation_minimizing_frames(curve), step=step, radius=radius,
                      spread=spread, closed=closed)


def cached_centerline(vertices: FloatArray, faces: NDArray[np.int64], cache_dir: Path | None,
                      max_files: int = CACHE_FILES,
                      should_stop: Callable[[], bool] | None = None) -> Centerline | None:
    """:func:`centerline`, kept in ``cache_dir`` (keyed by the mesh; a few kB; the ``max_files``
    newest are kept) when given; ``should_stop`` as for :func:`centerline` (nothing is cached
    then)."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    if cache_dir is None:
        return centerline(V, F, should_stop=should_stop)
    path = Path(cache_dir) / f"centerline-{mesh_digest(V, F, f'centerline={FORMAT_VERSION}')[:32]}.npz"
    if path.is_file():
        try:
            with np.load(path) as z:
                if not bool(z["found"]):
                    return None
                points = z["points"]
                return Centerline(points, rotation_minimizing_frames(points), float(z["step"]), float(z["radius"]),
                                  float(z["spread"]), bool(z["closed"]))
        except (OSError, ValueError, KeyError):
            pass  # unreadable: compute again
    curve = centerline(V, F, should_stop=should_stop)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
        if curve is None:
            np.savez(tmp, found=False)
        else:
            np.savez(tmp, found=True, points=curve.points, step=curve.step, radius=curve.radius, spread=curve.spread,
                     closed=curve.closed)
        os.replace(tmp, path)
        prune_centerlines(Path(cache_dir), path, max_files)
    except OSError:
        pass  # a read-only cache only costs time
    return curve


def prune_centerlines(cache_dir: Path, keep: Path, max_files: int) -> None:
    """Keeps the cache bounded: the ``max_files`` newest centre lines (and ``keep``)."""
    files = sorted(cache_dir.glob("centerline-*.npz"), key=lambda p: p.stat().st_mtime, reverse=True)
    for p in files[max_files:]:
        if p != keep:
            p.unlink(missing_ok=True)
