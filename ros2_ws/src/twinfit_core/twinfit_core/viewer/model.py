"""The scene and the timeline of ``twinfit view``, without any browser or web server.

:class:`ViewerModel` holds what the collision model knows of the cell -- the table and obstacles,
both UR5e and their Robotiq 2F-85 as the capsules of :mod:`twinfit_core.cell.geometry`, the two
parts (the plan's assembly meshes) -- and the plan's whole operation as the trajectory streamer
builds it (:func:`twinfit_core.execution.operation.build_operation`: home, open, transfer,
[approach], close, assembly, release, retreat, put_down, return). For a time ``t`` it gives the pose of
every body, the phase, and the clearance with the closest pair of bodies (:meth:`state`), for the
plan and, from a bag, for the executed joint states (:meth:`executed_state`).

Clearance is that of the collision world the streamer and the planner check each phase in: the
transfers (and the approach) with open, empty grippers; the close and the assembly motion with
both parts held and the grippers closed on them; the release, the retreat, the put-down and the
return with R1 holding the assembled pair and R2 open and empty. Part-part contact is not part of it (the tight
fit is the free-flying planner's). It is computed once at ``samples`` times spread evenly over
the operation (:meth:`compute_clearance`, a bounded cost) and is exact up to ``horizon``; a larger
value means "at least the horizon".

Bodies carry the names of the collision world (``left/forearm``, ``right/finger_left_pad``,
``table``, ``B1``), so its closest pair names them directly; a finger capsule exists twice
(``grip`` "open" and "closed", the two openings the model knows), one of them shown at a time.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.cell.config import ARMS, CellConfig
from twinfit_core.cell.geometry import Capsule, arm_capsules
from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.kinematics.ur5e import fk_frames
from twinfit_core.plan import AssemblyPlan
from twinfit_core.viewer.source import ExecutedMotion

DEFAULT_SAMPLES = 400
MAX_SAMPLES = 5000
DEFAULT_HORIZON_M = 0.3
#: the collision world each phase of the operation is checked in (see the module doc)
PHASE_WORLDS = {"home": "open", "open": "open", "transfer": "open", "approach": "open", "close": "holding",
                "assembly": "holding", "release": "released", "retreat": "released", "put_down": "released",
                "return": "released"}
HELD_PHASES = ("close", "assembly")
RELEASED_PHASES = ("release", "retreat", "put_down", "return")
KNUCKLE_HALF_CLOSED = 0.7929 / 2  # above: a gripper counts as closed


@dataclass(frozen=True)
class Body:
    """One shape of the scene. ``frame`` is the DH frame of ``arm`` it is fixed in (``local`` = pose
    of the shape in that frame; a capsule's centre with z along its axis), or -1 for the world
    (table, obstacles) and for parts (posed by :meth:`ViewerModel.state`)."""

    name: str
    kind: str  # "link", "gripper", "finger", "box", "part"
    arm: str | None
    frame: int
    local: np.ndarray
    radius: float = 0.0
    length: float = 0.0
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    grip: str = ""  # finger capsules: the "open" or "closed" variant

    @property
    def key(self) -> str:
        """Unique per body (a finger's name with its variant)."""
        return f"{self.name}@{self.grip}" if self.grip else self.name


@dataclass(frozen=True)
class PhaseSpan:
    name: str
    start: float
    end: float


@dataclass
class SceneState:
    """Everything posed at time ``t``: joint values, world DH frames ``(2, 7, 4, 4)`` of the arms,
    each gripper "open" or "closed", the parts' world poses and whether they are held yet."""

    t: float
    phase: str
    q: np.ndarray
    frames: np.ndarray
    grip: dict[str, str]
    parts: dict[str, np.ndarray]
    parts_held: bool
    clearance: float | None = None
    pair: tuple[str, str] | None = None


@dataclass
class ClearanceTrace:
    """Clearance (m, clipped at 0; values >= ``horizon`` are lower bounds) and the closest pair at
    ``times`` (s) of the planned operation."""

    times: np.ndarray
    distance: np.ndarray
    pairs: list[tuple[str, str] | None]
    horizon: float
    seconds: float = 0.0

    def at(self, t: float) -> tuple[float, tuple[str, str] | None]:
        """The sample nearest ``t``."""
        k = int(np.clip(np.searchsorted(self.times, t), 0, len(self.times) - 1))
        if k > 0 and abs(self.times[k - 1] - t) <= abs(self.times[k] - t):
            k -= 1
        return float(self.distance[k]), self.pairs[k]


@dataclass
class _Segment:
    name: str
    start: float
    duration: float
    time: np.ndarray
    positions: np.ndarray


@dataclass
class ViewerModel:
    """See the module doc. Build it with :meth:`build`."""

    plan: AssemblyPlan
    cell: CellConfig
    parts: dict[str, tuple[np.ndarray, np.ndarray]]
    segments: list[_Segment]
    grip_events: list[tuple[float, str, str]]  # (time, arm, "open"/"closed"), in time order
    openings: dict[str, dict[str, float]]  # arm -> grip -> opening (m)
    worlds: dict[str, Any]
    executed: ExecutedMotion | None = None
    notes: list[str] = field(default_factory=list)
    clearance: ClearanceTrace | None = None
    label: str = ""

    # ------------------------------------------------------------------ building
    @classmethod
    def build(cls, plan: AssemblyPlan, *, cell: CellConfig | None = None, assembly: Any = None,
              operation: Any = None, output_dt: float = 0.01, executed: ExecutedMotion | None = None,
              label: str = "", notes: list[str] | None = None) -> ViewerModel:
        """The model of ``plan`` in ``cell`` (default: the built-in cell, as the nodes use) with the
        meshes of ``assembly`` (default :func:`twinfit_core.pipeline.plan_assembly_parts`) and the
        streamer's ``operation`` (an ``OperationConfig``; default its defaults)."""
        from twinfit_core.cell.config import default_cell_config
        from twinfit_core.collision.world import CellCollisionWorld
        from twinfit_core.execution.assembly_check import holding_world
        from twinfit_core.execution.limits import cell_bounds
        from twinfit_core.execution.operation import OperationConfig, build_operation
        from twinfit_core.execution.path_timing import TimingConfig
        from twinfit_core.grasps import grip_opening
        from twinfit_core.pipeline import operation_end, plan_assembly_parts

        cell = cell or default_cell_config()
        assembly = assembly if assembly is not None else plan_assembly_parts(plan)
        static = (np.asarray(assembly.static.vertices, dtype=float), np.asarray(assembly.static.faces, dtype=np.int64))
        moving = (np.asarray(assembly.moving.vertices, dtype=float), np.asarray(assembly.moving.faces, dtype=np.int64))
        config = operation or OperationConfig()
        end = operation_end(cell, static, moving, plan.left_grasp, plan.right_grasp, plan.relative_path[-1], config)
        worlds = {
            "open": CellCollisionWorld(cell),
            "holding": holding_world(cell, static, moving, plan.left_grasp, plan.right_grasp),
            "released": end.world,
        }
        stroke = float(cell.gripper.stroke)
        openings = {"left": {"open": float(cell.gripper.default_opening),
                             "closed": grip_opening(static[0], plan.left_grasp, stroke)},
                    "right": {"open": float(cell.gripper.default_opening),
                              "closed": grip_opening(moving[0], plan.right_grasp, stroke)}}
        limits = cell_bounds(cell).motion
        timing = TimingConfig(output_dt=float(output_dt))
        notes = list(notes or [])
        try:
            op = build_operation(plan.joint_path, limits, config=config, timing=timing, cell=cell,
                                 collision_free=worlds["open"].check_edges, gripper_events=plan.gripper_events,
                                 after_release=end)
        except InputError:
            raise
        except TwinfitError as exc:
            notes.append(f"the trajectory streamer would refuse this plan ({exc}); its transfers are shown "
                         f"as straight joint moves")
            op = build_operation(plan.joint_path, limits, config=config, timing=timing, cell=cell,
                                 gripper_events=plan.gripper_events)
        segments: list[_Segment] = []
        events: list[tuple[float, str, str]] = []
        t = 0.0
        for phase in op.phases:
            tr = phase.trajectory
            segments.append(_Segment(phase.name, t, float(phase.duration), tr.time - tr.time[0], tr.positions))
            for cmd in phase.gripper:
                grip = "closed" if cmd.position > KNUCKLE_HALF_CLOSED else "open"
                events.append((t + float(cmd.time_s), cmd.arm, grip))
            t += float(phase.duration)
        notes += op.notes
        return cls(plan=plan, cell=cell, parts={"B1": static, "B2": moving}, segments=segments,
                   grip_events=sorted(events, key=lambda e: e[0]), openings=openings, worlds=worlds,
                   executed=executed, notes=notes, label=label)

    # ------------------------------------------------------------------ the timeline
    @property
    def planned_duration(self) -> float:
        return self.segments[-1].start + self.segments[-1].duration if self.segments else 0.0

    @property
    def duration(self) -> float:
        """Of the timeline: the planned operation, or longer if the executed one ran on after it."""
        if self.executed is None:
            return self.planned_duration
        offset = self.alignment()[-1] if self.alignment() else (0.0, 0.0)
        tail = self.executed.duration - offset[1]
        return max(self.planned_duration, offset[0] + tail)

    @property
    def phases(self) -> list[PhaseSpan]:
        return [PhaseSpan(s.name, s.start, s.start + s.duration) for s in self.segments]

    def _segment(self, t: float) -> _Segment:
        for s in self.segments:
            if t < s.start + s.duration:
                return s
        return self.segments[-1]

    def positions(self, t: float) -> tuple[np.ndarray, str]:
        """The planned 12 joint values at ``t`` (linear between the streamer's points) and the phase."""
        s = self._segment(t)
        local = float(np.clip(t - s.start, 0.0, s.time[-1]))
        if len(s.time) == 1:
            return s.positions[0].copy(), s.name
        k = int(np.clip(np.searchsorted(s.time, local, side="right") - 1, 0, len(s.time) - 2))
        w = (local - s.time[k]) / (s.time[k + 1] - s.time[k])
        return (1.0 - w) * s.positions[k] + w * s.positions[k + 1], s.name

    def grip_at(self, t: float) -> dict[str, str]:
        """Each gripper "open" or "closed" at ``t`` (open before the operation's first command)."""
        grip = {arm: "open" for arm in ARMS}
        for when, arm, state in self.grip_events:
            if when > t:
                break
            grip[arm] = state
        return grip

    def frames(self, q: np.ndarray) -> np.ndarray:
        """World DH frames ``(2, 7, 4, 4)`` of both arms at ``q`` (12,)."""
        q = np.asarray(q, dtype=float).reshape(12)
        return np.stack([self.cell.arm(arm).base_pose @ fk_frames(q[6 * a:6 * a + 6][None], self.cell.kinematics.params)[0]
                         for a, arm in enumerate(ARMS)])

    def _state(self, t: float, q: np.ndarray, phase: str, grip: dict[str, str]) -> SceneState:
        frames = self.frames(q)
        tcp = self.cell.tool.tool0_tcp
        held = phase in HELD_PHASES or phase in RELEASED_PHASES
        if not held:  # waiting to be handed over: where the plan starts them
            parts = {"B1": self.plan.static_pose, "B2": self.plan.moving_pose}
        else:
            b1 = frames[0, 6] @ tcp @ self.plan.left_grasp
            b2 = b1 @ self.plan.relative_path[-1] if phase in RELEASED_PHASES else frames[1, 6] @ tcp @ self.plan.right_grasp
            parts = {"B1": b1, "B2": b2}
        state = SceneState(t, phase, q, frames, grip, parts, held)
        if self.clearance is not None and len(self.clearance.times):
            state.clearance, state.pair = self.clearance.at(t)
        return state

    def state(self, t: float) -> SceneState:
        """The planned scene at ``t`` (clamped to the operation)."""
        t = float(np.clip(t, 0.0, self.planned_duration))
        q, phase = self.positions(t)
        return self._state(t, q, phase, self.grip_at(t))

    def executed_state(self, t: float) -> SceneState | None:
        """The executed scene at timeline time ``t`` (the bag's joint states at :meth:`executed_time`;
        the parts as planned), or None without a bag."""
        if self.executed is None:
            return None
        t = float(np.clip(t, 0.0, self.duration))
        te = self.executed_time(t)
        grip = self.grip_at(t)
        for arm in ARMS:
            k = self.executed.knuckle(arm, te)
            if k is not None:
                grip[arm] = "closed" if k > KNUCKLE_HALF_CLOSED else "open"
        return self._state(t, self.executed.positions(te), self.positions(t)[1], grip)

    def alignment(self) -> list[tuple[float, float]]:
        """``(planned start, executed start)`` of each phase that sends something (a motion or a
        gripper command), the executed one from the streamer's command groups in the bag; empty
        when they do not match the plan's phases one to one (then one offset: both start at 0)."""
        if self.executed is None:
            return []
        sending = [s.start for s in self.segments if s.duration > 0 and (len(s.time) > 1 or any(
            s.start <= e[0] < s.start + s.duration for e in self.grip_events))]
        starts = self.executed.command_times
        if len(starts) != len(sending):
            return []
        return [(float(a), float(b)) for a, b in zip(sending, starts, strict=True)]

    def executed_time(self, t: float) -> float:
        """The time of the execution shown at timeline time ``t``: phase by phase, each phase of the
        execution starting with the plan's (:meth:`alignment`), so the executed arms are compared
        with the planned ones in the same phase even when the streamer waited between phases."""
        pairs = self.alignment()
        if not pairs:
            return t
        k = max(int(np.searchsorted([a for a, _ in pairs], t, side="right")) - 1, 0)
        plan_start, exec_start = pairs[k]
        return exec_start + (t - plan_start)

    # ------------------------------------------------------------------ bodies and poses
    def bodies(self) -> list[Body]:
        """Every shape of the scene (both variants of each finger capsule)."""
        out: list[Body] = []
        t = self.cell.table
        out.append(Body("table", "box", None, -1, se3.make(np.eye(3), [0.0, 0.0, -t.height / 2]),
                        size=(t.size_x, t.size_y, t.height)))
        for ob in self.cell.obstacles:
            out.append(Body(f"obstacle/{ob.name}", "box", None, -1, ob.pose, size=tuple(ob.size)))
        tool = self.cell.tool.tool0_tcp
        stroke = float(self.cell.gripper.stroke)
        for arm in ARMS:
            for grip in ("open", "closed"):
                for c in arm_capsules(tool, self.openings[arm][grip], stroke=stroke):
                    finger = c.kind.startswith("finger")
                    if grip == "closed" and not finger:
                        continue
                    kind = "finger" if finger else ("gripper" if c.kind == "gripper" else "link")
                    out.append(Body(f"{arm}/{c.name}", kind, arm, c.frame, capsule_pose(c), c.radius, c.length,
                                    grip=grip if finger else ""))
        for name in self.parts:
            out.append(Body(name, "part", None, -1, np.eye(4)))
        return out

    def poses(self, state: SceneState, bodies: list[Body] | None = None) -> dict[str, tuple[np.ndarray, bool]]:
        """``key -> (world pose 4x4, visible)`` of every body in ``state``."""
        out: dict[str, tuple[np.ndarray, bool]] = {}
        for b in bodies if bodies is not None else self.bodies():
            if b.kind == "part":
                out[b.key] = (state.parts[b.name], True)
            elif b.arm is None:
                out[b.key] = (b.local, True)
            else:
                T = state.frames[ARMS.index(b.arm), b.frame] @ b.local
                out[b.key] = (T, not b.grip or b.grip == state.grip[b.arm])
        return out

    @staticmethod
    def pair_keys(pair: tuple[str, str] | None, state: SceneState) -> list[str]:
        """The body keys that a collision-world pair names in ``state`` ("B1+B2" is both parts; a
        finger its shown variant)."""
        keys: list[str] = []
        for name in pair or ():
            if name == "B1+B2":
                keys += ["B1", "B2"]
            elif "/finger_" in name:
                keys.append(f"{name}@{state.grip[name.split('/', 1)[0]]}")
            else:
                keys.append(name)
        return keys

    def relative_path_points(self, state: SceneState) -> np.ndarray:
        """B2's path in B1's frame, placed with B1 at ``state``: ``(N, 3)`` world points of B2's origin."""
        rel = self.plan.relative_path[:, :3, 3]
        return se3.transform_points(state.parts["B1"], rel)

    # ------------------------------------------------------------------ clearance
    def compute_clearance(self, samples: int = DEFAULT_SAMPLES, horizon: float = DEFAULT_HORIZON_M,
                          progress: Callable[[Mapping[str, Any]], None] | None = None,
                          batch: int = 40) -> ClearanceTrace:
        """Clearance and closest pair at ``samples`` times (at most :data:`MAX_SAMPLES`) spread evenly
        over the planned operation, each in its phase's collision world (see the module doc)."""
        import time

        n = int(samples)
        if not 2 <= n <= MAX_SAMPLES:
            raise InputError(f"clearance samples must be within 2..{MAX_SAMPLES}, got {samples}")
        h = float(horizon)
        if not (math.isfinite(h) and h > 0):
            raise InputError(f"clearance horizon must be a positive number of metres, got {horizon}")
        t0 = time.monotonic()
        times = np.linspace(0.0, self.planned_duration, n)
        qs, worlds = [], []
        for t in times:
            q, phase = self.positions(float(t))
            qs.append(q)
            worlds.append(PHASE_WORLDS.get(phase, "open"))
        Q = np.array(qs)
        distance = np.full(n, np.nan)
        pairs: list[tuple[str, str] | None] = [None] * n
        done = 0
        for name, world in self.worlds.items():
            idx = np.flatnonzero(np.array(worlds) == name)
            for s in range(0, len(idx), batch):
                sel = idx[s:s + batch]
                d, which = world.closest_pairs(Q[sel], h)
                distance[sel] = d
                for i, w in zip(sel, which, strict=True):
                    pairs[int(i)] = w
                done += len(sel)
                if progress is not None:
                    progress({"samples": done, "of": n})
        self.clearance = ClearanceTrace(times, distance, pairs, h, time.monotonic() - t0)
        return self.clearance


def capsule_pose(c: Capsule) -> np.ndarray:
    """Pose of a capsule in its frame: at its centre, z along ``p0 -> p1``."""
    p0, p1 = np.asarray(c.p0, dtype=float), np.asarray(c.p1, dtype=float)
    axis = p1 - p0
    n = float(np.linalg.norm(axis))
    if n < 1e-12:
        return se3.make(np.eye(3), (p0 + p1) / 2)
    z = axis / n
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return se3.make(np.stack([x, np.cross(z, x), z], axis=1), (p0 + p1) / 2)


def model_from_source(source: Any, *, cell_path: str | Path | None = None, execution_path: str | Path | None = None,
                      samples: int = DEFAULT_SAMPLES, horizon: float = DEFAULT_HORIZON_M,
                      progress: Callable[[Mapping[str, Any]], None] | None = None) -> ViewerModel:
    """A :class:`ViewerModel` of a :class:`~twinfit_core.viewer.source.ViewSource` with its clearance:
    the cell of ``cell_path`` (default the built-in cell) and the operation of the streamer's
    parameter file ``execution_path`` (default the repository's ``config/execution.yaml`` if found)."""
    from twinfit_core.cell.config import load_cell_config
    from twinfit_core.execution.operation import load_node_parameters, operation_config_from_parameters

    cell = load_cell_config(cell_path) if cell_path else None
    params_file = Path(execution_path) if execution_path else default_execution_path()
    operation, output_dt = None, 0.01
    if params_file is not None:
        values = load_node_parameters(params_file)
        operation = operation_config_from_parameters(values)
        output_dt = float(values.get("output_dt", output_dt))
    model = ViewerModel.build(source.plan, cell=cell, operation=operation, output_dt=output_dt,
                              executed=source.executed, label=source.label, notes=source.notes)
    model.compute_clearance(samples, horizon, progress)
    return model


def default_execution_path() -> Path | None:
    """``$TWINFIT_ROOT/config/execution.yaml``, else the repository's (found from this file), else None."""
    import os

    name = Path("config") / "execution.yaml"
    root = os.environ.get("TWINFIT_ROOT")
    candidates = [Path(root) / name] if root else []
    candidates += [p / name for p in Path(__file__).resolve().parents]
    return next((c for c in candidates if c.is_file()), None)
