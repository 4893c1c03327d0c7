"""Whether a gripper closed on its part: the knuckle angle where the fingers touch the part.

A Robotiq 2F-85 commanded closed stops where its fingers meet the part; closing further (toward its
fully closed angle) means the part is missing or slipped out, stopping well short means the fingers
are blocked or the part sits wrong. The expected angle comes from the part's width between the
finger pads at the plan's grasp (:func:`twinfit_core.grasps.grip_opening` without margin) through
the cell's opening-to-knuckle map, or is the commanded angle where no part is known (driver stubs,
which close fully).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def knuckle_on_part(cell: Any, vertices: np.ndarray, grasp: np.ndarray, command: float) -> float:
    """The knuckle angle (rad) at which a close toward ``command`` stops on the part (``vertices``
    in the part's frame, ``grasp`` = the part in the TCP frame); never beyond ``command``."""
    from twinfit_core.grasps import grip_opening

    stroke = float(cell.gripper.stroke)
    width = grip_opening(np.asarray(vertices, dtype=np.float64), np.asarray(grasp, dtype=np.float64), stroke,
                         margin_m=0.0)
    return float(min(float(command), cell.gripper.knuckle_angle(width)))


def grip_problem(arm: str, measured: float | None, expected: float, tolerance_rad: float,
                 closed_rad: float = 0.7929) -> str:
    """'' if the knuckle is within ``tolerance_rad`` of ``expected``, else the reason."""
    if measured is None:
        return f"no joint state of the {arm} gripper"
    if not math.isfinite(measured):
        return f"the {arm} gripper's joint state is not finite ({measured})"
    if abs(measured - expected) <= tolerance_rad:
        return ""
    if measured > expected:
        hint = "part missing or slipped" if measured >= closed_rad - tolerance_rad else "part slipped or too small"
        return (f"the {arm} gripper closed past its part (knuckle {measured:.3f} rad, expected {expected:.3f} "
                f"+- {tolerance_rad} rad): {hint}")
    return (f"the {arm} gripper stopped short of its part (knuckle {measured:.3f} rad, expected {expected:.3f} "
            f"+- {tolerance_rad} rad): blocked, or the part is not where the plan holds it")
