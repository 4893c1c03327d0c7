"""How far the moving part strays from the planned relative path on a sampled trajectory.

The relative pose of the parts is ``q = B1^-1 B2`` with ``B1 = base_L fk(q_L) tcp g_L`` (R1 holds
B1) and ``B2 = base_R fk(q_R) tcp g_R``, fk of the cell's own arm model and tool
(:func:`twinfit_core.cell.config.tcp_poses`). The planned relative path is the polyline of the
relative poses at the plan's joint path; the deviation of a sample is the distance of B2's origin
(in B1's frame) to that polyline and the rotation angle to the nearest planned pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.cell.config import tcp_poses


@dataclass(frozen=True)
class RelativeDeviation:
    max_translation_m: float
    max_rotation_rad: float
    samples: int


def relative_poses(q: np.ndarray, cell: Any, left_grasp: np.ndarray, right_grasp: np.ndarray) -> np.ndarray:
    """``B1^-1 B2`` (K, 4, 4) for joint vectors ``q`` (K, 12) [left | right] in ``cell``."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    b1 = tcp_poses(cell, "left", q[:, :6]) @ left_grasp
    b2 = tcp_poses(cell, "right", q[:, 6:]) @ right_grasp
    return se3.inverse(b1) @ b2


def relative_deviation(q_samples: np.ndarray, q_plan: np.ndarray, cell: Any, left_grasp: np.ndarray,
                       right_grasp: np.ndarray, window: int = 4) -> RelativeDeviation:
    """Deviation of sampled joint vectors from the plan's relative path (see the module doc).

    Samples are assumed to be in path order (a trajectory); each is compared with the planned
    segments around its nearest planned pose (``window`` segments either side)."""
    planned = relative_poses(q_plan, cell, left_grasp, right_grasp)
    real = relative_poses(q_samples, cell, left_grasp, right_grasp)
    p_plan = planned[:, :3, 3]
    p_real = real[:, :3, 3]
    n = p_plan.shape[0]
    if n == 1:
        d = np.linalg.norm(p_real - p_plan[0], axis=1)
        ang = se3.rotation_angle(np.swapaxes(planned[0, :3, :3], -1, -2) @ real[:, :3, :3])
        return RelativeDeviation(float(d.max()), float(np.max(ang)), int(p_real.shape[0]))
    # nearest planned pose, tracked monotonically-ish via a joint-space nearest search in chunks
    nearest = _nearest_indices(np.asarray(q_samples, dtype=np.float64), np.asarray(q_plan, dtype=np.float64))
    best = np.full(p_real.shape[0], np.inf)
    for off in range(-window, window):
        i0 = np.clip(nearest + off, 0, n - 2)
        a, b = p_plan[i0], p_plan[i0 + 1]
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", p_real - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-30),
                    0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(a + t[:, None] * ab - p_real, axis=1))
    rel_rot = np.swapaxes(planned[nearest, :3, :3], -1, -2) @ real[:, :3, :3]
    ang = se3.rotation_angle(rel_rot)
    return RelativeDeviation(float(best.max()), float(np.max(ang)), int(p_real.shape[0]))


def _nearest_indices(qs: np.ndarray, qp: np.ndarray, chunk: int = 64) -> np.ndarray:
    out = np.empty(qs.shape[0], dtype=np.intp)
    for k in range(0, qs.shape[0], chunk):
        d = np.max(np.abs(qs[k:k + chunk, None, :] - qp[None, :, :]), axis=2)
        out[k:k + chunk] = np.argmin(d, axis=1)
    return out
