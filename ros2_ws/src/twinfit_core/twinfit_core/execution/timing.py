"""Timed joint trajectories and their limits: the types the execution layer passes around, the
dense check of what a controller executes, and the ruckig profiles (transfers and stops).

:func:`check_limits` verifies a trajectory on the quintic spline the joint_trajectory_controller
builds from its points (:mod:`twinfit_core.execution.interpolation`), densely and at every knot;
:class:`DenseCheck` evaluates only the segments whose coefficient bounds can reach the maxima, with
the report of evaluating every sample (:func:`check_limits_dense`, the reference).
Transfers (:func:`point_to_point`) are ruckig profiles with phase synchronization (straight lines in
joint space); :func:`stop_trajectory` is a ruckig velocity-interface profile to standstill. The
timing of an assembly path is :mod:`twinfit_core.execution.path_timing`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.execution.interpolation import JointSpline, controller_spline, dense_times

UR5E_VELOCITY = np.pi  # rad/s, every joint
UR5E_ACCELERATION = 5.0  # rad/s^2 (the UR driver's default)
DEFAULT_JERK = 50.0  # rad/s^3 (no UR datasheet value; configurable)


@dataclass(frozen=True)
class Limits:
    """Per-joint limits (J,) in rad/s, rad/s^2, rad/s^3."""

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    def __post_init__(self) -> None:
        v, a, j = (np.asarray(x, dtype=np.float64).reshape(-1) for x in (self.velocity, self.acceleration,
                                                                          self.jerk))
        n = max(v.size, a.size, j.size)
        v, a, j = (np.broadcast_to(x, (n,)).copy() if x.size == 1 else x for x in (v, a, j))
        if not (v.shape == a.shape == j.shape):
            raise InputError("velocity, acceleration and jerk limits need one value per joint")
        if not (np.all(v > 0) and np.all(a > 0) and np.all(j > 0) and np.all(np.isfinite(np.r_[v, a, j]))):
            raise InputError("joint velocity/acceleration/jerk limits must be positive and finite")
        object.__setattr__(self, "velocity", v)
        object.__setattr__(self, "acceleration", a)
        object.__setattr__(self, "jerk", j)

    @property
    def dofs(self) -> int:
        return int(self.velocity.shape[0])

    def scaled(self, speed_scale: float) -> Limits:
        """Limits of the same motion slowed down in time by ``1/speed_scale`` (0 < s <= 1):
        velocity x s, acceleration x s^2, jerk x s^3."""
        s = float(speed_scale)
        if not 0.0 < s <= 1.0:
            raise InputError(f"speed scale must be in (0, 1], got {speed_scale}")
        return Limits(self.velocity * s, self.acceleration * s**2, self.jerk * s**3)

    def factors(self, velocity: float = 1.0, acceleration: float = 1.0, jerk: float = 1.0) -> Limits:
        """Each limit multiplied by its own factor (e.g. a safety margin)."""
        return Limits(self.velocity * velocity, self.acceleration * acceleration, self.jerk * jerk)


def ur5e_limits(arms: int = 2, velocity: float = UR5E_VELOCITY, acceleration: float = UR5E_ACCELERATION,
                jerk: float = DEFAULT_JERK) -> Limits:
    """The same limit on every joint of ``arms`` UR5e arms (6 joints each)."""
    n = 6 * arms
    return Limits(np.full(n, velocity), np.full(n, acceleration), np.full(n, jerk))


@dataclass
class TimedTrajectory:
    """Points of a trajectory on one time base: ``time`` (M,) from 0, ``positions``,
    ``velocities``, ``accelerations`` (M, J). Sent to the controllers as they are."""

    time: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray

    def __post_init__(self) -> None:
        self.time = np.asarray(self.time, dtype=np.float64).reshape(-1)
        for name in ("positions", "velocities", "accelerations"):
            setattr(self, name, np.atleast_2d(np.asarray(getattr(self, name), dtype=np.float64)))
        m = self.time.shape[0]
        if m < 1 or any(getattr(self, n).shape[0] != m for n in ("positions", "velocities", "accelerations")):
            raise InputError("a timed trajectory needs one time per point (and at least one point)")
        if m > 1 and np.any(np.diff(self.time) <= 0):
            raise InputError("trajectory times must increase strictly")

    @property
    def duration(self) -> float:
        return float(self.time[-1] - self.time[0])

    @property
    def dofs(self) -> int:
        return int(self.positions.shape[1])

    def spline(self) -> JointSpline:
        """The quintic spline a joint_trajectory_controller builds from these points."""
        return controller_spline(self.time, self.positions, self.velocities, self.accelerations)

    def sample(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p, v, a, _ = self.spline().evaluate(t)
        return p, v, a

    def time_scaled(self, k: float) -> TimedTrajectory:
        """The same path ``k`` times slower (k >= 1 divides v by k, a by k^2, jerk by k^3)."""
        return TimedTrajectory(self.time * k, self.positions.copy(), self.velocities / k,
                               self.accelerations / k**2)

    def columns(self, cols: slice | np.ndarray) -> TimedTrajectory:
        """The same points for a subset of the joints (e.g. ``slice(0, 6)`` = left arm)."""
        return TimedTrajectory(self.time.copy(), self.positions[:, cols], self.velocities[:, cols],
                               self.accelerations[:, cols])

    @staticmethod
    def hold(q: np.ndarray, duration: float = 0.0) -> TimedTrajectory:
        """Standing still at ``q`` (one point, or two if ``duration`` > 0)."""
        q = np.asarray(q, dtype=np.float64).reshape(1, -1)
        if duration <= 0:
            return TimedTrajectory(np.zeros(1), q, np.zeros_like(q), np.zeros_like(q))
        return TimedTrajectory(np.array([0.0, duration]), np.repeat(q, 2, 0), np.zeros((2, q.shape[1])),
                               np.zeros((2, q.shape[1])))


@dataclass(frozen=True)
class LimitReport:
    """Largest |value| / limit over all joints and checked samples (<= 1 means within limits)."""

    velocity_ratio: float
    acceleration_ratio: float
    jerk_ratio: float
    worst_time_s: float
    samples: int

    @property
    def ok(self) -> bool:
        return max(self.velocity_ratio, self.acceleration_ratio, self.jerk_ratio) <= 1.0 + 1e-9


def check_limits(trajectory: TimedTrajectory, limits: Limits, rate_hz: float = 500.0) -> LimitReport:
    """Check the controller's spline through ``trajectory`` at ``rate_hz`` and at every knot
    (:class:`DenseCheck`: the same report as :func:`check_limits_dense`, evaluating only the
    segments where the maxima can lie)."""
    return DenseCheck(trajectory, limits, rate_hz).report


def check_limits_dense(trajectory: TimedTrajectory, limits: Limits, rate_hz: float = 500.0) -> LimitReport:
    """The reference of :func:`check_limits`: every dense sample evaluated."""
    if trajectory.positions.shape[0] < 2:
        return LimitReport(0.0, 0.0, 0.0, 0.0, 1)
    spline = trajectory.spline()
    t = dense_times(spline, rate_hz)
    _, v, a, j = spline.evaluate(t)
    rv, ra, rj = (np.abs(x) / lim for x, lim in ((v, limits.velocity), (a, limits.acceleration),
                                                   (j, limits.jerk)))
    worst = np.maximum(np.maximum(rv.max(1), ra.max(1)), rj.max(1))
    return LimitReport(float(rv.max()), float(ra.max()), max(float(rj.max()), _jerk_vertex_ratio(spline, limits)),
                       float(t[int(np.argmax(worst))]), int(t.shape[0]))


def _jerk_vertex_ratio(spline: JointSpline, limits: Limits, rows: np.ndarray | None = None) -> float:
    """The jerk of a quintic segment is a parabola: its vertex where it lies inside the segment
    (largest ratio over the segments ``rows``, default all)."""
    c = spline.coeffs
    h = np.diff(spline.times)[:, None]
    if rows is not None:
        c, h = c[rows], h[rows]
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(np.abs(c[:, 5]) > 1e-300, -24.0 * c[:, 4] / (120.0 * c[:, 5]), -1.0)
    inside = (tau > 0) & (tau < h)
    j_vertex = np.where(inside, np.abs(6 * c[:, 3] + 24 * c[:, 4] * tau + 60 * c[:, 5] * tau**2), 0.0)
    return float(np.max(j_vertex / limits.jerk)) if j_vertex.size else 0.0


class DenseCheck:
    """The dense check of the controller's spline through a trajectory (samples at ``rate_hz`` and
    on both sides of every knot, :func:`dense_times`), evaluated only where a limit can be reached.

    Each segment's |velocity|, |acceleration| and |jerk| are bounded from its coefficients
    (:meth:`JointSpline.derivative_bounds`: exact extrema, a Bernstein bound for the velocity,
    plus a rounding slack). A segment whose bounds stay below the largest value already known at
    the knots (the points' own velocities, accelerations and jerks, which are samples too) cannot
    hold the maximum, so its samples are skipped: :attr:`report` is the :func:`check_limits_dense`
    report, sample for sample. :meth:`exceeding` gives the samples above a fraction of the limits
    the same way."""

    def __init__(self, trajectory: TimedTrajectory, limits: Limits, rate_hz: float = 500.0) -> None:
        self.limits = limits
        self.rate_hz = rate_hz
        self.spline: JointSpline | None = None
        if trajectory.positions.shape[0] < 2:
            self.report = LimitReport(0.0, 0.0, 0.0, 0.0, 1)
            return
        spline = self.spline = trajectory.spline()
        self.times = dense_times(spline, rate_hz)
        self.segment, self.tau = spline.segments_of(self.times)
        c = spline.coeffs
        self.finite = bool(np.all(np.isfinite(c)))
        if not self.finite:  # NaN/inf in the points: the reference's arithmetic says what it says
            self.report = check_limits_dense(trajectory, limits, rate_hz)
            return
        uv, ua, uj = spline.derivative_bounds()
        self.bounds = (uv / limits.velocity, ua / limits.acceleration, uj / limits.jerk)  # (K, J) ratios
        seg_v, seg_a, seg_j = (b.max(axis=1) for b in self.bounds)
        # the samples at the knots (tau = 0) are the coefficients themselves: lower bounds of the maxima
        kv = float(np.max(np.abs(c[:, 1]) / limits.velocity))
        ka = float(np.max(np.abs(2 * c[:, 2]) / limits.acceleration))
        kj = float(np.max(np.abs(6 * c[:, 3]) / limits.jerk))
        kw = max(kv, ka, kj)
        seg = (seg_v >= kv) | (seg_a >= ka) | (seg_j >= kj) | (np.maximum(np.maximum(seg_v, seg_a), seg_j) >= kw)
        idx = np.flatnonzero(seg[self.segment])
        rv, ra, rj = self._ratios(idx)
        worst = np.maximum(np.maximum(rv.max(1), ra.max(1)), rj.max(1))
        self.evaluated = int(idx.shape[0])
        rj_max = float(rj.max())
        # a vertex can raise the jerk ratio only on a segment whose jerk bound reaches the samples' max
        vertex = _jerk_vertex_ratio(spline, limits, np.flatnonzero(seg_j >= rj_max))
        self.report = LimitReport(float(rv.max()), float(ra.max()), max(rj_max, vertex),
                                  float(self.times[idx[int(np.argmax(worst))]]), int(self.times.shape[0]))

    def _ratios(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        assert self.spline is not None
        v, a, j = self.spline.derivatives_at(self.segment[idx], self.tau[idx])
        lim = self.limits
        return np.abs(v) / lim.velocity, np.abs(a) / lim.acceleration, np.abs(j) / lim.jerk

    def exceeding(self, level: float) -> tuple[np.ndarray, np.ndarray]:
        """The dense samples where ``need = max(|v|/v_max, sqrt(|a|/a_max), cbrt(|j|/j_max)) / level``
        exceeds 1 (over all joints): their times and needs, in time order."""
        if self.spline is None:
            return np.zeros(0), np.zeros(0)
        if self.finite:
            bv, ba, bj = (b.max(axis=1) for b in self.bounds)
            seg = np.maximum.reduce([bv, np.sqrt(ba), np.cbrt(bj)]) / level > 1.0
            idx = np.flatnonzero(seg[self.segment])
        else:
            idx = np.arange(self.times.shape[0])
        rv, ra, rj = self._ratios(idx)
        need = np.maximum.reduce([np.max(rv, 1), np.sqrt(np.max(ra, 1)), np.cbrt(np.max(rj, 1))]) / level
        bad = need > 1.0
        return self.times[idx[bad]], need[bad]


def point_to_point(q_start: np.ndarray, q_goal: np.ndarray, limits: Limits, output_dt: float = 0.01,
                   check_rate_hz: float = 500.0, margin: float = 0.97) -> TimedTrajectory:
    """Rest-to-rest ruckig profile with phase synchronization (a straight line in joint space),
    sampled every ``output_dt`` and verified on the controller's spline."""
    from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

    q0 = np.asarray(q_start, dtype=np.float64).reshape(-1)
    q1 = np.asarray(q_goal, dtype=np.float64).reshape(-1)
    if q0.shape != (limits.dofs,) or q1.shape != (limits.dofs,):
        raise InputError(f"transfer start/goal need {limits.dofs} joint values")
    if np.max(np.abs(q1 - q0)) < 1e-12:
        return TimedTrajectory.hold(q0)
    n = limits.dofs
    inp = InputParameter(n)
    inp.current_position = q0.tolist()
    inp.current_velocity = [0.0] * n
    inp.current_acceleration = [0.0] * n
    inp.target_position = q1.tolist()
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = (limits.velocity * margin).tolist()
    inp.max_acceleration = (limits.acceleration * margin).tolist()
    inp.max_jerk = (limits.jerk * margin).tolist()
    inp.synchronization = Synchronization.Phase
    traj = Trajectory(n)
    result = Ruckig(n).calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        raise TwinfitError(f"ruckig could not plan the transfer ({result})")
    out = _sample_ruckig(traj, output_dt)
    report = check_limits(out, limits, check_rate_hz)
    if not report.ok:
        k = max(report.velocity_ratio, report.acceleration_ratio**0.5, report.jerk_ratio ** (1 / 3)) * 1.001
        out = out.time_scaled(k)
    return out


def _sample_ruckig(traj, output_dt: float) -> TimedTrajectory:
    T = float(traj.duration)
    n = max(int(np.ceil(T / output_dt)), 1)
    ts = np.linspace(0.0, T, n + 1)
    pos, vel, acc = zip(*(traj.at_time(float(t)) for t in ts), strict=True)
    return TimedTrajectory(ts, np.array(pos), np.array(vel), np.array(acc))


def stop_trajectory(position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray, limits: Limits,
                    output_dt: float = 0.01) -> TimedTrajectory:
    """Decelerate from (position, velocity, acceleration) to standstill within the limits: a ruckig
    velocity-interface profile (all joints stop together), time 0 = the given state. TwinfitError
    when no tried profile keeps the limits on the controller's spline."""
    from ruckig import ControlInterface, InputParameter, Result, Ruckig, Synchronization, Trajectory

    p = np.asarray(position, dtype=np.float64).reshape(-1)
    n = p.shape[0]
    v = np.asarray(velocity, dtype=np.float64).reshape(-1)
    a = np.clip(np.asarray(acceleration, dtype=np.float64).reshape(-1), -limits.acceleration,
                limits.acceleration)
    if np.max(np.abs(v)) < 1e-9 and np.max(np.abs(a)) < 1e-9:
        return TimedTrajectory.hold(p)
    inp = InputParameter(n)
    inp.control_interface = ControlInterface.Velocity
    inp.synchronization = Synchronization.Time
    inp.current_position = p.tolist()
    inp.current_velocity = v.tolist()
    inp.current_acceleration = a.tolist()
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = np.maximum(limits.velocity, np.abs(v)).tolist()
    for margin in (0.9, 0.75, 0.6, 0.45):
        inp.max_acceleration = (limits.acceleration * margin).tolist()
        inp.max_jerk = (limits.jerk * margin).tolist()
        traj = Trajectory(n)
        result = Ruckig(n).calculate(inp, traj)
        if result not in (Result.Working, Result.Finished):
            inp.synchronization = Synchronization.No
            result = Ruckig(n).calculate(inp, traj)
            if result not in (Result.Working, Result.Finished):
                raise TwinfitError(f"ruckig could not plan a stop ({result})")
        out = _sample_ruckig(traj, output_dt)
        if check_limits(out, limits).ok:
            return out
    # a stop that fails its own check is never returned as if it had passed
    raise TwinfitError("no straight stop keeps the joint limits on the controller's spline")


def concatenate(trajectories: list[TimedTrajectory]) -> TimedTrajectory:
    """Join trajectories end to start (each one's first point = the previous one's last)."""
    times, pos, vel, acc = [], [], [], []
    t0 = 0.0
    for k, tr in enumerate(trajectories):
        sl = slice(0 if k == 0 else 1, None)
        if k and tr.positions.shape[0] > 0 and np.max(np.abs(tr.positions[0] - pos[-1][-1])) > 1e-6:
            raise InputError("trajectories to join must meet: one starts where the previous ends")
        times.append(tr.time[sl] - tr.time[0] + t0)
        pos.append(tr.positions[sl])
        vel.append(tr.velocities[sl])
        acc.append(tr.accelerations[sl])
        t0 = times[-1][-1] if times[-1].size else t0
    return TimedTrajectory(np.concatenate(times), np.concatenate(pos), np.concatenate(vel), np.concatenate(acc))


__all__ = ["DenseCheck", "Limits", "LimitReport", "TimedTrajectory", "check_limits", "check_limits_dense",
           "concatenate", "point_to_point",
           "stop_trajectory", "ur5e_limits"]
