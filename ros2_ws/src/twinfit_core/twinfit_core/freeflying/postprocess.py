"""Post-processing of a planner path: shortcut, re-interpolate, smooth, retract, check exactly.

The search tolerates a small penetration; this stage makes the output satisfy the contract
of a free-flying path, with the exact (coal) checks as the final word:

1. *shortcut*: waypoints are joined by their straight ``se3.interpolate`` segment when it is
   certified (conservative advancement on the signed distance) to stay out of contact
   (``clearance_floor``) or no closer than: first greedily, from each kept waypoint the
   farthest one it reaches, its two ends (:func:`greedy_shortcut`); then random pairs, the
   least clearance of the waypoints it replaces;
2. *smooth*: Laplacian passes on the waypoints, each moving halfway to the midpoint of its
   neighbours where that keeps its clearance and its two new segments are certified as the
   shortcuts' are;
3. *re-interpolate*: consecutive poses differ by at most ``max_step_translation`` (frame
   origins) and ``max_step_rotation`` (rad), as measured by ``se3.distance``;
4. *retract + exact check*: every pose whose exact penetration exceeds the start pose's own
   plus ``exact_tolerance`` is pushed out (contact retract on the field with a growing target
   for ``field_rounds`` rounds; then :func:`maximize_clearance`, a sequential LP over all 6 DOF
   on the dense contacts with the path tangent held (in a run of poses too deep, each starts
   from its predecessor's move, so that neighbours move alike), followed by :func:`exact_push`, random
   twists judged by the exact check, and then :func:`maximize_window_clearance`, the same LP
   over the pose and ``window`` neighbours either way bending together, where that is not
   enough), the path is re-interpolated,
   and moved and new poses are checked again, for up to ``retract_rounds`` rounds. A pose the
   LP leaves at a local optimum still too deep (random twists and windows failing too) is not
   tried again;
   the deepest such optimum is ``stats["worst_local_optimum_depth"]``: the bottleneck's depth
   as far as a local search over all 6 DOF can tell.

The first and last poses never move. ``PostprocessResult.ok`` is True only when the final
exact check passes.

Budget: with a ``deadline`` (:class:`~twinfit_core.freeflying.budget.Deadline`) every improving
stage stops when it passes (shortcuts, smoothing, retract rounds, the clearance LP between its
iterations) and keeps what it has; the exact check of the path as it then is always runs, so a
cut-short result is still checked (``stats["budget_cut"]`` names the stages cut; the exact
clearances of the final poses are then not measured: ``min_clearance`` is NaN).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core import se3
from twinfit_core.freeflying.budget import Deadline
from twinfit_core.progress import ProgressCallback

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PostprocessConfig:
    max_step_translation: float
    max_step_rotation: float
    exact_tolerance: float  # exact depth allowed beyond the start pose's own
    clearance_floor: float  # a change is always accepted while the path stays this far out
    greedy_shortcut: bool = True  # first the farthest certified jumps from the start (greedy_shortcut)
    shortcut_attempts: int = 60
    smooth_iterations: int = 4
    retract_rounds: int = 8
    field_rounds: int = 3  # the first rounds retract with the field; later ones optimize (below)
    optimize_iterations: int = 30  # maximize_clearance iterations per pose in the later rounds (0: off)
    optimize_exact: bool = False  # maximize_clearance on exact point-mesh values (slower; see there);
    # always so when the engine measures depth by points (TightFitEngine.exact_depth == "points")
    window: int = 3  # a pose still too deep after that: its neighbours this far either way optimized with it
    max_windows: int = 10  # window optimizations per path at most (each costs about a second)
    window_continuity: float | None = None  # neighbours' total moves at most this apart (default 0.4 max_t)
    # stop after this many optimizing rounds in a row that lower neither the deepest pose's depth
    # nor the number of poses too deep (0: run every round)
    stall_rounds: int = 0
    seed: int = 0


@dataclass
class PostprocessResult:
    path: FloatArray
    ok: bool
    message: str
    stats: dict[str, Any] = field(default_factory=dict)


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
    least clearance (as the random shortcuts are) runs at the search's tolerated depth all
    along, and the exact retract then has hundreds of poses to free (09301, seed 1: minutes of
    clearance LPs). Random pairs rarely hit the long jumps on a path of thousands of sliding
    steps; this pass finds them in O(kept · log jump) certifications."""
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
    the midpoints do not see it (alpha, seed 2: 0.07 deep, the wires crossing). Alternate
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


def exact_push(engine: Any, q: FloatArray, pen: float, allowed: float, frame: Any, rng: np.random.Generator,
               candidates: int = 16, iterations: int = 3, depth: str | None = None) -> tuple[FloatArray, float]:
    """Moves ``q`` by the best of ``candidates`` random scaled twists (lengths 1-3x the depth),
    judged by ``engine.penetration_exact`` (``depth``: its measure, None the engine's); a few
    greedy iterations. Returns the pose and depth."""
    from twinfit_core.freeflying.sliding import apply_twist

    best_q, best_p = q, pen
    for _ in range(iterations):
        if best_p <= allowed:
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
class ClearanceOptimum:
    """Outcome of :func:`maximize_clearance`: the pose, its dense signed distance, iterations
    and ``converged`` (the linearized problem found no better pose within the trust region)."""

    pose: FloatArray
    signed_distance: float
    iterations: int
    converged: bool


def maximize_clearance(engine: Any, q: ArrayLike, frame: Any, *, fixed: ArrayLike | None = None,
                       target: float = np.inf, iterations: int = 40, radius: float | None = None,
                       max_radius: float | None = None, exact: bool = False,
                       stop: Callable[[], bool] | None = None) -> ClearanceOptimum:
    """Locally maximizes the least signed distance of pose ``q`` over all 6 DOF (sequential LP).

    Each iteration linearizes every dense-sample contact near ``q`` (``engine.dense_contacts``:
    ``d_i + a_i . xi >= s`` with ``a_i`` its screw in the planner's scaled twist, see
    :mod:`~twinfit_core.freeflying.sliding`) and solves ``max s`` over the twist ``xi`` within a
    box trust region (``scipy.optimize.linprog``, HiGHS; less ``MOVE_COST`` per unit of ``|xi|_1``,
    so that directions that do not help stay still); the step (or half, a quarter of it) is
    kept when the dense signed distance (``engine.signed_distance_dense``) really improves, and
    the region grows after a full step, shrinks otherwise. ``fixed`` (``(K, 6)`` scaled-twist
    rows) are held at zero: e.g. the path tangent, so that a pose improves without sliding
    along the path. Stops at ``target``, after ``iterations``, or when converged (the LP finds
    no improvement larger than 1e-7 even in a small region): then the pose is a local optimum
    of the max-min problem (for the sample set and the fields' accuracy). ``exact``: values are
    exact point-mesh distances at the samples (``engine.dense_contacts(..., exact=True)`` and
    ``engine.sample_distance_exact``), free of the fields' interpolation error (slower).
    ``stop()`` true ends it between iterations (the best pose so far).
    """
    rows = None if fixed is None else [np.asarray(fixed, dtype=float).reshape(-1, 6)]
    poses, sd, done, converged = _maximize_least_clearance(
        engine, np.array(q, dtype=float)[None], frame, rows, None, target, iterations, radius, max_radius, exact,
        stop)
    return ClearanceOptimum(poses[0], sd, done, converged)


def maximize_window_clearance(engine: Any, poses: ArrayLike, frame: Any, *, tangents: ArrayLike | None = None,
                              continuity: float, target: float = np.inf, iterations: int = 40,
                              radius: float | None = None, max_radius: float | None = None,
                              exact: bool = False, stop: Callable[[], bool] | None = None) -> ClearanceOptimum:
    """:func:`maximize_clearance` for consecutive path poses at once: maximizes the least signed
    distance over the window, one twist per pose, with every component of neighbouring poses'
    total moves (and of the end poses' against the fixed poses outside the window) at most
    ``continuity`` apart (to first order), so the window bends as a whole. One pose at a time can find an
    isolated pocket its neighbours cannot follow (06397's bend: the worst pose freed alone,
    its neighbours deeper); the window finds where they all fit. ``tangents`` (``(N, 6)``, one
    row per pose) are held at zero. ``ClearanceOptimum.pose`` holds the ``(N, 4, 4)`` poses."""
    poses = np.array(poses, dtype=float).reshape(-1, 4, 4)
    rows = None if tangents is None else [r.reshape(1, 6) for r in np.asarray(tangents, dtype=float)]
    out, sd, done, converged = _maximize_least_clearance(
        engine, poses, frame, rows, float(continuity), target, iterations, radius, max_radius, exact, stop)
    return ClearanceOptimum(out, sd, done, converged)


EXACT_CHUNK = 256  # poses per exact-check call (progress between calls)

# cost of a unit of scaled twist against a unit of clearance in the clearance LP (see there)
MOVE_COST = 1e-3


def _maximize_least_clearance(engine: Any, poses: FloatArray, frame: Any, fixed: list[FloatArray] | None,
                              continuity: float | None, target: float, iterations: int, radius: float | None,
                              max_radius: float | None, exact: bool,
                              stop: Callable[[], bool] | None = None) -> tuple[FloatArray, float, int, bool]:
    """The sequential LP of :func:`maximize_clearance` over ``N`` poses; variables: one scaled
    twist per pose, then ``s`` (the least linearized distance)."""
    from twinfit_core.freeflying.sliding import apply_twist, contact_screws

    L = float(engine.scale)
    r = float(radius) if radius is not None else 0.001 * L
    r_max = float(max_radius) if max_radius is not None else 0.005 * L
    r_min = 1e-6 * L
    measure = engine.sample_distance_exact if exact else engine.signed_distance_dense
    n = len(poses)
    nv = 6 * n + 1
    best = poses.copy()
    best_sd = float(np.min(measure(best)))
    A_eq = b_eq = None
    if fixed is not None:
        eq = []
        for a, rows in enumerate(fixed):
            block = np.zeros((len(rows), nv))
            block[:, 6 * a:6 * a + 6] = rows
            eq.append(block)
        A_eq = np.vstack(eq)
        b_eq = np.zeros(len(A_eq))
    # |X_a - X_(a-1)| <= continuity per component for the poses' total moves X (the sum of the
    # steps so far plus this one; X_(-1) = X_n = 0: the fixed poses outside)
    rows_diff = 6 * (n + 1) if continuity is not None else 0
    diff = np.zeros((rows_diff, nv))
    diff[:, :-1] = np.eye(rows_diff, 6 * n) - np.eye(rows_diff, 6 * n, k=-6)
    total = np.zeros(nv)
    cost = np.zeros(nv)
    cost[-1] = -1.0

    # The LP is solved on x = x+ - x- (both in [0, r]) with a small cost on |x|: the max-min
    # optimum is degenerate along free directions (a ring's roll about its wire), where the
    # solver would otherwise step to a corner of the region, and neighbouring poses would turn
    # apart (06397: post-processing added 4.8 rad of rotation to a 10.3 rad path).
    def split(A: FloatArray) -> FloatArray:
        return np.concatenate([A[..., :6 * n], -A[..., :6 * n], A[..., 6 * n:]], axis=-1)

    split_cost = np.concatenate([np.full(12 * n, MOVE_COST), [0.0]])
    converged = False
    done = 0
    for _ in range(iterations):
        if stop is not None and stop():
            break
        done += 1
        if best_sd >= target:
            break
        # every sample that a step within the region can bring down to the current minimum
        threshold = best_sd + 4.0 * r + 2.0 * float(getattr(engine, "slack", 0.0))
        blocks, dists = [], []
        for a in range(n):
            pts, nrm, dist = engine.dense_contacts(best[a], threshold, exact=exact)
            block = np.zeros((len(dist), nv))
            block[:, 6 * a:6 * a + 6] = -contact_screws(pts, nrm, best[a], frame)
            block[:, -1] = 1.0
            blocks.append(block)
            dists.append(dist)
        if sum(len(d) for d in dists) == 0:
            break
        moved = diff @ total
        res = _solve_by_row_generation(
            split(cost) + split_cost, split(np.vstack(blocks)), np.concatenate(dists), split(np.vstack([diff, -diff])),
            np.concatenate([(continuity or 0.0) - moved, (continuity or 0.0) + moved]),
            None if A_eq is None else split(A_eq), b_eq, [(0.0, r)] * (12 * n) + [(None, None)])
        if res.status != 0 or res.x is None:
            r *= 0.5
            if r < r_min:
                break
            continue
        x = (np.asarray(res.x[:6 * n]) - np.asarray(res.x[6 * n:12 * n])).reshape(n, 6)
        if float(res.x[-1]) <= best_sd + 1e-7:
            if r <= 4.0 * r_min:
                converged = True
                break
            r *= 0.25  # no better optimum of the linearization: confirm in a smaller region
            continue
        steps = np.concatenate([f * x for f in (1.0, 0.5, 0.25)])
        cands = apply_twist(np.concatenate([best] * 3), frame.unscale(steps), frame)
        vals = np.asarray(measure(cands), dtype=float).reshape(3, n).min(axis=1)
        i = int(np.argmax(vals))
        if vals[i] > best_sd + 1e-9:
            best, best_sd = cands[i * n:(i + 1) * n], float(vals[i])
            total[:-1] += steps[i * n:(i + 1) * n].reshape(-1)
            r = min(1.5 * r, r_max) if i == 0 else max(0.5 * r, r_min)
        else:
            r *= 0.4
            if r < r_min:
                converged = True
                break
    return best, best_sd, done, converged


def _solve_by_row_generation(cost: FloatArray, A_rows: FloatArray, b_rows: FloatArray, A_fixed: FloatArray,
                             b_fixed: FloatArray, A_eq: FloatArray | None, b_eq: FloatArray | None,
                             bounds: list[tuple[float | None, float | None]], batch: int = 48) -> Any:
    """``linprog(cost, A_ub=[A_rows; A_fixed], ...)`` (HiGHS) solved on a growing subset of the
    contact rows: first the ``batch`` nearest contacts (smallest ``b_rows``), then, while the
    solution violates any row left out, the ``batch`` most violated ones. A 7-variable LP with
    1,800 contact rows (06397's post-processing) is solved on 50-150 of them: the optimum of
    the subset that satisfies every row is the optimum of the whole problem."""
    from scipy.optimize import linprog

    order = np.argsort(b_rows, kind="stable")
    active = order[:batch]
    left = np.ones(len(b_rows), dtype=bool)
    left[active] = False
    while True:
        res = linprog(cost, A_ub=np.vstack([A_rows[active], A_fixed]), b_ub=np.concatenate([b_rows[active], b_fixed]),
                      A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs")
        if res.status != 0 or res.x is None or not np.any(left):
            return res
        violation = np.where(left, A_rows @ res.x - b_rows, 0.0)
        worst = np.argsort(violation, kind="stable")[::-1][:batch]
        worst = worst[violation[worst] > 1e-12]
        if worst.size == 0:
            return res
        active = np.concatenate([active, worst])
        left[worst] = False


def path_tangent(path: FloatArray, k: int, frame: Any) -> FloatArray:
    """Unit scaled twist from pose ``k - 1`` to pose ``k + 1`` (one-sided at the ends)."""
    from twinfit_core.freeflying.sliding import twist_between

    a, b = max(k - 1, 0), min(k + 1, path.shape[0] - 1)
    xs = frame.scale(twist_between(path[a], path[b], frame))
    n = float(np.linalg.norm(xs))
    return xs / n if n > 0 else xs


def exact_clearance(engine: Any, path: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Exact penetration depth (>= 0) and exact distance of every pose."""
    path = np.asarray(path, dtype=float)
    pen = np.asarray(engine.penetration_exact(path), dtype=float)
    dist = np.asarray(engine.distance_exact(path), dtype=float)
    return pen, dist


def postprocess_path(engine: Any, path: ArrayLike, config: PostprocessConfig, frame: Any = None,
                     context: Any = None, depth: str | None = None, clearance: bool = True,
                     deadline: Deadline | None = None, progress: ProgressCallback | None = None) -> PostprocessResult:
    """Runs the four stages (module doc) on a raw path ``q_0 .. q_N`` and checks it exactly;
    ``depth`` ("field" or "points") overrides how the engine's exact check measures depth.
    ``clearance=False`` skips the exact distances of the final poses (``min_clearance`` is then
    the least of minus the depths and 0): for a result that another stage post-processes again
    (1-2 s of coal distances on a path of 1,000 poses). ``deadline``: the improving stages stop
    there (module doc); ``progress`` is told the stage, round and poses too deep as it goes."""
    from twinfit_core.freeflying.planner import SlidingContext, moving_twist_frame

    t0 = time.perf_counter()
    path = np.asarray(path, dtype=float)
    rng = np.random.default_rng(config.seed + 7919)
    if context is None:
        frame = frame if frame is not None else moving_twist_frame(engine)
        L = float(engine.scale)
        context = SlidingContext(engine, frame, 0.005 * L, 0.25, 0.001 * L, rng)
    ctx = context
    max_t, max_r = config.max_step_translation, config.max_step_rotation
    exact_s = 0.0

    known: dict[bytes, float] = {}
    cut: list[str] = []  # the stages the deadline cut short
    step = "exact check"

    def out_of_time() -> bool:
        return deadline is not None and deadline.passed()

    def stop(stage: str) -> Callable[[], bool]:
        def check() -> bool:
            if not out_of_time():
                return False
            if stage not in cut:
                cut.append(stage)
            return True
        return check

    def tell(**info: Any) -> None:
        if progress is not None:
            left = {} if deadline is None else {"budget_left_s": round(deadline.left(), 1)}
            progress({"stage": "post-processing", "step": step, **info, **left})

    def exact_pen(poses: FloatArray) -> FloatArray:
        """Exact penetration of every pose; poses already checked (bit-identical) are not redone."""
        nonlocal exact_s
        keys = [p.tobytes() for p in poses]
        todo = [i for i, k in enumerate(keys) if k not in known]
        for c in range(0, len(todo), EXACT_CHUNK):  # chunks: progress on long paths
            part = todo[c:c + EXACT_CHUNK]
            t = time.perf_counter()
            vals = np.asarray(engine.penetration_exact(poses[part], depth), dtype=float)
            exact_s += time.perf_counter() - t
            known.update(zip((keys[i] for i in part), vals.tolist(), strict=True))
            tell(checked=min(c + EXACT_CHUNK, len(todo)), of=len(todo))
        return np.array([known[k] for k in keys])

    raw_pen = exact_pen(reinterpolate(path, max_t, max_r))  # the raw path at the output's resolution
    start_pen = float(raw_pen[0])
    allowed = start_pen + config.exact_tolerance

    waypoints = path
    sd = ctx.signed_distance(waypoints)

    def certify(q0: FloatArray, q1: FloatArray, floor: float, sd0: float, sd1: float) -> bool:
        return ctx.certify_segment(q0, q1, floor, max_t, max_r, sd0=sd0, sd1=sd1)[0]

    step = "shortcuts"
    tell(waypoints=int(waypoints.shape[0]))
    if config.greedy_shortcut:
        # jumps no deeper than half the exact depth allowed (the fields' values are not exact)
        waypoints, sd = greedy_shortcut(waypoints, sd, certify, config.clearance_floor, deepest=-0.5 * allowed,
                                        stop=stop("shortcuts"))
    waypoints, sd = shortcut(waypoints, sd, certify, config.shortcut_attempts, config.clearance_floor, rng,
                             stop=stop("shortcuts"))
    step = "smoothing"
    tell(waypoints=int(waypoints.shape[0]))
    waypoints, sd = smooth(waypoints, sd, ctx.signed_distance, config.smooth_iterations, config.clearance_floor,
                           certify, stop=stop("smoothing"))
    dense = reinterpolate(waypoints, max_t, max_r)

    step = "exact check"
    pen = exact_pen(dense)
    retracted = 0
    optimized = 0
    windows = attempts = 0
    continuity = config.window_continuity if config.window_continuity is not None else 0.4 * max_t
    measure = depth if depth is not None else getattr(engine, "exact_depth", "field")
    optimize_exact = config.optimize_exact or measure == "points"

    def optimize_neighbourhood(k: int, p_k: float) -> tuple[float, bool]:
        """Pose ``k`` with ``config.window`` neighbours either way optimized together, or twice as
        many if that does not help (kept when the window's deepest exact depth decreases);
        returns pose ``k``'s exact depth (``p_k`` now) and whether the path changed."""
        nonlocal windows, attempts
        for half in (config.window, 2 * config.window):
            attempts += 1
            J = np.arange(max(1, k - half), min(dense.shape[0] - 1, k + half + 1))
            before = exact_pen(dense[J])
            opt = maximize_window_clearance(
                engine, dense[J], ctx.frame, tangents=np.array([path_tangent(dense, j, ctx.frame) for j in J]),
                continuity=continuity, target=-0.5 * allowed, iterations=2 * config.optimize_iterations,
                exact=optimize_exact, stop=stop("retract rounds"))
            after = exact_pen(opt.pose)
            if float(np.max(after)) < float(np.max(before)):
                dense[J] = opt.pose
                windows += 1
                return float(after[k - J[0]]), True
        return p_k, False
    settled: dict[bytes, float] = {}  # poses at a local optimum of the clearance, with their depth
    rounds = stalled = 0
    worst_by_round: list[float] = []  # the deepest interior pose after each round
    bad_by_round: list[int] = []  # how many interior poses were too deep after each round
    stopped_stalled = False
    for rounds in range(1, config.retract_rounds + 1):
        bad = np.flatnonzero(pen > allowed)
        bad = bad[(bad > 0) & (bad < dense.shape[0] - 1)]
        if bad.size == 0:
            break
        if config.stall_rounds > 0 and stalled >= config.stall_rounds:
            stopped_stalled = True
            break
        if stop("retract rounds")():
            break
        step = f"retract round {rounds}"
        tell(too_deep=int(bad.size), worst=float(np.max(pen[bad])))
        if rounds <= config.field_rounds:
            base = ctx.target * (2.0 ** (rounds - 1))
            sd_bad = ctx.signed_distance(dense[bad])
            for k, sd_k in zip(bad, sd_bad, strict=True):
                if stop("retract rounds")():
                    break
                # The field may miss what the exact check finds (thin features between samples):
                # then push out by the exact depth beyond the field's own value.
                target = max(base, float(sd_k) + float(pen[k]) + ctx.target)
                q, _ = ctx.retract(dense[k], sd=float(sd_k), target=target, max_move=ctx.eta)
                dense[k] = q
                retracted += 1
        else:
            # Poses the contact retract cannot free: maximize their clearance over all 6 DOF
            # (sequential LP on the dense contacts, the path tangent held so poses keep their
            # place along the path) up to half the allowed depth, then random twists judged by
            # the exact check itself (they also see overlaps between the fields' samples).
            carried: tuple[int, FloatArray] | None = None  # the last pose freed and its move (body frame)
            for done_k, k in enumerate(bad):
                if stop("retract rounds")():
                    break
                tell(pose=done_k, too_deep=int(bad.size))
                if dense[k].tobytes() in settled:
                    continue  # tried: a local optimum that random twists did not improve either
                p_k = float(pen[k])
                converged = False
                if config.optimize_iterations > 0:
                    before = dense[k].copy()
                    start = before
                    if carried is not None and carried[0] == k - 1:
                        # a run of poses too deep: start from the previous pose's move, so neighbours
                        # move alike (optimized apart, they turn against each other)
                        warm = before @ carried[1]
                        sd_warm, sd_before = (float(v) for v in ctx.signed_distance(np.stack([warm, before])))
                        if sd_warm >= sd_before:
                            start = warm
                    opt = maximize_clearance(engine, start, ctx.frame, fixed=path_tangent(dense, k, ctx.frame)[None],
                                             target=-0.5 * allowed, iterations=config.optimize_iterations,
                                             exact=optimize_exact, stop=stop("retract rounds"))
                    converged = opt.converged
                    if opt.signed_distance > -p_k:
                        dense[k] = opt.pose
                        optimized += 1
                        p_k = float(exact_pen(dense[k:k + 1])[0])
                        carried = (k, se3.inverse(before) @ dense[k])
                if p_k > allowed:
                    t = time.perf_counter()
                    dense[k], p_k = exact_push(engine, dense[k], p_k, allowed, ctx.frame, rng, depth=depth)
                    exact_s += time.perf_counter() - t
                bent = False
                if p_k > allowed and attempts < config.max_windows and config.optimize_iterations > 0:
                    p_k, bent = optimize_neighbourhood(k, p_k)
                if converged and p_k > allowed and not bent:
                    settled[dense[k].tobytes()] = p_k
                retracted += 1
        dense = reinterpolate(dense, max_t, max_r)
        step = "exact check"
        pen = exact_pen(dense)  # moved and newly inserted poses: everything is checked again
        worst_by_round.append(float(np.max(pen[1:-1])) if dense.shape[0] > 2 else 0.0)
        bad_by_round.append(int(np.sum(pen[1:-1] > allowed)))
        if rounds > config.field_rounds and len(worst_by_round) >= 2:
            # an optimizing round that lowered neither measure: the next one starts where it did
            improved = worst_by_round[-1] < worst_by_round[-2] or bad_by_round[-1] < bad_by_round[-2]
            stalled = 0 if improved else stalled + 1
    t = time.perf_counter()
    measured = clearance and not stop("clearance")()
    if measured:
        step = "clearance"
        tell(poses=int(dense.shape[0]))
        dist = np.asarray(engine.distance_exact(dense), dtype=float)
    else:  # not measured (NaN) when the deadline cut it, else 0 (another stage measures it)
        dist = np.full(len(dense), np.nan if clearance else 0.0)
    exact_s += time.perf_counter() - t
    interior = pen[1:]
    worst = float(np.max(interior)) if interior.size else 0.0
    n_bad = int(np.sum(interior > allowed))
    dt, dr = step_sizes(dense)
    length_t, length_r = float(dt.sum()), float(dr.sum())
    signed = np.where(pen > 0, -pen, dist)
    stats = {
        "poses": int(dense.shape[0]),
        "start_penetration": start_pen,
        "max_penetration_before": float(np.max(raw_pen)),
        "max_penetration": max(worst, start_pen),
        "allowed_penetration": allowed,
        "min_clearance": float(np.min(signed)),
        "path_length_translation": length_t,
        "path_length_rotation": length_r,
        "max_step_translation": float(dt.max()) if dt.size else 0.0,
        "max_step_rotation": float(dr.max()) if dr.size else 0.0,
        "retracted_poses": retracted,
        "retract_rounds": rounds,
        "worst_by_round": worst_by_round,
        "bad_by_round": bad_by_round,
        "stopped_stalled": stopped_stalled,
        "optimized_poses": optimized,
        "optimized_windows": windows,
        "window_attempts": attempts,
        "worst_local_optimum_depth": max((settled.get(q.tobytes(), 0.0) for q in dense[pen > allowed]),
                                         default=0.0),
        "exact_check_s": exact_s,
        "postprocess_s": time.perf_counter() - t0,
        "budget_cut": cut,
    }
    ok = n_bad == 0 and bool(np.all(dt <= max_t * (1 + 1e-9))) and bool(np.all(dr <= max_r * (1 + 1e-9)))
    message = "path checked exactly" if ok else (
        f"{n_bad} poses of the post-processed path penetrate deeper than allowed "
        f"(worst {worst:.3g} > {allowed:.3g})")
    if cut:
        message += f"; the time budget cut short: {', '.join(cut)}"
    return PostprocessResult(dense, ok, message, stats)


# the points polish stops after two rounds in a row without progress: its rounds cost seconds each
# and can all end alike, each at the same depth, seconds after the first
POLISH_STALL_ROUNDS = 2


def polish_by_points(engine: Any, path: ArrayLike, config: PostprocessConfig, frame: Any = None,
                     context: Any = None, deadline: Deadline | None = None,
                     progress: ProgressCallback | None = None) -> PostprocessResult:
    """A post-processed path checked, and where too deep repaired, by exact point-mesh depths:
    :func:`postprocess_path` with ``depth="points"`` and no shortcut, smoothing or field rounds
    (the clearance LP on exact values, random twists and windows only). The start depth and
    the allowance are the points' too. Starting from the field's result leaves few poses to
    repair (09301, seed 3: 0.000707 -> 0.000638 by points in 50 s; from the raw path the
    same rounds ended at 0.00107 in 71 s, too many poses for ``retract_rounds``). It stops
    after ``POLISH_STALL_ROUNDS`` rounds in a row that lower neither the deepest depth nor the
    number of poses too deep."""
    from dataclasses import replace

    polish = replace(config, greedy_shortcut=False, shortcut_attempts=0, smooth_iterations=0, field_rounds=0,
                     stall_rounds=max(config.stall_rounds, POLISH_STALL_ROUNDS))
    return postprocess_path(engine, path, polish, frame=frame, context=context, depth="points", deadline=deadline,
                            progress=progress)


__all__ = ["ClearanceOptimum", "PostprocessConfig", "PostprocessResult", "exact_clearance", "maximize_clearance",
           "maximize_window_clearance", "path_lengths", "path_tangent", "greedy_shortcut", "polish_by_points", "postprocess_path", "reinterpolate", "shortcut",
           "smooth", "step_sizes"]
