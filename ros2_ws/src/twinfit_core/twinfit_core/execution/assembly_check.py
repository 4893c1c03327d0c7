"""The assembly motion checked before execution, with both parts held.

The planner checks the assembly motion with the parts at every placement, but a plan given to the
streamer inline (or a stored file written elsewhere) has not passed that check. Here the assembly
phase's sampled trajectory is checked in the cell's collision world with B1 held by R1 and B2 by
R2, each gripper closed to its part as the motion holds it (the planner's "fitted" world,
:func:`twinfit_core.pathwise.make_world`). Part-part contact is the free-flying planner's and is
not checked here.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from twinfit_core.execution.timing import TimedTrajectory


def holding_world(cell: Any, static_part: tuple[np.ndarray, np.ndarray], moving_part: tuple[np.ndarray, np.ndarray],
                  left_grasp: np.ndarray, right_grasp: np.ndarray) -> Any:
    """The cell's collision world of the assembly motion: R1 holding B1, R2 holding B2 (fitted)."""
    from twinfit_core.collision.world import CellCollisionWorld
    from twinfit_core.grasps import grip_opening

    world = CellCollisionWorld(cell)
    stroke = float(cell.gripper.stroke)
    for arm, part, grasp in (("left", static_part, left_grasp), ("right", moving_part, right_grasp)):
        V = np.asarray(part[0], dtype=np.float64)
        g = np.asarray(grasp, dtype=np.float64)
        world.set_part(arm, V, np.asarray(part[1], dtype=np.int64), g, opening=grip_opening(V, g, stroke))
    return world


def plan_holding_world(plan: Any, assembly: Any, cell: Any) -> Any:
    """:func:`holding_world` of a plan's grasps with the meshes of ``assembly``."""
    return holding_world(cell, (assembly.static.vertices, assembly.static.faces),
                         (assembly.moving.vertices, assembly.moving.faces), plan.left_grasp, plan.right_grasp)


def assembly_motion_problem(trajectory: TimedTrajectory, collision_free: Any) -> str:
    """'' if every straight joint segment between consecutive samples of the assembly phase is
    collision-free (``collision_free(qa, qb) -> (N,) bool``, e.g. ``world.check_edges``), else the
    reason with the first colliding trajectory time."""
    q = trajectory.positions
    if q.shape[0] == 1:
        free = np.asarray(collision_free(q, q), dtype=bool)
        return "" if bool(free[0]) else "the assembly motion collides with the parts held (at t = 0.00 s)"
    free = np.asarray(collision_free(q[:-1], q[1:]), dtype=bool)
    if np.all(free):
        return ""
    k = int(np.argmin(free))
    return f"the assembly motion collides with the parts held (at t = {trajectory.time[k]:.2f} s)"
