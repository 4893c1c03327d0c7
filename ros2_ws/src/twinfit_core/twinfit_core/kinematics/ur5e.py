"""UR5e forward kinematics and batched closed-form inverse kinematics (numpy).

Model
-----
Standard Denavit-Hartenberg chain of the UR e-Series, ``A_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``
with ``alpha = (pi/2, 0, 0, pi/2, -pi/2, 0)``, ``a = (0, a2, a3, 0, 0, 0)``, ``d = (d1, 0, 0, d4, d5, d6)``
(Universal_Robots_ROS2_Description ``config/ur5e/default_kinematics.yaml``; identical to the
``ur-analytic-ik`` package, which the tests use as the oracle).

Frames (checked against ``ur_macro.xacro`` of Universal_Robots_ROS2_Description)
------------------------------------------------------------------------------
- DH frame 0 is the URDF link ``<prefix>base`` (the UR controller's "Base" frame, also
  ``<prefix>base_link_inertia``). ``<prefix>base_link`` (REP-103, x forward) is rotated by pi about z
  from it: ``T_base_link_base = Rz(pi)`` (:data:`T_BASE_LINK_BASE`), i.e. x and y flip sign.
- DH frame 6 is ``<prefix>tool0`` (same pose as ``<prefix>wrist_3_link``): z out of the flange face.
  The ROS-Industrial ``<prefix>flange`` link has the same origin but x along the tool axis:
  ``T_tool0_flange = rpy(0, -pi/2, -pi/2)`` (:data:`T_TOOL0_FLANGE_LINK`).
  In this module "flange" always means the tool0 frame (DH frame 6).
- A tool (TCP) transform is ``T_tool0_tcp``: ``T_base_tcp = fk(q) @ tool``.

Branches of :func:`ik` (fixed, so that branch ``k`` means the same along a continuous path)
-----------------------------------------------------------------------------------------
``k = 4 * shoulder + 2 * elbow + wrist``. With ``p5 = p - d6 z6`` the wrist point (origin of DH
frame 5), ``psi = atan2(p5y, p5x)``, ``phi = acos(d4 / |p5_xy|)``:

- shoulder 0 ("left"):  ``q1 = psi + pi/2 + phi``; shoulder 1 ("right"): ``q1 = psi + pi/2 - phi``.
  Equivalently, shoulder 0 iff the wrist point lies on the -x side of DH frame 1
  (``p5 . x1 <= 0``). The two meet only at the shoulder singularity ``|p5_xy| = d4``.
- wrist 0 ("not flipped"): ``q5 = +acos(z1 . z6)`` (``q5 in [0, pi]``); wrist 1 ("flipped"): ``q5 <= 0``.
  They meet only at the wrist singularity ``sin q5 = 0``.
- elbow 0 ("up"): ``sin q3 >= 0`` for shoulder 0 and ``sin q3 <= 0`` for shoulder 1; elbow 1 ("down")
  the other sign. This makes "up" the physical elbow-above-the-shoulder-wrist-line posture whenever the
  wrist is in front of the shoulder (the usual case); the two meet only at the elbow singularity
  ``sin q3 = 0`` (arm stretched or folded).

:func:`branch_of` computes the branch of a configuration by these same rules.

Singular and unreachable cases
------------------------------
- Wrist singularity (``|sin q5| < WRIST_SINGULAR_EPS``, with ``|sin q5|`` computed accurately as
  ``|z1 x z6|``): only q234 +- q6 is determined. q6 is set to ``singular_q6`` (default 0; pass the
  reference configuration's q6 to stay continuous along a path) and q2..q4 follow, so the solutions
  are valid and FK-exact. If that q6 puts the wrist-1 point (frame-4 origin, which then moves on a
  circle of radius d5) out of the elbow's reach, the q6 that puts it on the line from the shoulder
  through the wrist point, towards the middle of the reach, is used instead. Both wrist branches then
  hold (nearly) the same solution. The oracle ``ur-analytic-ik`` returns its own, different q6 there.
- Unreachable (wrist point inside the shoulder cylinder of radius d4, or out of the elbow's reach) and
  non-finite poses give ``valid = False`` with the solution filled with 0 -- never NaN, no warnings.
- Every returned joint angle is wrapped to ``[-pi, pi]``; use :func:`expand_representations` /
  :func:`closest_representation` for the ``+-2 pi`` ranges of the real joints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

TWO_PI = 2.0 * math.pi
WRIST_SINGULAR_EPS = 1e-12  # |sin q5| below this: q6 is free (set to singular_q6)
_REACH_TOL = 1e-10  # relative slack of the shoulder (d4/r) and elbow (cos q3) reach tests


@dataclass(frozen=True)
class URParams:
    """Standard-DH lengths of a UR arm in metres (alpha = (pi/2, 0, 0, pi/2, -pi/2, 0))."""

    d1: float
    a2: float
    a3: float
    d4: float
    d5: float
    d6: float


UR5E = URParams(d1=0.1625, a2=-0.425, a3=-0.3922, d4=0.1333, d5=0.0997, d6=0.0996)


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, each ``(6,)``: position (rad), velocity (rad/s), acceleration (rad/s^2)."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray = field(default_factory=lambda: np.full(6, 5.0))

    def __post_init__(self) -> None:
        for name in ("lower", "upper", "velocity", "acceleration"):
            value = np.array(getattr(self, name), dtype=float).reshape(-1)
            if value.shape != (6,) or not np.all(np.isfinite(value)):
                raise ValueError(f"JointLimits.{name} must be 6 finite numbers, got {value.tolist()}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if np.any(self.lower >= self.upper):
            raise ValueError("JointLimits: every lower limit must be below its upper limit")
        if np.any(self.velocity <= 0) or np.any(self.acceleration <= 0):
            raise ValueError("JointLimits: velocity and acceleration limits must be positive")


#: UR5e defaults: +-2 pi on every joint except the elbow (+-pi, as in the UR ROS 2 description's
#: ``joint_limits.yaml``), 180 deg/s on every joint, 5 rad/s^2 (the conservative value of the UR
#: MoveIt configuration; acceleration limits are not published).
UR5E_LIMITS = JointLimits(
    lower=np.array([-TWO_PI, -TWO_PI, -math.pi, -TWO_PI, -TWO_PI, -TWO_PI]),
    upper=np.array([TWO_PI, TWO_PI, math.pi, TWO_PI, TWO_PI, TWO_PI]),
    velocity=np.full(6, math.pi),
    acceleration=np.full(6, 5.0),
)

JOINT_NAMES: tuple[str, ...] = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)

#: Pose of the DH base (URDF ``base``) in the URDF ``base_link``: a rotation by pi about z.
T_BASE_LINK_BASE: FloatArray = np.diag([-1.0, -1.0, 1.0, 1.0])
#: Pose of the ROS-Industrial ``flange`` link in ``tool0`` (DH frame 6): rpy (0, -pi/2, -pi/2),
#: i.e. flange x = tool0 z, flange y = tool0 x, flange z = tool0 y.
T_TOOL0_FLANGE_LINK: FloatArray = np.array(
    [[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
for _m in (T_BASE_LINK_BASE, T_TOOL0_FLANGE_LINK):
    _m.setflags(write=False)

BRANCH_COUNT = 8
SHOULDER_LABELS = ("left", "right")
ELBOW_LABELS = ("up", "down")
WRIST_LABELS = ("noflip", "flip")


def joint_names(prefix: str = "") -> list[str]:
    """The six UR joint names with a prefix, e.g. ``joint_names("left_")``."""
    return [prefix + name for name in JOINT_NAMES]


def branch_index(shoulder: int, elbow: int, wrist: int) -> int:
    return 4 * int(shoulder) + 2 * int(elbow) + int(wrist)


def branch_parts(k: int) -> tuple[int, int, int]:
    """``k -> (shoulder, elbow, wrist)``, each 0 or 1."""
    if not 0 <= int(k) < BRANCH_COUNT:
        raise ValueError(f"branch index must be 0..7, got {k}")
    k = int(k)
    return k >> 2, (k >> 1) & 1, k & 1


def branch_label(k: int) -> str:
    """Human-readable name of branch ``k``, e.g. ``"left/up/noflip"``."""
    s, e, w = branch_parts(k)
    return f"{SHOULDER_LABELS[s]}/{ELBOW_LABELS[e]}/{WRIST_LABELS[w]}"


# --------------------------------------------------------------------------- forward kinematics
def _as_configs(q: ArrayLike) -> tuple[FloatArray, tuple[int, ...]]:
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (6,):
        raise ValueError(f"joint configurations must have shape (..., 6), got {q.shape}")
    return q, q.shape[:-1]


def _chain_vectors(q: FloatArray, p: URParams) -> dict[str, FloatArray]:
    """Axes and origins of the DH frames for configurations ``q (..., 6)``; vectors are (..., 3)."""
    q1, q2, q3, q4, q5, q6 = np.moveaxis(q, -1, 0)
    c1, s1 = np.cos(q1), np.sin(q1)
    q23 = q2 + q3
    q234 = q23 + q4
    c2, s2, c23, s23 = np.cos(q2), np.sin(q2), np.cos(q23), np.sin(q23)
    c234, s234, c5, s5, c6, s6 = np.cos(q234), np.sin(q234), np.cos(q5), np.sin(q5), np.cos(q6), np.sin(q6)
    zero = np.zeros_like(c1)
    one = np.ones_like(c1)
    x1 = np.stack([c1, s1, zero], -1)
    y1 = np.stack([zero, zero, one], -1)  # = z0
    z1 = np.stack([s1, -c1, zero], -1)
    o1 = np.stack([zero, zero, zero + p.d1], -1)

    def inplane(c: FloatArray, s: FloatArray) -> tuple[FloatArray, FloatArray]:
        # frame axes rotated about z1 (parallel joints 2-4) expressed in the base frame
        return c[..., None] * x1 + s[..., None] * y1, -s[..., None] * x1 + c[..., None] * y1

    x2, y2 = inplane(c2, s2)
    o2 = o1 + p.a2 * x2
    x3, y3 = inplane(c23, s23)
    o3 = o2 + p.a3 * x3
    x4, z4n = inplane(c234, s234)  # z4 = s234 x1 - c234 y1 = -(second axis)
    z4 = -z4n
    y4 = z1
    o4 = o3 + p.d4 * z1
    x5 = c5[..., None] * x4 + s5[..., None] * y4
    y5 = -z4
    z5 = -s5[..., None] * x4 + c5[..., None] * y4
    o5 = o4 + p.d5 * z4
    x6 = c6[..., None] * x5 + s6[..., None] * y5
    y6 = -s6[..., None] * x5 + c6[..., None] * y5
    o6 = o5 + p.d6 * z5
    return {
        "x1": x1, "y1": y1, "z1": z1, "o1": o1, "x2": x2, "y2": y2, "o2": o2, "x3": x3, "y3": y3,
        "o3": o3, "x4": x4, "y4": y4, "z4": z4, "o4": o4, "x5": x5, "y5": y5, "z5": z5, "o5": o5,
        "x6": x6, "y6": y6, "o6": o6,
    }


def _pose(x: FloatArray, y: FloatArray, z: FloatArray, o: FloatArray) -> FloatArray:
    out = np.zeros(x.shape[:-1] + (4, 4))
    out[..., :3, 0] = x
    out[..., :3, 1] = y
    out[..., :3, 2] = z
    out[..., :3, 3] = o
    out[..., 3, 3] = 1.0
    return out


def fk(q: ArrayLike, params: URParams = UR5E, tool: ArrayLike | None = None) -> FloatArray:
    """Flange (tool0, DH frame 6) poses in the arm's DH base frame for ``q (..., 6)`` -> ``(..., 4, 4)``.

    With ``tool`` (``T_tool0_tcp``, ``(4, 4)`` or broadcastable), returns TCP poses ``fk(q) @ tool``.
    """
    q, _ = _as_configs(q)
    v = _chain_vectors(q, params)
    out = _pose(v["x6"], v["y6"], v["z5"], v["o6"])
    if tool is not None:
        out = out @ np.asarray(tool, dtype=float)
    return out


def fk_frames(q: ArrayLike, params: URParams = UR5E) -> FloatArray:
    """All DH frames for ``q (..., 6)`` -> ``(..., 7, 4, 4)``.

    Frame 0 is the base, frame i is the frame after joint i (DH frame i, whose z axis is joint i+1's
    axis), frame 6 the flange (tool0). Link i's body moves with frame i.
    """
    q, batch = _as_configs(q)
    v = _chain_vectors(q, params)
    out = np.zeros(batch + (7, 4, 4))
    out[..., 0, :, :] = np.eye(4)
    z = v["z1"]  # joints 2-4 share the z axis direction of frame 1
    frames = [
        (v["x1"], v["y1"], v["z1"], v["o1"]),
        (v["x2"], v["y2"], z, v["o2"]),
        (v["x3"], v["y3"], z, v["o3"]),
        (v["x4"], v["y4"], v["z4"], v["o4"]),
        (v["x5"], v["y5"], v["z5"], v["o5"]),
        (v["x6"], v["y6"], v["z5"], v["o6"]),
    ]
    for i, (x, y, zz, o) in enumerate(frames, start=1):
        out[..., i, :3, 0] = x
        out[..., i, :3, 1] = y
        out[..., i, :3, 2] = zz
        out[..., i, :3, 3] = o
        out[..., i, 3, 3] = 1.0
    return out


# --------------------------------------------------------------------------- inverse kinematics
_WRIST_SIGN = np.array([1.0, -1.0])  # along the wrist axis: branch bit 0 -> q5 >= 0, bit 1 -> q5 <= 0
# elbow 0 ("up"): q3 >= 0 for shoulder 0 and q3 <= 0 for shoulder 1; shape (1, 2 shoulder, 2 elbow, 1)
_ELBOW_SIGN = np.array([[1.0, -1.0], [-1.0, 1.0]])[None, :, :, None]


def _wrap(a: FloatArray) -> FloatArray:
    """Angles to [-pi, pi] (pi itself stays pi)."""
    return np.where(np.abs(a) <= math.pi, a, np.remainder(a + math.pi, TWO_PI) - math.pi)


def ik(
    T: ArrayLike,
    params: URParams = UR5E,
    tool: ArrayLike | None = None,
    *,
    singular_q6: ArrayLike = 0.0,
) -> tuple[FloatArray, BoolArray]:
    """All closed-form IK solutions of flange poses ``T (..., 4, 4)`` in the DH base frame.

    If ``tool`` (``T_tool0_tcp``) is given, ``T`` are TCP poses and the flange is ``T @ inv(tool)``.
    Returns ``(solutions (..., 8, 6), valid (..., 8))``: solution ``k`` is branch ``k`` (see the
    module docstring), angles in ``[-pi, pi]``; invalid entries are 0. ``singular_q6`` (scalar or
    ``(...)``) is the q6 used at the wrist singularity. ``T`` must be rigid (orthonormal rotation);
    non-finite poses are invalid. Vectorized: no Python loop over poses.
    """
    T = np.asarray(T, dtype=float)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"poses must have shape (..., 4, 4), got {T.shape}")
    if tool is not None:
        tool = np.asarray(tool, dtype=float)
        rot_t = np.swapaxes(tool[..., :3, :3], -1, -2)
        inv_tool = np.zeros(np.broadcast_shapes(tool.shape, (4, 4)))
        inv_tool[..., :3, :3] = rot_t
        inv_tool[..., :3, 3] = -np.einsum("...ij,...j->...i", rot_t, tool[..., :3, 3])
        inv_tool[..., 3, 3] = 1.0
        with np.errstate(invalid="ignore", over="ignore"):
            T = T @ inv_tool
    batch = T.shape[:-2]
    n = int(np.prod(batch, dtype=int))
    Tf = T.reshape(n, 4, 4)
    q6s = np.broadcast_to(np.asarray(singular_q6, dtype=float), batch).reshape(n)
    sol, valid = _ik_flat(Tf, params, q6s)
    return sol.reshape(batch + (8, 6)), valid.reshape(batch + (8,))


def _ik_flat(T: FloatArray, p: URParams, singular_q6: FloatArray) -> tuple[FloatArray, BoolArray]:
    """Core of :func:`ik` for ``T (N, 4, 4)``. Axis layout inside: (N, shoulder, elbow, wrist)."""
    n = T.shape[0]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        finite = np.isfinite(T).all(axis=(1, 2))
        if not finite.all():
            T = np.where(finite[:, None, None], T, np.eye(4))
        # pose columns, shaped (N, 1, 1) to broadcast against (N, 2 shoulder, 2 wrist)
        cols = np.ascontiguousarray(T[:, :3, :].transpose(2, 1, 0)).reshape(12, n, 1, 1)
        Xx, Xy, Xz, Yx, Yy, Yz, Zx, Zy, Zz, px, py, pz = cols

        # ---- q1 (shoulder): s1*p5x - c1*p5y = d4 with p5 = p - d6 z6 the wrist point
        p5x = px - p.d6 * Zx
        p5y = py - p.d6 * Zy
        p5z = pz - p.d6 * Zz
        r = np.hypot(p5x[:, 0, 0], p5y[:, 0, 0])
        ratio = p.d4 / r  # inf at r = 0 -> unreachable
        shoulder_ok = finite & (ratio <= 1.0 + _REACH_TOL)
        phi = np.where(shoulder_ok, np.arccos(np.minimum(ratio, 1.0)), 0.0)
        base = np.arctan2(p5y[:, 0, 0], p5x[:, 0, 0]) + 0.5 * math.pi
        q1 = np.stack([base + phi, base - phi], axis=1)[:, :, None]  # (N, 2, 1): shoulder 0, 1
        c1, s1 = np.cos(q1), np.sin(q1)

        # ---- q5 (wrist): cos q5 = z1 . z6 with z1 = (s1, -c1, 0); |sin q5| = |z1 x z6| is taken
        # from z1's components along x6, y6 (accurate near the singularity, unlike sqrt(1 - c5^2))
        zX = s1 * Xx - c1 * Xy  # z1 . x6 =  s5 c6
        zY = s1 * Yx - c1 * Yy  # z1 . y6 = -s5 s6
        c5 = s1 * Zx - c1 * Zy  # (N, 2, 1)
        s5_abs = np.sqrt(zX * zX + zY * zY)
        q5 = np.arctan2(s5_abs, c5) * _WRIST_SIGN  # (N, 2, 2): wrist 0: q5 >= 0, wrist 1: q5 <= 0
        s5 = s5_abs * _WRIST_SIGN

        # ---- q6: s5 c6 = z1 . x6, -s5 s6 = z1 . y6 (already in [-pi, pi])
        q6 = np.arctan2(-zY * _WRIST_SIGN, zX * _WRIST_SIGN)  # (N, 2, 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            inv_s5 = _WRIST_SIGN / s5_abs
        c6 = zX * inv_s5
        s6 = -zY * inv_s5
        singular = np.broadcast_to(s5_abs < WRIST_SINGULAR_EPS, q6.shape)
        any_singular = bool(singular.any())
        if any_singular:
            q6 = np.where(singular, _wrap(singular_q6)[:, None, None], q6)
            c6 = np.where(singular, np.cos(q6), c6)
            s6 = np.where(singular, np.sin(q6), s6)

        def arm_plane(c6: FloatArray, s6: FloatArray) -> tuple[FloatArray, ...]:
            """For given q6: cos/sin q234, the frame-4 origin (u, v) in frame 1's plane, cos q3."""
            # x4 = c5 (c6 X - s6 Y) - s5 Z; its components along x1 and y1 = z0 are (c234, s234)
            x4x = c5 * (c6 * Xx - s6 * Yx) - s5 * Zx
            x4y = c5 * (c6 * Xy - s6 * Yy) - s5 * Zy
            s234 = c5 * (c6 * Xz - s6 * Yz) - s5 * Zz
            c234 = c1 * x4x + s1 * x4y
            # frame-4 origin o4 = p5 + d5 y5 with y5 = -z4 = s6 X + c6 Y
            u = c1 * (p5x + p.d5 * (s6 * Xx + c6 * Yx)) + s1 * (p5y + p.d5 * (s6 * Xy + c6 * Yy))
            v = p5z + p.d5 * (s6 * Xz + c6 * Yz) - p.d1
            c3 = (u * u + v * v - (p.a2 * p.a2 + p.a3 * p.a3)) * (0.5 / (p.a2 * p.a3))
            return c234, s234, u, v, c3

        c234, s234, u, v, c3 = arm_plane(c6, s6)
        elbow_ok = np.abs(c3) <= 1.0 + _REACH_TOL
        if any_singular and not elbow_ok[singular].all():
            # The free q6 of a singular wrist moves the wrist-1 point on a circle of radius d5 around
            # the wrist point; if the requested q6 puts it out of the elbow's reach, take the q6 that
            # puts it on the line shoulder -> wrist point, towards the middle of the reach.
            fix = singular & ~elbow_ok
            u5 = c1 * p5x + s1 * p5y
            v5 = p5z - p.d1
            toward = np.where(c3 > 1.0, -1.0, 1.0)  # too far: towards the shoulder
            wX = (u5 * (c1 * Xx + s1 * Xy) + v5 * Xz) * toward
            wY = (u5 * (c1 * Yx + s1 * Yy) + v5 * Yz) * toward
            q6 = np.where(fix, np.arctan2(wX, wY), q6)
            c6 = np.where(fix, np.cos(q6), c6)
            s6 = np.where(fix, np.sin(q6), s6)
            c234, s234, u, v, c3 = arm_plane(c6, s6)
            elbow_ok = np.abs(c3) <= 1.0 + _REACH_TOL

        # ---- q3 (elbow), q2, q4: shapes (N, 2 shoulder, 2 elbow, 2 wrist)
        c3 = np.clip(c3, -1.0, 1.0)
        q3 = np.arccos(c3)[:, :, None, :] * _ELBOW_SIGN
        s3 = np.sqrt(1.0 - c3 * c3)[:, :, None, :] * _ELBOW_SIGN
        c3 = c3[:, :, None, :]
        # q2 = atan2(v, u) - atan2(a3 s3, a2 + a3 c3), as one atan2 (already in [-pi, pi])
        A = p.a2 + p.a3 * c3
        B = p.a3 * s3
        ub, vb = u[:, :, None, :], v[:, :, None, :]
        y2 = vb * A - ub * B  # = r^2 sin q2 (r^2 = u^2 + v^2 = A^2 + B^2)
        x2 = ub * A + vb * B  # = r^2 cos q2
        q2 = np.arctan2(y2, x2)
        # q4 = q234 - q2 - q3, as one atan2 of (sin, cos) built from the parts
        c23 = x2 * c3 - y2 * s3  # = r^2 cos(q2 + q3)
        s23 = y2 * c3 + x2 * s3
        c234, s234 = c234[:, :, None, :], s234[:, :, None, :]
        q4 = np.arctan2(s234 * c23 - c234 * s23, c234 * c23 + s234 * s23)

        q1 = np.where(q1 > math.pi, q1 - TWO_PI, q1)  # q1 is in [-pi, 2 pi] by construction
        shape = (n, 2, 2, 2)
        sol = np.empty(shape + (6,))
        sol[..., 0] = q1[:, :, :, None]
        sol[..., 1] = q2
        sol[..., 2] = q3
        sol[..., 3] = q4
        sol[..., 4] = q5[:, :, None, :]
        sol[..., 5] = q6[:, :, None, :]
        valid = np.broadcast_to((shoulder_ok[:, None, None] & elbow_ok)[:, :, None, :], shape)
        sol = sol.reshape(n, 8, 6)
        valid = valid.reshape(n, 8)
        if not valid.all():
            sol *= valid[:, :, None]  # every entry is finite here: invalid ones become 0
        return sol, np.ascontiguousarray(valid)


def branch_of(q: ArrayLike, params: URParams = UR5E) -> NDArray[np.int64]:
    """The IK branch index (0..7) of configurations ``q (..., 6)``, by the rules of the module docstring.

    At a singularity (shoulder, elbow or wrist) the tie is broken towards index bit 0.
    """
    q, _ = _as_configs(q)
    v = _chain_vectors(q, params)
    shoulder = (np.einsum("...i,...i->...", v["o5"], v["x1"]) > 0.0).astype(np.int64)
    s3 = np.sin(q[..., 2])
    elbow = np.where(shoulder == 0, s3 < 0.0, s3 > 0.0).astype(np.int64)
    wrist = (np.sin(q[..., 4]) < 0.0).astype(np.int64)
    return 4 * shoulder + 2 * elbow + wrist


# --------------------------------------------------------------------------- joint space
def within_limits(q: ArrayLike, limits: JointLimits = UR5E_LIMITS, tol: float = 0.0) -> BoolArray:
    """Whether every joint of ``q (..., 6)`` lies in ``[lower - tol, upper + tol]`` (NaN -> False)."""
    q = np.asarray(q, dtype=float)
    return np.all((q >= limits.lower - tol) & (q <= limits.upper + tol), axis=-1)


_REP_BITS = ((np.arange(64)[:, None] >> (5 - np.arange(6))[None, :]) & 1).astype(np.intp)  # (64, 6)


def _two_representations(q: FloatArray, limits: JointLimits) -> tuple[FloatArray, BoolArray]:
    """Per joint the lowest in-or-above-lower representation and the next one up: ``(..., 6, 2)``."""
    lower, upper = limits.lower, limits.upper
    with np.errstate(invalid="ignore"):
        r0 = lower + np.remainder(q - lower, TWO_PI)
        # remainder can round up to exactly 2 pi
        r0 = np.where(r0 - lower >= TWO_PI, r0 - TWO_PI, r0)
        reps = np.stack([r0, r0 + TWO_PI], axis=-1)
        ok = (reps >= lower[:, None]) & (reps <= upper[:, None])
    return reps, ok


def expand_representations(q: ArrayLike, limits: JointLimits = UR5E_LIMITS) -> tuple[FloatArray, BoolArray]:
    """All in-limit representations ``q + 2 pi k`` (per joint) of ``q (..., 6)``.

    Returns ``(reps (..., 64, 6), valid (..., 64))``; representation ``r`` takes, for joint j, the lower
    (bit ``5 - j`` of r = 0) or the upper (bit = 1) of the two lowest in-limit values; an entry whose
    value is out of the limits is invalid (its values are still finite for finite ``q``). Ranges wider
    than 4 pi would have more representations; only the two lowest are given. A value exactly on a
    +-2 pi boundary (e.g. 0 with limits +-2 pi) yields -2 pi and 0, not +2 pi.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (6,):
        raise ValueError(f"joint configurations must have shape (..., 6), got {q.shape}")
    reps, ok = _two_representations(q, limits)
    j = np.arange(6)
    out = reps[..., j, _REP_BITS]  # (..., 64, 6)
    valid = ok[..., j, _REP_BITS].all(axis=-1)
    return out, valid


def closest_representation(
    q: ArrayLike, q_ref: ArrayLike, limits: JointLimits = UR5E_LIMITS
) -> FloatArray:
    """Per joint, the in-limit representation of ``q`` closest to ``q_ref`` (broadcast, ``(..., 6)``).

    If a joint has no in-limit representation (only possible for ranges narrower than 2 pi), the
    result is out of the limits there -- check with :func:`within_limits`.
    """
    q = np.asarray(q, dtype=float)
    q_ref = np.asarray(q_ref, dtype=float)
    q, q_ref = np.broadcast_arrays(q, q_ref)
    reps, ok = _two_representations(q, limits)
    dist = np.where(ok, np.abs(reps - q_ref[..., None]), np.inf)
    pick = np.argmin(dist, axis=-1)[..., None]
    return np.take_along_axis(reps, pick, axis=-1)[..., 0]
