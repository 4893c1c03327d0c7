"""Conversions between core plans/poses and twinfit_interfaces / geometry_msgs messages.

- :func:`plan_to_msg` / :func:`plan_from_msg`: :class:`twinfit_core.plan.AssemblyPlan` <-> ``Plan``.
  The trajectories carry the joint path with the UR driver's prefixed joint names and the
  ``time_from_start`` of constant-speed motion at the velocity limit (each segment takes its largest
  joint rotation of either arm divided by ``velocity_limit``). Gripper events: the plan's own
  (``AssemblyPlan.gripper_events``, by waypoint; by default both closed at t = 0 and the right one
  released at the end), at the ``time_from_start`` of their waypoint; read back to the nearest
  waypoint (a message without events gets the default ones).
- :func:`pose_to_msg` / :func:`pose_from_msg`: 4x4 <-> ``geometry_msgs/Pose``.
- :func:`metrics_to_msg`: the metrics/cell-bounds dicts of a plan -> ``PlanMetrics``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Pose, PoseArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from twinfit_core import se3
from twinfit_core.kinematics.ur5e import joint_names
from twinfit_core.plan import AssemblyPlan
from twinfit_core.plan_fields import plan_from_fields
from twinfit_interfaces.msg import CellBounds, GripperEvent, Plan, PlanMetrics

KNUCKLE_CLOSED_RAD = 0.7929
"""robotiq_85_left_knuckle_joint when closed on a part (0 = open)."""


def pose_to_msg(T: np.ndarray) -> Pose:
    xyz, q = se3.to_xyz_quat(np.asarray(T, dtype=float))
    msg = Pose()
    msg.position.x, msg.position.y, msg.position.z = (float(v) for v in xyz)
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = (float(v) for v in q)
    return msg


def pose_xyz_quat(msg: Pose) -> tuple[list[float], list[float]]:
    p, o = msg.position, msg.orientation
    return [p.x, p.y, p.z], [o.x, o.y, o.z, o.w]


def pose_from_msg(msg: Pose, field_name: str = "pose") -> np.ndarray:
    """A 4x4 pose; InputError on NaN or a non-unit quaternion."""
    from twinfit_core.registry_checks import pose_from_xyz_quat

    xyz, q = pose_xyz_quat(msg)
    return pose_from_xyz_quat(xyz, q, field_name)


def duration(seconds: float) -> Duration:
    sec = math.floor(seconds)
    nanosec = int(round((seconds - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return Duration(sec=int(sec), nanosec=nanosec)


def constant_speed_times(joint_path: np.ndarray, velocity_limit: float = math.pi) -> np.ndarray:
    """Cumulative times (s) of moving along the path at the velocity limit (largest joint step)."""
    steps = np.abs(np.diff(joint_path, axis=0)).max(axis=1) if len(joint_path) > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(steps / float(velocity_limit))])


def trajectory_msg(path: np.ndarray, names: list[str], times: np.ndarray) -> JointTrajectory:
    msg = JointTrajectory()
    msg.joint_names = list(names)
    for q, t in zip(path, times, strict=True):
        point = JointTrajectoryPoint()
        point.positions = [float(v) for v in q]
        point.time_from_start = duration(float(t))
        msg.points.append(point)
    return msg


def metrics_to_msg(metrics: Mapping[str, Any], cell_bounds: Mapping[str, Any]) -> PlanMetrics:
    msg = PlanMetrics()

    def f(key: str) -> float:
        v = metrics.get(key)
        return math.nan if v is None else float(v)

    msg.makespan_deg = f("makespan_deg")
    msg.makespan_s = f("makespan_s")
    msg.path_error_m = f("path_error_m")
    msg.path_error_bound_m = f("path_error_bound_m")
    msg.trials = int(metrics.get("trials") or 0)
    msg.valid = int(metrics.get("valid") or 0)
    msg.success_rate = f("success_rate")
    msg.planning_s = f("planning_s")
    msg.waypoints = int(metrics.get("waypoints") or 0)
    cb = CellBounds()
    for key in ("base_distance", "parts_diameter", "cell_size", "cell_size_min", "single_side_deviation"):
        v = cell_bounds.get(key)
        setattr(cb, key, math.nan if v is None else float(v))
    msg.cell_bounds = cb
    return msg


def plan_to_msg(plan: AssemblyPlan, velocity_limit: float = math.pi, frame_id: str = "world") -> Plan:
    """The ``Plan`` message of a core plan (see the module docstring for times and gripper events)."""
    times = constant_speed_times(plan.joint_path, velocity_limit)
    msg = Plan()
    msg.plan_id = plan.plan_id
    msg.assembly = plan.assembly
    msg.algorithm = plan.algorithm
    msg.objective = plan.objective
    msg.left_trajectory = trajectory_msg(plan.left_path, joint_names("left_"), times)
    msg.right_trajectory = trajectory_msg(plan.right_path, joint_names("right_"), times)
    msg.static_part_pose = pose_to_msg(plan.static_pose)
    msg.moving_part_pose = pose_to_msg(plan.moving_pose)
    msg.left_grasp = pose_to_msg(plan.left_grasp)
    msg.right_grasp = pose_to_msg(plan.right_grasp)
    rel = PoseArray()
    rel.header.frame_id = "twinfit_static_part"
    rel.poses = [pose_to_msg(T) for T in plan.relative_path]
    msg.relative_path = rel
    msg.gripper_events = [GripperEvent(arm=e.arm, position=float(e.position),
                                       time_from_start=duration(float(times[e.step])))
                          for e in plan.gripper_events or []]
    msg.metrics = metrics_to_msg(plan.metrics, plan.cell_bounds)
    for traj in (msg.left_trajectory, msg.right_trajectory):
        traj.header.frame_id = frame_id
    return msg


def plan_from_msg(msg: Plan, seed: int = 0) -> AssemblyPlan:
    """A core plan from a ``Plan`` message (InputError if it is malformed)."""
    return plan_from_fields(msg, seed)
