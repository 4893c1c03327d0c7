"""Collision geometry of a UR5e + Robotiq 2F-85: capsules fixed in the DH frames of ``fk_frames``.

This is the one source of truth for the arm/gripper shapes: :mod:`twinfit_core.cell.urdf` writes them
into the URDF (a capsule as a cylinder plus two end spheres) and :mod:`twinfit_core.collision.world`
checks them (closed-form capsule distances in numpy, coal for the parts).

Every shape is a capsule (a segment ``p0 -> p1`` swept by a sphere of ``radius``) given in DH frame
``frame`` (0 = arm base, i = after joint i, 6 = tool0/flange). Sizes follow the UR5e physical model of
Universal_Robots_ROS2_Description (``physical_parameters.yaml``: shoulder offset 0.138 m, elbow offset
0.007 m along the parallel joint axes) and the datasheet outer diameters (base 0.149 m, shoulder and
elbow joints ~0.12-0.15 m, wrists ~0.09 m), rounded up a little:

========  =====  =========================================================  ======
link      frame  capsule                                                    radius
========  =====  =========================================================  ======
base        0    joint-1 housing, z0 in [0.03, 0.09]                        0.076
shoulder    1    joint-1 housing up to the joint-2 axis (along y1 = z0)     0.075
            1    joint-2 housing along z1 in [0, shoulder_offset]           0.075
upper arm   2    tube from joint 2 to joint 3 at z = shoulder_offset        0.060
            2    joint-3 housing along z2 from shoulder to elbow offset     0.060
forearm     3    tube from joint 3 to joint 4 at z = elbow_offset           0.050
            3    joint-4 housing along z3 up to d4 - 0.045                  0.045
wrist 1     4    joint-5 housing along z4 in [-0.045, 0.02]                 0.045
wrist 2     5    joint-6 housing along z5 in [-0.03, 0.03]                  0.040
wrist 3     6    flange disc along z6 in [-0.02, 0]                         0.040
========  =====  =========================================================  ======

The radii leave the non-adjacent pairs of one arm more than the default 0.01 m margin apart at every
configuration where the links cannot physically touch (wrist 1 vs wrist 3 and forearm vs wrist 2 are
the tight ones), so the margin does not flag a self-collision that cannot happen.

Another UR model (the cell's ``kinematics`` block, e.g. the UR5 CB of ``config/cell_paper.yaml``)
keeps these sizes and moves the shapes with its lengths: the tubes span ``a2`` / ``a3`` at the
model's ``shoulder_offset`` / ``elbow_offset``, the wrist-1 housing ends ``0.045`` m before ``d4``,
the wrists sit at their DH frames (``d5``, ``d6``), and the base and shoulder housings keep their
height below the shoulder axis (shifted by ``d1 - 0.1625``). The UR5 CB and the UR5e have the same
link diameters within millimetres, so sizes stay; positions are what the lengths change.
:func:`cell_arm_capsules` gives one arm's capsules of a cell (its kinematics, tool and collision model).

Gripper (Robotiq 2F-85), defined in the TCP frame (z from the flange towards the fingertips, TCP
between the fingertips, fingers closing along the TCP y axis) and fixed in frame 6 through the tool
transform: a coupling from the flange to the body (r 0.04), the body (r 0.05, its palm 0.045 m
above the TCP), and per finger a knuckle/linkage capsule from the body to the pad and a pad capsule
(r 0.011, 0.04 m long, inner face at ``opening / 2`` from the TCP, reaching 0.005 m beyond it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core.errors import InputError
from twinfit_core.kinematics.ur5e import UR5E, URParams

if TYPE_CHECKING:  # pragma: no cover - typing only
    from twinfit_core.cell.config import CellConfig

Vec3 = tuple[float, float, float]

SHOULDER_OFFSET = 0.138  # m, physical_parameters.yaml: upper-arm tube plane along z1
ELBOW_OFFSET = 0.007  # m, physical_parameters.yaml: forearm tube plane along z2

# gripper dimensions in the TCP frame (m)
FINGER_RADIUS = 0.011
FINGER_PAD_LENGTH = 0.04
FINGER_TIP_BEYOND_TCP = 0.005
BODY_RADIUS = 0.05
PALM_Z = -0.045  # palm surface (top of the body's capsule) in the TCP frame
BODY_LENGTH = 0.015  # segment length of the body capsule
COUPLING_RADIUS = 0.04
KNUCKLE_RADIUS = 0.012
KNUCKLE_ROOT_Y = 0.03  # where the linkage leaves the body, |y| in the TCP frame

#: capsule kinds; a grasped part may touch the fingers of the gripper that holds it
KINDS = ("arm", "gripper", "finger_left", "finger_right")


@dataclass(frozen=True)
class Capsule:
    """A capsule fixed in DH frame ``frame`` of one arm; ``link`` is its URDF link (no prefix)."""

    name: str
    link: str
    frame: int
    p0: Vec3
    p1: Vec3
    radius: float
    kind: str = "arm"

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.subtract(self.p1, self.p0)))


def _v(*x: float) -> Vec3:
    return (float(x[0]), float(x[1]), float(x[2]))


def ur5e_link_capsules(params: URParams = UR5E, shoulder_offset: float = SHOULDER_OFFSET,
                       elbow_offset: float = ELBOW_OFFSET) -> tuple[Capsule, ...]:
    """The arm's own links (no gripper), see the module table (placed by ``params`` and the offsets)."""
    so, eo = shoulder_offset, elbow_offset
    lift = params.d1 - UR5E.d1  # the base housing keeps its height below the shoulder axis
    base_top = 0.09 + lift
    return (
        Capsule("base", "base_link_inertia", 0, _v(0, 0, 0.03 + lift), _v(0, 0, base_top), 0.076),
        Capsule("shoulder", "shoulder_link", 1, _v(0, -(params.d1 - base_top), 0), _v(0, 0, 0), 0.075),
        Capsule("shoulder_joint2", "shoulder_link", 1, _v(0, 0, 0), _v(0, 0, so), 0.075),
        Capsule("upper_arm", "upper_arm_link", 2, _v(-params.a2, 0, so), _v(0, 0, so), 0.060),
        Capsule("elbow", "upper_arm_link", 2, _v(0, 0, so), _v(0, 0, eo), 0.060),
        Capsule("forearm", "forearm_link", 3, _v(-params.a3, 0, eo), _v(0, 0, eo), 0.050),
        Capsule("wrist_1_housing", "forearm_link", 3, _v(0, 0, eo), _v(0, 0, params.d4 - 0.045), 0.045),
        Capsule("wrist_1", "wrist_1_link", 4, _v(0, 0, -0.045), _v(0, 0, 0.02), 0.045),
        Capsule("wrist_2", "wrist_2_link", 5, _v(0, 0, -0.03), _v(0, 0, 0.03), 0.040),
        Capsule("wrist_3", "wrist_3_link", 6, _v(0, 0, -0.02), _v(0, 0, 0.0), 0.040),
    )


def gripper_capsules(tool0_tcp: ArrayLike, opening: float, stroke: float = 0.085) -> tuple[Capsule, ...]:
    """Robotiq 2F-85 capsules in frame 6 for the TCP transform ``T_tool0_tcp`` and an ``opening`` (m)."""
    T = np.asarray(tool0_tcp, dtype=float)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise InputError(f"tool0_tcp must be a finite 4x4 transform, got shape {T.shape}")
    w = float(opening)
    if not np.isfinite(w) or not 0.0 <= w <= stroke + 1e-12:
        raise InputError(f"gripper opening must be within [0, {stroke}] m, got {opening!r}")

    def f6(*p: float) -> Vec3:  # TCP-frame point -> frame 6
        q = T[:3, :3] @ np.asarray(p, dtype=float) + T[:3, 3]
        return _v(*q)

    body_top = PALM_Z - BODY_RADIUS
    body_bottom = body_top - BODY_LENGTH
    y_pad = w / 2 + FINGER_RADIUS
    z_pad0 = FINGER_TIP_BEYOND_TCP - FINGER_PAD_LENGTH
    caps = [
        Capsule("coupling", "robotiq_85_base_link", 6, _v(0, 0, 0), f6(0, 0, body_bottom), COUPLING_RADIUS,
                "gripper"),
        Capsule("gripper_body", "robotiq_85_base_link", 6, f6(0, 0, body_bottom), f6(0, 0, body_top),
                BODY_RADIUS, "gripper"),
    ]
    for side, sign in (("left", 1.0), ("right", -1.0)):
        kind = f"finger_{side}"
        caps.append(Capsule(f"{kind}_knuckle", "robotiq_85_base_link", 6, f6(0, sign * KNUCKLE_ROOT_Y, body_top),
                            f6(0, sign * y_pad, z_pad0), KNUCKLE_RADIUS, kind))
        caps.append(Capsule(f"{kind}_pad", "robotiq_85_base_link", 6, f6(0, sign * y_pad, z_pad0),
                            f6(0, sign * y_pad, FINGER_TIP_BEYOND_TCP), FINGER_RADIUS, kind))
    return tuple(caps)


def arm_capsules(tool0_tcp: ArrayLike, opening: float, params: URParams = UR5E,
                 stroke: float = 0.085) -> tuple[Capsule, ...]:
    """All capsules of one arm with its gripper (links first, then gripper)."""
    return ur5e_link_capsules(params) + gripper_capsules(tool0_tcp, opening, stroke)


def cell_arm_capsules(config: CellConfig, opening: float, collision_model: str | None = None) -> tuple[Capsule, ...]:
    """One arm's capsules in a cell: its links (placed by ``config.kinematics``), then the gripper's
    at ``opening`` when the tool has one and the collision model (default the config's) is ``full``."""
    k = config.kinematics
    links = ur5e_link_capsules(k.params, k.shoulder_offset, k.elbow_offset)
    if (collision_model or config.collision_model) != "full" or not config.tool.has_gripper:
        return links
    return links + gripper_capsules(config.tool.tool0_tcp, opening, config.gripper.stroke)


def capsule_endpoints(caps: tuple[Capsule, ...]) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                          NDArray[np.float64], NDArray[np.intp]]:
    """``(P0 (K,3), P1 (K,3), radius (K,), frame (K,))`` arrays of capsules."""
    return (np.array([c.p0 for c in caps], dtype=float), np.array([c.p1 for c in caps], dtype=float),
            np.array([c.radius for c in caps], dtype=float), np.array([c.frame for c in caps], dtype=np.intp))
