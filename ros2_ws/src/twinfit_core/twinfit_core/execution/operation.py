"""The operation around an assembly plan: a list of phases with trajectories and gripper commands.

home -> grippers open -> transfer to the start of the assembly motion (optionally a straight
approach of both TCPs along their tool z: the "pick step") -> grippers close -> assembly motion ->
R2 (right) opens -> R2 retreats along its tool z -> both arms home. The close and release commands
are the plan's own gripper events (``AssemblyPlan.gripper_events``, :func:`gripper_phases`); only
opening both grippers at home is the operation's.

Transfers (``home``, ``transfer``, ``return``) are routes of ruckig point-to-point segments
(straight lines in joint space, rest to rest). With a collision checker, :func:`transfer_route` tries
the routes of :func:`route_candidates` in their documented order (direct, one arm at a time, via
ready poses), then a seeded joint-space route search (:func:`search_route`), and takes the first whose
sampled trajectory is collision-free; if none is, the operation is refused with "the <phase> motion
collides". Before that, the assembly path is shifted by whole turns per joint (same poses) into the
representation reachable from home (:func:`representation_near`). Where R2's straight tool-z retreat
passes a singularity or collides, R2 retraces its own assembly joint path instead.

What follows the release (the release pose itself, ``retreat``, ``return``) is checked in the world
after R2 let go, given as ``collision_free_after_release``: R1 carrying the assembled pair with its
gripper closed on B1, R2 open and empty (``twinfit_core.pipeline.after_release_world``). A release
pose in collision there (R2's fingers opened into B2) is refused as "the release collides".

Every trajectory is in the 12-joint order [left 6 | right 6] on its own time base starting at 0;
phases follow each other, the next starting where the previous one ends.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.execution.timing import (
    Limits,
    PathTiming,
    TimedTrajectory,
    TimingConfig,
    concatenate,
    parameterize_path,
    point_to_point,
)
from twinfit_core.plan import GripperEvent

PHASES = ("home", "open", "transfer", "approach", "close", "assembly", "release", "retreat", "return")
#: one arm's home: upper arm tilted back 0.73 rad from the vertical, forearm level, tool down. The
#: bases face each other across the table (x = -/+0.45 m): each arm stays on its own side (in the
#: default cell >= 0.43 m between any bodies of the two arms, >= 0.10 m above the table).
DEFAULT_HOME = (0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0)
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


OPERATION_PARAMETERS = ("home", "pick", "approach_distance_m", "retreat_distance_m", "gripper_wait_s")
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
    import yaml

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
                    cell=None, collision_free: EdgeChecker | None = None,
                    gripper_events: Sequence[GripperEvent] | None = None,
                    collision_free_after_release: EdgeChecker | None = None) -> Operation:
    """Phases of the whole operation for an assembly motion ``joint_path`` (N, 12).

    ``start``: the arms' current joint vector (12,) (default: home). ``cell`` (a ``CellConfig``)
    is needed for the straight-line approach/retreat (IK); without it the retreat is a joint move
    of R2 back along the last part of its own assembly path. ``collision_free`` checks every
    transfer (dense samples of the trajectory, consecutive pairs). ``gripper_events``: the plan's
    (``AssemblyPlan.gripper_events``; default: both close at step 0, R2 opens at the last step with
    ``config``'s positions): the events at step 0 are the ``close`` phase, those at the last step
    the ``release`` phase (:func:`gripper_phases`).

    ``collision_free_after_release`` checks what follows the release -- the release pose itself
    (R2's fingers just opened around B2), the ``retreat`` and the ``return`` -- in the world after
    R2 let go: R1 holding the assembled pair, R2 open and empty
    (``twinfit_core.pipeline.after_release_world``). None: those phases are checked with
    ``collision_free`` (no parts) and the operation notes "retreat/return checked without the parts"."""
    cfg = config or OperationConfig()
    path = np.asarray(joint_path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 12 or path.shape[0] < 1:
        raise InputError(f"assembly joint path must be (N, 12), got {path.shape}")
    close_cmds, release_cmds = gripper_phases(gripper_events, path.shape[0], cfg)
    home = np.asarray(cfg.home, dtype=np.float64)
    q_now = home if start is None else np.asarray(start, dtype=np.float64).reshape(12)
    notes: list[str] = []
    path, shifts = representation_near(path, representation_reference(home), _position_limits(cell))
    if np.any(shifts):
        joints = ", ".join(f"{j} by {shifts[j] / np.pi:+.0f} pi" for j in np.flatnonzero(shifts))
        notes.append(f"assembly path shifted by whole turns (same poses) into the representation of home: "
                     f"joints {joints}")
    phases: list[Phase] = []
    both_open = [GripperCommand("left", cfg.open_position), GripperCommand("right", cfg.open_position)]

    def transfer(name: str, qa: np.ndarray, qb: np.ndarray, checker: EdgeChecker | None = collision_free) -> Phase:
        tr, route = transfer_route(name, qa, qb, limits, checker, home=home,
                                   output_dt=(timing or TimingConfig()).output_dt, notes=notes)
        if route != "direct":
            notes.append(f"{name}: route '{route}' (the direct joint line collides)")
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
    phases.append(Phase("close", TimedTrajectory.hold(q_start), close_cmds, cfg.gripper_wait_s if close_cmds else 0.0))
    assembly = parameterize_path(path, limits, timing)
    phases.append(Phase("assembly", assembly.trajectory))
    q_end = path[-1]
    phases.append(Phase("release", TimedTrajectory.hold(q_end), release_cmds, cfg.gripper_wait_s))
    after_release = collision_free_after_release
    if after_release is None:
        after_release = collision_free
        if collision_free is not None:
            notes.append("retreat/return checked without the parts")
    else:
        # R2's fingers opened around B2 while R1 holds the pair: a contact here is a finding, not a detail
        if not bool(np.asarray(after_release(q_end[None], q_end[None]), dtype=bool)[0]):
            raise TwinfitError("the release collides: with R2's gripper open and R1 holding the assembled pair, "
                               "the end of the assembly motion is in collision")
    if cell is not None:
        # R2's TCP straight back along its tool z; where that line passes a singularity or collides,
        # R2 retraces its own assembly joint path instead (the way its gripper came in)
        try:
            retreat_path = tool_z_line(q_end, cell, -cfg.retreat_distance_m, cfg.cartesian_steps_per_m,
                                        arms=("right",))
            rt = parameterize_path(retreat_path, limits, timing)
            _check_collisions("retreat", rt.trajectory, after_release, notes)
        except TwinfitError as exc:
            retreat_path = _reverse_right_tcp(path, cell, cfg.retreat_distance_m)
            rt = parameterize_path(retreat_path, limits, timing)
            _check_collisions("retreat", rt.trajectory, after_release, notes)
            notes.append(f"retreat: R2 back along its own assembly joint path ({exc})")
    else:
        retreat_path = _reverse_right(path, cfg.retreat_distance_m)
        notes.append("retreat: R2 back along its own assembly joint path (no cell config for IK)")
        rt = parameterize_path(retreat_path, limits, timing)
        _check_collisions("retreat", rt.trajectory, after_release, notes)
    phases.append(Phase("retreat", rt.trajectory))
    phases.append(transfer("return", retreat_path[-1], home, after_release))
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


def _position_limits(cell) -> tuple[np.ndarray, np.ndarray]:
    """Joint position range (12,) x 2 of both arms: the cell's, else the UR5e's."""
    if cell is not None:
        lower, upper = np.asarray(cell.limits.lower, dtype=np.float64), np.asarray(cell.limits.upper, dtype=np.float64)
    else:
        from twinfit_core.kinematics.ur5e import UR5E_LIMITS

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


def folded_like_home(q_arm: np.ndarray, home_arm: np.ndarray) -> tuple[float, float]:
    """Shoulder lift and elbow (rad) of one arm folded like at home, on the elbow side of ``q_arm``:
    home's own (lift, elbow), or its mirror ``(-pi - lift, -elbow)`` when the elbow signs differ (the
    same upper arm and forearm as home turned by pi in pan); the lift is shifted by a multiple of
    2 pi (same pose) to the one nearest ``q_arm``'s."""
    lift, elbow = float(home_arm[1]), float(home_arm[2])
    if elbow * float(q_arm[2]) < 0.0:
        lift, elbow = -np.pi - lift, -elbow
    lift += 2.0 * np.pi * round((float(q_arm[1]) - lift) / (2.0 * np.pi))
    if abs(lift) > 2.0 * np.pi:  # stay within the UR5e's +-2 pi
        lift -= np.sign(lift) * 2.0 * np.pi
    return lift, elbow


def ready_pose(q: np.ndarray, home: np.ndarray, keep: tuple[int, ...] = (0, 3, 4, 5)) -> np.ndarray:
    """Home (12,) with each arm's joints ``keep`` (indices 0..5) taken from ``q`` and the shoulder
    lift and elbow folded like at home on ``q``'s elbow side (:func:`folded_like_home`). Default: the
    arm turned (pan, wrists) as at ``q`` but folded -- the way into and out of a working pose;
    ``keep=(0,)``: home turned to the pan of ``q``."""
    r = np.array(home, dtype=np.float64).reshape(12)
    q = np.asarray(q, dtype=np.float64).reshape(12)
    for base in (0, 6):
        r[base + 1], r[base + 2] = folded_like_home(q[base:base + 6], r[base:base + 6])
        for j in keep:
            r[base + j] = q[base + j]
    return r


def _mix(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    return np.concatenate([left[:6], right[6:]])


#: ready poses tried by :func:`route_candidates`: (label, joints kept from the working end)
READY_KINDS = (("ready", (0, 3, 4, 5)), ("turned home", (0,)))


def route_candidates(qa: np.ndarray, qb: np.ndarray, home: np.ndarray) -> list[tuple[str, list[np.ndarray]]]:
    """Joint-space routes ``qa -> ... -> qb`` (name, waypoints incl. both ends), in the order tried:

    1. ``direct``: both arms together along the straight joint line;
    2. ``left first`` / ``right first``: one arm moves while the other waits, then the other;
    3. through an intermediate pose ``r``, for each of :data:`READY_KINDS` (``ready``: the pan and
       wrists of the working end with home's shoulder lift and elbow; ``turned home``: home with the
       working end's pan) and each end (the goal's, i.e. turn folded then reach out, then the
       start's, i.e. fold then turn; skipped where ``r`` equals an end, as for home itself), in this
       order: both arms ``qa -> r -> qb``; both to ``r``, then one arm to ``qb`` (left, then right
       first); one arm to ``r``, the other, then both to ``qb`` (left, right first); one arm all the
       way ``qa -> r -> qb``, then the other (left, right first).

    Every leg is a straight joint line. Consecutive duplicate waypoints are dropped and routes with
    the same waypoints appear once (the first name is kept).
    """
    qa = np.asarray(qa, dtype=np.float64).reshape(12)
    qb = np.asarray(qb, dtype=np.float64).reshape(12)
    out: list[tuple[str, list[np.ndarray]]] = [
        ("direct", [qa, qb]),
        ("left first", [qa, _mix(qb, qa), qb]),
        ("right first", [qa, _mix(qa, qb), qb]),
    ]
    for kind, keep in READY_KINDS:
        for end, q_end in (("goal", qb), ("start", qa)):
            r = ready_pose(q_end, home, keep)
            if min(np.max(np.abs(r - qa)), np.max(np.abs(r - qb))) < 1e-9:
                continue
            label = f"{kind} of the {end}"
            out += [
                (f"via {label}", [qa, r, qb]),
                (f"via {label}, then left first", [qa, r, _mix(qb, r), qb]),
                (f"via {label}, then right first", [qa, r, _mix(r, qb), qb]),
                (f"left first to {label}, then both", [qa, _mix(r, qa), r, qb]),
                (f"right first to {label}, then both", [qa, _mix(qa, r), r, qb]),
                (f"left first via {label}", [qa, _mix(r, qa), _mix(qb, qa), _mix(qb, r), qb]),
                (f"right first via {label}", [qa, _mix(qa, r), _mix(qa, qb), _mix(r, qb), qb]),
            ]
    seen: set[bytes] = set()
    unique: list[tuple[str, list[np.ndarray]]] = []
    for name, waypoints in out:
        kept = [waypoints[0]]
        for w in waypoints[1:]:
            if np.max(np.abs(w - kept[-1])) > 1e-9:
                kept.append(w)
        key = np.round(np.array(kept), 9).tobytes()
        if key not in seen:
            seen.add(key)
            unique.append((name, kept))
    return unique


def search_route(qa: np.ndarray, qb: np.ndarray, collision_free: EdgeChecker, *, iterations: int = 400,
                 step_rad: float = 0.6, seed: int = 0, lower: np.ndarray | None = None,
                 upper: np.ndarray | None = None, widen_rad: float = 1.0) -> list[np.ndarray] | None:
    """Waypoints ``qa -> ... -> qb`` (12-joint, straight collision-free legs) found by a seeded
    bidirectional RRT (RRT-connect) in joint space, then shortcut greedily; None if no route within
    ``iterations``. Samples are drawn from the box around both ends widened by 1 rad, within the UR5e
    joint range (default) or ``lower``/``upper`` (12,). Deterministic for a given seed."""
    from twinfit_core.kinematics.ur5e import UR5E_LIMITS

    lo = np.tile(UR5E_LIMITS.lower, 2) if lower is None else np.asarray(lower, dtype=np.float64)
    hi = np.tile(UR5E_LIMITS.upper, 2) if upper is None else np.asarray(upper, dtype=np.float64)
    box_lo = np.maximum(np.minimum(qa, qb) - widen_rad, lo)
    box_hi = np.minimum(np.maximum(qa, qb) + widen_rad, hi)
    rng = np.random.default_rng(seed)

    def free(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.asarray(collision_free(np.atleast_2d(a), np.atleast_2d(b)), dtype=bool)

    nodes = [np.empty((iterations * 2 + 2, 12)), np.empty((iterations * 2 + 2, 12))]
    parent = [np.full(iterations * 2 + 2, -1), np.full(iterations * 2 + 2, -1)]
    count = [1, 1]
    nodes[0][0], nodes[1][0] = qa, qb

    def extend(t: int, target: np.ndarray) -> tuple[int, bool]:
        """One step of tree ``t`` toward ``target``: (index of the new node or -1, reached)."""
        dist = np.linalg.norm(nodes[t][:count[t]] - target, axis=1)
        i = int(np.argmin(dist))
        d = target - nodes[t][i]
        n = float(np.max(np.abs(d)))
        reached = n <= step_rad
        q_new = target if reached else nodes[t][i] + d * (step_rad / n)
        if not free(nodes[t][i], q_new)[0]:
            return -1, False
        k = count[t]
        nodes[t][k], parent[t][k] = q_new, i
        count[t] += 1
        return k, reached

    def branch(t: int, k: int) -> list[np.ndarray]:
        out = []
        while k >= 0:
            out.append(nodes[t][k].copy())
            k = int(parent[t][k])
        return out

    for it in range(iterations):
        t = it % 2
        q_rand = nodes[1 - t][0] if rng.random() < 0.1 else rng.uniform(box_lo, box_hi)
        k, _ = extend(t, q_rand)
        if k < 0:
            continue
        while True:  # connect the other tree to the new node
            j, reached = extend(1 - t, nodes[t][k])
            if j < 0:
                break
            if reached:  # node j of tree 1 - t equals node k of tree t
                k_a, k_b = (k, j) if t == 0 else (j, k)
                return _shortcut(branch(0, k_a)[::-1] + branch(1, k_b)[1:], free)
    return None


def _shortcut(path: list[np.ndarray], free: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> list[np.ndarray]:
    """From each kept waypoint, jump to the farthest later one joined by a free straight leg."""
    out = [path[0]]
    i = 0
    while i < len(path) - 1:
        later = np.array(path[i + 1:])
        ok = free(np.repeat(path[i][None], len(later), axis=0), later)
        i = i + 1 + int(np.flatnonzero(ok).max()) if ok.any() else i + 1
        out.append(path[i])
    return out


def transfer_route(name: str, qa: np.ndarray, qb: np.ndarray, limits: Limits,
                   collision_free: EdgeChecker | None, *, home: np.ndarray | None = None,
                   output_dt: float = 0.01, notes: list[str] | None = None,
                   search_iterations: int = 400) -> tuple[TimedTrajectory, str]:
    """The first collision-free route of :func:`route_candidates` from ``qa`` to ``qb`` as one
    trajectory (ruckig point-to-point segments joined at rest) and the route's name.

    Without ``collision_free`` the direct line is returned unchecked. A route is first screened by
    checking its straight legs, then its sampled trajectory is checked exactly like a single
    transfer. When none is free, a seeded route search (:func:`search_route`, ``search_iterations``;
    0 = off) is the last resort. Raises ``TwinfitError("the <name> motion collides ...")`` when no
    route is free."""
    qa = np.asarray(qa, dtype=np.float64).reshape(12)
    qb = np.asarray(qb, dtype=np.float64).reshape(12)
    h = qa if home is None else np.asarray(home, dtype=np.float64).reshape(12)
    if np.max(np.abs(qb - qa)) < 1e-12:
        return TimedTrajectory.hold(qa), "direct"
    if collision_free is None:
        tr = point_to_point(qa, qb, limits, output_dt=output_dt)
        _check_collisions(name, tr, None, notes if notes is not None else [])
        return tr, "direct"
    ends = np.array([qa, qb])
    ends_free = np.asarray(collision_free(ends, ends), dtype=bool)
    if not np.all(ends_free):
        where = "start" if not ends_free[0] else "goal"
        raise TwinfitError(f"the {name} motion collides: its {where} configuration is in collision")
    candidates = route_candidates(qa, qb, h)
    for route, waypoints in candidates:
        tr = _route_trajectory(name, waypoints, limits, collision_free, output_dt)
        if tr is not None:
            return tr, route
    if search_iterations > 0:
        waypoints = search_route(qa, qb, collision_free, iterations=search_iterations, seed=0)
        if waypoints is not None:
            tr = _route_trajectory(name, waypoints, limits, collision_free, output_dt)
            if tr is not None:
                return tr, f"searched ({len(waypoints) - 1} legs)"
    raise TwinfitError(f"the {name} motion collides: none of {len(candidates)} joint-space routes "
                       f"(direct, one arm at a time, via ready poses) is collision-free"
                       + (f", nor a route search of {search_iterations} iterations" if search_iterations else ""))


def _route_trajectory(name: str, waypoints: list[np.ndarray], limits: Limits, collision_free: EdgeChecker,
                      output_dt: float) -> TimedTrajectory | None:
    """Point-to-point segments through ``waypoints`` joined at rest, or None if a leg or the
    sampled trajectory collides."""
    starts, ends = np.array(waypoints[:-1]), np.array(waypoints[1:])
    if not np.all(np.asarray(collision_free(starts, ends), dtype=bool)):
        return None
    tr = concatenate([point_to_point(a, b, limits, output_dt=output_dt) for a, b in zip(starts, ends, strict=True)])
    try:
        _check_collisions(name, tr, collision_free, [])
    except TwinfitError:
        return None
    return tr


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


def _reverse_right_tcp(path: np.ndarray, cell, distance_m: float) -> np.ndarray:
    """R2 back along its assembly joint path (R1 still at the end) until its TCP is ``distance_m``
    from where it ended (or the whole path back)."""
    from twinfit_core.kinematics.ur5e import fk

    right = path[::-1, 6:]
    tcp = fk(right, tool=cell.tool.tool0_tcp)[:, :3, 3]
    moved = np.linalg.norm(tcp - tcp[0], axis=1)
    k = int(np.argmax(moved >= distance_m)) + 1 if np.any(moved >= distance_m) else right.shape[0]
    k = min(max(k, 2), right.shape[0])
    out = np.repeat(path[-1][None], k, axis=0)
    out[:, 6:] = right[:k]
    return out
