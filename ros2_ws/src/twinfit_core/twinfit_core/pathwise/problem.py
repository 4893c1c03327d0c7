"""Data of a path-wise IK problem: what to realize, where, with which settings, and the outcome.

Notation (the method's): ``p1``, ``p2`` are world poses of the static part B1 (held by the LEFT arm
R1) and the moving part B2 (held by the RIGHT arm R2); the relative pose is ``q = p1^-1 p2``; the
relative path is ``q_0 .. q_N``. A grasp is the pose of a part in its arm's TCP frame, so the TCP's
world pose is ``part_pose @ inv(grasp)``. Joint vectors are 12 long: ``[left 6 | right 6]`` (rad).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from twinfit_core import se3
from twinfit_core.algorithms import OBJECTIVES
from twinfit_core.errors import InputError

if TYPE_CHECKING:  # pragma: no cover - typing only
    from twinfit_core.cell.config import CellConfig
    from twinfit_core.kinematics.ur5e import URParams

NORMS = ("max", "l1")


@dataclass(frozen=True)
class PathwiseConfig:
    """Settings shared by the algorithms.

    - ``joint_step_limit_rad`` (delta): largest joint distance allowed between consecutive layers, in
      the ``joint_norm`` ("max": largest joint difference, the reference code; "l1": sum, the paper).
      For the dual-arm algorithms it bounds each arm separately.
    - ``objective``: "minmax" (lightest heaviest edge = smallest path-error bound) or "makespan"
      (smallest sum over segments of the largest joint rotation, under the same delta bound).
      GPW-IK is greedy and always ranks its starting branches by makespan.
    - ``deviation_tolerance_m`` (epsilon): if set, delta is lowered to ``epsilon / D`` where D is the
      largest distance of a point of the moving part from the moving arm's base (paper's bound).
    - ``path_error_points`` / ``path_error_samples``: surface points of B2 and samples per segment
      used for the ``path_error_m`` metric of a successful result (0 points: skip that metric).
    - ``split_grid`` / ``split_rounds`` / ``split_time_budget_s`` (global split only): splits per
      layer of its graph, refinement rounds, and its time per placement (GPW-IK included) after
      which it returns the best path found so far (GPW-IK's at least).
    """

    joint_step_limit_rad: float = float(np.deg2rad(10.0))
    joint_norm: str = "max"
    objective: str = "minmax"
    check_collisions: bool = True
    deviation_tolerance_m: float | None = None
    path_error_points: int = 16
    path_error_samples: int = 4
    split_grid: int = 11
    split_rounds: int = 2
    split_time_budget_s: float = 5.0

    def __post_init__(self) -> None:
        d = float(self.joint_step_limit_rad)
        if not np.isfinite(d) or d <= 0 or d >= np.pi:
            raise InputError(f"joint_step_limit_rad must be in (0, pi) rad, got {self.joint_step_limit_rad}")
        if self.joint_norm not in NORMS:
            raise InputError(f"joint_norm must be one of {', '.join(NORMS)}, got {self.joint_norm!r}")
        if self.objective not in OBJECTIVES:
            raise InputError(f"objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")
        eps = self.deviation_tolerance_m
        if eps is not None and (not np.isfinite(float(eps)) or float(eps) <= 0):
            raise InputError(f"deviation_tolerance_m must be > 0 m or None, got {eps}")
        if int(self.path_error_points) < 0 or int(self.path_error_samples) < 1:
            raise InputError("path_error_points must be >= 0 and path_error_samples >= 1")
        if int(self.split_grid) < 2 or int(self.split_rounds) < 0:
            raise InputError("split_grid must be >= 2 and split_rounds >= 0")
        if not float(self.split_time_budget_s) > 0:
            raise InputError(f"split_time_budget_s must be > 0 s, got {self.split_time_budget_s}")


@dataclass(frozen=True)
class PathwiseProblem:
    """What to realize: a relative path of B2 in B1's frame, the cell, the grasps and the part meshes.

    The cell decides the arms' kinematics (:attr:`arm_params`, used by the samplers' IK and the
    metrics' FK) and, through :func:`twinfit_core.pathwise.make_world`, the collision model."""

    relative_path: np.ndarray
    cell: CellConfig
    left_grasp: np.ndarray
    right_grasp: np.ndarray
    static_part: tuple[np.ndarray, np.ndarray] | None = None
    moving_part: tuple[np.ndarray, np.ndarray] | None = None
    memo: dict[Any, Any] = field(default_factory=dict, init=False, repr=False, compare=False)
    """Placement-independent values derived from this problem (surface points, the desired polyline
    of the path error, ...), computed once on first use and kept with the problem (see ``metrics``)."""

    def __post_init__(self) -> None:
        path = np.asarray(self.relative_path, dtype=float)
        if path.ndim != 3 or path.shape[1:] != (4, 4) or path.shape[0] < 1:
            raise InputError(f"relative_path must have shape (N+1, 4, 4), got {np.shape(self.relative_path)}")
        bad = np.flatnonzero(~se3.is_rigid(path))
        if bad.size:
            raise InputError(f"relative_path pose {int(bad[0])} is not a rigid transform")
        for name in ("left_grasp", "right_grasp"):
            g = np.asarray(getattr(self, name), dtype=float)
            if g.shape != (4, 4) or not bool(se3.is_rigid(g)):
                raise InputError(f"{name} must be a rigid 4x4 transform")
            object.__setattr__(self, name, g)
        object.__setattr__(self, "relative_path", path)

    @property
    def waypoints(self) -> int:
        return int(self.relative_path.shape[0])

    @property
    def arm_params(self) -> URParams:
        """The DH parameters every ``fk``/``ik`` of this problem uses: the cell's kinematics (both arms)."""
        return self.cell.kinematics.params


@dataclass(frozen=True)
class Placement:
    """World pose of B1 at step 0 (``p1_0``). Single-arm: B1 stays there; B2 starts at ``p1_0 @ q_0``."""

    static_pose: np.ndarray

    def __post_init__(self) -> None:
        T = np.asarray(self.static_pose, dtype=float)
        if T.shape != (4, 4) or not bool(se3.is_rigid(T)):
            raise InputError("placement static_pose must be a rigid 4x4 transform")
        object.__setattr__(self, "static_pose", T)


@dataclass
class PathwiseResult:
    """Outcome of one algorithm at one placement.

    ``failed_layer`` is the index of the first pose (layer) that cannot be reached: its layer is empty
    ("unreachable at layer k"), no allowed step leads into it ("joint jump at layer k"), every way into
    it collides ("collision at layer k") or leaves the joint limits ("joint limit at layer k").
    """

    success: bool
    reason: str
    failed_layer: int | None
    joint_path: np.ndarray | None
    static_poses: np.ndarray | None
    moving_poses: np.ndarray | None
    metrics: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def failure(cls, reason: str, layer: int | None, metrics: dict[str, Any] | None = None) -> PathwiseResult:
        return cls(success=False, reason=reason, failed_layer=layer, joint_path=None, static_poses=None,
                   moving_poses=None, metrics=dict(metrics or {}))
