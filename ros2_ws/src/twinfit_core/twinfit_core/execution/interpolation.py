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

import math
from dataclasses import dataclass
from functools import cached_property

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

    @cached_property
    def _by_degree(self) -> tuple[np.ndarray, ...]:
        """The coefficients as six contiguous (M-1, J) tables, one per degree (fast row gathers)."""
        return tuple(np.ascontiguousarray(self.coeffs[:, d]) for d in range(6))

    def segments_of(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Segment index (Q,) of each time and the time into it (Q, 1), as :meth:`evaluate` uses them."""
        k = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, self.coeffs.shape[0] - 1)
        return k, np.clip(t - self.times[k], 0.0, None)[:, None]

    def evaluate(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration and jerk at times ``t`` (Q,), each (Q, J)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        J = self.first.shape[0]
        if self.coeffs.shape[0] == 0:
            zero = np.zeros((t.shape[0], J))
            return np.broadcast_to(self.first, (t.shape[0], J)).copy(), zero, zero.copy(), zero.copy()
        k, tau = self.segments_of(t)
        c0, c1, c2, c3, c4, c5 = (c[k] for c in self._by_degree)
        pos = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        vel, acc, jerk = _derivatives(c1, c2, c3, c4, c5, tau)
        before = t < self.times[0]
        after = t > self.times[-1]
        for mask, hold in ((before, self.first), (after, self.last)):
            if np.any(mask):
                pos[mask] = hold
                vel[mask] = 0.0
                acc[mask] = 0.0
                jerk[mask] = 0.0
        return pos, vel, acc, jerk

    def derivatives_at(self, k: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Velocity, acceleration and jerk (each (Q, J)) at ``tau`` (Q, 1) into segments ``k`` (Q,)
        (:meth:`segments_of`): the same arithmetic as :meth:`evaluate`, so the same numbers, for
        times inside the spline."""
        c = self.coeffs[k]  # (Q, 6, J): a few rows, no per-degree tables needed
        return _derivatives(c[:, 1], c[:, 2], c[:, 3], c[:, 4], c[:, 5], tau)

    def derivative_bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Upper bounds (each (M-1, J)) of |velocity|, |acceleration| and |jerk| over each segment
        ``[times[k], times[k+1]]`` (:func:`segment_bounds`)."""
        return segment_bounds(self.coeffs, np.diff(self.times))

    def position_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds (each (M-1, J)) of the position over each segment (Bernstein form)."""
        h = np.diff(self.times)[:, None]
        p = [self.coeffs[:, d] * h**d for d in range(6)]
        lo, hi, slack = _bernstein_range(p)
        return lo - slack, hi + slack


def _derivatives(c1: np.ndarray, c2: np.ndarray, c3: np.ndarray, c4: np.ndarray, c5: np.ndarray,
                 tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    vel = c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5)))
    acc = 2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5))
    jerk = 6 * c3 + tau * (24 * c4 + tau * 60 * c5)
    return vel, acc, jerk


#: relative slack of :func:`segment_bounds` over the exact extrema: far above the rounding of the
#: samples' Horner sums (~1e-16 of their terms), far below any limit margin
BOUND_SLACK = 1e-9


def _bernstein_range(p: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Min and max Bernstein coefficient of the polynomial ``sum_d p[d] u^d`` on u in [0, 1] (it
    lies between them there) and a slack for rounding (:data:`BOUND_SLACK` of its terms)."""
    n = len(p) - 1
    bern = [sum(math.comb(i, d) / math.comb(n, d) * p[d] for d in range(i + 1)) for i in range(n + 1)]
    lo = np.minimum.reduce(bern)
    hi = np.maximum.reduce(bern)
    slack = BOUND_SLACK * sum(np.abs(x) for x in p) + 1e-300
    return lo, hi, slack


def _bernstein_matrix() -> tuple[np.ndarray, np.ndarray, tuple[slice, slice, slice]]:
    """Rows giving, from the scaled coefficients ``P_d = c_d h^d`` (d = 0..5) of a quintic segment,
    the Bernstein coefficients in u = t / h of ``h`` x velocity (degree 4), ``h^2`` x acceleration
    (3) and ``h^3`` x jerk (2); a second matrix gives the sums of their absolute power-basis terms
    (for the rounding slack); and the row slices of the three derivatives."""
    rows, abs_rows, groups, start = [], [], [], 0
    for order in (1, 2, 3):
        n = 5 - order
        # power coefficient of u^d in h^order x the order-th derivative: falling factorial x P_{d+order}
        power = np.zeros((n + 1, 6))
        for d in range(n + 1):
            power[d, d + order] = math.perm(d + order, order)
        for i in range(n + 1):
            rows.append(sum(math.comb(i, d) / math.comb(n, d) * power[d] for d in range(i + 1)))
        abs_rows.append(power.sum(axis=0))
        groups.append(slice(start, start + n + 1))
        start += n + 1
    return np.array(rows), np.array(abs_rows), tuple(groups)  # type: ignore[return-value]


_BERNSTEIN, _BERNSTEIN_ABS, _BERNSTEIN_GROUPS = _bernstein_matrix()


def segment_bounds(coeffs: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Upper bounds (each (K, J)) of |velocity|, |acceleration| and |jerk| of polynomial segments
    ``coeffs`` (K, 6, J) over ``[0, h]`` (h (K,)): where a limit can be exceeded at all.

    Each derivative, written in u = t / h in [0, 1], lies between its smallest and largest
    Bernstein coefficient (the convex-hull property); the bound is the larger magnitude of the two
    plus :data:`BOUND_SLACK` of the sum of the polynomial's absolute terms (rounding), so that no
    sample of the segment, as :meth:`JointSpline.evaluate` computes it, lies above it.
    Non-finite coefficients give inf."""
    c = np.asarray(coeffs, dtype=np.float64)
    K, _, J = c.shape
    h = np.asarray(h, dtype=np.float64)
    if K == 0:
        return np.zeros((0, J)), np.zeros((0, J)), np.zeros((0, J))
    with np.errstate(all="ignore"):
        hp = h[None, :] ** np.arange(6)[:, None]  # (6, K)
        P = c.transpose(1, 0, 2) * hp[:, :, None]  # (6, K, J)
        A = np.abs(P)
        out = []
        for g, (rows, order) in enumerate(zip(_BERNSTEIN_GROUPS, (1, 2, 3), strict=True)):
            # small fixed matrices: elementwise sums (a BLAS call here would start its threads)
            top = np.zeros((K, J))
            for row in _BERNSTEIN[rows]:
                b = np.zeros((K, J))
                for d in np.flatnonzero(row):
                    b += row[d] * P[d]
                np.maximum(top, np.abs(b), out=top)
            absum = np.zeros((K, J))
            for d in np.flatnonzero(_BERNSTEIN_ABS[g]):
                absum += _BERNSTEIN_ABS[g, d] * A[d]
            out.append((top + BOUND_SLACK * absum) / (h**order)[:, None])
    finite = np.all(np.isfinite(c), axis=1)
    return tuple(np.where(finite & np.isfinite(u), u, np.inf) for u in out)  # type: ignore[return-value]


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
