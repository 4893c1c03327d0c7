"""Controlled stops that stay on the planned (collision-checked) motion.

A stop decided at trajectory time ``t_now`` of a running phase trajectory ``q(t)`` is, by
preference, the same motion slowed down to rest: ``q_stop(t) = q(sigma(t))`` with the time warp
``sigma`` equal to ``t`` up to the stop's start ``t_start`` (the first output point at least
``lead_s`` after ``t_now``) and then a jerk-limited deceleration of the path speed ``sigma'`` from 1
to 0 (:func:`path_speed_ramp`). The joints therefore only visit states of the planned motion -- which
the planner (assembly) or the operation (transfers, approach, retreat) has collision-checked -- and
both arms share ``sigma``, so the parts' relative pose keeps following the plan. Velocity is
``q' sigma'`` (never above the plan's), acceleration ``q'' sigma'^2 + q' sigma''`` and jerk
``q''' sigma'^3 + 3 q'' sigma' sigma'' + q' sigma'''``: the ramp's deceleration and jerk are chosen
from the plan's speed there, and the sampled stop is verified on the controller's spline
(:func:`~twinfit_core.execution.timing.check_limits`); gentler ramps are tried until it holds.

When the plan itself comes to rest sooner than the ramp would (its end, or a corner where the
timing stops, see ``parameterize_path``), the stop is the plan up to that standstill
(``kind = "plan rest"``); so it is when no ramp satisfies the limits, if that standstill is at most
``max_follow_s`` away. Only beyond that is the stop a straight ruckig deceleration from the state
at ``t_start`` (``kind = "straight"``, off the plan): it is collision-checked when a checker is
given and ``collision_free`` says whether it is free; if it collides, or fails its own check of the
limits (and, with :class:`~twinfit_core.execution.limits.JointBounds`, of the position range) on the
controller's spline, the plan to its next standstill is the stop after all, however far (the notes
say so): the plan was checked before it was sent, a failed straight stop is never sent as if it had
passed. ``checked`` says whether the returned stop itself passed that check.

Late delivery: the stop is expressed in the running trajectory's own time base (same start stamp,
``time`` = trajectory time) and its first points are the plan's points from just before
``t_now`` to ``t_start``. A joint_trajectory_controller samples a trajectory whose stamp lies in the
past at the current time in that time base (ros2_controllers ``Trajectory::sample``), so a stop
arriving anywhere before ``t_start`` continues the running motion seamlessly. Only arrival after
``t_start`` (more than ``lead_s`` late) lets the controller jump to the stop's state at that
time, which is still a state of the plan (a little behind the running one).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.execution.interpolation import JointSpline
from twinfit_core.execution.limits import JointBounds, check_motion
from twinfit_core.execution.timing import Limits, TimedTrajectory, check_limits, stop_trajectory

#: deceleration and jerk factors of the path-speed ramp, as fractions of the largest ramp the joint
#: limits allow at the plan's speed (see :func:`stop_along_path`); every pair is a candidate, tried
#: shortest first. Small jerk factors matter: the assembly timing uses nearly all of the jerk limit.
DECELERATION_FACTORS: tuple[float, ...] = (0.9, 0.6, 0.4, 0.25, 0.12)
JERK_FACTORS: tuple[float, ...] = (0.9, 0.6, 0.4, 0.25, 0.15, 0.08, 0.04, 0.02)


def ramp_candidates(a_room: float, j_room: float,
                    deceleration_factors: tuple[float, ...] = DECELERATION_FACTORS,
                    jerk_factors: tuple[float, ...] = JERK_FACTORS) -> list[tuple[float, float, float]]:
    """(duration, deceleration, jerk) of the ramps for every factor pair, shortest first (pairs that
    give the same ramp appear once)."""
    out: dict[tuple[float, float], float] = {}
    for fa in deceleration_factors:
        for fj in jerk_factors:
            A, J = min(fa * a_room, 1e3), min(fj * j_room, 1e5)
            A = min(A, float(np.sqrt(J)))  # the ramp cannot use more (see path_speed_ramp)
            out.setdefault((round(A, 12), round(J, 12)), path_speed_ramp(np.zeros(1), A, J)[3])
    return sorted((T, A, J) for (A, J), T in out.items())


@dataclass
class StopPlan:
    """A stop in the running trajectory's time base: ``trajectory.time`` is trajectory time (the
    first point lies at or before ``t_now``); the deceleration starts at ``t_start`` and the arms
    are at rest from ``t_rest`` on. ``kind``: "path" (the plan slowed down), "plan rest" (the
    plan itself up to its next standstill), "straight" (ruckig deceleration off the plan) or "rest" (nothing moves).
    ``path_deviation_rad``: largest joint distance of the stop's samples from the planned motion
    (0 on the plan). ``collision_free``: None when not checked (on the plan: checked by the planner).
    ``checked``: the stop passed the limits (and position range) on the controller's spline."""

    trajectory: TimedTrajectory
    kind: str
    t_now: float
    t_start: float
    t_rest: float
    path_deviation_rad: float = 0.0
    collision_free: bool | None = None
    notes: list[str] = field(default_factory=list)
    checked: bool = True

    @property
    def duration_after_now(self) -> float:
        """Trajectory time from the decision to standstill (s)."""
        return self.t_rest - self.t_now


def path_speed_ramp(t: np.ndarray, deceleration: float, jerk: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Jerk-limited ramp of a path speed from 1 to 0 starting with zero acceleration:
    ``(s, s', s'')`` at times ``t`` (s(0) = 0) and its duration. ``deceleration`` and ``jerk`` are in
    1/s and 1/s^2 (path seconds per second^2, ^3). Three phases: jerk -J, constant -A, jerk +J (the
    middle one vanishes when A^2/J >= 1)."""
    A, J = float(deceleration), float(jerk)
    if A <= 0 or J <= 0:
        raise InputError("path-speed ramp needs a positive deceleration and jerk")
    if A * A / J >= 1.0:
        A = float(np.sqrt(J))
    ta = A / J
    tc = (1.0 - A * A / J) / A
    T = 2 * ta + tc
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, T)
    # phase boundaries (state after phase 1 and 2)
    v1, s1 = 1.0 - 0.5 * J * ta**2, ta - J * ta**3 / 6.0
    v2, s2 = v1 - A * tc, s1 + v1 * tc - 0.5 * A * tc**2
    s = np.empty_like(t)
    v = np.empty_like(t)
    a = np.empty_like(t)
    p1 = t < ta
    p2 = (t >= ta) & (t < ta + tc)
    p3 = ~(p1 | p2)
    x = t[p1]
    s[p1], v[p1], a[p1] = x - J * x**3 / 6.0, 1.0 - 0.5 * J * x**2, -J * x
    x = t[p2] - ta
    s[p2], v[p2], a[p2] = s1 + v1 * x - 0.5 * A * x**2, v1 - A * x, -A
    x = t[p3] - ta - tc
    s[p3] = s2 + v2 * x - 0.5 * A * x**2 + J * x**3 / 6.0
    v[p3] = v2 - A * x + 0.5 * J * x**2
    a[p3] = -A + J * x
    v = np.maximum(v, 0.0)
    return s, v, a, T


def _warped(spline: JointSpline, t_start: float, t: np.ndarray, A: float, J: float, dt: float
            ) -> tuple[TimedTrajectory, float]:
    """The plan from ``t_start`` slowed by the ramp (A, J), sampled every ``dt`` from ``t_start``
    (trajectory time ``t_start + k dt``), and where the warped plan time ends."""
    _, _, _, T = path_speed_ramp(np.zeros(1), A, J)
    n = max(int(np.ceil(T / dt)), 1)
    tk = np.linspace(0.0, T, n + 1)
    s, sd, sdd, _ = path_speed_ramp(tk, A, J)
    sigma = t_start + s
    p, v, a, _ = spline.evaluate(sigma)
    vel = v * sd[:, None]
    acc = a * (sd**2)[:, None] + v * sdd[:, None]
    vel[-1] = 0.0
    acc[-1] = 0.0
    return TimedTrajectory(t_start + tk, p, vel, acc), float(sigma[-1])


def _prefix(trajectory: TimedTrajectory, t_now: float, t_start: float) -> TimedTrajectory:
    """The plan's points from the last one at or before ``t_now`` up to ``t_start`` (a point)."""
    times = trajectory.time
    i0 = max(int(np.searchsorted(times, t_now, side="right")) - 1, 0)
    i1 = int(np.searchsorted(times, t_start, side="left"))
    sl = slice(i0, i1 + 1)
    return TimedTrajectory(times[sl], trajectory.positions[sl], trajectory.velocities[sl],
                           trajectory.accelerations[sl])


def _join(prefix: TimedTrajectory, rest: TimedTrajectory) -> TimedTrajectory:
    """``prefix`` followed by ``rest`` (whose first point equals prefix's last), one time base."""
    return TimedTrajectory(np.concatenate([prefix.time, rest.time[1:]]),
                           np.concatenate([prefix.positions, rest.positions[1:]]),
                           np.concatenate([prefix.velocities, rest.velocities[1:]]),
                           np.concatenate([prefix.accelerations, rest.accelerations[1:]]))


def stop_along_path(trajectory: TimedTrajectory, t_now: float, limits: Limits | JointBounds, *, lead_s: float = 0.2,
                    output_dt: float = 0.01, check_rate_hz: float = 500.0, collision_free=None,
                    deceleration_factors: tuple[float, ...] = DECELERATION_FACTORS,
                    jerk_factors: tuple[float, ...] = JERK_FACTORS, max_follow_s: float = 5.0) -> StopPlan:
    """A controlled stop of ``trajectory`` decided at its trajectory time ``t_now`` (see the module
    doc). ``collision_free(qa (N, J), qb (N, J)) -> (N,) bool`` checks a straight fallback stop.

    The ramp's scale: with the plan's largest joint speed ``|q'_j|`` over the stretch the stop can
    cover, a path deceleration ``A`` adds at most ``|q'_j| A`` to joint j's acceleration and a path
    jerk ``J`` at most ``|q'_j| J`` to its jerk; ``A = f_a min_j(a_j / |q'_j|)``,
    ``J = f_j min_j(j_j / |q'_j|)`` for every pair of factors (:func:`ramp_candidates`), shortest
    ramp first; the first whose sampled stop passes :func:`check_limits` is kept. Once a ramp would
    carry the plan past its next standstill (its end, or a corner where the timing stops), the plan
    up to that standstill is the stop (longer ramps go farther). When no ramp keeps the limits, the
    stop is also the plan up to its next standstill if that is at most ``max_follow_s`` (trajectory
    time) away, else a straight deceleration (checked with ``collision_free`` when given).
    ``limits`` as :class:`~twinfit_core.execution.limits.JointBounds` also checks every candidate
    against the position range along the controller's spline."""
    bounds = limits if isinstance(limits, JointBounds) else None
    limits = bounds.motion if bounds is not None else limits

    def passes(candidate: TimedTrajectory) -> bool:
        if bounds is not None:
            return check_motion(candidate, bounds, check_rate_hz).ok
        return check_limits(candidate, limits, check_rate_hz).ok

    tr = trajectory
    if tr.positions.shape[0] < 2 or t_now >= tr.time[-1]:
        q = tr.positions[-1]
        hold = TimedTrajectory(np.array([tr.time[-1]]), q[None], np.zeros((1, q.shape[0])),
                               np.zeros((1, q.shape[0])))
        return StopPlan(hold, "rest", float(t_now), float(tr.time[-1]), float(tr.time[-1]))
    t_now = float(max(t_now, tr.time[0]))
    k = min(int(np.searchsorted(tr.time, t_now + lead_s - 1e-9, side="left")), tr.time.shape[0] - 1)
    # the plan's own next standstill at or after the stop's start (its end, or a corner stop)
    at_rest = (np.max(np.abs(tr.velocities), axis=1) < 1e-9) & (np.max(np.abs(tr.accelerations), axis=1) < 1e-9)
    at_rest[-1] = True
    r = k + int(np.argmax(at_rest[k:]))
    t_rest_plan = float(tr.time[r])
    t_start = float(tr.time[k])
    to_rest = _prefix(tr, t_now, t_rest_plan)

    def plan_rest(notes: list[str], collision_free: bool | None = None) -> StopPlan:
        return StopPlan(to_rest, "plan rest", t_now, t_start, t_rest_plan, collision_free=collision_free,
                        notes=notes, checked=passes(to_rest))

    if r == k:  # the plan is at rest where the stop would start: it is the stop
        return plan_rest([])
    spline = tr.spline()
    prefix = _prefix(tr, t_now, t_start)
    # the plan's speed over the stretch a stop can cover (up to its next standstill)
    speed = np.max(np.abs(tr.velocities[k:r + 1]), axis=0)
    with np.errstate(divide="ignore"):
        a_room = float(np.min(limits.acceleration / np.maximum(speed, 1e-9)))
        j_room = float(np.min(limits.jerk / np.maximum(speed, 1e-9)))
    notes: list[str] = []
    for _, A, J in ramp_candidates(a_room, j_room, deceleration_factors, jerk_factors):
        warped, sigma_end = _warped(spline, t_start, tr.time, A, J, output_dt)
        if sigma_end >= t_rest_plan - 1e-9:
            # the plan comes to rest before this ramp would (longer ramps go farther): it is the stop
            return plan_rest(notes)
        candidate = _join(prefix, warped)
        if passes(candidate):
            if warped.time[-1] >= t_rest_plan:  # the plan itself is at rest sooner: the quicker stop
                return plan_rest(notes)
            return StopPlan(candidate, "path", t_now, t_start, float(warped.time[-1]),
                            path_deviation_rad=_deviation(candidate, spline, t_start, A, J), notes=notes)
    if t_rest_plan - t_now <= max_follow_s:
        notes.append("no path-speed ramp keeps the joint limits here: the plan to its next standstill")
        return plan_rest(notes)
    # the plan cannot hold a stop within the limits: straight deceleration from the state at t_start
    notes.append("no path-speed ramp keeps the joint limits here")
    p, v, a, _ = spline.evaluate(t_start)
    try:
        straight = stop_trajectory(p[0], v[0], a[0], limits, output_dt=output_dt)
    except TwinfitError as exc:  # no straight deceleration within the limits either
        notes.append(f"no straight stop within the limits ({exc}): the plan to its next standstill instead")
        return plan_rest(notes)
    straight = TimedTrajectory(straight.time + t_start, straight.positions, straight.velocities,
                               straight.accelerations)
    candidate = _join(prefix, straight)
    free = None
    if collision_free is not None and straight.positions.shape[0] > 1:
        q = straight.spline().evaluate(np.linspace(t_start, straight.time[-1],
                                                   max(2, int((straight.duration) * 500) + 1)))[0]
        free = bool(np.all(np.asarray(collision_free(q[:-1], q[1:]), dtype=bool)))
    dev = _distance_to_plan(straight.positions, spline)
    notes.append("straight stop off the planned motion" + ("" if free is None else
                                                           (": collision-free" if free else ": COLLIDES")))
    if free is False:  # the plan to its next standstill is checked: safer than a colliding line, however long
        notes.append("so the stop follows the plan to its next standstill instead")
        return plan_rest(notes, collision_free=True)
    if not passes(candidate):  # never sent as if it had passed: the plan to its standstill is checked
        notes.append("the straight stop fails its own check of the limits on the controller's spline: "
                     "the plan to its next standstill instead")
        return plan_rest(notes)
    return StopPlan(candidate, "straight", t_now, t_start, float(straight.time[-1]), path_deviation_rad=dev,
                    collision_free=free, notes=notes)


def _deviation(candidate: TimedTrajectory, plan: JointSpline, t_start: float, A: float, J: float) -> float:
    """Largest joint distance of the controller's spline through the stop's points from the plan's
    state at the same warped time, between the points (midpoints) and at them."""
    sp = candidate.spline()
    mid = 0.5 * (candidate.time[1:] + candidate.time[:-1])
    t = np.concatenate([candidate.time, mid])
    t = t[t >= t_start]
    s, _, _, _ = path_speed_ramp(t - t_start, A, J)
    want = plan.evaluate(t_start + s)[0]
    got = sp.evaluate(t)[0]
    return float(np.max(np.abs(got - want))) if t.size else 0.0


def _distance_to_plan(q: np.ndarray, plan: JointSpline, samples: int = 2000) -> float:
    """Largest distance (max joint) of the states ``q`` (K, J) from the nearest sampled plan state."""
    ref = plan.evaluate(np.linspace(plan.times[0], plan.times[-1], samples))[0]
    return float(np.max(np.min(np.max(np.abs(q[:, None, :] - ref[None]), axis=2), axis=1)))


__all__ = ["DECELERATION_FACTORS", "JERK_FACTORS", "StopPlan", "path_speed_ramp", "ramp_candidates",
           "stop_along_path"]
