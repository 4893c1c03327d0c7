"""A core plan from the fields of a ``twinfit_interfaces/msg/Plan``, whoever deserialized it (rclpy or rosbags)."""

from __future__ import annotations

from typing import Any

import numpy as np

from twinfit_core.errors import InputError
from twinfit_core.kinematics.ur5e import joint_names
from twinfit_core.plan import AssemblyPlan
from twinfit_core.registry_checks import pose_from_xyz_quat

METRICS = ("makespan_deg", "makespan_s", "path_error_m", "path_error_bound_m", "trials", "valid",
           "success_rate", "planning_s", "waypoints")
CELL_BOUNDS = ("base_distance", "parts_diameter", "cell_size", "cell_size_min", "single_side_deviation")


def pose_from_fields(p: Any, field_name: str) -> np.ndarray:
    """A (4, 4) pose from a ``geometry_msgs/Pose``; InputError on NaN or a non-unit quaternion."""
    return pose_from_xyz_quat([p.position.x, p.position.y, p.position.z],
                              [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w], field_name)


def seconds(d: Any) -> float:
    """A ``builtin_interfaces/Duration`` or ``Time`` in seconds."""
    return float(d.sec) + 1e-9 * float(d.nanosec)


def plan_from_fields(msg: Any, seed: int = 0) -> AssemblyPlan:
    """The :class:`AssemblyPlan` a ``Plan`` message holds (InputError naming the plan if it is malformed)."""
    try:
        left = np.array([list(p.positions) for p in msg.left_trajectory.points], dtype=float)
        right = np.array([list(p.positions) for p in msg.right_trajectory.points], dtype=float)
        if left.ndim != 2 or left.shape[1:] != (6,) or left.shape != right.shape:
            raise InputError(f"left/right trajectories must have the same number of 6-joint points, "
                             f"got {left.shape} and {right.shape}")
        for traj, prefix in ((msg.left_trajectory, "left_"), (msg.right_trajectory, "right_")):
            if list(traj.joint_names) != joint_names(prefix):
                raise InputError(f"joint names must be {joint_names(prefix)}")
        rel = np.array([pose_from_fields(p, "plan.relative_path") for p in msg.relative_path.poses])
        if rel.shape != (len(left), 4, 4):
            raise InputError("relative_path must have one pose per trajectory point")
        t_points = np.array([seconds(p.time_from_start) for p in msg.left_trajectory.points], dtype=float)
        events = [{"arm": e.arm, "position": e.position,
                   "step": int(np.argmin(np.abs(t_points - seconds(e.time_from_start))))}
                  for e in msg.gripper_events] if len(msg.gripper_events) and len(t_points) else None
        metrics = {k: getattr(msg.metrics, k) for k in METRICS}
        bounds = {k: getattr(msg.metrics.cell_bounds, k) for k in CELL_BOUNDS}
        return AssemblyPlan(plan_id=str(msg.plan_id), assembly=str(msg.assembly), algorithm=str(msg.algorithm),
                            objective=str(msg.objective), joint_path=np.hstack([left, right]), relative_path=rel,
                            static_pose=pose_from_fields(msg.static_part_pose, "plan.static_part_pose"),
                            moving_pose=pose_from_fields(msg.moving_part_pose, "plan.moving_part_pose"),
                            left_grasp=pose_from_fields(msg.left_grasp, "plan.left_grasp"),
                            right_grasp=pose_from_fields(msg.right_grasp, "plan.right_grasp"),
                            metrics=metrics, cell_bounds=bounds, seed=seed, gripper_events=events)
    except InputError as exc:
        raise InputError(f"plan {getattr(msg, 'plan_id', '')!r}: {exc}") from None
