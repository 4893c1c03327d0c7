"""Checks before anything is sent: limits, joint ranges, collisions, continuity, start state.

The position range and the limits are checked on the controller's spline through each phase's
points (densely), which is what the controller executes; the streamer passes the cell's per-joint
range (:func:`twinfit_core.execution.limits.cell_bounds`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from twinfit_core.execution.limits import JointBounds, position_range_problem
from twinfit_core.execution.operation import Operation
from twinfit_core.execution.timing import Limits, check_limits

UR5E_LOWER = np.tile([-2 * np.pi, -2 * np.pi, -np.pi, -2 * np.pi, -2 * np.pi, -2 * np.pi], 2)
UR5E_UPPER = -UR5E_LOWER


@dataclass
class PreflightResult:
    ok: bool
    reasons: list[str] = field(default_factory=list)

    @property
    def reason(self) -> str:
        return "; ".join(self.reasons)


def joint_range_problem(path: np.ndarray, lower: np.ndarray = UR5E_LOWER, upper: np.ndarray = UR5E_UPPER,
                        what: str = "the plan") -> str:
    """A one-line reason if joint vectors (N, 12) leave the joint position range, else ''."""
    path = np.atleast_2d(np.asarray(path, dtype=np.float64))
    out = (path < lower - 1e-9) | (path > upper + 1e-9)
    if not np.any(out):
        return ""
    i, j = np.argwhere(out)[0]
    return (f"{what} leaves the joint position range: joint {j} = {path[i, j]:.3f} rad at point {i} "
            f"(range [{lower[j]:.3f}, {upper[j]:.3f}])")


def preflight(operation: Operation, limits: Limits, *, start_state: np.ndarray | None = None,
              start_tolerance_rad: float = 0.01, lower: np.ndarray = UR5E_LOWER,
              upper: np.ndarray = UR5E_UPPER, collision_check=None, check_rate_hz: float = 500.0,
              continuity_tolerance_rad: float = 1e-6) -> PreflightResult:
    """``collision_check(q (N, 12)) -> (N,) colliding`` (e.g. ``lambda q: world.check(q).colliding``).
    ``start_state``: the measured joint vector (12,); ``None`` = not known (refused)."""
    reasons: list[str] = []
    if start_state is None:
        reasons.append("no joint state received from the arms")
    else:
        first = operation.phases[0].trajectory.positions[0]
        err = np.abs(np.asarray(start_state, dtype=np.float64).reshape(-1) - first)
        if float(err.max()) > start_tolerance_rad:
            j = int(np.argmax(err))
            reasons.append(f"start state does not match the plan: joint {j} off by {err[j]:.4f} rad "
                           f"(tolerance {start_tolerance_rad} rad)")
    prev_end = None
    for phase in operation.phases:
        tr = phase.trajectory
        rep = check_limits(tr, limits, check_rate_hz)
        if not rep.ok:
            reasons.append(f"phase {phase.name} exceeds the joint limits (velocity x{rep.velocity_ratio:.3f}, "
                           f"acceleration x{rep.acceleration_ratio:.3f}, jerk x{rep.jerk_ratio:.3f} "
                           f"of the limit)")
        # the range along the controller's spline, not only at the points (it can swing out between them)
        problem = position_range_problem(tr, JointBounds(lower, upper, limits), f"phase {phase.name}", check_rate_hz)
        if problem:
            reasons.append(problem)
        if prev_end is not None and np.max(np.abs(tr.positions[0] - prev_end)) > continuity_tolerance_rad:
            reasons.append(f"phase {phase.name} does not start where the previous phase ends")
        if np.max(np.abs(tr.velocities[[0, -1]])) > 1e-6 or np.max(np.abs(tr.accelerations[[0, -1]])) > 1e-6:
            reasons.append(f"phase {phase.name} does not start and end at rest")
        if collision_check is not None and tr.positions.shape[0] > 1:
            spline = tr.spline()
            t = np.linspace(0.0, tr.duration, max(2, int(tr.duration * 100) + 1))
            q, _, _, _ = spline.evaluate(t)
            colliding = np.asarray(collision_check(q), dtype=bool)
            if np.any(colliding):
                reasons.append(f"phase {phase.name} collides at t = {t[int(np.argmax(colliding))]:.2f} s")
        prev_end = tr.positions[-1]
    return PreflightResult(not reasons, reasons)
