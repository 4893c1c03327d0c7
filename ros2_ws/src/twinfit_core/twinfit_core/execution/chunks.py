"""A phase in messages that each end at rest: chunks with a stop tail.

A controller holds one trajectory message at a time. A long phase goes out in overlapping messages of
at most ``max_points`` points of the plan, and every message but the phase's last carries a *stop
tail*: from its last plan point on, the plan slowed down to rest along its own path
(:func:`~twinfit_core.execution.stop.stop_along_path`, the controlled stop), within the velocity,
acceleration and jerk limits and on the planned (collision-checked) motion. What a controller holds
therefore always ends at rest on the plan: if the streamer dies (even by SIGKILL) or the network is
lost, the arms stop as a controlled stop would stop them.

The next message replaces the running one before its tail begins: it is sent once both controllers'
trajectory time has passed its ``send_after`` (``refresh_s`` before the running message's
``deadline``, where its tail starts), and its first points lie ``back_s`` before ``send_after``. A
joint_trajectory_controller samples a message whose points reach into the past on the segment that
holds the current time (ros2_controllers ``Trajectory::sample``), which is the plan's own segment:
there is no join off the plan when it takes the new message over (:func:`takeover_deviation` checks
this on the controller model). Where the plan itself comes to rest before a tail could (a corner
stop), the message is the plan up to that standstill and its deadline is that standstill.

All times are the phase trajectory's own (the messages share the phase's header stamp).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.execution.interpolation import controller_spline
from twinfit_core.execution.limits import JointBounds, check_motion
from twinfit_core.execution.stop import StopPlan, stop_along_path
from twinfit_core.execution.timing import TimedTrajectory


@dataclass
class Chunk:
    """One message of a phase: ``trajectory`` (the phase's trajectory time), sent once both
    controllers have passed ``send_after``; it equals the plan up to ``deadline`` (its tail's start, or
    the plan's standstill it ends at; ``inf`` for the phase's last message, which ends at the phase's
    end). ``tail`` is the stop that ends it (None for the last message)."""

    trajectory: TimedTrajectory
    send_after: float
    deadline: float
    tail: StopPlan | None = None

    @property
    def points(self) -> int:
        return int(self.trajectory.positions.shape[0])


def _slice(tr: TimedTrajectory, i0: int, i1: int) -> TimedTrajectory:
    sl = slice(i0, i1)
    return TimedTrajectory(tr.time[sl], tr.positions[sl], tr.velocities[sl], tr.accelerations[sl])


def plan_chunks(trajectory: TimedTrajectory, bounds: JointBounds, *, max_points: int, refresh_s: float = 1.0,
                back_s: float = 0.05, output_dt: float = 0.01, check_rate_hz: float = 500.0,
                collision_free=None) -> list[Chunk]:
    """The messages of one phase (see the module doc). A phase of at most ``max_points`` points is one
    message. InputError when ``max_points`` covers no more of the plan than ``refresh_s + back_s``
    (the messages could not advance); TwinfitError when a stop tail fails its check."""
    tr = trajectory
    n = int(tr.time.shape[0])
    if max_points < 2:
        raise InputError(f"max_points_per_message must be at least 2, got {max_points}")
    if refresh_s <= 0 or back_s < 0:
        raise InputError(f"chunk refresh time must be > 0 s and the overlap >= 0 s, got {refresh_s}, {back_s}")
    t = tr.time
    chunks: list[Chunk] = []
    i_first, send_after = 0, float(t[0])
    while True:
        i_end = i_first + max_points - 1
        if i_end >= n - 1:
            chunks.append(Chunk(_slice(tr, i_first, n), send_after, float("inf")))
            return chunks
        stop = _tail(tr, bounds, i_first, i_end, refresh_s + back_s, output_dt, check_rate_hz, collision_free)
        if not stop.checked:
            raise TwinfitError(f"the stop tail of the message from t = {t[i_first]:.2f} s fails its check: "
                               f"{check_motion(stop.trajectory, bounds, check_rate_hz).reason('it')}")
        if stop.kind == "plan rest" and stop.t_rest >= t[-1] - 1e-12:  # the plan's end: the last message
            chunks.append(Chunk(_slice(tr, i_first, n), send_after, float("inf")))
            return chunks
        deadline = stop.t_start if stop.kind == "path" else stop.t_rest
        chunks.append(Chunk(stop.trajectory, send_after, float(deadline), stop))
        send_next = float(deadline) - refresh_s
        i_next = max(int(np.searchsorted(t, send_next - back_s, side="right")) - 1, 0)
        if i_next <= i_first or send_next <= send_after:
            span = float(t[i_end] - t[i_first])
            raise InputError(f"max_points_per_message {max_points} ({span:.2f} s of the plan) must cover more "
                             f"than the refresh time {refresh_s} s + overlap {back_s} s: messages could not advance")
        i_first, send_after = i_next, send_next


def _tail(tr: TimedTrajectory, bounds: JointBounds, i_first: int, i_end: int, min_span_s: float, output_dt: float,
          check_rate_hz: float, collision_free, tries: int = 24) -> StopPlan:
    """The stop tail of a message from point ``i_first``: starting at point ``i_end`` if a path-speed
    ramp keeps the limits there, else at the latest earlier point (at least ``min_span_s`` after the
    first, so messages advance) where one does. Where none does, the plan to its next standstill
    (a longer message). Where the plan accelerates or jerks at its limits, the ramps' extra
    deceleration does not fit; a little earlier or later it does."""
    t = tr.time
    t0 = float(t[i_first])
    lowest = min(int(np.searchsorted(t, t0 + min_span_s, side="right")), i_end)
    step = max(1, (i_end - lowest) // tries)
    first = None
    for k in range(i_end, max(lowest, i_first + 1) - 1, -step):
        stop = stop_along_path(tr, t0, bounds, lead_s=float(t[k] - t0), output_dt=output_dt,
                               check_rate_hz=check_rate_hz, collision_free=collision_free, max_follow_s=float("inf"))
        first = first or stop
        if stop.kind == "path" or (stop.kind == "plan rest" and stop.t_rest <= t[i_end] + 1e-12):
            return stop
    assert first is not None
    return first


def takeover_deviation(running: Chunk, new: Chunk, t_recv: float, samples: int = 200) -> float:
    """Largest difference (position, velocity, acceleration; rad, rad/s, rad/s^2) between what the
    controller commands after taking ``new`` over at trajectory time ``t_recv`` and what ``running``
    commands, up to ``running``'s deadline. The controller model is the stub's (and the
    joint_trajectory_controller's for points in the past): from its state at reception, a spline
    through the new message's points ahead."""
    tr_run, tr_new = running.trajectory, new.trajectory
    run = tr_run.spline()
    p, v, a, _ = run.evaluate(t_recv)
    ahead = tr_new.time > t_recv + 1e-12
    take = controller_spline(tr_new.time[ahead] - t_recv, tr_new.positions[ahead], tr_new.velocities[ahead],
                             tr_new.accelerations[ahead], start_state=(p[0], v[0], a[0]))
    end = min(running.deadline, float(tr_new.time[-1]))
    ts = np.linspace(t_recv, end, samples)
    got = take.evaluate(ts - t_recv)[:3]
    want = run.evaluate(ts)[:3]
    return float(max(np.max(np.abs(g - w)) for g, w in zip(got, want, strict=True)))


__all__ = ["Chunk", "plan_chunks", "takeover_deviation"]
