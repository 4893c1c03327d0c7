"""URDF of the whole cell, generated from a :class:`~twinfit_core.cell.config.CellConfig`.

Tree (``<p>`` = ``left_`` / ``right_``)::

    world
    ├── table (box, top at z = 0), one link per config obstacle
    └── <p>base_joint (fixed, T_world_base_link) -> <p>base_link
        ├── <p>base_link-base_fixed_joint (rpy 0 0 pi) -> <p>base          (= DH frame 0, UR "Base")
        └── <p>base_link-base_link_inertia (rpy 0 0 pi) -> <p>base_link_inertia
            └── <p>shoulder_pan_joint -> <p>shoulder_link -> <p>shoulder_lift_joint -> <p>upper_arm_link
                -> <p>elbow_joint -> <p>forearm_link -> <p>wrist_1_joint -> <p>wrist_1_link
                -> <p>wrist_2_joint -> <p>wrist_2_link -> <p>wrist_3_joint -> <p>wrist_3_link
                ├── <p>wrist_3_link-ft_frame (rpy pi 0 0) -> <p>ft_frame
                └── <p>wrist_3-flange (rpy 0 -pi/2 -pi/2) -> <p>flange
                    -> <p>flange-tool0 (rpy pi/2 0 pi/2) -> <p>tool0            (= DH frame 6)
                       ├── <p>robotiq_85_base_joint (fixed) -> <p>robotiq_85_base_link (gripper shapes)
                       │   └── <p>robotiq_85_left_knuckle_joint (revolute 0..0.7929, no collision)
                       └── <p>tcp_joint (fixed, T_tool0_tcp) -> <p>tcp

This follows ``ur_macro.xacro`` of Universal_Robots_ROS2_Description exactly: the same link/joint names,
``base_link`` REP-103 aligned with ``base`` and ``base_link_inertia`` turned by pi about z, and joint
origins derived from the DH parameters the way ``default_kinematics.yaml`` writes them
(shoulder ``z = d1``; upper arm ``roll = pi/2``; forearm ``x = a2``; wrist 1 ``x = a3, z = d4``;
wrist 2 ``y = -d5, roll = pi/2``; wrist 3 ``y = d6, rpy = (pi/2, pi, pi)``) with exact values (the
yaml's rounded pi/2 and its 1e-11 z offsets are not reproduced). Hence ``<p>wrist_3_link`` and
``<p>tool0`` coincide with DH frame 6 and ``T_world_tool0 = T_world_base @ fk(q)``.

Collision shapes are the capsules of :mod:`twinfit_core.cell.geometry`, each written as a cylinder plus
two spheres (URDF has no capsule). The fingers are drawn at ``gripper.default_opening``: a URDF cannot
express the 2F-85 linkage without mimic joints, so the knuckle joint is there for joint states only;
the collision world uses the actual opening.
"""

from __future__ import annotations

import math
import os
from dataclasses import replace
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from numpy.typing import NDArray

from twinfit_core import se3
from twinfit_core.cell.config import ARMS, CellConfig, pose_from_xyz_rpy
from twinfit_core.cell.geometry import Capsule, cell_arm_capsules
from twinfit_core.kinematics.ur5e import JOINT_NAMES, UR5E, URParams, fk_frames

_PI = math.pi
_EFFORT = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)  # N m, UR5e joint_limits.yaml
_ARM_LINKS = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link")


def urdf_joint_origins(params: URParams = UR5E) -> tuple[tuple[tuple[float, float, float],
                                                              tuple[float, float, float]], ...]:
    """``(xyz, rpy)`` of the six revolute joints, parent link -> child link (UR description form)."""
    return (
        ((0.0, 0.0, params.d1), (0.0, 0.0, 0.0)),
        ((0.0, 0.0, 0.0), (_PI / 2, 0.0, 0.0)),
        ((params.a2, 0.0, 0.0), (0.0, 0.0, 0.0)),
        ((params.a3, 0.0, params.d4), (0.0, 0.0, 0.0)),
        ((0.0, -params.d5, 0.0), (_PI / 2, 0.0, 0.0)),
        ((0.0, params.d6, 0.0), (_PI / 2, _PI, _PI)),
    )


def link_in_dh_frames(params: URParams = UR5E) -> dict[str, NDArray[np.float64]]:
    """Pose of each URDF arm link in the DH frame that moves with it (constant in q)."""
    dh = fk_frames(np.zeros(6), params)
    link = np.eye(4)  # base_link_inertia = DH frame 0
    out = {"base_link_inertia": np.eye(4)}
    for i, (xyz, rpy) in enumerate(urdf_joint_origins(params)):
        link = link @ pose_from_xyz_rpy(xyz, rpy)  # q = 0
        out[_ARM_LINKS[i]] = se3.inverse(dh[i + 1]) @ link
    out["robotiq_85_base_link"] = np.eye(4)  # = tool0 = DH frame 6
    return out


def _rpy_of(R: NDArray[np.float64]) -> tuple[float, float, float]:
    """URDF rpy of a rotation (``R = Rz(yaw) Ry(pitch) Rx(roll)``), yaw = 0 at the gimbal lock."""
    if math.hypot(R[2, 1], R[2, 2]) < 1e-9:  # pitch = +-pi/2
        pitch = math.copysign(math.pi / 2, -R[2, 0])
        roll = math.atan2(R[0, 1], R[1, 1]) if pitch > 0 else math.atan2(-R[0, 1], R[1, 1])
        return roll, pitch, 0.0
    roll = math.atan2(R[2, 1], R[2, 2])
    pitch = math.atan2(-R[2, 0], math.hypot(R[2, 1], R[2, 2]))
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


def _g(value: float) -> str:
    """A number to 12 significant digits, and below 1e-12 as 0: far below any tolerance of the cell
    (a picometre, a picoradian), and above the last-bit noise in which two machines' float
    arithmetic may differ, so the text is the same on every machine."""
    v = float(value)
    return "0" if abs(v) < 1e-12 else f"{v:.12g}"


def _fmt(values: tuple[float, ...] | NDArray[np.float64]) -> str:
    return " ".join(_g(v) for v in values)


def _origin(T: NDArray[np.float64]) -> str:
    return f'<origin xyz="{_fmt(T[:3, 3])}" rpy="{_fmt(_rpy_of(T[:3, :3]))}"/>'


def _capsule_xml(c: Capsule, T_link_dh: NDArray[np.float64], material: str | None) -> list[str]:
    p0 = T_link_dh[:3, :3] @ np.asarray(c.p0) + T_link_dh[:3, 3]
    p1 = T_link_dh[:3, :3] @ np.asarray(c.p1) + T_link_dh[:3, 3]
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    parts: list[tuple[NDArray[np.float64], str]] = []
    if length > 1e-9:
        z = axis / length
        helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z], axis=1)
        parts.append((se3.make(R, (p0 + p1) / 2), f'<cylinder radius="{_g(c.radius)}" length="{_g(length)}"/>'))
    for p in (p0, p1) if length > 1e-9 else (p0,):
        parts.append((se3.make(np.eye(3), p), f'<sphere radius="{_g(c.radius)}"/>'))
    out = []
    for T, geom in parts:
        out.append(f'    <collision name="{c.name}">{_origin(T)}<geometry>{geom}</geometry></collision>')
        if material is not None:
            out.append(f'    <visual>{_origin(T)}<geometry>{geom}</geometry>'
                       f'<material name="{material}"/></visual>')
    return out


def _fixed(name: str, parent: str, child: str, T: NDArray[np.float64]) -> str:
    return (f'  <joint name="{name}" type="fixed"><parent link="{parent}"/><child link="{child}"/>'
            f'{_origin(T)}</joint>')


def cell_urdf(config: CellConfig, params: URParams | None = None, openings: dict[str, float] | None = None) -> str:
    """The URDF (XML text) of the cell: both arms with grippers (unless ``tool.gripper`` is none) and
    TCP frames, table, obstacles. ``params``: default the cell's kinematics. Every body is written
    whatever the cell's collision model (that is a choice of the checks, not of the cell)."""
    openings = dict(openings or {})
    if params is not None and params != config.kinematics.params:
        config = replace(config, kinematics=replace(config.kinematics, params=params))
    params = config.kinematics.params
    lines = ['<?xml version="1.0"?>',
             '<!-- generated by twinfit_core.cell.urdf from the cell config; do not edit -->',
             '<robot name="twinfit_cell">',
             '  <material name="ur_grey"><color rgba="0.7 0.7 0.7 1"/></material>',
             '  <material name="ur_blue"><color rgba="0.2 0.5 0.8 1"/></material>',
             '  <material name="robotiq_black"><color rgba="0.15 0.15 0.15 1"/></material>',
             '  <material name="table_wood"><color rgba="0.75 0.6 0.4 1"/></material>',
             '  <link name="world"/>']
    t = config.table
    table_geom = f'<box size="{_g(t.size_x)} {_g(t.size_y)} {_g(t.height)}"/>'
    table_origin = f'<origin xyz="0 0 {_g(-t.height / 2)}" rpy="0 0 0"/>'
    lines += ['  <link name="table">',
              f'    <collision name="table">{table_origin}<geometry>{table_geom}</geometry></collision>',
              f'    <visual>{table_origin}<geometry>{table_geom}</geometry><material name="table_wood"/></visual>',
              '  </link>', _fixed("table_joint", "world", "table", np.eye(4))]
    for ob in config.obstacles:
        g = f'<box size="{_fmt(ob.size)}"/>'
        name = f"obstacle_{ob.name}"
        lines += [f'  <link name={quoteattr(name)}>',
                  f'    <collision name={quoteattr(name)}><origin xyz="0 0 0" rpy="0 0 0"/><geometry>{g}</geometry>'
                  '</collision>',
                  f'    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry>{g}</geometry>'
                  '<material name="ur_grey"/></visual>',
                  '  </link>', _fixed(f"{name}_joint", "world", name, ob.pose)]
    dh_link = link_in_dh_frames(params)
    frame_link = ("base_link_inertia",) + _ARM_LINKS
    rz_pi = se3.make(se3.rot_z(_PI), np.zeros(3))
    lim = config.limits
    for arm in ARMS:
        p = f"{arm}_"
        opening = float(openings.get(arm, config.gripper.default_opening))
        caps = cell_arm_capsules(config, opening, collision_model="full")
        by_link: dict[str, list[str]] = {}
        for c in caps:
            T_link_dh = se3.inverse(dh_link[c.link])
            material = "robotiq_black" if c.kind != "arm" else ("ur_blue" if c.frame in (0, 6) else "ur_grey")
            by_link.setdefault(c.link, []).extend(_capsule_xml(c, T_link_dh, material))
        names = ("base_link", "base", "ft_frame", "flange", "tool0", "tcp", "robotiq_85_left_knuckle_link",
                 *frame_link, "robotiq_85_base_link")
        for name in names:
            body = by_link.get(name, [])
            lines += [f'  <link name="{p}{name}">', *body, '  </link>'] if body else [f'  <link name="{p}{name}"/>']
        lines.append(_fixed(f"{p}base_joint", "world", f"{p}base_link", config.arm(arm).base_link_pose))
        lines.append(_fixed(f"{p}base_link-base_link_inertia", f"{p}base_link", f"{p}base_link_inertia", rz_pi))
        lines.append(_fixed(f"{p}base_link-base_fixed_joint", f"{p}base_link", f"{p}base", rz_pi))
        for i, (xyz, rpy) in enumerate(urdf_joint_origins(params)):
            lines.append(
                f'  <joint name="{p}{JOINT_NAMES[i]}" type="revolute"><parent link="{p}{frame_link[i]}"/>'
                f'<child link="{p}{frame_link[i + 1]}"/><origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>'
                f'<axis xyz="0 0 1"/><limit lower="{_g(lim.lower[i])}" upper="{_g(lim.upper[i])}" '
                f'effort="{_g(_EFFORT[i])}" velocity="{_g(lim.velocity[i])}"/>'
                '<dynamics damping="0" friction="0"/></joint>')
        lines.append(_fixed(f"{p}wrist_3_link-ft_frame", f"{p}wrist_3_link", f"{p}ft_frame",
                            pose_from_xyz_rpy((0, 0, 0), (_PI, 0, 0))))
        lines.append(_fixed(f"{p}wrist_3-flange", f"{p}wrist_3_link", f"{p}flange",
                            pose_from_xyz_rpy((0, 0, 0), (0, -_PI / 2, -_PI / 2))))
        lines.append(_fixed(f"{p}flange-tool0", f"{p}flange", f"{p}tool0",
                            pose_from_xyz_rpy((0, 0, 0), (_PI / 2, 0, _PI / 2))))
        lines.append(_fixed(f"{p}robotiq_85_base_joint", f"{p}tool0", f"{p}robotiq_85_base_link", np.eye(4)))
        lines.append(_fixed(f"{p}tcp_joint", f"{p}tool0", f"{p}tcp", config.tool.tool0_tcp))
        lines.append(
            f'  <joint name="{p}robotiq_85_left_knuckle_joint" type="revolute">'
            f'<parent link="{p}robotiq_85_base_link"/><child link="{p}robotiq_85_left_knuckle_link"/>'
            '<origin xyz="0 0.0306 0.0549" rpy="0 0 0"/><axis xyz="1 0 0"/>'
            f'<limit lower="0" upper="{_g(config.gripper.knuckle_closed_rad)}" effort="1000" velocity="2"/>'
            '</joint>')
    lines.append('</robot>')
    return "\n".join(lines) + "\n"


def write_cell_urdf(config: CellConfig, path: str | os.PathLike[str], params: URParams | None = None) -> Path:
    """Write :func:`cell_urdf` to ``path`` atomically (temp file + rename); returns the path."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(cell_urdf(config, params))
    tmp.replace(path)
    return path
