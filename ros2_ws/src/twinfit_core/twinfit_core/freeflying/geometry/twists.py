"""The planner's twist convention: where the moving part pivots, how poses move and how far apart they are.

A twist ``xi = (v, w)`` (shape ``(..., 6)``) is expressed in the STATIC part's frame (the frame of
relative poses ``q``); the rotation ``w`` (rotation vector, rad) turns the moving part about its
reference point ``c`` (:attr:`TwistFrame.center`, mesh frame), so a material point at ``p`` moves
with ``v + w x (p - c_w)`` where ``c_w = R c + t``. *Scaled* twists ``(v, rho * w)`` have both
halves in lengths (``rho``: the moving part's characteristic radius); the searches' step sizes are
their Euclidean norms. The one-pose forms run the compiled loops of :mod:`.kernels` when present.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core import se3
from twinfit_core.freeflying.geometry import kernels

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TwistFrame:
    """Where rotations of the moving part pivot (``center``, mesh frame) and how they weigh."""

    center: FloatArray  # (3,)
    rho: float  # characteristic radius (length per radian)

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", np.asarray(self.center, dtype=float).reshape(3))

    def world_center(self, q: ArrayLike) -> FloatArray:
        q = np.asarray(q, dtype=float)
        return np.einsum("...ij,j->...i", q[..., :3, :3], self.center) + q[..., :3, 3]

    def scale(self, xi: ArrayLike) -> FloatArray:
        """Physical twist ``(v, w)`` -> scaled ``(v, rho w)``."""
        xi = np.array(xi, dtype=float)
        xi[..., 3:] *= self.rho
        return xi

    def unscale(self, xs: ArrayLike) -> FloatArray:
        xs = np.array(xs, dtype=float)
        xs[..., 3:] /= self.rho
        return xs


def apply_twist(q: ArrayLike, xi: ArrayLike, frame: TwistFrame) -> FloatArray:
    """Moves poses ``q (..., 4, 4)`` by physical twists ``xi (..., 6)`` (see module doc)."""
    q = np.asarray(q, dtype=float)
    xi = np.asarray(xi, dtype=float)
    if q.shape == (4, 4) and xi.shape == (6,) and kernels.available():
        return apply_scaled_twist(q, xi, frame, rho=1.0)  # dividing by 1 is exact: the same pose
    Rw = se3.exp_so3(xi[..., 3:])
    R = q[..., :3, :3]
    cw = frame.world_center(q)
    rot = Rw @ R
    trans = np.einsum("...ij,...j->...i", Rw, q[..., :3, 3] - cw) + cw + xi[..., :3]
    return se3.make(rot, trans)


def apply_scaled_twist(q: FloatArray, xs: FloatArray, frame: TwistFrame, rho: float | None = None) -> FloatArray:
    """``apply_twist(q, frame.unscale(xs), frame)`` of one pose ``(4, 4)`` and scaled twist ``(6,)``:
    the search's step, by the compiled loop when there is one (the same values to rounding)."""
    rho = frame.rho if rho is None else rho
    if kernels.available():
        out = np.empty((4, 4))
        kernels.apply_scaled_twist_into(q, np.asarray(xs, dtype=float), frame.center, float(rho), out)
        return out
    xi = np.array(xs, dtype=float)
    xi[3:] /= rho
    return apply_twist(q, xi, frame)


def twist_between(q0: ArrayLike, q1: ArrayLike, frame: TwistFrame) -> FloatArray:
    """The physical twist with ``apply_twist(q0, xi) == q1``: centre displacement and rotation vector."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    if q0.shape == q1.shape == (4, 4) and kernels.available():
        parts = np.empty(8)
        kernels.twist_parts(q0, q1, frame.center, parts)
        if parts[7] == parts[7]:  # else degenerate: the numpy form raises as it did
            x, y, z, w, s = (float(v) for v in parts[3:])
            # se3._quat_to_rotvec_one from here on: numpy's arctan kept
            angle = 2.0 * float(np.arctan2(np.float64(s), np.float64(w)))
            scale = 2.0 if s < 1e-12 else angle / s
            return np.array([parts[0], parts[1], parts[2], x * scale, y * scale, z * scale])
    w = se3.log_so3(q1[..., :3, :3] @ np.swapaxes(q0[..., :3, :3], -1, -2))
    v = frame.world_center(q1) - frame.world_center(q0)
    return np.concatenate([v, w], axis=-1)


def pose_distance(q0: ArrayLike, q1: ArrayLike, frame: TwistFrame) -> FloatArray:
    """Weighted SE(3) distance ``|delta c| + rho * angle`` (broadcasts)."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    if q0.shape == q1.shape == (4, 4):
        return _pose_distance_one(q0, q1, frame)
    dc = np.linalg.norm(frame.world_center(q1) - frame.world_center(q0), axis=-1)
    rel = np.swapaxes(q0[..., :3, :3], -1, -2) @ q1[..., :3, :3]
    return dc + frame.rho * se3.rotation_angle(rel)


def _pose_distance_one(q0: FloatArray, q1: FloatArray, frame: TwistFrame) -> np.float64:
    """:func:`pose_distance` of two poses: the same operations, the norm and sums on floats
    (the same values to rounding), without the batch handling (the search asks ~100 of these per iteration);
    by the compiled loop up to numpy's arctan when there is one."""
    if kernels.available():
        parts = np.empty(3)
        kernels.pose_distance_parts(q0, q1, frame.center, parts)
        if parts[1] == parts[1]:  # not NaN (a degenerate rotation raises below, as it did)
            angle = float(np.float64(2.0 * np.arctan2(float(parts[1]), float(parts[2]))))
            return np.float64(float(parts[0]) + frame.rho * angle)
    x, y, z = (float(v) for v in frame.world_center(q1) - frame.world_center(q0))
    dc = math.sqrt(x * x + y * y + z * z)
    return np.float64(dc + frame.rho * float(se3.rotation_angle(q0[:3, :3].T @ q1[:3, :3])))
