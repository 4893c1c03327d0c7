"""The operation around an assembly plan: a list of phases with trajectories and gripper commands.

home -> grippers open -> transfer to the start of the assembly motion (optionally a straight
approach of both TCPs along their tool z: the "pick step") -> grippers close -> assembly motion ->
R2 (right) opens -> R2 retreats along its tool z -> both arms home.

Every trajectory is in the 12-joint order [left 6 | right 6] on its own time base starting at 0;
phases follow each other, the next starting where the previous one ends.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.execution.timing import (
    Limits,
    PathTiming,
    TimedTrajectory,
    TimingConfig,
    parameterize_path,
    point_to_point,
)

PHASES = ("home", "open", "transfer", "approach", "close", "assembly", "release", "retreat", "return")
DEFAULT_HOME = (0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0)
KNUCKLE_OPEN = 0.0
KNUCKLE_CLOSED = 0.7929

#: ``collision_free(qa (N, 12), qb (N, 12)) -> (N,) bool`` (e.g. ``CellCollisionWorld.check_edges``)
EdgeChecker = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class GripperCommand:
    """Knuckle position (rad: 0 open, ~0.79 closed) for one gripper at ``time_s`` into its phase."""

    arm: str
    position: float
    time_s: float = 0.0


@dataclass
class Phase:
    name: str
    trajectory: TimedTrajectory
    gripper: list[GripperCommand] = field(default_factory=list)
    wait_s: float = 0.0  # standing still after the trajectory (grippers moving)

    @property
    def duration(self) -> float:
        return self.trajectory.duration + self.wait_s


@dataclass
class Operation:
    phases: list[Phase]
    assembly_timing: PathTiming | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return float(sum(p.duration for p in self.phases))

    def phase(self, name: str) -> Phase:
        for p in self.phases:
            if p.name == name:
                return p
        raise KeyError(name)


@dataclass(frozen=True)
class OperationConfig:
    """``pick``: ``"handover"`` (the parts are handed to the grippers at the start of the assembly
    motion) or ``"approach"`` (both TCPs come in along their tool z over ``approach_distance_m``
    with open grippers). ``home``: 12 joint values [left | right]."""

    home: tuple[float, ...] = DEFAULT_HOME + DEFAULT_HOME
    pick: str = "handover"
    approach_distance_m: float = 0.05
    retreat_distance_m: float = 0.05
    gripper_wait_s: float = 1.0
    open_position: float = KNUCKLE_OPEN
    closed_position: float = KNUCKLE_CLOSED
    cartesian_steps_per_m: float = 1000.0  # IK samples of straight TCP lines

    def __post_init__(self) -> None:
        if self.pick not in ("handover", "approach"):
            raise InputError(f"pick step must be 'handover' or 'approach', got {self.pick!r}")
        if len(self.home) != 12:
            raise InputError("home needs 12 joint values [left 6 | right 6]")


def build_operation(joint_path: np.ndarray, limits: Limits, *, start: np.ndarray | None = None,
                    config: OperationConfig | None = None, timing: TimingConfig | None = None,
                    cell=None, collision_free: EdgeChecker | None = None) -> Operation:
    """Phases of the whole operation for an assembly motion ``joint_path`` (N, 12).

    ``start``: the arms' current joint vector (12,) (default: home). ``cell`` (a ``CellConfig``)
    is needed for the straight-line approach/retreat (IK); without it the retreat is a joint move
    of R2 back along the last part of its own assembly path. ``collision_free`` checks every
    transfer (dense samples of the trajectory, consecutive pairs)."""
    cfg = config or OperationConfig()
    path = np.asarray(joint_path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 12 or path.shape[0] < 1:
        raise InputError(f"assembly joint path must be (N, 12), got {path.shape}")
    home = np.asarray(cfg.home, dtype=np.float64)
    q_now = home if start is None else np.asarray(start, dtype=np.float64).reshape(12)
    notes: list[str] = []
    phases: list[Phase] = []
    both_open = [GripperCommand("left", cfg.open_position), GripperCommand("right", cfg.open_position)]
    both_closed = [GripperCommand("left", cfg.closed_position), GripperCommand("right", cfg.closed_position)]

    def transfer(name: str, qa: np.ndarray, qb: np.ndarray) -> Phase:
        tr = point_to_point(qa, qb, limits, output_dt=(timing or TimingConfig()).output_dt)
        _check_collisions(name, tr, collision_free, notes)
        return Phase(name, tr)

    phases.append(transfer("home", q_now, home))
    phases.append(Phase("open", TimedTrajectory.hold(home), both_open, cfg.gripper_wait_s))
    q_start = path[0]
    if cfg.pick == "approach":
        if cell is None:
            raise InputError("the 'approach' pick step needs the cell configuration (IK of the TCP line)")
        approach_rev = tool_z_line(q_start, cell, -cfg.approach_distance_m, cfg.cartesian_steps_per_m,
                                    arms=("left", "right"))
        pre_grasp = approach_rev[-1]
        phases.append(transfer("transfer", home, pre_grasp))
        ap = parameterize_path(approach_rev[::-1], limits, timing)
        _check_collisions("approach", ap.trajectory, collision_free, notes)
        phases.append(Phase("approach", ap.trajectory))
    else:
        phases.append(transfer("transfer", home, q_start))
    phases.append(Phase("close", TimedTrajectory.hold(q_start), both_closed, cfg.gripper_wait_s))
    assembly = parameterize_path(path, limits, timing)
    phases.append(Phase("assembly", assembly.trajectory))
    q_end = path[-1]
    phases.append(Phase("release", TimedTrajectory.hold(q_end), [GripperCommand("right", cfg.open_position)],
                        cfg.gripper_wait_s))
    if cell is not None:
        retreat_path = tool_z_line(q_end, cell, -cfg.retreat_distance_m, cfg.cartesian_steps_per_m,
                                    arms=("right",))
    else:
        retreat_path = _reverse_right(path, cfg.retreat_distance_m)
        notes.append("retreat: R2 back along its own assembly joint path (no cell config for IK)")
    rt = parameterize_path(retreat_path, limits, timing)
    _check_collisions("retreat", rt.trajectory, collision_free, notes)
    phases.append(Phase("retreat", rt.trajectory))
    phases.append(transfer("return", retreat_path[-1], home))
    return Operation(phases, assembly, notes)


def _check_collisions(name: str, tr: TimedTrajectory, collision_free: EdgeChecker | None,
                      notes: list[str]) -> None:
    if collision_free is None:
        if "collision checks skipped (no collision world)" not in notes:
            notes.append("collision checks skipped (no collision world)")
        return
    q = tr.positions
    if q.shape[0] < 2:
        return
    free = np.asarray(collision_free(q[:-1], q[1:]), dtype=bool)
    if not np.all(free):
        k = int(np.argmin(free))
        raise TwinfitError(f"the {name} motion collides (at t = {tr.time[k]:.2f} s)")


def tool_z_line(q: np.ndarray, cell, distance: float, steps_per_m: float,
                 arms: tuple[str, ...]) -> np.ndarray:
    """Joint path (K, 12) moving the TCPs of ``arms`` along their own tool z by ``distance`` (m)
    from ``q``; the other arm stands still. IK branch and representation follow ``q``."""
    from twinfit_core.kinematics.ur5e import closest_representation, fk, ik

    n = max(int(np.ceil(abs(distance) * steps_per_m)), 2)
    tcp = cell.tool.tool0_tcp
    out = np.repeat(q[None, :], n + 1, axis=0)
    for arm in arms:
        cols = slice(0, 6) if arm == "left" else slice(6, 12)
        q_arm = q[cols]
        T0 = fk(q_arm[None], tool=tcp)[0]
        offs = np.linspace(0.0, distance, n + 1)
        T = np.repeat(T0[None], n + 1, axis=0)
        T[:, :3, 3] = T0[:3, 3] + offs[:, None] * T0[:3, 2]
        sols, valid = ik(T, tool=tcp)
        prev = q_arm
        for k in range(n + 1):
            cand = sols[k][valid[k]]
            if cand.shape[0] == 0:
                raise TwinfitError(f"the {arm} TCP cannot move {abs(distance):.3f} m along its tool z "
                                   f"(no IK at step {k})")
            cand = closest_representation(cand, prev[None, :])
            best = cand[int(np.argmin(np.max(np.abs(cand - prev), axis=1)))]
            if np.max(np.abs(best - prev)) > 0.2:
                raise TwinfitError(f"the {arm} TCP line passes a singularity (joint jump at step {k})")
            out[k, cols] = best
            prev = best
    return out


def _reverse_right(path: np.ndarray, distance_rad: float) -> np.ndarray:
    """R2 back along its assembly joint path until it moved ``distance`` (rad, largest joint)."""
    q_end = path[-1]
    right = path[::-1, 6:]
    moved = np.max(np.abs(right - right[0]), axis=1)
    k = int(np.searchsorted(moved, distance_rad)) + 1
    k = min(max(k, 2), right.shape[0])
    out = np.repeat(q_end[None], k, axis=0)
    out[:, 6:] = right[:k]
    return out
