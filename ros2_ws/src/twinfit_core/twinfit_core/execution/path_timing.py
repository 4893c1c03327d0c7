"""Time parameterization of dual-arm joint paths: one time base, jerk-limited, checked densely.

One module because the whole-path timing and the corner-stop timing share the attempts, their
bookkeeping and their early stops against the best result so far.

Assembly motion (:func:`parameterize_path`), all 12 joints on one time base:

1. The path parameter ``s`` is the constant-speed time: segment ``i`` lasts
   ``max_j |dq_ij| / v_j`` at full speed, so ``s_end`` is the constant-speed bound and the
   dimensionless path speed ``r = ds/dt`` is 1 where the path could be followed at the velocity limit.
2. ``Q(s)`` is a C2 cubic spline of the path points: the interpolating spline, or -- when the points
   are noisy (dense IK paths) -- the smoothest least-squares spline (every k-th point a knot, ends
   pinned) that stays within ``max_path_deviation_rad`` of every point.
3. A speed limit curve ``r_max(s)`` from the velocity limit (``|Q'| r``), the centripetal
   acceleration (``|Q''| r^2``) and the jerk term ``|Q'''| r^3``; a forward/backward pass
   (vectorized min-plus scans, TOPP-like) bounds the tangential acceleration ``|Q'| s''`` by what the
   acceleration limit leaves after the centripetal part.
4. The speed ``r(t)`` is averaged over a window ``W`` in time (a box filter): this keeps the
   integral (so the path is completed), the velocity and acceleration bounds, and bounds the jerk
   term ``|Q'| s'''`` by ``2 max(s'') / W``. Several tangential acceleration scales are tried
   (a short motion is faster with a gentler ramp and a shorter window) and the fastest verified
   result is kept.
5. The output is sampled every ``output_dt`` with position, velocity and acceleration, and
   **verified on the quintic spline the joint_trajectory_controller builds from those points**
   (:class:`~twinfit_core.execution.timing.DenseCheck`), densely at ``check_rate_hz`` and at every
   knot (evaluating only the segments whose bounds can reach a limit: the same numbers). Where a limit is exceeded, the speed is capped locally and steps 3-5 repeat; if violations
   remain, the whole trajectory is slowed down uniformly by the smallest factor that satisfies every
   limit (time scaling by ``k`` divides velocity by ``k``, acceleration by ``k^2``, jerk by ``k^3``).
   The result therefore never exceeds a limit on the checked samples.

The constant-speed bound ignores starting and stopping; :func:`rest_to_rest_bound` (the slowest
joint's time-optimal jerk-limited 1-DOF motion over its net displacement) is a true lower bound for
any rest-to-rest timing and shows what the acceleration and jerk limits cost on short motions.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline, make_lsq_spline

from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.execution.timing import (
    DenseCheck,
    LimitReport,
    Limits,
    TimedTrajectory,
    check_limits,
    concatenate,
)


def constant_speed_bound(path: np.ndarray, velocity: np.ndarray | float) -> float:
    """Sum over segments of the largest joint move / its velocity limit (s)."""
    path = np.asarray(path, dtype=np.float64)
    if path.shape[0] < 2:
        return 0.0
    return float(np.sum(np.max(np.abs(np.diff(path, axis=0)) / np.asarray(velocity), axis=1)))


def rest_to_rest_bound(path: np.ndarray, limits: Limits) -> float:
    """A lower bound on any rest-to-rest timing of ``path``: the slowest joint's time-optimal
    jerk-limited 1-DOF motion over its net displacement (ruckig), i.e. the constant-speed bound plus
    what the acceleration and jerk limits cost to start and stop."""
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    path = np.asarray(path, dtype=np.float64)
    best = 0.0
    for j in range(path.shape[1]):
        d = float(path[-1, j] - path[0, j])
        if abs(d) < 1e-12:
            continue
        inp = InputParameter(1)
        inp.current_position, inp.target_position = [0.0], [d]
        inp.max_velocity = [float(limits.velocity[j])]
        inp.max_acceleration = [float(limits.acceleration[j])]
        inp.max_jerk = [float(limits.jerk[j])]
        traj = Trajectory(1)
        if Ruckig(1).calculate(inp, traj) in (Result.Working, Result.Finished):
            best = max(best, float(traj.duration))
    return best


@dataclass(frozen=True)
class TimingConfig:
    """Knobs of :func:`parameterize_path` (fractions of the limits each term may use)."""

    centripetal_fraction: float = 0.6  # of the acceleration limit for |Q''| r^2 (speed limit curve)
    tangential_fraction: float = 0.95  # of the acceleration limit for centripetal + tangential together
    cubic_jerk_fraction: float = 0.5  # of the jerk limit for |Q'''| r^3 (speed limit curve)
    path_jerk_fraction: float = 0.9  # of the jerk limit for |Q'| s''' (sets the box window)
    # tangential acceleration scales tried (short motions are faster with a gentler, shorter ramp)
    acceleration_scales: tuple[float, ...] = (1.0, 0.6, 0.35, 0.2)
    # box window W = factor x max(s'') / jerk bound: 2 is safe where s'' jumps from -a to +a (speed
    # dips); a smaller factor suffices where s'' only ramps (start, stop, cruise), but the
    # controller's quintic overshoots the jerk corners; both are tried, the dense check decides
    window_factors: tuple[float, ...] = (2.0, 1.3)
    max_path_deviation_rad: float = 1e-5  # the path spline may smooth the points by this much
    # Between the points the spline must also stay this close to the planned joint-linear path
    # (the motion the planner checked): an interpolating cubic overshoots at the path's corners
    # (e.g. lift -> twist) and would move the parts off their relative path. Segments that deviate
    # more are subdivided (points inserted on the segment).
    max_interpolation_deviation_rad: float = 2e-5
    max_refinements: int = 8
    output_dt: float = 0.01  # s between the points sent to the controller
    grid_dt: float = 0.002  # s, internal time grid of the speed profile
    check_rate_hz: float = 500.0
    max_iterations: int = 4  # local lowering rounds per acceleration scale
    margin: float = 0.98  # target ratio of the verified limits (the final fallback enforces <= 1)
    # corner stops (see parameterize_path): turning angles (deg) above which the path is also tried
    # split into pieces timed rest to rest; () = never split. At most max_corner_stops cuts.
    corner_stop_deg: tuple[float, ...] = (8.0, 30.0)
    max_corner_stops: int = 40


@dataclass
class PathTiming:
    """Result of :func:`parameterize_path`: the trajectory, the path parameter of each point
    (``s`` in constant-speed seconds) and the verification report."""

    trajectory: TimedTrajectory
    path_parameter: np.ndarray
    constant_speed_bound_s: float
    report: LimitReport
    iterations: int
    uniformly_slowed: float = 1.0
    path_deviation_rad: float = 0.0  # largest |Q(s_i) - q_i| of the path spline at the points
    notes: list[str] = field(default_factory=list)


def _dedupe(path: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    keep = np.ones(path.shape[0], dtype=bool)
    keep[1:] = np.max(np.abs(np.diff(path, axis=0)), axis=1) > tol
    return path[keep]


def _box(x: np.ndarray, width: int) -> np.ndarray:
    """Moving average over ``width`` samples (trapezoidal weights: the discrete form of a box of
    ``width - 1`` grid steps, so a linear ramp becomes an exact parabola), zero-padded; the
    output is longer by ``width - 1``."""
    if width <= 2:
        return x.copy()
    kernel = np.ones(width)
    kernel[[0, -1]] = 0.5
    return np.convolve(x, kernel / kernel.sum(), mode="full")


def _refined_spline(path: np.ndarray, velocity: np.ndarray, cfg: TimingConfig
                    ) -> tuple[np.ndarray, np.ndarray, BSpline, float]:
    """The path spline, with segments subdivided until it stays within
    ``cfg.max_interpolation_deviation_rad`` of the joint-linear path everywhere (not only at the
    points). Returns (refined path, its s knots, spline, largest deviation in rad)."""
    frac = np.linspace(0.0, 1.0, 10)[1:-1]
    for _ in range(cfg.max_refinements + 1):
        s_knots = np.concatenate([[0.0], np.cumsum(np.max(np.abs(np.diff(path, axis=0)) / velocity, axis=1))])
        Q, point_err = _path_spline(s_knots, path, cfg.max_path_deviation_rad)
        ds = np.diff(s_knots)
        s_in = s_knots[:-1, None] + ds[:, None] * frac  # (M-1, 8) inside every segment
        linear = path[:-1, None, :] + frac[None, :, None] * np.diff(path, axis=0)[:, None, :]
        dev = np.max(np.abs(Q(s_in.ravel()).reshape(linear.shape) - linear), axis=(1, 2))
        worst = float(max(point_err, dev.max(initial=0.0)))
        bad = np.flatnonzero(dev > cfg.max_interpolation_deviation_rad)
        if bad.size == 0:
            break
        mid = 0.5 * (path[bad] + path[bad + 1])
        path = np.insert(path, bad + 1, mid, axis=0)
    return path, s_knots, Q, worst


def _path_spline(s: np.ndarray, path: np.ndarray, tolerance: float) -> tuple[BSpline, float]:
    """C2 cubic spline Q(s) through (or, within ``tolerance`` rad, near) the path points.

    The interpolating spline reproduces every point; noise in dense IK paths makes its third
    derivative (hence the jerk) large, so least-squares splines with every k-th point as a knot
    are tried and the smoothest one within the tolerance is kept (ends pinned exactly)."""
    best = make_interp_spline(s, path, k=3, bc_type="natural")
    best_err = 0.0
    n = s.shape[0]
    if tolerance <= 0 or n < 12:
        return best, best_err
    w = np.ones(n)
    w[[0, -1]] = 1e6
    for stride in (2, 3, 4, 6, 8, 12, 16):
        interior = s[stride:n - stride:stride]
        if interior.shape[0] < 1:
            break
        knots = np.concatenate([[s[0]] * 4, interior, [s[-1]] * 4])
        try:
            cand = make_lsq_spline(s, path, knots, k=3, w=w)
        except (ValueError, np.linalg.LinAlgError):
            break
        err = float(np.max(np.abs(cand(s) - path)))
        if err > tolerance or np.max(np.abs(cand(s[[0, -1]]) - path[[0, -1]])) > 1e-9:
            break
        best, best_err = cand, err
    return best, best_err


def _forward_backward(cap2: np.ndarray, b: np.ndarray) -> np.ndarray:
    """u_{k+1} <= u_k + b_k and u_k <= u_{k+1} + b_k under u <= cap2, u_0 = u_end = 0 (vectorized
    min-plus scans: u_k = min_j (cap2_j + B_k - B_j))."""
    c = cap2.copy()
    c[0] = c[-1] = 0.0
    B = np.concatenate([[0.0], np.cumsum(b)])
    u = B + np.minimum.accumulate(c - B)
    ur, br = u[::-1], b[::-1]
    Br = np.concatenate([[0.0], np.cumsum(br)])
    return (Br + np.minimum.accumulate(ur - Br))[::-1]


#: a corner sharper than this (deg, velocity-scaled joint space) turns the path back on itself
REVERSAL_DEG = 120.0


def corner_angles(path: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """Turning angle (rad) of the joint-linear path at each interior point (N-2,): the angle between
    the directions of the segments before and after it, each joint scaled by its velocity limit."""
    d = np.diff(np.asarray(path, dtype=np.float64), axis=0) / np.asarray(velocity)
    u = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    return np.arccos(np.clip(np.einsum("ij,ij->i", u[:-1], u[1:]), -1.0, 1.0))


def parameterize_path(path: np.ndarray, limits: Limits, config: TimingConfig | None = None) -> PathTiming:
    """Jerk-limited timing of a joint path (N, J) that starts and ends at rest (see module doc).

    Corner stops: a sharp corner of the joint-linear path (the planner's path turns by tens of
    degrees between two points, e.g. lift -> twist) makes the path spline's third derivative huge
    there, so the jerk limit forces the speed almost to zero at the corner anyway -- and the box
    filter then slows down a whole window around it. For each threshold of
    ``config.corner_stop_deg`` the path is also split at its corners sharper than that, each piece
    timed rest to rest and the pieces joined at rest (exactly through the corner point, which the
    planner checked); the fastest verified candidate (the unsplit path included) is returned."""
    cfg = config or TimingConfig()
    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != limits.dofs:
        raise InputError(f"path must be (N, {limits.dofs}) joint positions, got {path.shape}")
    if not np.all(np.isfinite(path)):
        raise InputError("path contains NaN or inf")
    path = _dedupe(path)
    if path.shape[0] < 3 or not cfg.corner_stop_deg:
        return _parameterize_whole(path, limits, cfg)
    angles = np.degrees(corner_angles(path, limits.velocity))
    reversal = np.flatnonzero(angles > REVERSAL_DEG) + 1
    timed: dict[tuple[int, int], PathTiming] = {}  # pieces (first, last point) timed already

    def piece(a: int, b: int) -> PathTiming:
        if (a, b) not in timed:
            timed[a, b] = _parameterize_whole(path[a:b + 1], limits, cfg)
        return timed[a, b]

    if reversal.size and reversal.size <= cfg.max_corner_stops:
        # the path turns back on itself: it must stop there, and timed as one piece its derivative
        # vanishing at the turn would ask for an unbounded filter window
        bounds = (0, *(int(i) for i in reversal), path.shape[0] - 1)
        best = _joined([piece(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)], limits, cfg,
                       f"stops where the path turns back ({reversal.size} points)")
    else:
        best = _parameterize_whole(path, limits, cfg)
    tried: set[tuple[int, ...]] = set()
    for threshold in cfg.corner_stop_deg:
        cuts = tuple(int(i) + 1 for i in np.flatnonzero(angles > threshold))
        if not cuts or cuts in tried or len(cuts) > cfg.max_corner_stops:
            continue
        tried.add(cuts)
        bounds = (0, *cuts, path.shape[0] - 1)
        spans = list(zip(bounds[:-1], bounds[1:], strict=True))
        # the longest pieces first: a candidate whose pieces so far already take as long as the best
        # cannot win (every piece takes > 0 s), so the rest of it need not be timed
        order = sorted(range(len(spans)), key=lambda i: -constant_speed_bound(path[spans[i][0]:spans[i][1] + 1],
                                                                              limits.velocity))
        duration, pieces = 0.0, {}
        for i in order:
            pieces[i] = piece(*spans[i])
            duration += pieces[i].trajectory.duration
            if duration >= best.trajectory.duration - 1e-9:
                break
        if duration < best.trajectory.duration - 1e-9:
            best = _joined([pieces[i] for i in range(len(spans))], limits, cfg,
                           f"stops at {len(cuts)} corners sharper than {threshold:g} deg")
    return best


def _joined(pieces: list[PathTiming], limits: Limits, cfg: TimingConfig, note: str) -> PathTiming:
    """Pieces timed rest to rest, joined at rest into one timing (path parameters continue)."""
    traj = concatenate([pc.trajectory for pc in pieces])
    s_parts, offset = [], 0.0
    for k, pc in enumerate(pieces):
        s_parts.append(pc.path_parameter[(0 if k == 0 else 1):] + offset)
        offset += pc.constant_speed_bound_s
    report = check_limits(traj, limits, cfg.check_rate_hz)
    if not report.ok:  # each piece was verified; the joins are at rest, so this does not happen
        raise TwinfitError("joined trajectory pieces exceed the joint limits")
    notes = [note] + [n for pc in pieces for n in pc.notes]
    return PathTiming(traj, np.concatenate(s_parts), offset, report, sum(pc.iterations for pc in pieces),
                      max(pc.uniformly_slowed for pc in pieces), max(pc.path_deviation_rad for pc in pieces),
                      notes)


def _parameterize_whole(path: np.ndarray, limits: Limits, cfg: TimingConfig) -> PathTiming:
    """Steps 1-5 of the module doc on one deduplicated path."""
    if path.shape[0] < 2:
        traj = TimedTrajectory.hold(path[0])
        return PathTiming(traj, np.zeros(1), 0.0, LimitReport(0, 0, 0, 0, 1), 0)
    v, a, jm = limits.velocity, limits.acceleration, limits.jerk
    path, s_knots, Q, path_err = _refined_spline(path, v, cfg)
    S = float(s_knots[-1])
    # fine s grid: the points + 3 more inside each interval
    sub = 4
    frac = np.arange(sub) / sub
    s_grid = np.concatenate([(s_knots[:-1, None] + np.diff(s_knots)[:, None] * frac).ravel(), [S]])
    tiny = 1e-12
    d1 = np.abs(Q(s_grid, 1))
    d2 = np.abs(Q(s_grid, 2))
    eps = 1e-9 * max(S, 1.0)
    d3 = np.maximum(np.abs(Q(np.clip(s_grid + eps, 0, S), 3)), np.abs(Q(np.clip(s_grid - eps, 0, S), 3)))
    with np.errstate(divide="ignore"):
        r_vel = np.min(v / np.maximum(d1, tiny), axis=1)
        r_acc = np.sqrt(np.min(cfg.centripetal_fraction * a / np.maximum(d2, tiny), axis=1))
        r_jerk = np.cbrt(np.min(cfg.cubic_jerk_fraction * jm / np.maximum(d3, tiny), axis=1))
    r_curve = np.minimum.reduce([r_vel, r_acc, r_jerk])
    u_curve = np.minimum(r_curve, 1e3) ** 2
    # tangential acceleration left after the centripetal part (at the curve's speed: conservative)
    a_t = cfg.tangential_fraction * a
    a_floor = np.min(0.05 * a / np.maximum(d1, tiny), axis=1)
    acc_curve = np.maximum(np.min((a_t - d2 * u_curve[:, None]) / np.maximum(d1, tiny), axis=1), a_floor)
    jerk_s = float(np.min(cfg.path_jerk_fraction * jm / np.maximum(d1, tiny).max(axis=0)))
    notes: list[str] = []
    attempts = []
    for scale, window_factor in ((sc, wf) for sc in cfg.acceleration_scales for wf in cfg.window_factors):
        acc_s = acc_curve * scale
        # the path's own acceleration bound is capped like its speed (a reversal, where the path's
        # derivative vanishes, would otherwise ask for an unbounded filter window)
        window_s = window_factor * float(np.max(np.minimum(acc_s, 1e3))) / jerk_s
        attempts.append(_Attempt(Q, s_grid, r_curve.copy(), acc_s, window_s, limits, cfg))
    for att in attempts:  # every attempt's first profile: its fastest
        att.step()
    # The fastest verified attempt wins (the first of equals). A round only lowers the speed cap, so
    # the next profile is no shorter, up to the grid step's rounding of the filter window at both
    # ends, and a uniform slow-down only lengthens it: an attempt whose latest profile is longer than
    # the best final duration by more than that cannot win, and its remaining rounds are skipped.
    # The attempts are continued fastest first, so that the best is known early.
    best: _Attempt | None = None
    slack = 2.0 * cfg.grid_dt
    for att in sorted(attempts, key=lambda x: x.traj.duration):
        while not att.finished:
            if best is not None and att.traj.duration - slack > best.duration:
                break
            att.step()
        if att.finished and (best is None or att.duration < best.duration
                             or (att.duration == best.duration and attempts.index(att) < attempts.index(best))):
            best = att
    assert best is not None
    traj, s_out, report, slowed = best.traj, best.s_out, best.report, best.slowdown
    iterations = sum(att.rounds for att in attempts)
    if slowed > 1.0:
        base = traj
        for _ in range(6):  # the checked samples move with the scaling: re-check until it holds
            traj = base.time_scaled(slowed)
            report = check_limits(traj, limits, cfg.check_rate_hz)
            if report.ok:
                break
            slowed *= max(report.velocity_ratio, report.acceleration_ratio**0.5,
                          report.jerk_ratio ** (1 / 3)) * 1.001
        else:
            raise TwinfitError("time parameterization could not satisfy the joint limits")
        notes.append(f"uniformly slowed by {slowed:.3f} to meet every limit")
    return PathTiming(traj, s_out, S, report, iterations, slowed, path_err, notes)


class _Attempt:
    """One (tangential acceleration scale, window) attempt of :func:`_parameterize_whole`: rounds of
    profile, dense check and local lowering of the speed cap (steps 3-5 of the module doc) until the
    check is met with the margin or ``max_iterations`` rounds are done; then :attr:`duration` is the
    profile's duration after the uniform slow-down :attr:`slowdown` its report asks for."""

    def __init__(self, Q: BSpline, s_grid: np.ndarray, cap: np.ndarray, acc_s: np.ndarray, window_s: float,
                 limits: Limits, cfg: TimingConfig) -> None:
        self.Q, self.s_grid, self.cap, self.acc_s, self.window_s = Q, s_grid, cap, acc_s, window_s
        self.limits, self.cfg = limits, cfg
        self.rounds = 0
        self.pending = False  # profiled, not yet checked
        self.finished = False
        self.duration = np.inf
        self.slowdown = 1.0

    def step(self) -> None:
        """Half a round: the profile (steps 3-5 of the module doc), or its dense check, which
        finishes the attempt or lowers the cap where a limit is exceeded."""
        cfg = self.cfg
        if not self.pending:
            self.rounds += 1
            self.traj, self.s_out, self._t_grid, self._s_t, self._speed = _profile(
                self.Q, self.s_grid, self.cap, self.acc_s, self.window_s, cfg)
            self.pending = True
            return
        self.pending = False
        check = DenseCheck(self.traj, self.limits, cfg.check_rate_hz)
        report = self.report = check.report
        worst = max(report.velocity_ratio, report.acceleration_ratio**0.5, report.jerk_ratio ** (1 / 3))
        if worst <= cfg.margin ** (1 / 3) or self.rounds >= cfg.max_iterations:
            self.finished = True
            if not report.ok:
                self.slowdown = worst * 1.001
            self.duration = self.traj.duration * self.slowdown
            return
        _lower_cap(self.cap, check, cfg, self.s_grid, self._t_grid, self._s_t, self._speed, self.window_s)


def _lower_cap(cap: np.ndarray, check: DenseCheck, cfg: TimingConfig, s_grid: np.ndarray,
               t_grid: np.ndarray, s_of_t: Callable[[], np.ndarray], speed: np.ndarray, window_s: float) -> None:
    """Cap the speed around every violating sample at the needed fraction of its present speed
    (the samples of the trajectory's dense check, :meth:`DenseCheck.exceeding`)."""
    t_bad, need_bad = check.exceeding(cfg.margin ** (1 / 3))
    if t_bad.size == 0:
        return
    s_t = s_of_t()
    s_lo = np.interp(t_bad - 0.25 * window_s, t_grid, s_t)
    s_hi = np.interp(t_bad + 0.25 * window_s, t_grid, s_t)
    f_bad = 1.0 / need_bad
    r_now = np.interp(s_grid, s_t, speed)
    lo = np.searchsorted(s_grid, s_lo, "left")
    hi = np.searchsorted(s_grid, s_hi, "right")
    factor = _interval_min(cap.shape[0], lo, hi, f_bad)
    sel = factor < 1.0
    cap[sel] = np.minimum(cap[sel], factor[sel] * r_now[sel])


def _interval_min(n: int, lo: np.ndarray, hi: np.ndarray, f: np.ndarray) -> np.ndarray:
    """``out[g] = min(1, min f[i] over the intervals lo[i] <= g < hi[i])`` for g in 0..n-1.

    When both ends are sorted (the usual case: the samples are in time order and s(t) rises), the
    intervals holding g are the consecutive ones from the first with hi > g to the last with
    lo <= g, and a sparse table answers each range's minimum; otherwise one interval at a time."""
    factor = np.ones(n)
    if f.size == 0:
        return factor
    if np.any(np.diff(lo) < 0) or np.any(np.diff(hi) < 0):
        for i0, i1, v in zip(lo, hi, f, strict=True):
            factor[i0:i1] = np.minimum(factor[i0:i1], v)
        return factor
    g = np.arange(n)
    first = np.searchsorted(hi, g, "right")  # first interval with hi > g
    last = np.searchsorted(lo, g, "right")  # one past the last interval with lo <= g
    has = first < last
    if not np.any(has):
        return factor
    a, b = first[has], last[has]
    table = [f]
    while 2 ** len(table) <= f.size:
        prev, step = table[-1], 2 ** (len(table) - 1)
        table.append(np.minimum(prev[:-step], prev[step:]))
    level = np.frexp((b - a).astype(np.float64))[1] - 1  # floor(log2(length)), exactly
    width = 2 ** level
    mins = np.empty(a.shape[0])
    for lv in np.unique(level):
        sel = level == lv
        row = table[lv]
        mins[sel] = np.minimum(row[a[sel]], row[b[sel] - width[sel]])
    factor[has] = np.minimum(factor[has], mins)
    return factor


def _profile(Q: BSpline, s_grid: np.ndarray, cap: np.ndarray, acc_s: np.ndarray, window_s: float,
             cfg: TimingConfig) -> tuple[TimedTrajectory, np.ndarray, np.ndarray, Callable[[], np.ndarray], np.ndarray]:
    """Steps 3-5 of the module doc: forward/backward pass, time grid, box filter, output points."""
    ds = np.diff(s_grid)
    a_seg = np.minimum(acc_s[:-1], acc_s[1:])
    u = _forward_backward(np.minimum(cap, 1e3) ** 2, 2.0 * a_seg * ds)
    r = np.sqrt(np.maximum(u, 0.0))
    dt = 2.0 * ds / np.maximum(r[:-1] + r[1:], 1e-12)
    t_knots = np.concatenate([[0.0], np.cumsum(dt)])
    T = float(t_knots[-1])
    n = max(int(np.ceil(T / cfg.grid_dt)), 2)
    h = T / n
    r_t = np.interp(np.linspace(0.0, T, n + 1), t_knots, r)
    width = min(max(int(round(window_s / h)) + 1, 1), r_t.shape[0])  # at most the whole profile
    b = _box(r_t, width)
    t_grid = np.arange(b.shape[0]) * h
    # s(t), s'(t), s''(t) from one spline of the speed, so the three are exactly consistent (the
    # controller's quintic through the output points is sensitive to 1e-7 rad inconsistencies)
    speed = make_interp_spline(t_grid, b, k=3)
    position = speed.antiderivative()
    S = float(s_grid[-1])
    p0 = position(0.0)  # one evaluation, used thrice (the same number each time)
    scale = S / float(position(t_grid[-1]) - p0)
    b *= scale

    def s_t() -> np.ndarray:  # s on the time grid: only a round that lowers the cap needs it
        return (position(t_grid) - p0) * scale

    # output points every ~output_dt, uniformly over the whole duration
    T_out = float(t_grid[-1])
    n_out = max(int(np.ceil(T_out / cfg.output_dt)), 2)
    t_out = np.linspace(0.0, T_out, n_out + 1)
    s_o = np.clip((position(t_out) - p0) * scale, 0.0, S)
    s_o[-1] = S
    r_o = speed(t_out) * scale
    sdd_o = speed(t_out, 1) * scale
    r_o[[0, -1]] = 0.0
    sdd_o[[0, -1]] = 0.0
    q = Q(s_o)
    q1 = Q(s_o, 1)
    q2 = Q(s_o, 2)
    vel = q1 * r_o[:, None]
    acc = q2 * (r_o**2)[:, None] + q1 * sdd_o[:, None]
    traj = TimedTrajectory(t_out, q, vel, acc)
    return traj, s_o, t_grid, s_t, b

__all__ = ["PathTiming", "REVERSAL_DEG", "TimingConfig", "constant_speed_bound", "corner_angles",
           "parameterize_path", "rest_to_rest_bound"]
