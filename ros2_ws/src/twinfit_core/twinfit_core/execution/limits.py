"""One source of joint limits for execution, and the check of what a controller will execute.

The 12 joints [left 6 | right 6] take their position range and their velocity, acceleration and jerk
limits from the cell configuration (``joint_limits`` of ``config/cell.yaml``, per joint, the same for
both arms). Scalar caps (the streamer's ``velocity_limit``, ``acceleration_limit``, ``jerk_limit``)
may only lower them: a cap above the cell's limit of a joint is refused, since it would say the cell
allows more than its own configuration.

:func:`check_motion` checks a trajectory as the controller executes it: the quintic spline it builds
through the points (:mod:`twinfit_core.execution.interpolation`), sampled densely and at every knot,
for velocity, acceleration and jerk (:func:`~twinfit_core.execution.timing.check_limits`) and for the
position range -- between the points too, where a spline can overshoot a range the points keep.
Both evaluate the spline only where a limit can be reached (segment bounds from its coefficients):
the results are those of evaluating every sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twinfit_core.errors import InputError
from twinfit_core.execution.interpolation import dense_times
from twinfit_core.execution.timing import LimitReport, Limits, TimedTrajectory, check_limits

ARM_JOINTS = 6


@dataclass(frozen=True)
class JointBounds:
    """Position range ``lower``/``upper`` (J,) in rad and the motion limits of the same joints."""

    lower: np.ndarray
    upper: np.ndarray
    motion: Limits

    def __post_init__(self) -> None:
        lo = np.asarray(self.lower, dtype=np.float64).reshape(-1)
        hi = np.asarray(self.upper, dtype=np.float64).reshape(-1)
        if lo.shape != hi.shape or lo.shape[0] != self.motion.dofs or np.any(lo >= hi):
            raise InputError("joint position ranges need one lower < upper per joint of the motion limits")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    def scaled(self, speed_scale: float) -> JointBounds:
        """The same range with the motion limits of a slowed-down motion (:meth:`Limits.scaled`)."""
        return JointBounds(self.lower, self.upper, self.motion.scaled(speed_scale))


def cell_bounds(cell=None, *, arms: int = 2, velocity_cap: float = 0.0, acceleration_cap: float = 0.0,
                jerk_cap: float = 0.0) -> JointBounds:
    """The cell's per-joint limits (``CellConfig.limits``; None = the built-in UR5e defaults) for
    ``arms`` arms, each motion limit optionally lowered by a scalar cap (0 = no cap). InputError when
    a cap is not finite, negative, or above the cell's limit of some joint."""
    from twinfit_core.cell.config import JointLimitsConfig

    lim = cell.limits if cell is not None else JointLimitsConfig()
    values = {}
    for name, cap in (("velocity", velocity_cap), ("acceleration", acceleration_cap), ("jerk", jerk_cap)):
        own = np.tile(np.asarray(getattr(lim, name), dtype=np.float64), arms)
        cap = float(cap)
        if not np.isfinite(cap) or cap < 0:
            raise InputError(f"{name} cap must be 0 (none) or a positive number, got {cap}")
        if cap > 0:
            if cap > float(np.min(own)) + 1e-12:
                j = int(np.argmin(own))
                raise InputError(f"{name} cap {cap:g} is above the cell's {name} limit {own[j]:g} of joint {j} "
                                 f"(joint_limits.{name}): a cap may only lower the cell's limits")
            own = np.minimum(own, cap)
        values[name] = own
    motion = Limits(values["velocity"], values["acceleration"], values["jerk"])
    return JointBounds(np.tile(np.asarray(lim.lower, dtype=np.float64), arms),
                       np.tile(np.asarray(lim.upper, dtype=np.float64), arms), motion)


@dataclass(frozen=True)
class MotionCheck:
    """Result of :func:`check_motion`: the limit ratios and the largest excursion beyond the position
    range (rad, 0 inside), with the time and joint of the worst one."""

    report: LimitReport
    position_excess_rad: float
    position_time_s: float = 0.0
    position_joint: int = -1

    @property
    def ok(self) -> bool:
        return self.report.ok and self.position_excess_rad <= 1e-9

    def reason(self, what: str = "the motion") -> str:
        """One line saying what is exceeded ('' when within every limit)."""
        out = []
        r = self.report
        if not r.ok:
            out.append(f"{what} exceeds the joint limits (velocity x{r.velocity_ratio:.3f}, acceleration "
                       f"x{r.acceleration_ratio:.3f}, jerk x{r.jerk_ratio:.3f} of the limit)")
        if self.position_excess_rad > 1e-9:
            out.append(f"{what} leaves the joint position range by {self.position_excess_rad:.4f} rad on joint "
                       f"{self.position_joint} at t = {self.position_time_s:.3f} s")
        return "; ".join(out)


def check_motion(trajectory: TimedTrajectory, bounds: JointBounds, rate_hz: float = 500.0) -> MotionCheck:
    """Velocity, acceleration, jerk and position range on the controller's spline through
    ``trajectory`` (dense samples at ``rate_hz`` and every knot). The samples' positions are
    evaluated only when the segments' position bounds (:meth:`JointSpline.position_bounds`) do not
    already keep every segment inside the range (the common case: then no sample can leave it)."""
    report = check_limits(trajectory, bounds.motion, rate_hz)
    if trajectory.positions.shape[0] < 2:
        q = trajectory.positions
        t = trajectory.time[:1]
    else:
        spline = trajectory.spline()
        lo, hi = spline.position_bounds()
        if np.all(lo > bounds.lower) and np.all(hi < bounds.upper):
            return MotionCheck(report, 0.0)
        t = dense_times(spline, rate_hz)
        q = spline.evaluate(t)[0]
    excess = np.maximum(bounds.lower - q, q - bounds.upper)
    i, j = np.unravel_index(int(np.argmax(excess)), excess.shape)
    worst = float(excess[i, j])
    if worst <= 0.0:
        return MotionCheck(report, 0.0)
    return MotionCheck(report, worst, float(t[i]), int(j))


def position_range_problem(trajectory: TimedTrajectory, bounds: JointBounds, what: str,
                           rate_hz: float = 500.0) -> str:
    """A one-line reason if the controller's spline through ``trajectory`` leaves the position
    range anywhere (not only at the points), else ''."""
    check = check_motion(trajectory, bounds, rate_hz)
    if check.position_excess_rad <= 1e-9:
        return ""
    return (f"{what} leaves the joint position range: joint {check.position_joint} by "
            f"{check.position_excess_rad:.4f} rad at t = {check.position_time_s:.3f} s "
            f"(range [{bounds.lower[check.position_joint]:.3f}, {bounds.upper[check.position_joint]:.3f}])")


__all__ = ["JointBounds", "MotionCheck", "cell_bounds", "check_motion", "position_range_problem"]
