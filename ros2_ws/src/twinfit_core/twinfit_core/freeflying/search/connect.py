"""Bidirectional RRT-Connect in SE(3): long, cheap, exactly checked straight moves for parts with clearance.

The sliding RRT (:mod:`.rrt`) pays a signed-distance query per small step in contact; parts with
clearance at the assembled pose mostly need the moving part carried, turning, through gaps of the
other part, the classic narrow-passage problem two trees growing towards each other answer:

- two trees, from ``q_start`` and from ``q_goal``; each iteration extends one a step towards a
  uniform sample (centre of the moving part in a box around the static part, uniform rotation),
  then *connects* the other towards the new node with one long straight move, as far as it stays
  valid; the trees then swap;
- a blocked straight move *slides* (``ConnectConfig.slides`` times at most): the rest of it is
  projected off the field gradients met at the first invalid poses
  (:func:`~twinfit_core.freeflying.search.sliding.project_twist`) and continued from the last
  valid pose, so the trees creep along walls into gaps;
- straight moves are :func:`screw_interpolate` (centre on a line, rotation about one axis at a
  constant rate); the weighted distance ``|delta centre| + rho * angle`` bounds every point's
  travel, so poses ``resolution`` apart in it are at most that apart in every point;
- validity (:class:`PoseValidity`) is the exact coal collision check; when the assembly already
  touches, a colliding pose is also valid while the search engine's signed distance stays above
  ``-tolerance``;
- the path holds every checked pose of the tree edges, so post-processing's straight segments
  between them stay within a fraction of the resolution of what was checked.

Deterministic for a given seed; cut short only by the time budget, the iteration limit or
``should_stop``. The coupled ride (:mod:`.linked`) joins its poses with short runs of it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core import se3
from twinfit_core.freeflying.budget import stop_reason
from twinfit_core.freeflying.geometry.protocol import Engine, SearchEngine
from twinfit_core.freeflying.geometry.twists import (
    TwistFrame,
    apply_scaled_twist,
    apply_twist,
    pose_distance,
    twist_between,
)
from twinfit_core.freeflying.search.sliding import project_twist
from twinfit_core.freeflying.search.tree import PoseTree
from twinfit_core.progress import ProgressCallback

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def screw_interpolate(q0: ArrayLike, q1: ArrayLike, s: ArrayLike, frame: TwistFrame) -> FloatArray:
    """Poses ``(len(s), 4, 4)`` from ``q0`` (s=0) to ``q1`` (s=1): the centre on a line, the
    rotation about one axis at a constant rate (``apply_twist(q0, s * twist_between(q0, q1))``)."""
    s = np.asarray(s, dtype=float).reshape(-1)
    xi = twist_between(q0, q1, frame)
    out = apply_twist(np.broadcast_to(np.asarray(q0, dtype=float), (s.size, 4, 4)), s[:, None] * xi, frame)
    if s.size and s[-1] == 1.0:
        out[-1] = q1  # exact end point (no round-off)
    return out


class PoseValidity:
    """Batched validity of relative poses: exact collision, or a bounded field depth.

    ``exact`` has ``collide_exact`` (coal); ``field`` has ``signed_distance``. With
    ``tolerance is None`` a pose is valid when it does not collide exactly; otherwise a
    colliding pose is still valid while ``field.signed_distance >= -tolerance``.
    """

    def __init__(self, exact: Engine, field: SearchEngine, tolerance: float | None) -> None:
        self.exact = exact
        self.field = field
        self.tolerance = tolerance
        self.poses_checked = 0

    def __call__(self, poses: ArrayLike) -> BoolArray:
        q = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
        self.poses_checked += len(q)
        hit = np.asarray(self.exact.collide_exact(q), dtype=bool)
        valid = ~hit
        if self.tolerance is not None and np.any(hit):
            sd = np.asarray(self.field.signed_distance(q[hit]), dtype=float)
            valid[hit] = sd >= -self.tolerance
        return valid


@dataclass(frozen=True)
class ConnectConfig:
    """Settings of :func:`plan_connect`; ``None`` lengths derive from ``frame.rho`` (the moving
    part's radius) or the engine's scale ``L``."""

    seed: int = 0
    time_budget_s: float = 60.0
    max_iterations: int | None = None
    step: float | None = None  # extension length in the weighted metric (default 0.25 rho)
    resolution: float | None = None  # checked pose spacing, largest point travel (default 0.004 L)
    connect_length: float | None = None  # longest connect move (default: unlimited)
    sample_margin: float | None = None  # growth of the static part's box for centres (default rho)
    slides: int = 8  # slides along the contact (field gradient) when a straight move is blocked
    progress_hz: float = 2.0


@dataclass
class ConnectResult:
    """Outcome of :func:`plan_connect`; ``path`` runs ``q_start -> q_goal`` when found, else it is
    the start tree's path to its node nearest the goal."""

    success: bool
    message: str
    path: FloatArray
    iterations: int
    tree_sizes: tuple[int, int]
    seconds: float
    best_distance_to_goal: float
    stats: dict[str, Any] = field(default_factory=dict)


def densify(poses: FloatArray, subdivisions: ArrayLike, frame: TwistFrame) -> FloatArray:
    """Inserts :func:`screw_interpolate` poses: ``subdivisions[i]`` equal steps from ``poses[i]``
    to ``poses[i + 1]`` (the poses a tree edge was checked at)."""
    out = [poses[:1]]
    for a, b, n in zip(poses[:-1], poses[1:], np.asarray(subdivisions, dtype=np.int64), strict=True):
        n = max(1, int(n))
        out.append(screw_interpolate(a, b, np.arange(1, n + 1) / n, frame))
    return np.concatenate(out)


def subdivisions_for(poses: FloatArray, resolution: float, frame: TwistFrame) -> NDArray[np.int64]:
    """Equal steps per segment so consecutive poses are at most ``resolution`` apart."""
    d = np.atleast_1d(pose_distance(poses[:-1], poses[1:], frame))
    return np.maximum(1, np.ceil(d / resolution - 1e-9)).astype(np.int64)


class _Mover:
    """Straight validated moves between poses (shared by both trees)."""

    def __init__(self, valid: PoseValidity, frame: TwistFrame, resolution: float) -> None:
        self.valid = valid
        self.frame = frame
        self.resolution = resolution

    def advance(self, q0: FloatArray, q1: FloatArray, length: float) -> tuple[float, FloatArray | None, float]:
        """How far (``s`` in [0, 1] of ``q0 -> q1``) the straight move stays valid, trying at most
        ``length`` of it; returns ``(s_valid, first invalid pose or None, grid)``: the move is
        checked at the multiples of ``grid`` (at most ``resolution`` apart), in growing chunks,
        up to the first invalid pose; ``s_valid`` is one of them."""
        d = float(pose_distance(q0, q1, self.frame))
        if d <= 0.0:
            return 1.0, None, 1.0
        s_end = min(1.0, length / d)
        n = max(1, int(math.ceil(s_end * d / self.resolution - 1e-9)))
        s_all = np.arange(1, n + 1) / n * s_end
        done, chunk = 0, 8
        while done < n:
            s = s_all[done:done + chunk]
            poses = screw_interpolate(q0, q1, s, self.frame)
            ok = self.valid(poses)
            if not np.all(ok):
                first = int(np.argmin(ok))
                s_ok = float(s[first - 1]) if first > 0 else (float(s_all[done - 1]) if done else 0.0)
                return s_ok, poses[first], s_end / n
            done += s.size
            chunk *= 2
        return s_end, None, s_end / n


def contact_row(field: SearchEngine, q: FloatArray, frame: TwistFrame) -> FloatArray:
    """Gradient of the signed distance at ``q`` as a constraint row on SCALED twists
    (``row . xi_scaled`` ~ change of distance; see :mod:`twinfit_core.freeflying.geometry.twists`)."""
    _, g = field.signed_distance_grad(np.asarray(q, dtype=float).reshape(1, 4, 4))
    R = q[:3, :3]
    gv = R @ g[0, :3]
    gw = R @ g[0, 3:] - np.cross(R @ frame.center, gv)
    return np.concatenate([gv, gw / frame.rho])


def plan_connect(engine: Engine, q_start: ArrayLike, q_goal: ArrayLike, frame: TwistFrame,
                 config: ConnectConfig | None = None, search: SearchEngine | None = None, tolerance: float | None = None,
                 progress: ProgressCallback | None = None,
                 should_stop: Callable[[], bool] | None = None,
                 iteration_limit: Callable[[], int | None] | None = None) -> ConnectResult:
    """RRT-Connect from ``q_start`` and ``q_goal`` (relative poses) on ``engine``.

    ``engine`` gives the exact checks (``collide_exact``) and ``scale``; ``search`` (default:
    ``engine``) the signed distances used when the start already collides, with ``tolerance``
    (default 0.001 L) the depth accepted then. ``iteration_limit()`` (see
    :func:`~twinfit_core.freeflying.budget.stop_reason`) can end the search early.
    """
    config = config or ConnectConfig()
    t0 = time.perf_counter()
    q_start = np.asarray(q_start, dtype=float)
    q_goal = np.asarray(q_goal, dtype=float)
    search = engine if search is None else search
    L = float(engine.scale)
    rho = frame.rho
    step = float(config.step) if config.step is not None else 0.25 * rho
    resolution = float(config.resolution) if config.resolution is not None else 0.004 * L
    connect_length = float(config.connect_length) if config.connect_length is not None else math.inf
    margin = float(config.sample_margin) if config.sample_margin is not None else rho
    rng = np.random.default_rng(config.seed)

    touching = bool(np.asarray(engine.collide_exact(q_start[None]))[0])
    tol = None
    if touching:
        tol = float(tolerance) if tolerance is not None else 0.001 * L
        sd0 = float(np.asarray(search.signed_distance(q_start[None]))[0])
        tol = max(tol, -sd0 + 0.5 * tol)
    valid = PoseValidity(engine, search, tol)
    mover = _Mover(valid, frame, resolution)
    stats: dict[str, Any] = {"algorithm": "connect", "step": step, "resolution": resolution,
                             "start_collides": touching, "tolerance": tol, "slides": 0}
    slide_ok = config.slides > 0 and hasattr(search, "signed_distance_grad")

    static_vertices = np.asarray(engine.static.vertices, dtype=float)
    lo = static_vertices.min(axis=0) - margin
    hi = static_vertices.max(axis=0) + margin

    trees = [PoseTree(q_start, frame), PoseTree(q_goal, frame)]
    best_i, best_d = 0, float(pose_distance(q_start, q_goal, frame))
    iterations = 0
    period = 1.0 / config.progress_hz if config.progress_hz > 0 else math.inf
    last_report = -math.inf

    def report(force: bool = False) -> None:
        nonlocal last_report
        now = time.perf_counter()
        if progress is not None and (force or now - last_report >= period):
            last_report = now
            progress({"iterations": iterations, "tree_size": trees[0].size + trees[1].size,
                      "best_distance_to_goal": best_d, "elapsed_s": now - t0})

    def add_move(tree: PoseTree, parent: int, q0: FloatArray, q1: FloatArray, s_ok: float, grid: float) -> int:
        """Adds nodes about every ``step`` along the valid part ``[0, s_ok]`` of ``q0 -> q1``, on
        the checked poses (the multiples of ``grid``)."""
        nonlocal best_i, best_d
        d = float(pose_distance(q0, q1, frame))
        k_end = int(round(s_ok / grid))
        every = max(1, int(step / max(grid * d, 1e-300)))
        ks = list(range(every, k_end, every)) + [k_end]
        poses = screw_interpolate(q0, q1, np.array(ks, dtype=float) * grid, frame)
        first = tree.size
        for p, sub in zip(poses, np.diff([0, *ks]), strict=True):
            parent = tree.add(p, parent, int(sub))
        if tree is trees[0]:
            dg = np.asarray(pose_distance(poses, q_goal, frame))
            j = int(np.argmin(dg))
            if float(dg[j]) < best_d:
                best_i, best_d = first + j, float(dg[j])
        return parent

    def grow(tree: PoseTree, near: int, target: FloatArray, length: float) -> tuple[int, bool]:
        """Moves from node ``near`` towards ``target`` (at most ``length`` in all), adding a node
        every ``step``; where a straight move is blocked, slides: the rest of the move projected
        off the field gradients met so far (at most ``config.slides`` times). Returns the last
        node and whether ``target`` was reached."""
        q, parent, remaining = tree.poses[near], near, length
        rows: list[FloatArray] = []
        for attempt in range(config.slides + 1):
            d = float(pose_distance(q, target, frame))
            s_ok, blocked, grid = mover.advance(q, target, remaining)
            if s_ok * d >= 0.5 * resolution:
                parent = add_move(tree, parent, q, target, s_ok, grid)
                q = tree.poses[parent]
                remaining -= s_ok * d
            if blocked is None:
                return parent, bool(s_ok >= 1.0)
            if attempt == config.slides or remaining < resolution or not slide_ok:
                break
            # slide: project the rest of the move off the contacts met (one gradient query)
            rows.append(contact_row(search, blocked, frame))
            stats["slides"] += 1
            xs = project_twist(frame.scale(twist_between(q, target, frame)), np.array(rows[-4:]))
            n = float(np.linalg.norm(xs))
            if n < 0.5 * resolution:
                break
            sub = apply_scaled_twist(q, xs * (min(step, remaining, n) / n), frame)
            d_sub = float(pose_distance(q, sub, frame))
            s_sub, _, grid = mover.advance(q, sub, math.inf)
            if s_sub * d_sub < 0.5 * resolution:
                break
            parent = add_move(tree, parent, q, sub, s_sub, grid)
            q = tree.poses[parent]
            remaining -= s_sub * d_sub
        return parent, False

    def path_between(ia: int, ib: int) -> FloatArray:
        ca, cb = trees[0].chain(ia), trees[1].chain(ib)
        poses = np.concatenate([trees[0].poses[ca], trees[1].poses[cb][::-1]])
        subs = np.concatenate([trees[0].subdivisions[ca[1:]], [1], trees[1].subdivisions[cb[1:]][::-1]])
        return densify(poses, subs, frame)

    # a straight move first (many disassemblies are a pull)
    s_ok, _, grid = mover.advance(q_start, q_goal, math.inf)
    if s_ok >= 1.0:
        stats["poses_checked"] = valid.poses_checked
        return ConnectResult(True, "straight move from the assembled pose to the goal",
                             densify(np.stack([q_start, q_goal]), [round(1.0 / grid)], frame), 0, (1, 1),
                             time.perf_counter() - t0, 0.0, stats)

    a = 0  # index of the tree that extends this iteration
    while True:
        stopped = stop_reason(t0, config.time_budget_s, iterations, config.max_iterations, should_stop,
                              iteration_limit)
        if stopped is not None:
            break
        iterations += 1
        target = se3.make(_random_rotation(rng), np.zeros(3))
        target[:3, 3] = rng.uniform(lo, hi) - target[:3, :3] @ frame.center
        ta, tb = trees[a], trees[1 - a]
        near = ta.nearest(target)
        new, _ = grow(ta, near, target, step)
        if new != near:
            q_new = ta.poses[new]
            other, reached = grow(tb, tb.nearest(q_new), q_new, connect_length)
            if reached:
                ia, ib = (new, other) if a == 0 else (other, new)
                path = path_between(ia, ib)
                best_d = 0.0
                report(force=True)
                stats["poses_checked"] = valid.poses_checked
                return ConnectResult(True, f"trees connected after {iterations} iterations", path, iterations,
                                     (trees[0].size, trees[1].size), time.perf_counter() - t0, 0.0, stats)
        a = 1 - a
        report()
    report(force=True)
    stats["poses_checked"] = valid.poses_checked
    budget = f"{config.time_budget_s:g} s" if stopped == "time budget" else stopped
    chain = trees[0].chain(best_i)
    partial = densify(trees[0].poses[chain], trees[0].subdivisions[chain[1:]], frame)
    return ConnectResult(False, f"no path found ({budget}, {iterations} iterations, "
                                f"{trees[0].size}+{trees[1].size} nodes); partial path ends {best_d:.3g} "
                                f"from the goal", partial, iterations, (trees[0].size, trees[1].size),
                         time.perf_counter() - t0, best_d, stats)


def _random_rotation(rng: np.random.Generator) -> FloatArray:
    q = rng.normal(size=4)
    return se3.quat_to_matrix(q / np.linalg.norm(q))
