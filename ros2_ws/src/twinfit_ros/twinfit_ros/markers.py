"""Markers and frames of a plan for RViz / Foxglove.

:func:`plan_markers` gives a ``visualization_msgs/MarkerArray`` in ``world``: the two parts as
TRIANGLE_LIST markers at their start poses (namespace ``parts``; faces are thinned to at most
``max_triangles`` each for display), the moving part's path as a LINE_STRIP of its reference point
(``path``), and the cell: the table (CUBE), the two arm bases (CYLINDER) and the box obstacles
(``cell``). A DELETEALL marker comes first so a new plan replaces the old one.

:func:`plan_frames` gives ``geometry_msgs/TransformStamped`` of the frames a plan defines:
``world -> left_base_link``, ``world -> right_base_link``, ``world -> twinfit_static_part`` and
``world -> twinfit_moving_part`` (start pose). The planner publishes them all in one
``tf2_msgs/TFMessage`` on ``/tf_static`` (latched, as tf2_ros' StaticTransformBroadcaster does) and
also one per message on the latched ``/twinfit/frames`` topic.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from geometry_msgs.msg import Point, TransformStamped
from twinfit_core.plan import AssemblyPlan
from visualization_msgs.msg import Marker, MarkerArray

from twinfit_ros.plan_msgs import pose_to_msg

STATIC_FRAME = "twinfit_static_part"
MOVING_FRAME = "twinfit_moving_part"


def _color(marker: Marker, rgba: tuple[float, float, float, float]) -> None:
    marker.color.r, marker.color.g, marker.color.b, marker.color.a = rgba


def _base_marker(ns: str, mid: int, mtype: int, frame_id: str, stamp: Any) -> Marker:
    m = Marker()
    m.header.frame_id = frame_id
    m.header.stamp = stamp
    m.ns = ns
    m.id = mid
    m.type = mtype
    m.action = Marker.ADD
    m.scale.x = m.scale.y = m.scale.z = 1.0
    m.pose.orientation.w = 1.0
    m.frame_locked = False
    return m


def triangle_marker(vertices: np.ndarray, faces: np.ndarray, pose: np.ndarray, ns: str, mid: int,
                    frame_id: str, stamp: Any, rgba: tuple[float, float, float, float],
                    max_triangles: int) -> Marker:
    """A TRIANGLE_LIST of a mesh at ``pose``; every k-th face if it has more than ``max_triangles``."""
    faces = np.asarray(faces, dtype=np.int64)
    if max_triangles > 0 and len(faces) > max_triangles:
        faces = faces[:: int(np.ceil(len(faces) / max_triangles))]
    m = _base_marker(ns, mid, Marker.TRIANGLE_LIST, frame_id, stamp)
    m.pose = pose_to_msg(pose)
    corners = np.asarray(vertices, dtype=float)[faces.reshape(-1)]
    m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in corners]
    _color(m, rgba)
    return m


def plan_markers(plan: AssemblyPlan, assembly: Any, cell: Any, stamp: Any, frame_id: str = "world",
                 max_triangles: int = 4000) -> MarkerArray:
    """The MarkerArray of a plan (see the module docstring)."""
    out = MarkerArray()
    clear = Marker()
    clear.action = Marker.DELETEALL
    clear.header.frame_id = frame_id
    clear.header.stamp = stamp
    out.markers.append(clear)
    out.markers.append(triangle_marker(assembly.static.vertices, assembly.static.faces, plan.static_pose,
                                       "parts", 0, frame_id, stamp, (0.2, 0.5, 0.9, 1.0), max_triangles))
    out.markers.append(triangle_marker(assembly.moving.vertices, assembly.moving.faces, plan.moving_pose,
                                       "parts", 1, frame_id, stamp, (0.95, 0.55, 0.1, 1.0), max_triangles))
    # B2's vertex centroid along the relative path, drawn with B1 held at its start pose
    ref = np.asarray(assembly.moving.vertices, dtype=float).mean(axis=0)
    world = plan.static_pose @ plan.relative_path
    pts = np.einsum("nij,j->ni", world[:, :3, :3], ref) + world[:, :3, 3]
    line = _base_marker("path", 0, Marker.LINE_STRIP, frame_id, stamp)
    line.scale.x = 0.002
    line.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in np.asarray(pts).reshape(-1, 3)]
    _color(line, (0.1, 0.8, 0.2, 1.0))
    out.markers.append(line)
    table = _base_marker("cell", 0, Marker.CUBE, frame_id, stamp)
    table.scale.x, table.scale.y, table.scale.z = cell.table.size_x, cell.table.size_y, 0.02
    table.pose.position.z = -0.01
    _color(table, (0.6, 0.6, 0.6, 0.6))
    out.markers.append(table)
    for i, arm in enumerate(("left", "right")):
        base = _base_marker("cell", 1 + i, Marker.CYLINDER, frame_id, stamp)
        base.pose = pose_to_msg(cell.arm(arm).base_pose)
        base.scale.x = base.scale.y = 0.15
        base.scale.z = 0.09
        _color(base, (0.3, 0.3, 0.35, 1.0))
        out.markers.append(base)
    for j, box in enumerate(getattr(cell, "obstacles", ()) or ()):
        m = _base_marker("cell", 10 + j, Marker.CUBE, frame_id, stamp)
        m.pose = pose_to_msg(box.pose)
        m.scale.x, m.scale.y, m.scale.z = (float(v) for v in box.size)
        _color(m, (0.8, 0.2, 0.2, 0.5))
        out.markers.append(m)
    return out


def transform_msg(parent: str, child: str, T: np.ndarray, stamp: Any) -> TransformStamped:
    msg = TransformStamped()
    msg.header.frame_id = parent
    msg.header.stamp = stamp
    msg.child_frame_id = child
    pose = pose_to_msg(T)
    msg.transform.translation.x = pose.position.x
    msg.transform.translation.y = pose.position.y
    msg.transform.translation.z = pose.position.z
    msg.transform.rotation = pose.orientation
    return msg


def plan_frames(plan: AssemblyPlan, cell: Any, stamp: Any, world: str = "world") -> list[TransformStamped]:
    """The frames of a plan as TransformStamped (see the module docstring)."""
    return [
        transform_msg(world, "left_base_link", cell.left.base_link_pose, stamp),
        transform_msg(world, "right_base_link", cell.right.base_link_pose, stamp),
        transform_msg(world, STATIC_FRAME, plan.static_pose, stamp),
        transform_msg(world, MOVING_FRAME, plan.moving_pose, stamp),
    ]
