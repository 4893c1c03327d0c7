"""Online monitoring of the parts' relative pose during the assembly motion.

The joint tolerance of the tracking monitor (0.05 rad) moves a TCP by centimetres, far more than a
tight assembly's clearance. Here the measured joint states of both arms give B2 in B1's frame by
forward kinematics (``B1^-1 B2``, :func:`twinfit_core.execution.deviation.relative_poses`), which is
compared with the relative pose at the planned joint states of the same trajectory time, shifted
alike for both arms by up to a window (a lag common to both arms keeps the parts on the planned
relative path, which is what the planner checked: the nearest of these counts). The
deviation is the largest displacement of B2's points in B1's frame (the corners of B2's bounding
box, which contain the part; B2's origin when its mesh is not known), so a rotation counts by the
lever it has on the part.

The bound defaults to a fraction of the assembly's clearance when the assembly carries one (its
``metadata["clearance"]``, m), else an explicit distance (:func:`relative_pose_bound`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from twinfit_core.execution.deviation import relative_poses


@dataclass(frozen=True)
class RelativePoseBound:
    bound_m: float
    source: str  # what the bound was derived from, for the stop's reason

    def describe(self) -> str:
        return f"{1e3 * self.bound_m:.3f} mm, {self.source}"


def assembly_clearance(assembly: Any) -> float | None:
    """The clearance (m) an assembly declares (``metadata["clearance"]``), or None."""
    value = (getattr(assembly, "metadata", None) or {}).get("clearance")
    try:
        c = float(value)
    except (TypeError, ValueError):
        return None
    return c if math.isfinite(c) and c > 0.0 else None


def relative_pose_bound(clearance_m: float | None, fraction: float, fallback_m: float) -> RelativePoseBound:
    """``fraction`` x the clearance when it is known (and ``fraction`` > 0), else ``fallback_m``."""
    if clearance_m is not None and fraction > 0.0:
        return RelativePoseBound(fraction * clearance_m,
                                 f"{fraction:g} x the assembly's {1e3 * clearance_m:.3f} mm clearance")
    return RelativePoseBound(float(fallback_m), "relative_pose_tolerance_m (the assembly declares no clearance)")


def box_corners(vertices: np.ndarray | None) -> np.ndarray:
    """The 8 corners of the axis-aligned bounding box of ``vertices`` (K, 3); the origin if None."""
    if vertices is None or np.size(vertices) == 0:
        return np.zeros((1, 3))
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    lo, hi = v.min(axis=0), v.max(axis=0)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


class RelativePoseMonitor:
    """Deviation of the measured relative pose from the planned one at the same trajectory time."""

    def __init__(self, cell: Any, left_grasp: np.ndarray, right_grasp: np.ndarray, bound: RelativePoseBound,
                 moving_vertices: np.ndarray | None = None) -> None:
        self.cell = cell
        self.left_grasp = np.asarray(left_grasp, dtype=np.float64)
        self.right_grasp = np.asarray(right_grasp, dtype=np.float64)
        self.bound = bound
        self.points = box_corners(moving_vertices)
        self.largest_m = 0.0

    def deviation(self, expected: np.ndarray, measured: np.ndarray) -> float:
        """Largest displacement (m) of B2's points in B1's frame between the measured state
        ``measured`` (12,) and the nearest of the planned states ``expected`` ((12,) or (K, 12));
        NaN if any is not finite."""
        plans = np.atleast_2d(np.asarray(expected, dtype=np.float64)).reshape(-1, 12)
        q = np.vstack([plans, np.asarray(measured, dtype=np.float64).reshape(1, 12)])
        if not np.all(np.isfinite(q)):
            return math.nan
        poses = relative_poses(q, self.cell, self.left_grasp, self.right_grasp)
        pp = np.einsum("kij,pj->kpi", poses[:-1, :3, :3], self.points) + poses[:-1, None, :3, 3]
        pr = self.points @ poses[-1, :3, :3].T + poses[-1, :3, 3]
        return float(np.min(np.max(np.linalg.norm(pr[None] - pp, axis=2), axis=1)))

    def check(self, expected: np.ndarray, measured: np.ndarray) -> str:
        """'' while within the bound, else the reason (in mm). ``expected``: the planned state at
        the same trajectory time, or planned states around it (both arms shifted alike: a lag
        common to both arms keeps the parts on their planned relative path)."""
        d = self.deviation(expected, measured)
        if math.isfinite(d):
            self.largest_m = max(self.largest_m, d)
        if not math.isfinite(d) or d > self.bound.bound_m:
            return (f"relative pose deviation of the parts {1e3 * d:.3f} mm from the plan above "
                    f"{self.bound.describe()}")
        return ""
