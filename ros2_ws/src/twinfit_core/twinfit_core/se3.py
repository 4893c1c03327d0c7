"""Batched rigid-body transforms (numpy), the one pose toolbox of twinfit.

Conventions (REP 103): metres and radians; a pose is a 4x4 homogeneous matrix
``T`` mapping points of the child frame to the parent frame (``p_parent = R p + t``);
batches carry leading dimensions (``(..., 4, 4)``). Quaternions are ``(x, y, z, w)``
as in ``geometry_msgs/Quaternion`` and are returned with ``w >= 0``.
Interpolation in SE(3) is *decoupled*: straight line in translation, slerp
(geodesic) in rotation, which is what "the SE(3) midpoint" means in twinfit.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

_EPS = 1e-12


def identity(n: int | None = None) -> FloatArray:
    """One 4x4 identity, or ``(n, 4, 4)`` of them."""
    if n is None:
        return np.eye(4)
    return np.tile(np.eye(4), (n, 1, 1))


def make(rotation: ArrayLike, translation: ArrayLike) -> FloatArray:
    """Poses from rotation matrices ``(..., 3, 3)`` and translations ``(..., 3)``."""
    rot = np.asarray(rotation, dtype=float)
    trans = np.asarray(translation, dtype=float)
    shape = np.broadcast_shapes(rot.shape[:-2], trans.shape[:-1])
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = rot
    out[..., :3, 3] = trans
    out[..., 3, 3] = 1.0
    return out


def inverse(T: ArrayLike) -> FloatArray:
    """Inverse of rigid transforms (uses R^T, not a general matrix inverse)."""
    T = np.asarray(T, dtype=float)
    rot_t = np.swapaxes(T[..., :3, :3], -1, -2)
    return make(rot_t, -np.einsum("...ij,...j->...i", rot_t, T[..., :3, 3]))


def transform_points(T: ArrayLike, points: ArrayLike) -> FloatArray:
    """Apply poses ``(..., 4, 4)`` to points ``(M, 3)`` -> ``(..., M, 3)``."""
    T = np.asarray(T, dtype=float)
    pts = np.asarray(points, dtype=float)
    return np.einsum("...ij,mj->...mi", T[..., :3, :3], pts) + T[..., None, :3, 3]


# --------------------------------------------------------------------------- rotations
def rot_x(angle: ArrayLike) -> FloatArray:
    a = np.asarray(angle, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([o, z, z, z, c, -s, z, s, c], axis=-1).reshape(a.shape + (3, 3))


def rot_y(angle: ArrayLike) -> FloatArray:
    a = np.asarray(angle, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, z, s, z, o, z, -s, z, c], axis=-1).reshape(a.shape + (3, 3))


def rot_z(angle: ArrayLike) -> FloatArray:
    a = np.asarray(angle, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape(a.shape + (3, 3))


def skew(v: ArrayLike) -> FloatArray:
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([z, -w, y, w, z, -x, -y, x, z], axis=-1).reshape(v.shape[:-1] + (3, 3))


def norm3(v: ArrayLike) -> FloatArray:
    """Lengths of 3-vectors ``(..., 3)``: ``np.linalg.norm(v, axis=-1)``'s sum in its order (the
    same values to rounding), on whole columns: cheaper than ``norm`` on large batches."""
    v = np.asarray(v, dtype=float)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.sqrt(x * x + y * y + z * z)


def cross3(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """``np.cross`` of two 3-vectors on Python floats: the same products and differences (the
    same values to rounding), without ``np.cross``'s axis handling (cheaper on one pair)."""
    a0, a1, a2 = (float(v) for v in a)
    b0, b1, b2 = (float(v) for v in b)
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def exp_so3(omega: ArrayLike) -> FloatArray:
    """Rodrigues: rotation vectors ``(..., 3)`` -> matrices ``(..., 3, 3)``."""
    w = np.asarray(omega, dtype=float)
    if w.shape == (3,):
        return _exp_so3_one(w)
    theta = np.linalg.norm(w, axis=-1)
    K = skew(w)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def _exp_so3_one(w: FloatArray) -> FloatArray:
    """:func:`exp_so3` of one rotation vector: the same operations on floats (the same values
    to rounding as the batched form, tiny angles included), cheaper than on arrays. ``K @ K`` stays
    numpy's matrix product, whose rounding (BLAS, fused multiply-adds) it keeps."""
    x, y, z = (float(v) for v in w)
    theta = math.sqrt(x * x + y * y + z * z)  # np.linalg.norm's sum, in its order
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    if theta < 1e-8:
        a, b = 1.0 - theta * theta / 6.0, 0.5 - theta * theta / 24.0
    else:  # numpy's sin and cos (their rounding may differ from math's)
        a = float(np.sin(np.float64(theta))) / theta
        b = (1.0 - float(np.cos(np.float64(theta)))) / (theta * theta)
    return np.eye(3) + a * K + b * (K @ K)


def log_so3(R: ArrayLike) -> FloatArray:
    """Rotation matrices -> rotation vectors (angle in [0, pi]), robust near pi."""
    return quat_to_rotvec(matrix_to_quat(R))


def rotation_angle(R: ArrayLike) -> FloatArray:
    """Angle (rad, [0, pi]) of rotation matrices."""
    # arccos of the trace is ill-conditioned near 0 and pi; the quaternion form is not.
    R = np.asarray(R, dtype=float)
    if R.ndim == 2:  # one matrix: the same arithmetic on floats, cheaper than on arrays
        x, y, z, w = _matrix_to_quat_one(R)
        return np.float64(2.0 * np.arctan2(math.sqrt(x * x + y * y + z * z), abs(w)))
    q = matrix_to_quat(R)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., :3], axis=-1), np.abs(q[..., 3]))


def euler_zyx(a: ArrayLike, b: ArrayLike, c: ArrayLike) -> FloatArray:
    """``R = Rx(c) Ry(b) Rz(a)`` (scipy ``from_euler('zyx', [a, b, c])``), the dataset form."""
    return rot_x(c) @ rot_y(b) @ rot_z(a)


def matrix_to_euler_zyx(R: ArrayLike) -> FloatArray:
    """Inverse of :func:`euler_zyx`: ``(..., 3)`` as ``(a, b, c)``."""
    R = np.asarray(R, dtype=float)
    # R = Rx(c) Ry(b) Rz(a): R[0,2] = sin b, R[0,0] = cos b cos a, R[0,1] = -cos b sin a,
    # R[1,2] = -sin c cos b, R[2,2] = cos c cos b.
    b = np.arcsin(np.clip(R[..., 0, 2], -1.0, 1.0))
    a = np.arctan2(-R[..., 0, 1], R[..., 0, 0])
    c = np.arctan2(-R[..., 1, 2], R[..., 2, 2])
    return np.stack([a, b, c], axis=-1)


# --------------------------------------------------------------------------- quaternions
def quat_normalize(q: ArrayLike) -> FloatArray:
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < _EPS) or not np.all(np.isfinite(n)):
        raise ValueError("quaternion with zero or non-finite norm")
    q = q / n
    return np.where(q[..., 3:4] < 0.0, -q, q)


def quat_to_matrix(q: ArrayLike) -> FloatArray:
    """Unit quaternions ``(x, y, z, w)`` -> rotation matrices (normalizes first)."""
    x, y, z, w = np.moveaxis(quat_normalize(q), -1, 0)
    return np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    ).reshape(x.shape + (3, 3))


def _matrix_to_quat_one(m: FloatArray) -> tuple[float, float, float, float]:
    """:func:`matrix_to_quat` of one matrix on Python floats, operation for operation the same
    (the same values to rounding, near 0 and pi included)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = (row[:3] for row in m.tolist()[:3])
    t = m00 + m11 + m22
    k, best = 0, m00  # np.argmax of (m00, m11, m22, t): the first of equal pivots
    if m11 > best:
        k, best = 1, m11
    if m22 > best:
        k, best = 2, m22
    if t > best:
        k = 3
    if k == 0:
        s = math.sqrt(max(1 + m00 - m11 - m22, _EPS)) * 2
        q = (0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    elif k == 1:
        s = math.sqrt(max(1 + m11 - m00 - m22, _EPS)) * 2
        q = ((m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s)
    elif k == 2:
        s = math.sqrt(max(1 + m22 - m00 - m11, _EPS)) * 2
        q = ((m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s)
    else:
        s = math.sqrt(max(1 + t, _EPS)) * 2
        q = ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not n >= _EPS or not math.isfinite(n):
        raise ValueError("quaternion with zero or non-finite norm")
    x, y, z, w = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    return (-x, -y, -z, -w) if w < 0.0 else (x, y, z, w)


def matrix_to_quat(R: ArrayLike) -> FloatArray:
    """Rotation matrices -> unit quaternions ``(x, y, z, w)``, ``w >= 0`` (Shepperd)."""
    R = np.asarray(R, dtype=float)
    if R.ndim == 2:
        return np.array(_matrix_to_quat_one(R))
    m = R[..., :3, :3]
    t = np.trace(m, axis1=-2, axis2=-1)
    d = np.stack([m[..., 0, 0], m[..., 1, 1], m[..., 2, 2], t], axis=-1)
    k = np.argmax(d, axis=-1)
    # Four candidate formulas; pick the numerically largest pivot per element.
    cand = np.empty((4,) + R.shape[:-2] + (4,))
    s0 = np.sqrt(np.maximum(1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2], _EPS)) * 2
    cand[0] = np.stack([0.25 * s0, (m[..., 0, 1] + m[..., 1, 0]) / s0,
                        (m[..., 0, 2] + m[..., 2, 0]) / s0, (m[..., 2, 1] - m[..., 1, 2]) / s0], -1)
    s1 = np.sqrt(np.maximum(1 + m[..., 1, 1] - m[..., 0, 0] - m[..., 2, 2], _EPS)) * 2
    cand[1] = np.stack([(m[..., 0, 1] + m[..., 1, 0]) / s1, 0.25 * s1,
                        (m[..., 1, 2] + m[..., 2, 1]) / s1, (m[..., 0, 2] - m[..., 2, 0]) / s1], -1)
    s2 = np.sqrt(np.maximum(1 + m[..., 2, 2] - m[..., 0, 0] - m[..., 1, 1], _EPS)) * 2
    cand[2] = np.stack([(m[..., 0, 2] + m[..., 2, 0]) / s2, (m[..., 1, 2] + m[..., 2, 1]) / s2,
                        0.25 * s2, (m[..., 1, 0] - m[..., 0, 1]) / s2], -1)
    s3 = np.sqrt(np.maximum(1 + t, _EPS)) * 2
    cand[3] = np.stack([(m[..., 2, 1] - m[..., 1, 2]) / s3, (m[..., 0, 2] - m[..., 2, 0]) / s3,
                        (m[..., 1, 0] - m[..., 0, 1]) / s3, 0.25 * s3], -1)
    q = np.take_along_axis(np.moveaxis(cand, 0, -2), k[..., None, None], axis=-2)[..., 0, :]
    return quat_normalize(q)


def quat_to_rotvec(q: ArrayLike) -> FloatArray:
    q = np.asarray(q, dtype=float)
    if q.shape == (4,):
        return _quat_to_rotvec_one(q)
    q = quat_normalize(q)
    v = q[..., :3]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 3])
    scale = np.where(s < 1e-12, 2.0, angle / np.where(s < 1e-12, 1.0, s))
    return v * scale[..., None]


def _quat_to_rotvec_one(q: FloatArray) -> FloatArray:
    """:func:`quat_to_rotvec` of one quaternion on floats, operation for operation (the same
    bits; numpy's ``arctan2`` kept, its rounding differs from ``math.atan2``'s)."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n >= _EPS or not math.isfinite(n):
        raise ValueError("quaternion with zero or non-finite norm")
    x, y, z, w = x / n, y / n, z / n, w / n
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    angle = 2.0 * float(np.arctan2(np.float64(s), np.float64(w)))
    scale = 2.0 if s < 1e-12 else angle / s
    return np.array([x * scale, y * scale, z * scale])


def quat_slerp(q0: ArrayLike, q1: ArrayLike, s: ArrayLike) -> FloatArray:
    """Geodesic interpolation between unit quaternions (shortest arc)."""
    q0 = quat_normalize(q0)
    q1 = quat_normalize(q1)
    s = np.asarray(s, dtype=float)
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where((dot < 0)[..., None], -q1, q1)
    dot = np.abs(dot)
    omega = np.arccos(np.clip(dot, -1.0, 1.0))
    so = np.sin(omega)
    lin = so < 1e-9
    safe = np.where(lin, 1.0, so)
    w0 = np.where(lin, 1.0 - s, np.sin((1.0 - s) * omega) / safe)
    w1 = np.where(lin, s, np.sin(s * omega) / safe)
    return quat_normalize(w0[..., None] * q0 + w1[..., None] * q1)


# --------------------------------------------------------------------------- poses
def from_xyz_quat(xyz: ArrayLike, quat: ArrayLike) -> FloatArray:
    return make(quat_to_matrix(quat), xyz)


def to_xyz_quat(T: ArrayLike) -> tuple[FloatArray, FloatArray]:
    T = np.asarray(T, dtype=float)
    return T[..., :3, 3].copy(), matrix_to_quat(T[..., :3, :3])


def from_xyz_euler_zyx(v: ArrayLike) -> FloatArray:
    """Dataset pose ``(x, y, z, a, b, c)`` -> 4x4 (``R = Rx(c) Ry(b) Rz(a)``)."""
    v = np.asarray(v, dtype=float)
    return make(euler_zyx(v[..., 3], v[..., 4], v[..., 5]), v[..., :3])


def to_xyz_euler_zyx(T: ArrayLike) -> FloatArray:
    T = np.asarray(T, dtype=float)
    return np.concatenate([T[..., :3, 3], matrix_to_euler_zyx(T[..., :3, :3])], axis=-1)


def interpolate(T0: ArrayLike, T1: ArrayLike, s: ArrayLike) -> FloatArray:
    """Decoupled SE(3) interpolation: lerp translation, slerp rotation; ``s`` in [0, 1]."""
    T0 = np.asarray(T0, dtype=float)
    T1 = np.asarray(T1, dtype=float)
    s = np.asarray(s, dtype=float)
    q = quat_slerp(matrix_to_quat(T0[..., :3, :3]), matrix_to_quat(T1[..., :3, :3]), s)
    t = (1.0 - s)[..., None] * T0[..., :3, 3] + s[..., None] * T1[..., :3, 3]
    return make(quat_to_matrix(q), t)


def distance(T0: ArrayLike, T1: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Translation distance (m) and rotation angle (rad) between poses."""
    T0 = np.asarray(T0, dtype=float)
    T1 = np.asarray(T1, dtype=float)
    dt = np.linalg.norm(T1[..., :3, 3] - T0[..., :3, 3], axis=-1)
    rel = np.swapaxes(T0[..., :3, :3], -1, -2) @ T1[..., :3, :3]
    return dt, rotation_angle(rel)


def is_rigid(T: ArrayLike, tol: float = 1e-6) -> NDArray[np.bool_]:
    """True where ``T`` is a finite proper rigid transform."""
    T = np.asarray(T, dtype=float)
    finite = np.all(np.isfinite(T), axis=(-2, -1))
    R = np.where(finite[..., None, None], T, np.eye(4))[..., :3, :3]
    ortho = np.all(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)) < tol, axis=(-2, -1))
    det = np.abs(np.linalg.det(R) - 1.0) < tol
    bottom = np.all(np.abs(np.where(finite[..., None], T[..., 3, :], 0) - [0, 0, 0, 1]) < tol, axis=-1)
    return finite & ortho & det & bottom
