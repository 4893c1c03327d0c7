"""The dual-arm assembly plan: what the ROS nodes, execution and bags consume.

An :class:`AssemblyPlan` is the result of :func:`twinfit_core.pipeline.plan_assembly`: the joint
path of both arms (one row per pose of the relative path, ``[left 6 | right 6]`` in rad), the
relative path itself, where the parts are at the start (the placement), the grasps, the metrics
of the placement search and the robotic-cell bounds of the assembly.

``plan_id`` is deterministic: the first 16 hex digits of a SHA-256 over the assembly name, the
algorithm, the objective, the seed and the bytes of the joint path, the relative path and the
static part's pose (see :func:`make_plan_id`). The same request on the same code gives the same
id; any change of the motion gives another one.

``gripper_events`` say what the grippers do during the assembly motion, by waypoint index
(``step``): by default both close on their parts at step 0 and R2 (right) opens at the last step
(:func:`default_gripper_events`). The operation (``twinfit_core.execution.operation``) executes
exactly these -- events at step 0 before the motion, at the last step after it -- and only adds
opening both grippers at home before the transfer (to receive the parts). A plan file without
gripper events reads back with the default events.

``cell`` records the cell the plan was planned in (:func:`twinfit_core.cell.choice.cell_record`:
its name or file, arm model, DH lengths, collision model, gripper, TCP, base distance). A plan file
without one (written before cells were recorded) reads back as planned in the default cell; a plan
built without one (e.g. from a ``Plan`` message, which carries none) has ``cell`` None and is not
checked. Where a plan is executed or checked against a cell, :func:`check_plan_cell` (or
``load(path, cell=...)``) refuses it in any other cell with a one-line InputError.

Files: ``.json`` (human-readable, lists of numbers) or ``.npz`` (anything else; numpy arrays and
one JSON string of the scalar fields, read with ``allow_pickle=False``). Both are written to a
temporary file in the target directory and renamed, so a reader never sees a half-written plan.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from twinfit_core.cell.choice import cell_mismatch, record_or_default
from twinfit_core.errors import InputError
from twinfit_core.fileio import atomic_write_bytes, to_jsonable

FORMAT = "twinfit-plan/1"
ARRAY_FIELDS = ("joint_path", "relative_path", "static_pose", "moving_pose", "left_grasp", "right_grasp")
SCALAR_FIELDS = ("plan_id", "assembly", "algorithm", "objective", "seed")
KNUCKLE_OPEN_RAD = 0.0
KNUCKLE_CLOSED_RAD = 0.7929  # robotiq_85_left_knuckle_joint closed (on a part it stops earlier)
METRIC_KEYS = ("makespan_deg", "makespan_s", "path_error_m", "path_error_bound_m", "trials", "valid",
               "success_rate", "planning_s", "waypoints")
CELL_BOUND_KEYS = ("base_distance", "parts_diameter", "cell_size", "cell_size_min", "single_side_deviation")


def make_plan_id(assembly: str, algorithm: str, objective: str, seed: int, joint_path: np.ndarray,
                 relative_path: np.ndarray, static_pose: np.ndarray) -> str:
    """16 hex digits of SHA-256 over the request and the motion (see the module doc)."""
    h = hashlib.sha256()
    h.update(f"{assembly}\0{algorithm}\0{objective}\0{int(seed)}\0".encode())
    for arr in (joint_path, relative_path, static_pose):
        h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class GripperEvent:
    """A gripper command during the assembly motion: ``arm`` ("left"/"right") moves its knuckle to
    ``position`` (rad, 0 open .. ~0.79 closed) at waypoint ``step`` (0 .. N) of the joint path."""

    arm: str
    position: float
    step: int

    def __post_init__(self) -> None:
        if self.arm not in ("left", "right"):
            raise InputError(f"gripper event arm must be 'left' or 'right', got {self.arm!r}")
        pos = float(self.position)
        if not (math.isfinite(pos) and -1e-9 <= pos <= 0.81):
            raise InputError(f"gripper event position must be a knuckle angle in [0, 0.81] rad, got {self.position}")
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "step", int(self.step))

    def to_dict(self) -> dict[str, Any]:
        return {"arm": self.arm, "position": self.position, "step": self.step}


def default_gripper_events(waypoints: int) -> list[GripperEvent]:
    """Both grippers close on their parts at step 0; R2 (right, the moving part) opens at the end."""
    last = max(int(waypoints) - 1, 0)
    return [GripperEvent("left", KNUCKLE_CLOSED_RAD, 0), GripperEvent("right", KNUCKLE_CLOSED_RAD, 0),
            GripperEvent("right", KNUCKLE_OPEN_RAD, last)]


def _gripper_events(raw: Any, waypoints: int) -> list[GripperEvent]:
    if raw is None:
        return default_gripper_events(waypoints)
    try:
        events = [e if isinstance(e, GripperEvent) else GripperEvent(str(e["arm"]), float(e["position"]),
                                                                      int(e["step"])) for e in raw]
    except (TypeError, KeyError, ValueError) as exc:
        raise InputError(f"plan gripper_events must be a list of {{arm, position, step}}: {exc}") from None
    for e in events:
        if not 0 <= e.step < waypoints:
            raise InputError(f"gripper event step {e.step} is outside the joint path (0..{waypoints - 1})")
    return sorted(events, key=lambda e: e.step)


@dataclass
class AssemblyPlan:
    """A complete plan. Poses are 4x4 (m); ``left_grasp`` = B1 in the left TCP frame,
    ``right_grasp`` = B2 in the right TCP frame; ``static_pose``/``moving_pose`` = world poses of
    B1/B2 at step 0. An empty ``plan_id`` is filled by :func:`make_plan_id`."""

    plan_id: str
    assembly: str
    algorithm: str
    objective: str
    joint_path: np.ndarray
    relative_path: np.ndarray
    static_pose: np.ndarray
    moving_pose: np.ndarray
    left_grasp: np.ndarray
    right_grasp: np.ndarray
    metrics: dict[str, float] = field(default_factory=dict)
    cell_bounds: dict[str, float] = field(default_factory=dict)
    seed: int = 0
    gripper_events: list[GripperEvent] | None = None  # None = default_gripper_events(waypoints)
    cell: dict[str, Any] | None = None  # cell_record of the cell planned in; None = not recorded

    def __post_init__(self) -> None:
        for name in ARRAY_FIELDS:
            setattr(self, name, np.array(getattr(self, name), dtype=np.float64))
        jp, rp = self.joint_path, self.relative_path
        if jp.ndim != 2 or jp.shape[1] != 12 or jp.shape[0] < 1:
            raise InputError(f"plan joint_path must be (N+1, 12), got {jp.shape}")
        if rp.shape != (jp.shape[0], 4, 4):
            raise InputError(f"plan relative_path must be ({jp.shape[0]}, 4, 4) like the joint path, "
                             f"got {rp.shape}")
        for name in ("static_pose", "moving_pose", "left_grasp", "right_grasp"):
            if getattr(self, name).shape != (4, 4):
                raise InputError(f"plan {name} must be a 4x4 pose, got {getattr(self, name).shape}")
        if not (np.all(np.isfinite(jp)) and np.all(np.isfinite(rp))):
            raise InputError("plan joint_path/relative_path contain NaN or inf")
        self.seed = int(self.seed)
        self.gripper_events = _gripper_events(self.gripper_events, jp.shape[0])
        self.metrics = {str(k): _scalar(v) for k, v in dict(self.metrics).items()}
        self.cell_bounds = {str(k): _scalar(v) for k, v in dict(self.cell_bounds).items()}
        if self.cell is not None:
            if not isinstance(self.cell, dict):
                raise InputError(f"plan cell must be a mapping (the cell's record), got {type(self.cell).__name__}")
            self.cell = dict(to_jsonable(self.cell))
        if not self.plan_id:
            self.plan_id = make_plan_id(self.assembly, self.algorithm, self.objective, self.seed,
                                        jp, rp, self.static_pose)

    @property
    def waypoints(self) -> int:
        return int(self.joint_path.shape[0])

    @property
    def left_path(self) -> np.ndarray:
        return self.joint_path[:, :6]

    @property
    def right_path(self) -> np.ndarray:
        return self.joint_path[:, 6:]

    # --- dict / file forms -------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: arrays as nested lists, metrics and bounds as plain numbers."""
        d: dict[str, Any] = {"format": FORMAT}
        for name in SCALAR_FIELDS:
            d[name] = getattr(self, name)
        for name in ARRAY_FIELDS:
            d[name] = getattr(self, name).tolist()
        d["metrics"] = dict(self.metrics)
        d["cell_bounds"] = dict(self.cell_bounds)
        d["gripper_events"] = [e.to_dict() for e in self.gripper_events or []]
        if self.cell is not None:
            d["cell"] = dict(self.cell)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AssemblyPlan:
        """The plan of :meth:`to_dict`'s form; one without a cell is the default cell's."""
        if not isinstance(d, dict):
            raise InputError("a plan must be a JSON object / mapping")
        fmt = d.get("format", FORMAT)
        if fmt != FORMAT:
            raise InputError(f"unknown plan format {fmt!r} (expected {FORMAT!r})")
        missing = [k for k in (*SCALAR_FIELDS, *ARRAY_FIELDS) if k not in d]
        if missing:
            raise InputError(f"plan is missing field(s): {', '.join(missing)}")
        try:
            arrays = {k: np.asarray(d[k], dtype=np.float64) for k in ARRAY_FIELDS}
        except (TypeError, ValueError) as exc:
            raise InputError(f"plan arrays are not numeric: {exc}") from None
        return cls(plan_id=str(d["plan_id"]), assembly=str(d["assembly"]), algorithm=str(d["algorithm"]),
                   objective=str(d["objective"]), seed=int(d["seed"]),
                   metrics=dict(d.get("metrics") or {}), cell_bounds=dict(d.get("cell_bounds") or {}),
                   gripper_events=d.get("gripper_events"), cell=record_or_default(d.get("cell")), **arrays)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write atomically (temp file + rename): ``.json`` as JSON, otherwise ``.npz``."""
        path = Path(path)
        if path.suffix.lower() == ".json":
            data = json.dumps(to_jsonable(self.to_dict()), indent=1).encode()
        else:
            meta = {k: getattr(self, k) for k in SCALAR_FIELDS}
            meta.update(format=FORMAT, metrics=self.metrics, cell_bounds=self.cell_bounds,
                        gripper_events=[e.to_dict() for e in self.gripper_events or []])
            if self.cell is not None:
                meta["cell"] = self.cell
            buf = io.BytesIO()
            np.savez_compressed(buf, meta=np.array(json.dumps(to_jsonable(meta))),
                                **{k: getattr(self, k) for k in ARRAY_FIELDS})
            data = buf.getvalue()
        atomic_write_bytes(path, data)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str], cell: Any = None) -> AssemblyPlan:
        """Read a plan written by :meth:`save`; any damaged or foreign file raises InputError, and so,
        with ``cell`` (a ``CellConfig``), does a plan planned in another cell (:func:`check_plan_cell`)."""
        plan = cls._read(Path(path))
        if cell is not None:
            check_plan_cell(plan, cell, where=str(path))
        return plan

    @classmethod
    def _read(cls, path: Path) -> AssemblyPlan:
        if not path.is_file():
            raise InputError(f"plan file {path} does not exist")
        try:
            if path.suffix.lower() == ".json":
                return cls.from_dict(json.loads(path.read_text()))
            with np.load(path, allow_pickle=False) as z:
                if "meta" not in z.files:
                    raise InputError(f"{path} is not a twinfit plan (no 'meta' entry)")
                d = json.loads(str(z["meta"][()]))
                for k in ARRAY_FIELDS:
                    if k not in z.files:
                        raise InputError(f"{path} is not a complete twinfit plan (no '{k}')")
                    d[k] = z[k]
            return cls.from_dict(d)
        except InputError as exc:
            raise InputError(f"{path}: {exc}") from None
        except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, UnicodeDecodeError) as exc:
            raise InputError(f"{path} is not a readable twinfit plan (truncated or damaged file: "
                             f"{type(exc).__name__}: {exc})") from None


def check_plan_cell(plan: AssemblyPlan, cell: Any, where: str = "") -> None:
    """Refuse (one-line InputError) ``plan`` in ``cell`` when it was planned in another cell: its
    joint path would put the parts elsewhere (another arm model or tool) or was checked against other
    collisions (:func:`twinfit_core.cell.choice.cell_mismatch`). A plan without a recorded cell
    (``cell`` None: not known, e.g. from a message) is not checked."""
    if plan.cell is None:
        return
    why = cell_mismatch(plan.cell, cell)
    if why:
        name = plan.cell.get("name", "default")
        raise InputError(f"{where + ': ' if where else ''}plan {plan.plan_id} was {why}: plan it again in this "
                         f"cell, or use the cell it was planned in (--cell {name})")


def _scalar(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    return v


