"""The operation around an assembly plan: a list of phases with trajectories and gripper commands.

home -> grippers open -> transfer to the start of the assembly motion (optionally a straight
approach of both TCPs along their tool z: the "pick step") -> grippers close -> assembly motion ->
R2 (right) opens -> R2 retreats along a free direction of its fingers -> R1 carries the assembled
pair to its put-down pose (``put_down``) -> R2 returns home (``return``; where that order collides,
R2 returns first, or both move in one ``return``); R1 ends at the put-down pose, holding the pair.
The close and release commands are the plan's own gripper events (``AssemblyPlan.gripper_events``,
:func:`gripper_phases`; R2's "open" at the release becomes its release opening where the parts are
known); only opening both grippers at home is the operation's.

Transfers (``home``, ``transfer``, ``put_down``, ``return``) are routes of ruckig point-to-point
segments (straight lines in joint space, rest to rest; :mod:`twinfit_core.execution.routes`): the
first collision-free route is taken, else the operation is refused with "the <phase> motion
collides". Before that, the assembly path is shifted by whole turns per joint (same poses) into the
representation reachable from home (:func:`representation_near`).

What follows the release (the release pose itself, ``retreat``, ``put_down``, ``return``:
:data:`AFTER_RELEASE_PHASES`) is checked in the world after R2 let go: R1 carrying the assembled
pair with its gripper closed on B1, R2 open and empty. Given as an
:class:`~twinfit_core.execution.operation_end.OperationEnd` (``twinfit_core.pipeline.operation_end``),
the parts also decide R2's release opening, its retreat (the first of the fingers' free directions
whose straight TCP line is free, as far as the fingers need to clear the pair) and R1's put-down pose
(chosen for the pair's size: above the table, reachable, free; R1's home first where the pair hangs
clear of the table there). Given only as a checker (``collision_free_after_release``), R2 retreats
``retreat_distance_m`` back along its tool z and R1's put-down pose is its home. Where no straight
retreat is free, R2 retraces its own assembly joint path. A release pose in collision (R2's fingers
opened into the pair) is refused as "the release collides".

Every trajectory is in the 12-joint order [left 6 | right 6] on its own time base starting at 0;
phases follow each other, the next starting where the previous one ends.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.execution.operation_end import (
    PUT_DOWN_CLEARANCE_M,
    OperationEnd,
    RetreatMove,
    put_down_and_return,
    retreat_motion,
    tcp_line,
)
from twinfit_core.execution.path_timing import PathTiming, TimingConfig, parameterize_path
from twinfit_core.execution.routes import EdgeChecker, require_collision_free, transfer_route
from twinfit_core.execution.timing import Limits, TimedTrajectory
from twinfit_core.kinematics.ur5e import UR5E_LIMITS
from twinfit_core.plan import GripperEvent

PHASES = ("home", "open", "transfer", "approach", "close", "assembly", "release", "retreat", "put_down",
          "return")
AFTER_RELEASE_PHASES = ("retreat", "put_down", "return")
"""The phases that move after R2 let go: checked in the world after the release (R1 holding the pair)."""
#: one arm's home: upper arm tilted back 0.73 rad from the vertical, forearm level, tool down. The
#: bases face each other across the table (x = -/+0.45 m): each arm stays on its own side, clear of
#: the other arm and of the table in the default cell.
DEFAULT_HOME = (0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0)
KNUCKLE_OPEN = 0.0
KNUCKLE_CLOSED = 0.7929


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
    with open grippers). ``home``: 12 joint values [left | right]. ``retreat_distance_m``: R2's
    retreat at least this far (further where its fingers need it to clear the pair).
    ``put_down_clearance_m``: the assembled pair's lowest point this far above the table where R1
    puts it down."""

    home: tuple[float, ...] = DEFAULT_HOME + DEFAULT_HOME
    pick: str = "handover"
    approach_distance_m: float = 0.05
    retreat_distance_m: float = 0.05
    put_down_clearance_m: float = PUT_DOWN_CLEARANCE_M
    gripper_wait_s: float = 1.0
    open_position: float = KNUCKLE_OPEN
    closed_position: float = KNUCKLE_CLOSED
    cartesian_steps_per_m: float = 1000.0  # IK samples of straight TCP lines

    def __post_init__(self) -> None:
        if self.pick not in ("handover", "approach"):
            raise InputError(f"pick step must be 'handover' or 'approach', got {self.pick!r}")
        if len(self.home) != 12:
            raise InputError("home needs 12 joint values [left 6 | right 6]")
        for name in ("approach_distance_m", "retreat_distance_m", "put_down_clearance_m"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0.0:
                raise InputError(f"{name} must be a finite distance >= 0 m, got {value!r}")


OPERATION_PARAMETERS = ("home", "pick", "approach_distance_m", "retreat_distance_m", "put_down_clearance_m",
                        "gripper_wait_s")
"""The trajectory streamer's parameters that make its :class:`OperationConfig` (same names)."""
STREAMER_NODE = "trajectory_streamer"


def operation_config_from_parameters(values: Mapping[str, Any]) -> OperationConfig:
    """The :class:`OperationConfig` of the streamer's parameter values (:data:`OPERATION_PARAMETERS`;
    a missing one keeps its default). InputError with one line for a bad value."""
    fields: dict[str, Any] = {}
    try:
        for name in OPERATION_PARAMETERS:
            if name not in values:
                continue
            value = values[name]
            if name == "home":
                fields[name] = tuple(float(v) for v in value)
            elif name == "pick":
                fields[name] = str(value)
            else:
                fields[name] = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"operation parameter {name!r}: {exc}") from None
    return OperationConfig(**fields)


def load_node_parameters(path: str | Path, node: str = STREAMER_NODE) -> dict[str, Any]:
    """The ``ros__parameters`` of ``node`` in a ROS 2 parameter file (over those of ``/**``).
    InputError with one line when the file or the section cannot be read."""
    file = Path(path).expanduser()
    try:
        data = yaml.safe_load(file.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(f"cannot read the execution parameters {file}: {exc}") from None
    values: dict[str, Any] = {}
    found = False
    for key in ("/**", node, f"/{node}"):
        section = data.get(key) if isinstance(data, dict) else None
        params = section.get("ros__parameters") if isinstance(section, dict) else None
        if isinstance(params, dict):
            values.update(params)
            found = True
    if not found:
        raise InputError(f"the execution parameters {file} have no '{node}: ros__parameters:' section")
    return values


def load_operation_config(path: str | Path, node: str = STREAMER_NODE) -> OperationConfig:
    """The operation of a ROS 2 parameter file (``config/execution.yaml``), so the planner checks
    the operation the streamer will run (:func:`load_node_parameters`)."""
    return operation_config_from_parameters(load_node_parameters(path, node))


def build_operation(joint_path: np.ndarray, limits: Limits, *, start: np.ndarray | None = None,
                    config: OperationConfig | None = None, timing: TimingConfig | None = None,
                    cell: Any = None, collision_free: EdgeChecker | None = None,
                    gripper_events: Sequence[GripperEvent] | None = None,
                    collision_free_after_release: EdgeChecker | None = None,
                    after_release: OperationEnd | None = None) -> Operation:
    """Phases of the whole operation for an assembly motion ``joint_path`` (N, 12).

    ``start``: the arms' current joint vector (12,) (default: home). ``cell`` (a ``CellConfig``)
    is needed for the straight-line approach/retreat (IK); without it the retreat is a joint move
    of R2 back along the last part of its own assembly path. ``collision_free`` checks every
    transfer (dense samples of the trajectory, consecutive pairs). ``gripper_events``: the plan's
    (``AssemblyPlan.gripper_events``; default: both close at step 0, R2 opens at the last step with
    ``config``'s positions): the events at step 0 are the ``close`` phase, those at the last step
    the ``release`` phase (:func:`gripper_phases`).

    ``after_release`` (an :class:`OperationEnd`, ``twinfit_core.pipeline.operation_end``) decides and
    checks what follows the release -- the release pose itself (R2's fingers just opened around B2),
    the ``retreat``, the ``put_down`` and the ``return`` -- in the world after R2 let go: R1 holding
    the assembled pair, R2 open and empty (see the module doc). ``collision_free_after_release``:
    that world's checker alone (R1's put-down pose is then its home). Neither: those phases are
    checked with ``collision_free`` (no parts) and the operation notes "retreat/return checked
    without the parts"."""
    cfg = config or OperationConfig()
    path = np.asarray(joint_path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 12 or path.shape[0] < 1:
        raise InputError(f"assembly joint path must be (N, 12), got {path.shape}")
    if after_release is not None and collision_free_after_release is not None:
        raise InputError("give the world after the release once: after_release or collision_free_after_release")
    close_cmds, release_cmds = gripper_phases(gripper_events, path.shape[0], cfg)
    home = np.asarray(cfg.home, dtype=np.float64)
    q_now = home if start is None else np.asarray(start, dtype=np.float64).reshape(12)
    notes: list[str] = []
    lower, upper = _position_limits(cell)
    path, shifts = representation_near(path, representation_reference(home), (lower, upper))
    if np.any(shifts):
        joints = ", ".join(f"{j} by {shifts[j] / np.pi:+.0f} pi" for j in np.flatnonzero(shifts))
        notes.append(f"assembly path shifted by whole turns (same poses) into the representation of home: "
                     f"joints {joints}")
    phases: list[Phase] = []
    both_open = [GripperCommand("left", cfg.open_position), GripperCommand("right", cfg.open_position)]

    def transfer(name: str, qa: np.ndarray, qb: np.ndarray, checker: EdgeChecker | None = collision_free,
                 into: list[str] = notes, search_iterations: int | None = None) -> Phase:
        extra = {} if search_iterations is None else {"search_iterations": search_iterations}
        tr, route = transfer_route(name, qa, qb, limits, checker, home=home,
                                   output_dt=(timing or TimingConfig()).output_dt, notes=into, **extra)
        if route != "direct":
            into.append(f"{name}: route '{route}' (the direct joint line collides)")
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
        require_collision_free("approach", ap.trajectory, collision_free, notes)
        phases.append(Phase("approach", ap.trajectory))
    else:
        phases.append(transfer("transfer", home, q_start))
    phases.append(Phase("close", TimedTrajectory.hold(q_start), close_cmds, cfg.gripper_wait_s if close_cmds else 0.0))
    assembly = parameterize_path(path, limits, timing)
    phases.append(Phase("assembly", assembly.trajectory))
    q_end = path[-1]
    if after_release is not None and after_release.release_position is not None:
        # R2 opens as far as its part needs (the release opening), not wider into what lies beside it
        release_cmds = [GripperCommand(c.arm, after_release.release_position, c.time_s)
                        if c.arm == "right" and c.position <= cfg.open_position + 0.05 else c for c in release_cmds]
    phases.append(Phase("release", TimedTrajectory.hold(q_end), release_cmds, cfg.gripper_wait_s))
    checker = after_release.collision_free if after_release is not None else collision_free_after_release
    if checker is None:
        checker = collision_free
        if collision_free is not None:
            notes.append("retreat/return checked without the parts")
    else:
        # R2's fingers opened around B2 while R1 holds the pair: a contact here is a finding, not a detail
        if not bool(np.asarray(checker(q_end[None], q_end[None]), dtype=bool)[0]):
            raise TwinfitError("the release collides: with R2's gripper open and R1 holding the assembled pair, "
                               "the end of the assembly motion is in collision")
    moves = after_release.retreats if after_release is not None and after_release.retreats else (
        RetreatMove("back along its tool z", (0.0, 0.0, -1.0), cfg.retreat_distance_m),)
    retreat_path, rt = retreat_motion(path, cell, cfg.retreat_distance_m, cfg.cartesian_steps_per_m, limits,
                                      timing, checker, moves, notes)
    phases.append(Phase("retreat", rt.trajectory))
    phases += put_down_and_return(retreat_path[-1], home, after_release, (lower, upper), checker, transfer, notes)
    return Operation(phases, assembly, notes)


def gripper_phases(events: Sequence[GripperEvent] | None, waypoints: int, config: OperationConfig
                   ) -> tuple[list[GripperCommand], list[GripperCommand]]:
    """The ``close`` and ``release`` phases' commands from a plan's gripper events (step 0 / the
    last step). Events inside the motion, or a plan that does not open R2 at its end (the operation
    then retreats R2 along its tool z), are refused with an InputError."""
    last = waypoints - 1
    if events is None:
        events = [GripperEvent("left", config.closed_position, 0), GripperEvent("right", config.closed_position, 0),
                  GripperEvent("right", config.open_position, last)]
    close: list[GripperCommand] = []
    release: list[GripperCommand] = []
    for e in events:
        opening = e.position <= config.open_position + 0.05
        if e.step == last and (last > 0 or opening):  # a one-point motion: closing first, then opening
            release.append(GripperCommand(e.arm, e.position))
        elif e.step == 0:
            close.append(GripperCommand(e.arm, e.position))
        else:
            raise InputError(f"the plan's gripper event at step {e.step} lies inside the assembly motion: the "
                             f"operation executes gripper events only at its start (step 0) or end (step {last})")
    if not any(c.arm == "right" and c.position <= config.open_position + 0.05 for c in release):
        raise InputError("the plan must open the right gripper (R2) at the end of the assembly motion: the "
                         "operation retreats R2 from the assembled parts")
    return close, release


def _position_limits(cell: Any) -> tuple[np.ndarray, np.ndarray]:
    """Joint position range (12,) x 2 of both arms: the cell's, else the UR5e's."""
    if cell is not None:
        lower, upper = np.asarray(cell.limits.lower, dtype=np.float64), np.asarray(cell.limits.upper, dtype=np.float64)
    else:
        lower, upper = UR5E_LIMITS.lower, UR5E_LIMITS.upper
    return np.tile(lower, 2), np.tile(upper, 2)


#: per UR joint, the centre of the joint-value range reachable from home without sweeping through the
#: table or the arm itself (None: home's value): shoulder lift -pi/2 (upper arm up; (0, pi) points it
#: down into the table), wrist 2 at 0 (near +-pi the gripper folds onto the forearm)
SHEET_CENTRES: tuple[float | None, ...] = (None, -np.pi / 2, None, None, 0.0, None)


def representation_reference(home: np.ndarray) -> np.ndarray:
    """Joint values (12,) each plan's representation is brought nearest by :func:`build_operation`."""
    ref = np.array(home, dtype=np.float64).reshape(12)
    for base in (0, 6):
        for j, c in enumerate(SHEET_CENTRES):
            if c is not None:
                ref[base + j] = c
    return ref


def representation_near(path: np.ndarray, reference: np.ndarray,
                        limits: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``path`` (N, 12) with each joint column shifted by the whole number of turns (2 pi k, the same
    poses) that brings its first value nearest ``reference`` (12,) while the whole column stays within
    ``limits`` (lower, upper); returns (path, shifts (12,) in rad). A joint range narrower than 2 pi
    (the UR5e elbow) leaves nothing to choose. A plan's start with, e.g., a shoulder lift of +3.1 rad
    (= -3.18 rad) cannot be reached from a home at -2 rad without sweeping the upper arm through the
    table; its equivalent can."""
    lower, upper = limits
    out = np.array(path, dtype=np.float64)
    shifts = np.zeros(12)
    two_pi = 2.0 * np.pi
    for j in range(12):
        col = out[:, j]
        k_lo = int(np.ceil((lower[j] - col.min()) / two_pi - 1e-12))
        k_hi = int(np.floor((upper[j] - col.max()) / two_pi + 1e-12))
        if k_hi <= k_lo:
            continue
        ks = np.arange(k_lo, k_hi + 1)
        k = int(ks[np.argmin(np.abs(col[0] + two_pi * ks - reference[j]))])
        if k:
            shifts[j] = two_pi * k
            out[:, j] = col + shifts[j]
    return out, shifts


def tool_z_line(q: np.ndarray, cell: Any, distance: float, steps_per_m: float,
                 arms: tuple[str, ...]) -> np.ndarray:
    """Joint path (K, 12) moving the TCPs of ``arms`` along their own tool z by ``distance`` (m)
    from ``q``; the other arm stands still. IK branch and representation follow ``q``."""
    return tcp_line(q, cell, np.array([0.0, 0.0, 1.0]), distance, steps_per_m, arms)
