"""Post-processing of one path: shortcut, smooth, re-interpolate, retract, check exactly.

The searches tolerate a small penetration; this stage makes the output a free-flying path, with
the exact (coal) checks as the final word. The first and last poses never move.
One module because the rounds of :func:`postprocess_path` share one path, the exact check's
cache of measured poses and the deadline's bookkeeping (what is left to check, what was cut).

1. *shortcut*: waypoints joined by their straight ``se3.interpolate`` segment where it is
   certified (conservative advancement) to stay out of contact (``clearance_floor``) or no
   closer than before: greedily (:func:`greedy_shortcut`), then random pairs (:func:`shortcut`);
2. *smooth*: Laplacian passes (:func:`smooth`) where clearance holds and the new segments are
   certified;
3. *re-interpolate*: consecutive poses at most ``max_step_translation`` and ``max_step_rotation``
   apart (``se3.distance``);
4. *retract + exact check*: every pose deeper than the start's own depth plus ``exact_tolerance``
   is pushed out (the field's contact retract for ``field_rounds`` rounds; then the clearance LP,
   :mod:`~twinfit_core.freeflying.search.clearance`, with the path tangent held, random twists
   judged by the exact check (:func:`exact_push`) and windows of neighbours optimized together),
   the path re-interpolated and checked again, for up to ``retract_rounds`` rounds. A pose the LP
   leaves at a local optimum still too deep is not tried again; the deepest such optimum is
   ``stats["worst_local_optimum_depth"]``. Each optimizing round first restarts the LP from
   several poses about its deepest pose (:func:`restart_clearance`, its place along the path
   held) when the depth is measured as the result is judged; where no start gets within the
   allowance, the passage there is measured: ``stats["passage_bound"]`` and the message say
   that no pose at that place shallower than the best optimum was found (the geometry, not the
   search, sets the depth there, to the sampling and the LP's locality).

The exact check measures the path after the shortcuts and smoothing in full; the raw path too
(the fallback of a later check cut short) where that check can end within the time left
(``check_raw``), else only a probe of a few poses of it (the start's depth, the seconds per
pose): a check that cannot end is no fallback.
``stats["max_penetration_before"]`` is the raw path's deepest pose of those checked
(``raw_checked_poses`` of ``raw_poses``; all of them without a deadline). The final exact distances (``min_clearance``) are measured only where they can be
the least (:func:`least_clearance`).

``PostprocessResult.ok`` is True only when the final exact check passes. With a ``deadline``
(:class:`~twinfit_core.freeflying.budget.Deadline`) post-processing is anytime: the improving
stages stop early enough to leave the time that checking what they changed needs (the exact
check's seconds per pose, measured as it goes); the exact checks stop at the deadline (calls
sized by :class:`Chunks`); a round whose path cannot be checked in full by then is undone,
so the result is the last path checked in full. When none was (the deadline came first), the
input path is returned unchanged and ``PostprocessResult.checked`` is False: the path is
unchecked, and says so. ``stats["budget_cut"]`` names the stages cut; ``min_clearance`` is NaN
where the clearance was not measured.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core import se3
from twinfit_core.freeflying.budget import Deadline, RunClock
from twinfit_core.freeflying.geometry.protocol import Engine
from twinfit_core.freeflying.geometry.twists import TwistFrame
from twinfit_core.freeflying.postprocess.stages import (
    Restarts,
    exact_push,
    greedy_shortcut,
    path_tangent,
    reinterpolate,
    restart_clearance,
    shortcut,
    smooth,
    step_sizes,
)
from twinfit_core.freeflying.search.clearance import maximize_clearance, maximize_window_clearance
from twinfit_core.freeflying.search.context import SlidingContext, sliding_context
from twinfit_core.progress import ProgressCallback

FloatArray = NDArray[np.float64]

EXACT_CHUNK = 256  # most poses per exact-check call (progress and the deadline between calls)
EXACT_CHUNK_S = 0.1  # an exact call is planned to take about this long (:class:`Chunks`)
FIRST_EXACT_CHUNK = 8  # poses of the first call, before any time per pose is known
CHECK_MARGIN = 1.5  # the time an improving stage leaves for checking its changes, over the estimate
ROUND_CHECK_POSES = 2  # poses a retract round leaves time to check per pose it moved (and those inserted)
PUSH_CANDIDATES = 16  # poses one iteration of exact_push checks (its default candidates)
RESTART_SHARE = 0.5  # the restarts of a round take at most this share of the time left
POLISH_STALL_ROUNDS = 2  # the points polish stops after this many rounds in a row without progress
RAW_CHECK_SHARE = 1.0  # the raw path is checked in full where that takes at most this share of the time left
STALL_PROGRESS = 0.1  # of exact_tolerance: the least lowering of the deepest depth a round's progress is


class Chunks:
    """How many poses the next call of an exact query takes: about ``EXACT_CHUNK_S`` seconds at
    the costlier of the last call's seconds per pose and the mean so far, at most twice the last
    call's poses (a pose's cost varies along a path, ten times over between free poses and deep
    contact on large parts) and, with a deadline, at most half the time left. A call started
    before the deadline ends past it by at most its own poses at their real cost."""

    def __init__(self, first: int = FIRST_EXACT_CHUNK, most: int = EXACT_CHUNK) -> None:
        self.first, self.most = first, most
        self.poses, self.seconds, self.last = 0, 0.0, (0, 0.0)

    def size(self, deadline: Deadline | None) -> int:
        if not self.last[0]:
            return self.first
        rate = max(self.last[1] / self.last[0], self.seconds / self.poses, 1e-6)
        n = min(int(EXACT_CHUNK_S / rate), 2 * self.last[0], self.most)
        if deadline is not None:
            n = min(n, int(0.5 * deadline.left() / rate))
        return max(n, 1)

    def record(self, poses: int, seconds: float) -> None:
        self.poses += poses
        self.seconds += seconds
        self.last = (poses, seconds)


def moving_radius(engine: Engine) -> float | None:
    """The largest distance of the moving part's vertices from its frame origin, or None when the
    engine does not give them: a pose change of translation ``dt`` and rotation angle ``a`` moves
    no point of the part farther than ``dt + a * radius`` (the farthest point of a triangle from
    the origin is one of its vertices)."""
    verts = getattr(getattr(engine, "moving", None), "vertices", None)
    if verts is None or len(verts) == 0:
        return None
    return float(np.max(np.linalg.norm(np.asarray(verts, dtype=float), axis=1)))


def least_clearance(engine: Engine, poses: FloatArray, pen: FloatArray, radius: float | None,
                    stop: Callable[[int, int], bool] | None = None) -> FloatArray:
    """Exact distances (``engine.distance_exact``) of the poses whose least is the path's least
    clearance, in path order; NaN where ``stop(poses left, poses measured)`` came first. None are measured when a pose
    penetrates (``pen > 0``: the least signed distance is then minus the deepest depth; all come
    back 0). A pose is not measured where the last measured pose's distance, less the motion bound
    between the two (``radius``, :func:`moving_radius`), is still no less than the least
    distance so far (the distance is 1-Lipschitz in the motion of the part's points): it gets
    that lower bound, so the least of the values returned is the least distance over all poses."""
    n = len(poses)
    if np.any(pen > 0):
        return np.zeros(n)
    dist = np.full(n, np.nan)
    least, last, measured = np.inf, -1, 0
    for j in range(n):
        if last >= 0 and radius is not None:
            dt, dr = (float(v) for v in se3.distance(poses[last], poses[j]))
            bound = float(dist[last]) - (dt + dr * radius)
            if bound >= least:
                dist[j] = bound
                continue
        if stop is not None and stop(n - j, measured):
            break
        dist[j] = float(np.asarray(engine.distance_exact(poses[j:j + 1]), dtype=float)[0])
        measured += 1
        least, last = min(least, float(dist[j])), j
    return dist


@dataclass(frozen=True)
class PostprocessConfig:
    """Settings of :func:`postprocess_path`; lengths in the parts' units."""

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
    max_windows: int = 10  # window optimizations per path at most (each is costly)
    window_continuity: float | None = None  # neighbours' total moves at most this apart (default 0.4 max_t)
    # stop after this many optimizing rounds in a row that lower neither the deepest pose's depth
    # (by STALL_PROGRESS of exact_tolerance) nor the number of poses too deep (0: run every round)
    stall_rounds: int = 0
    # the deepest pose of an optimizing round, when the measure is the engine's own: the clearance
    # LP from this many starts about it (restart_clearance), so a pose no start frees is a measured
    # bound of the passage there (0: off); the starts spread this many field resolutions (slack)
    restarts: int = 6
    restart_spread: float = 3.0
    # the whole raw path checked before the shortcuts (the fallback where the deadline cuts the
    # check after them): None where that can end within RAW_CHECK_SHARE of the time left, else
    # only a probe of it
    check_raw: bool | None = None
    seed: int = 0


@dataclass
class PostprocessResult:
    """The post-processed path, whether it passed the exact check, a message and the numbers;
    ``checked`` False: the deadline came before any path was checked in full (``path`` is then
    the input, unchanged, and ``ok`` False)."""

    path: FloatArray
    ok: bool
    message: str
    stats: dict[str, Any] = field(default_factory=dict)
    checked: bool = True


def postprocess_path(engine: Engine, path: ArrayLike, config: PostprocessConfig, frame: TwistFrame | None = None,
                     context: SlidingContext | None = None, depth: str | None = None, clearance: bool = True,
                     deadline: Deadline | None = None, progress: ProgressCallback | None = None,
                     clock: RunClock | None = None) -> PostprocessResult:
    """Runs the four stages (module doc) on a raw path ``q_0 .. q_N`` and checks it exactly;
    ``depth`` ("field" or "points") overrides how the engine's exact check measures depth.
    ``clearance=False`` skips the exact distances of the final poses (``min_clearance`` is then
    the least of minus the depths and 0): for a result that another stage post-processes again
    (the coal distances of a long path take seconds). ``deadline``: where it ends (module doc;
    default ``clock.deadline`` when a clock is given, else none); ``progress`` is told the stage,
    round and poses too deep as it goes; ``clock`` books the exact queries as its stage
    "exact check"."""
    t0 = time.perf_counter()
    path = np.asarray(path, dtype=float)
    if deadline is None and clock is not None:
        deadline = clock.deadline
    rng = np.random.default_rng(config.seed + 7919)
    if context is None:
        context = sliding_context(engine, rng, frame=frame)
    ctx = context
    max_t, max_r = config.max_step_translation, config.max_step_rotation
    exact_s = 0.0
    exact_poses = 0  # poses the exact check measured (its seconds per pose: exact_s / exact_poses)
    depth_chunks = Chunks()

    known: dict[bytes, float] = {}
    cut: list[str] = []  # the stages the deadline cut short
    step = "exact check"

    def note_cut(stage: str) -> None:
        if stage not in cut:
            cut.append(stage)

    def per_pose_s() -> float:
        return exact_s / exact_poses if exact_poses else 0.0

    def out_of_time(check_poses: int = 0) -> bool:
        """The deadline has passed, or is nearer than checking ``check_poses`` poses takes."""
        if deadline is None:
            return False
        return deadline.left() <= CHECK_MARGIN * per_pose_s() * check_poses

    def stop(stage: str, check_poses: int | Callable[[], int] = 0) -> Callable[[], bool]:
        """A stop for ``stage`` that leaves time to check ``check_poses`` poses (a count, or a
        function giving the count so far)."""
        def check() -> bool:
            if not out_of_time(check_poses() if callable(check_poses) else check_poses):
                return False
            note_cut(stage)
            return True
        return check

    def tell(**info: Any) -> None:
        if progress is not None:
            left = {} if deadline is None else {"budget_left_s": round(deadline.left(), 1)}
            progress({"stage": "post-processing", "step": step, **info, **left})

    def exact_stage() -> Any:
        return clock.stage("exact check") if clock is not None else contextlib.nullcontext()

    def exact_pen(poses: FloatArray, bounded: bool = True) -> FloatArray:
        """Exact penetration of every pose, NaN where the deadline stopped the check first
        (``bounded``); poses already checked (bit-identical) are not redone."""
        nonlocal exact_s, exact_poses
        keys = [p.tobytes() for p in poses]
        todo = [i for i, k in enumerate(keys) if k not in known]
        c = 0
        while c < len(todo):  # chunks of about EXACT_CHUNK_S: progress, and the deadline between them
            if bounded and out_of_time():
                break
            part = todo[c:c + depth_chunks.size(deadline if bounded else None)]
            t = time.perf_counter()
            with exact_stage():
                vals = np.asarray(engine.penetration_exact(poses[part], depth), dtype=float)
            took = time.perf_counter() - t
            exact_s += took
            exact_poses += len(part)
            depth_chunks.record(len(part), took)
            known.update(zip((keys[i] for i in part), vals.tolist(), strict=True))
            c += len(part)
            tell(checked=c, of=len(todo))
        return np.array([known.get(k, np.nan) for k in keys])

    def unchecked(why: str) -> PostprocessResult:
        """The input path unchanged: no path was checked in full before the deadline."""
        note_cut("exact check")
        n_checked = sum(1 for q in reinterpolate(path, max_t, max_r) if q.tobytes() in known)
        first = known.get(path[0].tobytes())
        stats = {"poses": int(path.shape[0]), "exact_check": "unchecked", "checked_poses": n_checked,
                 "start_penetration": first, "max_penetration_before": None, "max_penetration": None,
                 "allowed_penetration": None if first is None else first + config.exact_tolerance,
                 "min_clearance": float("nan"), "exact_check_s": exact_s,
                 "postprocess_s": time.perf_counter() - t0, "budget_cut": cut}
        return PostprocessResult(path.copy(), False, f"the path is unchecked: {why}", stats, checked=False)

    if out_of_time():
        return unchecked("the time budget ended before post-processing")
    raw_dense = reinterpolate(path, max_t, max_r)  # the raw path at the output's resolution
    # A probe spread along the raw path: the start's depth and the seconds per pose the stops
    # below reserve. The whole raw path where its check can end in time (config.check_raw None):
    # the fallback of a later check cut short; a check that cannot end would only take the time
    # of the rounds.
    probe = np.unique(np.linspace(0, raw_dense.shape[0] - 1, min(FIRST_EXACT_CHUNK, raw_dense.shape[0])).astype(int))
    probe_pen = exact_pen(raw_dense[probe])
    if np.isnan(probe_pen).any():  # every later stage would stop at once
        return unchecked("the time budget ended during the exact check")
    start_pen = float(probe_pen[0])
    allowed = start_pen + config.exact_tolerance
    check_all = int(raw_dense.shape[0])  # poses the check after the shortcuts and smoothing may need
    check_raw = config.check_raw
    if check_raw is None:  # a fallback only where its check can end
        check_raw = deadline is None or CHECK_MARGIN * per_pose_s() * check_all <= RAW_CHECK_SHARE * deadline.left()
    # the last path checked in full: what a round cut short falls back to (None: none yet)
    checked_state: tuple[FloatArray, FloatArray] | None = None
    if check_raw:
        raw_pen = exact_pen(raw_dense)
        if np.isnan(raw_pen).any():  # every later stage would stop at once
            return unchecked("the time budget ended during the exact check")
        checked_state = (raw_dense, raw_pen)

    waypoints = path

    def certify(q0: FloatArray, q1: FloatArray, floor: float, sd0: float, sd1: float) -> bool:
        return ctx.certify_segment(q0, q1, floor, max_t, max_r, sd0=sd0, sd1=sd1)[0]

    improving = config.greedy_shortcut or config.shortcut_attempts > 0 or config.smooth_iterations > 0
    if improving and stop("shortcuts", check_all)():
        note_cut("smoothing")  # no time for either: not even the waypoints' signed distances they start from
    elif improving:
        sd = ctx.signed_distance(waypoints)
        step = "shortcuts"
        tell(waypoints=int(waypoints.shape[0]))
        if config.greedy_shortcut:
            # jumps no deeper than half the exact depth allowed (the fields' values are not exact)
            waypoints, sd = greedy_shortcut(waypoints, sd, certify, config.clearance_floor, deepest=-0.5 * allowed,
                                            stop=stop("shortcuts", check_all))
        waypoints, sd = shortcut(waypoints, sd, certify, config.shortcut_attempts, config.clearance_floor, rng,
                                 stop=stop("shortcuts", check_all))
        step = "smoothing"
        tell(waypoints=int(waypoints.shape[0]))
        waypoints, sd = smooth(waypoints, sd, ctx.signed_distance, config.smooth_iterations, config.clearance_floor,
                               certify, stop=stop("smoothing", check_all))
    dense = reinterpolate(waypoints, max_t, max_r)

    step = "exact check"
    pen = exact_pen(dense)
    if np.isnan(pen).any():  # not checked in full by the deadline: the raw path, if it was
        if checked_state is None:
            return unchecked("the time budget ended during the exact check")
        note_cut("shortcuts and smoothing (undone: their path was not checked in time)")
        dense, pen = (a.copy() for a in checked_state)
    checked_state = (dense.copy(), pen.copy())
    retracted = 0
    optimized = 0
    windows = attempts = 0
    continuity = config.window_continuity if config.window_continuity is not None else 0.4 * max_t
    measure = depth if depth is not None else getattr(engine, "exact_depth", "field")
    optimize_exact = config.optimize_exact or measure == "points"
    # restarts bound a passage in the measure the result is judged by (not in a field pass before
    # a points polish)
    restarts = config.restarts if measure == getattr(engine, "exact_depth", "field") else 0
    bounds: dict[bytes, tuple[float, int]] = {}  # poses the restarts left too deep: (depth, starts)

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
                exact=optimize_exact, stop=round_stop)
            after = exact_pen(opt.pose)
            if np.isnan(before).any() or np.isnan(after).any():
                break  # the deadline: not judged, so not taken
            if float(np.max(after)) < float(np.max(before)):
                dense[J] = opt.pose
                moved[0] += len(J)
                windows += 1
                return float(after[k - J[0]]), True
        return p_k, False

    def restart(poses: FloatArray, k: int, round_stop: Callable[[], bool]) -> Restarts:
        """:func:`restart_clearance` of pose ``k``, in at most ``RESTART_SHARE`` of the time left."""
        end = None if deadline is None else time.perf_counter() + RESTART_SHARE * deadline.left()

        def restart_stop() -> bool:
            return round_stop() or (end is not None and time.perf_counter() >= end)
        return restart_clearance(engine, poses[k], ctx.frame, path_tangent(poses, k, ctx.frame), rng, allowed,
                                 restarts, config.restart_spread * float(engine.slack), 2 * config.optimize_iterations,
                                 depth=depth, exact=optimize_exact, stop=restart_stop)
    moved = [0]  # poses the round under way has moved so far: it leaves the time to check them

    def round_check_poses() -> int:
        return ROUND_CHECK_POSES * (moved[0] + 1)

    def push_check_poses() -> int:
        return round_check_poses() + PUSH_CANDIDATES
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
        moved[0] = 0
        round_stop = stop("retract rounds", round_check_poses)
        push_stop = stop("retract rounds", push_check_poses)  # and one iteration's candidates
        if round_stop():
            break
        step = f"retract round {rounds}"
        tell(too_deep=int(bad.size), worst=float(np.max(pen[bad])))
        if rounds <= config.field_rounds:
            base = ctx.target * (2.0 ** (rounds - 1))
            sd_bad = ctx.signed_distance(dense[bad])
            for k, sd_k in zip(bad, sd_bad, strict=True):
                if round_stop():
                    break
                # The field may miss what the exact check finds (thin features between samples):
                # then push out by the exact depth beyond the field's own value.
                target = max(base, float(sd_k) + float(pen[k]) + ctx.target)
                q, _ = ctx.retract(dense[k], sd=float(sd_k), target=target, max_move=ctx.eta)
                dense[k] = q
                retracted += 1
                moved[0] += 1
        else:
            fresh = [int(k) for k in bad if dense[k].tobytes() not in bounds]
            deepest = max(fresh, key=lambda k: float(pen[k])) if fresh else -1
            if restarts > 0 and fresh and not round_stop():
                # the deepest pose first, from several starts: freed, or the passage there is
                # measured (no start found a pose within the allowance)
                step = f"retract round {rounds}: restarts"
                tell(pose=deepest, depth=float(pen[deepest]))
                found = restart(dense, deepest, round_stop)
                moved[0] += 1
                if found.depth > allowed and found.starts > 0:
                    # the pose the starts were about, and the best they found (a round undone
                    # for the deadline keeps the former: the bound holds for its place too)
                    bounds[dense[deepest].tobytes()] = bounds[found.pose.tobytes()] = (found.depth, found.starts)
                    settled[found.pose.tobytes()] = found.depth
                if found.depth < float(pen[deepest]):
                    # checked at once (its inserted neighbours only): the rest of the round may be
                    # undone for the deadline, this pose's gain is kept
                    dense[deepest] = found.pose
                    trial = reinterpolate(dense, max_t, max_r)
                    step = "exact check"
                    trial_pen = exact_pen(trial)
                    if np.isnan(trial_pen).any():
                        note_cut("retract rounds (the last one undone: not checked in time)")
                        dense, pen = (a.copy() for a in checked_state)
                        break
                    dense, pen = trial, trial_pen
                    checked_state = (dense.copy(), pen.copy())
                    moved[0] = 0
                bad = np.flatnonzero(pen > allowed)
                bad = bad[(bad > 0) & (bad < dense.shape[0] - 1)]
                bad = bad[[dense[k].tobytes() not in bounds for k in bad]] if bad.size else bad
                step = f"retract round {rounds}"
            # Poses the contact retract cannot free: maximize their clearance over all 6 DOF
            # (sequential LP on the dense contacts, the path tangent held so poses keep their
            # place along the path) up to half the allowed depth, then random twists judged by
            # the exact check itself (they also see overlaps between the fields' samples).
            carried: tuple[int, FloatArray] | None = None  # the last pose freed and its move (body frame)
            for done_k, k in enumerate(bad):
                if round_stop():
                    break
                tell(pose=done_k, too_deep=int(bad.size))
                if dense[k].tobytes() in settled:
                    continue  # tried: a local optimum that random twists did not improve either
                p_k = float(pen[k])
                moved[0] += 1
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
                                             exact=optimize_exact, stop=round_stop)
                    converged = opt.converged
                    if opt.signed_distance > -p_k:
                        dense[k] = opt.pose
                        optimized += 1
                        p_k = float(exact_pen(dense[k:k + 1], bounded=False)[0])  # one pose
                        carried = (k, se3.inverse(before) @ dense[k])
                if p_k > allowed and not push_stop():
                    t = time.perf_counter()
                    with exact_stage():
                        dense[k], p_k = exact_push(engine, dense[k], p_k, allowed, ctx.frame, rng, depth=depth,
                                                   stop=push_stop)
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
        if np.isnan(pen).any():  # the deadline came first: this round is undone
            note_cut("retract rounds (the last one undone: not checked in time)")
            dense, pen = (a.copy() for a in checked_state)
            break
        checked_state = (dense.copy(), pen.copy())
        worst_by_round.append(float(np.max(pen[1:-1])) if dense.shape[0] > 2 else 0.0)
        bad_by_round.append(int(np.sum(pen[1:-1] > allowed)))
        if rounds > config.field_rounds and len(worst_by_round) >= 2:
            # an optimizing round that lowered neither measure: the next one starts where it did
            # (by a share of the tolerance: a round that moves the deepest pose by a rounding
            # error has not improved it)
            gain = worst_by_round[-2] - worst_by_round[-1]
            improved = gain > STALL_PROGRESS * abs(config.exact_tolerance) or bad_by_round[-1] < bad_by_round[-2]
            stalled = 0 if improved else stalled + 1
    # The raw path's depth (a statistic): its poses checked so far, and the rest where there is
    # no deadline (with one, the time goes to the result, not to a path it replaced).
    raw_pen = np.array([known.get(q.tobytes(), np.nan) for q in raw_dense])
    if deadline is None and np.isnan(raw_pen).any():
        step = "exact check (raw path)"
        raw_pen = exact_pen(raw_dense)
    raw_checked = int(np.sum(~np.isnan(raw_pen)))
    t = time.perf_counter()
    if clearance:  # NaN where the deadline cut it; without (another stage measures it) 0
        step = "clearance"

        def clearance_stop(left: int, measured: int) -> bool:
            """The deadline, or sooner where the poses left cannot all be measured by then at the
            seconds per pose so far (of ``FIRST_EXACT_CHUNK`` poses at least): a least clearance
            cut short is not known (NaN) anyway."""
            tell(poses=int(dense.shape[0]), measured=measured)
            if stop("clearance")():
                return True
            if deadline is None or measured < FIRST_EXACT_CHUNK:
                return False
            if (time.perf_counter() - t) / measured * left <= deadline.left():
                return False
            note_cut("clearance")
            return True
        with exact_stage():
            dist = least_clearance(engine, dense, pen, moving_radius(engine), clearance_stop)
    else:
        dist = np.zeros(len(dense))
    exact_s += time.perf_counter() - t
    interior = pen[1:]
    worst = float(np.max(interior)) if interior.size else 0.0
    n_bad = int(np.sum(interior > allowed))
    dt, dr = step_sizes(dense)
    length_t, length_r = float(dt.sum()), float(dr.sum())
    signed = np.where(pen > 0, -pen, dist)
    ok = n_bad == 0 and bool(np.all(dt <= max_t * (1 + 1e-9))) and bool(np.all(dr <= max_r * (1 + 1e-9)))
    stats = {
        "poses": int(dense.shape[0]),
        "start_penetration": start_pen,
        "max_penetration_before": float(np.nanmax(raw_pen)) if raw_checked else None,
        "raw_checked_poses": raw_checked,  # of the raw path's poses at the output's resolution
        "raw_poses": int(raw_dense.shape[0]),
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
        "exact_check": "passed" if ok else "failed",
        "checked_poses": int(dense.shape[0]),
    }
    message = "path checked exactly" if ok else (
        f"{n_bad} poses of the post-processed path penetrate deeper than allowed "
        f"(worst {worst:.3g} > {allowed:.3g})")
    # the deepest pose still in the path whose restarts found no start within the allowance
    bounded = [(*bounds[q.tobytes()], i) for i, q in enumerate(dense) if q.tobytes() in bounds and pen[i] > allowed]
    if not ok and bounded:
        bound, starts, at = max(bounded)
        stats["passage_bound"] = {"pose": at, "depth": bound, "starts": starts}
        tried = "the one local clearance optimum" if starts == 1 else f"the best of {starts} local clearance optima"
        message += (f"; the passage at pose {at} admits no pose shallower than {bound:.3g} ({tried} from starts "
                    f"about it, its place along the path held)")
    if cut:
        message += f"; the time budget cut short: {', '.join(cut)}"
    return PostprocessResult(dense, ok, message, stats)


def polish_by_points(engine: Engine, path: ArrayLike, config: PostprocessConfig, frame: TwistFrame | None = None,
                     context: SlidingContext | None = None, deadline: Deadline | None = None,
                     progress: ProgressCallback | None = None, clock: RunClock | None = None) -> PostprocessResult:
    """A post-processed path checked, and where too deep repaired, by exact point-mesh depths:
    :func:`postprocess_path` with ``depth="points"`` and no shortcut, smoothing or field rounds
    (the clearance LP on exact values, random twists and windows only). The start depth and
    the allowance are the points' too. Starting from the field's result leaves few poses to
    repair (from the raw path, too many for ``retract_rounds``). It stops after ``POLISH_STALL_ROUNDS`` rounds in a row that lower neither the deepest depth nor the
    number of poses too deep (its rounds cost seconds each and can all end alike)."""
    polish = replace(config, greedy_shortcut=False, shortcut_attempts=0, smooth_iterations=0, field_rounds=0,
                     stall_rounds=max(config.stall_rounds, POLISH_STALL_ROUNDS))
    return postprocess_path(engine, path, polish, frame=frame, context=context, depth="points", deadline=deadline,
                            progress=progress, clock=clock)
