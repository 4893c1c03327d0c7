"""How a UR ``joint_trajectory_controller`` turns the points it receives into a motion.

The controller (ros2_controllers' ``joint_trajectory_controller``, also behind the UR driver's
``scaled_joint_trajectory_controller``) interpolates each joint between consecutive points with
a polynomial that matches the data it is given at both ends:

- positions and velocities: a cubic Hermite segment;
- positions, velocities and accelerations: a quintic Hermite segment;
- positions only: linear (not used by twinfit).

Before the first point's ``time_from_start`` it interpolates from the state it had when the
trajectory arrived; after the last point it holds the last point. This module is the same
arithmetic in numpy, so the limits are checked on the motion the controller will really command,
and the fake driver (``twinfit_ros.fake_ur_driver``) moves along exactly these splines.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twinfit_core.errors import InputError


@dataclass(frozen=True)
class JointSpline:
    """Piecewise polynomial through trajectory points: ``coeffs[k, d, j]`` is the coefficient of
    ``(t - times[k])**d`` for joint ``j`` on segment ``k`` (``d`` = 0..5; cubic segments have zero
    ``d`` = 4, 5 terms). Before ``times[0]`` and after ``times[-1]`` the end points are held."""

    times: np.ndarray  # (M,)
    coeffs: np.ndarray  # (M-1, 6, J)
    first: np.ndarray  # (J,) position at times[0]
    last: np.ndarray  # (J,) position at times[-1]

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])

    def evaluate(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration and jerk at times ``t`` (Q,), each (Q, J)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        J = self.first.shape[0]
        if self.coeffs.shape[0] == 0:
            zero = np.zeros((t.shape[0], J))
            return np.broadcast_to(self.first, (t.shape[0], J)).copy(), zero, zero.copy(), zero.copy()
        k = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, self.coeffs.shape[0] - 1)
        tau = np.clip(t - self.times[k], 0.0, None)[:, None]
        c = self.coeffs[k]  # (Q, 6, J)
        pos = c[:, 0] + tau * (c[:, 1] + tau * (c[:, 2] + tau * (c[:, 3] + tau * (c[:, 4] + tau * c[:, 5]))))
        vel = c[:, 1] + tau * (2 * c[:, 2] + tau * (3 * c[:, 3] + tau * (4 * c[:, 4] + tau * 5 * c[:, 5])))
        acc = 2 * c[:, 2] + tau * (6 * c[:, 3] + tau * (12 * c[:, 4] + tau * 20 * c[:, 5]))
        jerk = 6 * c[:, 3] + tau * (24 * c[:, 4] + tau * 60 * c[:, 5])
        before = t < self.times[0]
        after = t > self.times[-1]
        for mask, hold in ((before, self.first), (after, self.last)):
            if np.any(mask):
                pos[mask] = hold
                vel[mask] = 0.0
                acc[mask] = 0.0
                jerk[mask] = 0.0
        return pos, vel, acc, jerk


def hermite_coefficients(h: np.ndarray, p0: np.ndarray, v0: np.ndarray, p1: np.ndarray, v1: np.ndarray,
                         a0: np.ndarray | None = None, a1: np.ndarray | None = None) -> np.ndarray:
    """Coefficients (K, 6, J) of cubic (no accelerations) or quintic Hermite segments of length
    ``h`` (K,) matching position/velocity(/acceleration) at both ends."""
    h = np.asarray(h, dtype=np.float64)[:, None]
    if np.any(h <= 0):
        raise InputError("trajectory time_from_start must increase strictly from point to point")
    dp = p1 - p0
    c = np.zeros((dp.shape[0], 6, dp.shape[1]))
    c[:, 0] = p0
    c[:, 1] = v0
    if a0 is None or a1 is None:
        c[:, 2] = (3 * dp - (2 * v0 + v1) * h) / h**2
        c[:, 3] = (-2 * dp + (v0 + v1) * h) / h**3
        return c
    c[:, 2] = a0 / 2
    c[:, 3] = (20 * dp - (8 * v1 + 12 * v0) * h - (3 * a0 - a1) * h**2) / (2 * h**3)
    c[:, 4] = (-30 * dp + (14 * v1 + 16 * v0) * h + (3 * a0 - 2 * a1) * h**2) / (2 * h**4)
    c[:, 5] = (12 * dp - 6 * (v1 + v0) * h - (a0 - a1) * h**2) / (2 * h**5)
    return c


def controller_spline(times: np.ndarray, positions: np.ndarray, velocities: np.ndarray,
                      accelerations: np.ndarray | None = None, *,
                      start_state: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> JointSpline:
    """The spline the controller builds from points ``times`` (M,) (time_from_start), positions
    (M, J), velocities (M, J) and optionally accelerations (M, J).

    ``start_state`` = (position, velocity, acceleration) of the controller when the trajectory
    arrives; when given and ``times[0] > 0`` the first segment goes from it (at t = 0) to point 0,
    as the controller does. Without it, the spline starts at point 0.
    """
    times = np.asarray(times, dtype=np.float64)
    pos = np.atleast_2d(np.asarray(positions, dtype=np.float64))
    vel = np.atleast_2d(np.asarray(velocities, dtype=np.float64))
    acc = None if accelerations is None else np.atleast_2d(np.asarray(accelerations, dtype=np.float64))
    if times.ndim != 1 or pos.shape[0] != times.shape[0] or vel.shape != pos.shape or \
            (acc is not None and acc.shape != pos.shape):
        raise InputError("trajectory points must all have the same joints and one time each")
    if start_state is not None and times.shape[0] and times[0] > 0:
        sp, sv, sa = (np.asarray(x, dtype=np.float64).reshape(1, -1) for x in start_state)
        times = np.concatenate([[0.0], times])
        pos = np.concatenate([sp, pos])
        vel = np.concatenate([sv, vel])
        if acc is not None:
            acc = np.concatenate([sa, acc])
    h = np.diff(times)
    if acc is None:
        coeffs = hermite_coefficients(h, pos[:-1], vel[:-1], pos[1:], vel[1:])
    else:
        coeffs = hermite_coefficients(h, pos[:-1], vel[:-1], pos[1:], vel[1:], acc[:-1], acc[1:])
    return JointSpline(times=times, coeffs=coeffs, first=pos[0].copy(), last=pos[-1].copy())


def dense_times(spline: JointSpline, rate_hz: float = 500.0) -> np.ndarray:
    """Sample times at ``rate_hz`` over the spline plus every knot (where jerk may jump)."""
    n = max(2, int(np.ceil(spline.duration * rate_hz)) + 1)
    grid = np.linspace(spline.times[0], spline.times[-1], n)
    knots = spline.times
    # both sides of each knot: the segment ending there and the one starting there
    eps = 1e-9
    return np.unique(np.concatenate([grid, knots, np.clip(knots - eps, knots[0], None)]))
