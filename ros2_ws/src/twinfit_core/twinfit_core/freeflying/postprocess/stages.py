"""The single stages of post-processing: shortcuts, smoothing, re-interpolation, exact pushes and restarts.

Each works on waypoints and their signed distances with a ``certify(q0, q1, floor, sd0, sd1)``
that guarantees a straight ``se3.interpolate`` segment stays at or above ``floor``
(:meth:`~twinfit_core.freeflying.search.context.SlidingContext.certify_segment`), so no stage
lowers a path's clearance below what it allows; :mod:`.process` runs them in order.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core import se3
from twinfit_core.freeflying.geometry.protocol import Engine
from twinfit_core.freeflying.geometry.twists import TwistFrame, apply_twist, twist_between
from twinfit_core.freeflying.search.clearance import maximize_clearance

FloatArray = NDArray[np.float64]


def step_sizes(path: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Translation (frame origins) and rotation angle between consecutive poses."""
    path = np.asarray(path, dtype=float)
    if path.shape[0] < 2:
        return np.zeros(0), np.zeros(0)
    return se3.distance(path[:-1], path[1:])


def path_lengths(path: ArrayLike) -> tuple[float, float]:
    dt, dr = step_sizes(path)
    return float(dt.sum()), float(dr.sum())


def reinterpolate(path: ArrayLike, max_translation: float, max_rotation: float) -> FloatArray:
    """Inserts ``se3.interpolate`` poses so that every step is within both bounds."""
    path = np.asarray(path, dtype=float)
    if path.shape[0] < 2:
        return path.copy()
    dt, dr = step_sizes(path)
    counts = np.maximum(1, np.ceil(np.maximum(dt / max_translation, dr / max_rotation) - 1e-9)).astype(int)
    seg = np.repeat(np.arange(path.shape[0] - 1), counts)
    offsets = np.concatenate([np.arange(c) for c in counts]) / np.repeat(counts, counts)
    out = se3.interpolate(path[seg], path[seg + 1], offsets)
    starts = offsets == 0.0
    out[starts] = path[seg[starts]]  # waypoints stay bit-exact
    return np.concatenate([out, path[-1:]])


def shortcut(path: FloatArray, sd: FloatArray, certify: Any, attempts: int, floor: float,
             rng: np.random.Generator, stop: Callable[[], bool] | None = None) -> tuple[FloatArray, FloatArray]:
    """Random shortcuts between waypoints that never lower clearance below ``min(replaced, floor)``.

    ``certify(q0, q1, floor, sd0, sd1) -> bool`` must guarantee the straight segment stays at or
    above ``floor`` (:meth:`SlidingContext.certify_segment`); ``sd`` are the waypoints' signed
    distances. Returns the remaining waypoints and their signed distances.
    """
    path, sd = np.asarray(path, dtype=float), np.asarray(sd, dtype=float)
    for _ in range(attempts):
        if stop is not None and stop():
            break
        n = path.shape[0]
        if n < 3:
            break
        i, j = sorted(int(v) for v in rng.choice(n, size=2, replace=False))
        if j - i < 2:
            continue
        old_min = float(np.min(sd[i:j + 1]))
        if not certify(path[i], path[j], min(old_min, floor), float(sd[i]), float(sd[j])):
            continue
        path = np.concatenate([path[: i + 1], path[j:]])
        sd = np.concatenate([sd[: i + 1], sd[j:]])
    return path, sd


def greedy_shortcut(path: FloatArray, sd: FloatArray, certify: Any, floor: float,
                    deepest: float = 0.0, stop: Callable[[], bool] | None = None) -> tuple[FloatArray, FloatArray]:
    """From each kept waypoint, the farthest later one its straight segment reaches (exponential,
    then binary search over the index; ``certify`` as in :func:`shortcut`). A jump stays no
    closer than ``min(floor, its two ends)`` and never deeper than ``deepest`` (<= 0), so jumps
    join waypoints at most that deep: a long jump allowed down to the replaced waypoints'
    least clearance (as the random shortcuts are) would run at the search's tolerated depth all
    along and leave the exact retract hundreds of poses to free. Random pairs rarely hit the
    long jumps on a path of thousands of sliding steps; this pass finds them in
    O(kept · log jump) certifications."""
    path, sd = np.asarray(path, dtype=float), np.asarray(sd, dtype=float)
    n = path.shape[0]

    def reaches(i: int, j: int) -> bool:
        if sd[j] < deepest:
            return False
        return bool(certify(path[i], path[j], min(floor, float(sd[i]), float(sd[j])), float(sd[i]), float(sd[j])))

    keep, i = [0], 0
    while i < n - 1:
        if stop is not None and stop():  # the rest of the path as it was
            keep.extend(range(i + 1, n))
            break
        lo, hi, step = i + 1, None, 2
        while lo < n - 1 and sd[i] >= deepest:  # lo is reachable (a path step); double until a jump fails
            j = min(n - 1, i + step)
            if not reaches(i, j):
                hi = j
                break
            lo, step = j, 2 * step
        while hi is not None and hi - lo > 1:
            mid = (lo + hi) // 2
            lo, hi = (mid, hi) if reaches(i, mid) else (lo, mid)
        keep.append(lo)
        i = lo
    return path[keep], sd[keep]


def smooth(path: FloatArray, sd: FloatArray, signed_distance: Any, iterations: int,
           floor: float, certify: Any = None, stop: Callable[[], bool] | None = None) -> tuple[FloatArray, FloatArray]:
    """Laplacian smoothing of interior waypoints: each moves halfway to its neighbours' midpoint
    where neither it nor the midpoints of its two new segments lose clearance (below
    ``min(old, floor)``) and, with ``certify`` (as in :func:`shortcut`), where both new segments
    are certified to stay above ``min(old, floor, their ends)``: after the shortcuts, segments
    can be long, and a waypoint moved in free space can swing one through the other part where
    the midpoints do not see it (two wires crossing). Alternate
    halves move, so neighbours stay fixed within a pass."""
    path, sd = np.array(path, dtype=float), np.array(sd, dtype=float)
    for it in range(iterations):
        if path.shape[0] < 3 or (stop is not None and stop()):
            break
        idx = np.arange(1 + it % 2, path.shape[0] - 1, 2)
        if idx.size == 0:
            continue
        half = np.full(idx.size, 0.5)
        mid = se3.interpolate(path[idx - 1], path[idx + 1], half)
        cand = se3.interpolate(path[idx], mid, half)
        probes = np.concatenate([cand, se3.interpolate(path[idx - 1], cand, half),
                                 se3.interpolate(cand, path[idx + 1], half)])
        vals = np.asarray(signed_distance(probes), dtype=float).reshape(3, idx.size)
        keep = np.all(vals >= np.minimum(sd[idx], floor)[None, :], axis=0)
        if certify is not None:
            for n in np.flatnonzero(keep):
                if stop is not None and stop():
                    keep[n:] = False  # not certified: left where they were
                    break
                i, v = int(idx[n]), float(vals[0, n])
                low = min(float(sd[i]), floor)
                keep[n] = bool(certify(path[i - 1], cand[n], min(low, float(sd[i - 1]), v), float(sd[i - 1]), v)
                               and certify(cand[n], path[i + 1], min(low, v, float(sd[i + 1])), v, float(sd[i + 1])))
        path[idx[keep]] = cand[keep]
        sd[idx[keep]] = vals[0, keep]
    return path, sd


def exact_push(engine: Engine, q: FloatArray, pen: float, allowed: float, frame: TwistFrame, rng: np.random.Generator,
               candidates: int = 16, iterations: int = 3, depth: str | None = None,
               stop: Callable[[], bool] | None = None) -> tuple[FloatArray, float]:
    """Moves ``q`` by the best of ``candidates`` random scaled twists (lengths 1-3x the depth),
    judged by ``engine.penetration_exact`` (``depth``: its measure, None the engine's); a few
    greedy iterations (``stop()`` true ends them, the best so far kept). Returns the pose and depth."""
    best_q, best_p = q, pen
    for _ in range(iterations):
        if best_p <= allowed or (stop is not None and stop()):
            break
        dirs = rng.normal(size=(candidates, 6))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        lengths = max(best_p, 1e-12) * rng.uniform(1.0, 3.0, size=(candidates, 1))
        cands = apply_twist(np.broadcast_to(best_q, (candidates, 4, 4)), frame.unscale(dirs * lengths), frame)
        p = np.asarray(engine.penetration_exact(cands, depth), dtype=float)
        i = int(np.argmin(p))
        if p[i] >= best_p:
            continue
        best_q, best_p = cands[i], float(p[i])
    return best_q, best_p


@dataclass(frozen=True)
class Restarts:
    """Outcome of :func:`restart_clearance`: the best pose, its exact depth, how many starts ran
    and whether every start ran to a local optimum (``converged``)."""

    pose: FloatArray
    depth: float
    starts: int
    converged: bool


def restart_clearance(engine: Engine, q: FloatArray, frame: TwistFrame, tangent: ArrayLike, rng: np.random.Generator,
                      allowed: float, starts: int, spread: float, iterations: int, depth: str | None = None,
                      exact: bool = True, stop: Callable[[], bool] | None = None) -> Restarts:
    """The clearance LP (:func:`maximize_clearance`; on exact point values with ``exact``) from ``q`` and from
    ``starts - 1`` random poses about it, each moved by a scaled twist of length ``spread``
    across the path (``tangent``, a unit scaled twist, held: the starts and the LP keep the
    pose's place along the path); the shallowest optimum by ``engine.penetration_exact``
    (``depth``). Ends at the first optimum within ``allowed`` or when ``stop()`` is true
    between starts. One start finds one local optimum of the max-min problem; the best of many
    is a measured bound on how shallow the passage is at that place."""
    t = np.asarray(tangent, dtype=float).reshape(6)
    best_q, best_p = q, float(engine.penetration_exact(q[None], depth)[0])
    ran, converged = 0, True
    for i in range(starts):
        if best_p <= allowed or (stop is not None and stop()):
            break
        start = q
        if i > 0:
            d = rng.normal(size=6)
            d -= (d @ t) * t
            d *= spread / max(float(np.linalg.norm(d)), 1e-12)
            start = apply_twist(q[None], frame.unscale(d[None]), frame)[0]
        opt = maximize_clearance(engine, start, frame, fixed=t[None], target=-0.5 * allowed, iterations=iterations,
                                 exact=exact, stop=stop)
        ran += 1
        converged = converged and opt.converged
        p = float(engine.penetration_exact(opt.pose[None], depth)[0])
        if p < best_p:
            best_q, best_p = opt.pose, p
    return Restarts(best_q, best_p, ran, converged and ran == starts)


def path_tangent(path: FloatArray, k: int, frame: TwistFrame) -> FloatArray:
    """Unit scaled twist from pose ``k - 1`` to pose ``k + 1`` (one-sided at the ends)."""
    a, b = max(k - 1, 0), min(k + 1, path.shape[0] - 1)
    xs = frame.scale(twist_between(path[a], path[b], frame))
    n = float(np.linalg.norm(xs))
    return xs / n if n > 0 else xs


def exact_clearance(engine: Engine, path: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Exact penetration depth (>= 0) and exact distance of every pose."""
    path = np.asarray(path, dtype=float)
    pen = np.asarray(engine.penetration_exact(path), dtype=float)
    dist = np.asarray(engine.distance_exact(path), dtype=float)
    return pen, dist
