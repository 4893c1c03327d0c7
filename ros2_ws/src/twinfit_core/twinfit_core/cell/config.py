"""The dual-arm cell configuration (``config/cell.yaml``): typed, frozen, validated on load.

Frames (REP 103, metres, radians):

- ``world``: z up, origin at the centre of the table's top surface.
- ``<arm>.base_xyz`` / ``base_rpy`` give the pose of the arm's ``base`` frame in ``world``: the UR
  controller's *Base* coordinates = DH frame 0 = the frame in which ``kinematics.ur5e.fk`` works.
  In the URDF, ``<prefix>base_link`` is this frame turned by pi about z (the UR description's
  convention: ``base_link`` is REP-103 aligned, ``base`` and ``base_link_inertia`` are turned by pi).
- ``tool.tcp_xyz`` / ``tcp_rpy``: pose of the TCP (between the fingertips) in ``tool0`` (= flange,
  DH frame 6), ``T_tool0_tcp``.
- rpy angles are URDF's fixed-axis roll-pitch-yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

Arm model and collision model (both optional in the YAML; absent = the UR5e + 2F-85 cell):

- ``kinematics``: ``model`` (a name recorded with plans) and the standard-DH lengths ``d1 a2 a3 d4 d5
  d6`` (m) that :func:`~twinfit_core.kinematics.ur5e.fk` / ``ik`` take, plus ``shoulder_offset`` /
  ``elbow_offset``, the physical offsets of the upper-arm and forearm tubes along the parallel joint
  axes that place the capsule model (:mod:`twinfit_core.cell.geometry`). Both arms are the same model.
- ``collision_model``: ``full`` (arms, grippers, parts, table, obstacles) or ``arms_only`` (the arm
  links only, the published simulation's model: no gripper, part, table or obstacle contact counts).
- ``tool.gripper``: ``robotiq_2f85`` or ``none`` (no gripper bodies: the part is held at the TCP).
  ``tool.part_d6`` (registry name -> m) and ``tool.part_d6_clearance`` (m) place the TCP per
  assembly on the tool axis (:func:`twinfit_core.cell.choice.cell_for_assembly`); ``tcp_xyz`` is
  the TCP without an assembly.

Default layout: the two bases face each other across the table at distance ``base_distance`` along
world x (left at ``-B/2``, right at ``+B/2``), each arm's ``base_link`` x-axis pointing at the table
centre, so at q = 0 each arm stretches towards the other.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from twinfit_core import se3
from twinfit_core.cell.geometry import ELBOW_OFFSET, SHOULDER_OFFSET
from twinfit_core.errors import InputError
from twinfit_core.kinematics.ur5e import UR5E, JointLimits, URParams, fk

Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]

ARMS: tuple[str, str] = ("left", "right")
DEFAULT_BASE_DISTANCE = 0.9  # m
DEFAULT_TABLE_HEIGHT = 0.75  # m (top surface above the floor)
COLLISION_MODELS: tuple[str, str] = ("full", "arms_only")
"""``full``: arms, grippers, parts, table, obstacles; ``arms_only``: the arm links only."""
PLACEMENT_ROTATIONS: tuple[str, str] = ("tilt_spin", "euler")
"""The placement search's rotation samplers a cell may choose (``placement_rotations``)."""
GRIPPERS: tuple[str, str] = ("robotiq_2f85", "none")
"""Tool bodies: the Robotiq 2F-85 capsules, or none (the part held at the TCP, nothing between)."""
DH_NAMES: tuple[str, ...] = ("d1", "a2", "a3", "d4", "d5", "d6")


def rpy_matrix(rpy: Vec3 | NDArray[np.float64]) -> NDArray[np.float64]:
    """URDF roll-pitch-yaw (fixed axes x, y, z): ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    r, p, y = (float(v) for v in rpy)
    return se3.rot_z(y) @ se3.rot_y(p) @ se3.rot_x(r)


def pose_from_xyz_rpy(xyz: Vec3, rpy: Vec3) -> NDArray[np.float64]:
    return se3.make(rpy_matrix(rpy), np.asarray(xyz, dtype=float))


@dataclass(frozen=True)
class ArmMount:
    """Where one arm stands: pose of its ``base`` frame (DH frame 0) in ``world``."""

    base_xyz: Vec3
    base_rpy: Vec3

    @property
    def base_pose(self) -> NDArray[np.float64]:
        """``T_world_base`` (4x4): the frame ``fk``/``ik`` of the arm are expressed in."""
        return pose_from_xyz_rpy(self.base_xyz, self.base_rpy)

    @property
    def base_link_pose(self) -> NDArray[np.float64]:
        """``T_world_base_link`` = ``T_world_base @ Rz(pi)`` (UR description convention)."""
        return self.base_pose @ se3.make(se3.rot_z(math.pi), np.zeros(3))


@dataclass(frozen=True)
class TableConfig:
    """A solid table block: top surface at world z = 0, centred on the world origin."""

    size_x: float = 1.6
    size_y: float = 1.0
    height: float = DEFAULT_TABLE_HEIGHT


@dataclass(frozen=True)
class KinematicsConfig:
    """The arms' model: a name, the standard-DH lengths of ``kinematics.ur5e`` and the two tube
    offsets that place the capsule model (defaults: the UR5e)."""

    model: str = "ur5e"
    params: URParams = UR5E
    shoulder_offset: float = SHOULDER_OFFSET  # m, upper-arm tube plane along the joint-2 axis
    elbow_offset: float = ELBOW_OFFSET  # m, forearm tube plane along the joint-3 axis


@dataclass(frozen=True)
class ToolConfig:
    """Flange (``tool0``) -> TCP: Robotiq 2F-85 + coupling, TCP between the fingertips.

    ``gripper="none"``: no gripper bodies, the part is held at the TCP. ``part_d6`` (pairs
    ``(registry name, d6)``, m) and ``part_d6_clearance`` (m): the TCP per assembly on the tool axis,
    ``d6 - kinematics.d6`` beyond the flange (:func:`twinfit_core.cell.choice.cell_for_assembly`)."""

    tcp_xyz: Vec3 = (0.0, 0.0, 0.16)
    tcp_rpy: Vec3 = (0.0, 0.0, 0.0)
    gripper: str = "robotiq_2f85"
    part_d6: tuple[tuple[str, float], ...] = ()
    part_d6_clearance: float | None = None

    @property
    def tool0_tcp(self) -> NDArray[np.float64]:
        return pose_from_xyz_rpy(self.tcp_xyz, self.tcp_rpy)

    @property
    def has_gripper(self) -> bool:
        return self.gripper != "none"


@dataclass(frozen=True)
class GripperConfig:
    """Robotiq 2F-85: opening between the finger pads, 0 (closed) to ``stroke`` (open)."""

    stroke: float = 0.085
    default_opening: float = 0.085
    knuckle_closed_rad: float = 0.7929  # robotiq_85_left_knuckle_joint at opening 0

    def knuckle_angle(self, opening: float) -> float:
        """``robotiq_85_left_knuckle_joint`` position for an opening (linear approximation)."""
        return self.knuckle_closed_rad * (1.0 - float(opening) / self.stroke)


@dataclass(frozen=True)
class JointLimitsConfig:
    """Per-joint limits of one UR5e (same for both arms), order shoulder_pan ... wrist_3."""

    lower: Vec6 = (-2 * math.pi, -2 * math.pi, -math.pi, -2 * math.pi, -2 * math.pi, -2 * math.pi)
    upper: Vec6 = (2 * math.pi, 2 * math.pi, math.pi, 2 * math.pi, 2 * math.pi, 2 * math.pi)
    velocity: Vec6 = (math.pi,) * 6  # rad/s (180 deg/s, joint_limits.yaml)
    acceleration: Vec6 = (5.0,) * 6  # rad/s^2 (UR MoveIt config's conservative value)
    jerk: Vec6 = (50.0,) * 6  # rad/s^3 (not published; a conservative choice)

    def to_joint_limits(self) -> JointLimits:
        """The kinematics module's :class:`JointLimits` (position, velocity, acceleration)."""
        return JointLimits(lower=np.array(self.lower), upper=np.array(self.upper),
                           velocity=np.array(self.velocity), acceleration=np.array(self.acceleration))


@dataclass(frozen=True)
class BoxObstacle:
    """A box in the cell: ``size`` (full edge lengths) centred at ``xyz`` turned by ``rpy``."""

    name: str
    size: Vec3
    xyz: Vec3
    rpy: Vec3 = (0.0, 0.0, 0.0)

    @property
    def pose(self) -> NDArray[np.float64]:
        return pose_from_xyz_rpy(self.xyz, self.rpy)


@dataclass(frozen=True)
class CellConfig:
    left: ArmMount
    right: ArmMount
    table: TableConfig = field(default_factory=TableConfig)
    tool: ToolConfig = field(default_factory=ToolConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)
    limits: JointLimitsConfig = field(default_factory=JointLimitsConfig)
    safety_margin: float = 0.01  # m: minimum clearance between bodies
    obstacles: tuple[BoxObstacle, ...] = ()
    kinematics: KinematicsConfig = field(default_factory=KinematicsConfig)
    collision_model: str = "full"
    placement_rotations: str = "tilt_spin"
    """How the placement search turns the sampled part (:class:`~twinfit_core.pathwise.region.PlacementRegion`):
    ``tilt_spin`` uniform on SO(3), ``euler`` three uniform Euler angles (the published reference code's)."""
    name: str = field(default="", compare=False, repr=False)
    """What plans and records call the cell: ``default``, ``paper`` or its file ('' when built
    otherwise). Not part of its content: cells of the same content are equal whatever their names."""

    def __post_init__(self) -> None:
        if self.collision_model not in COLLISION_MODELS:
            raise InputError(f"collision_model must be one of {', '.join(COLLISION_MODELS)}, "
                             f"got {self.collision_model!r}")
        if self.placement_rotations not in PLACEMENT_ROTATIONS:
            raise InputError(f"placement_rotations must be one of {', '.join(PLACEMENT_ROTATIONS)}, "
                             f"got {self.placement_rotations!r}")

    def arm(self, name: str) -> ArmMount:
        if name not in ARMS:
            raise InputError(f"arm must be 'left' or 'right', got {name!r}")
        return self.left if name == "left" else self.right

    @property
    def base_distance(self) -> float:
        """B: distance between the two arms' base origins (m)."""
        return float(np.linalg.norm(np.subtract(self.left.base_xyz, self.right.base_xyz)))


def arm_params(cell: Any) -> URParams:
    """The DH lengths fk/ik of ``cell``'s arms take: its ``kinematics`` where it has one (a
    :class:`CellConfig`), else the UR5e's (a cell-like object without an arm model, or None)."""
    kinematics = getattr(cell, "kinematics", None)
    return getattr(kinematics, "params", UR5E)


def tcp_poses(cell: Any, arm: str, q: Any) -> NDArray[np.float64]:
    """World poses (K, 4, 4) of ``arm``'s TCP at joint vectors ``q`` (K, 6) or (6,) in ``cell``:
    ``T_world_base @ fk(q, arm model) @ T_tool0_tcp`` with the cell's own arm model and tool."""
    mount = cell.left if arm == "left" else cell.right
    return mount.base_pose @ fk(np.atleast_2d(np.asarray(q, dtype=float)), arm_params(cell),
                                tool=cell.tool.tool0_tcp)


def default_cell_config(base_distance: float = DEFAULT_BASE_DISTANCE,
                        table_height: float = DEFAULT_TABLE_HEIGHT) -> CellConfig:
    """The built-in cell: two UR5e facing each other across the table at ``base_distance``."""
    b = _positive(base_distance, "base_distance")
    h = _positive(table_height, "table.height")
    return CellConfig(
        left=ArmMount(base_xyz=(-b / 2, 0.0, 0.0), base_rpy=(0.0, 0.0, math.pi)),
        right=ArmMount(base_xyz=(b / 2, 0.0, 0.0), base_rpy=(0.0, 0.0, 0.0)),
        table=TableConfig(height=h),
        name="default",
    )


# ----------------------------------------------------------------------------- YAML
def cell_config_to_dict(config: CellConfig) -> dict[str, Any]:
    """Plain-data form (what ``config/cell.yaml`` holds)."""

    def arm(a: ArmMount) -> dict[str, Any]:
        return {"base_xyz": list(a.base_xyz), "base_rpy": list(a.base_rpy)}

    lim = config.limits
    k = config.kinematics
    tool: dict[str, Any] = {"tcp_xyz": list(config.tool.tcp_xyz), "tcp_rpy": list(config.tool.tcp_rpy)}
    if config.tool.gripper != ToolConfig.gripper:
        tool["gripper"] = config.tool.gripper
    if config.tool.part_d6:
        tool["part_d6"] = dict(config.tool.part_d6)
    if config.tool.part_d6_clearance is not None:
        tool["part_d6_clearance"] = config.tool.part_d6_clearance
    return {
        "kinematics": {"model": k.model, **{n: getattr(k.params, n) for n in DH_NAMES},
                       "shoulder_offset": k.shoulder_offset, "elbow_offset": k.elbow_offset},
        "collision_model": config.collision_model,
        "placement_rotations": config.placement_rotations,
        "arms": {"left": arm(config.left), "right": arm(config.right)},
        "table": {"size_x": config.table.size_x, "size_y": config.table.size_y,
                  "height": config.table.height},
        "tool": tool,
        "gripper": {"stroke": config.gripper.stroke, "default_opening": config.gripper.default_opening,
                    "knuckle_closed_rad": config.gripper.knuckle_closed_rad},
        "joint_limits": {"lower": list(lim.lower), "upper": list(lim.upper), "velocity": list(lim.velocity),
                         "acceleration": list(lim.acceleration), "jerk": list(lim.jerk)},
        "safety_margin": config.safety_margin,
        "obstacles": [{"name": o.name, "size": list(o.size), "xyz": list(o.xyz), "rpy": list(o.rpy)}
                      for o in config.obstacles],
    }


def write_cell_config(config: CellConfig, path: str | Path) -> Path:
    """Write ``config`` as YAML (temp file + rename: never a half-written file)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    text = (f"# twinfit cell: two {config.kinematics.model} arms across a table. SI units (m, rad).\n"
            "# Frames: world z up at the table-top centre; arms.<arm>.base_* = pose of the arm's 'base'\n"
            "# frame (DH frame 0; base_link = base turned by pi about z); rpy = URDF Rz(y) Ry(p) Rx(r);\n"
            "# tool.tcp_* = TCP in tool0 (flange).\n")
    text += yaml.safe_dump(cell_config_to_dict(config), sort_keys=False, default_flow_style=None)
    tmp.write_text(text)
    tmp.replace(path)
    return path


def load_cell_config(path: str | Path) -> CellConfig:
    """Read and validate a cell YAML; bad content raises a one-line :class:`InputError`."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise InputError(f"cannot read cell config {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise InputError(f"cell config {path} is not valid YAML: {str(exc).splitlines()[0]}") from None
    try:
        return replace(cell_config_from_dict(data), name=str(path))
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def cell_config_from_dict(data: Any) -> CellConfig:
    """Validate plain data (the YAML's content) into a :class:`CellConfig`."""
    root = _mapping(data, "<top level>")
    arms = _mapping(_key(root, "arms", ""), "arms")
    mounts = {}
    for name in ARMS:
        a = _mapping(_key(arms, name, "arms."), f"arms.{name}")
        mounts[name] = ArmMount(base_xyz=_vec(_key(a, "base_xyz", f"arms.{name}."), 3, f"arms.{name}.base_xyz"),
                                base_rpy=_vec(_key(a, "base_rpy", f"arms.{name}."), 3, f"arms.{name}.base_rpy"))
    if np.linalg.norm(np.subtract(mounts["left"].base_xyz, mounts["right"].base_xyz)) < 1e-6:
        raise InputError("arms.left.base_xyz and arms.right.base_xyz coincide: the base distance B must be > 0")
    t = _mapping(_key(root, "table", ""), "table")
    table = TableConfig(size_x=_positive(_key(t, "size_x", "table."), "table.size_x"),
                        size_y=_positive(_key(t, "size_y", "table."), "table.size_y"),
                        height=_positive(_key(t, "height", "table."), "table.height"))
    kinematics = _kinematics(root.get("kinematics"))
    tool = _tool(_mapping(_key(root, "tool", ""), "tool"))
    g = _mapping(_key(root, "gripper", ""), "gripper")
    stroke = _positive(_key(g, "stroke", "gripper."), "gripper.stroke")
    opening = _float(_key(g, "default_opening", "gripper."), "gripper.default_opening")
    if not 0.0 <= opening <= stroke:
        raise InputError(f"gripper.default_opening must be within [0, stroke={stroke}] m, got {opening}")
    gripper = GripperConfig(stroke=stroke, default_opening=opening,
                            knuckle_closed_rad=_positive(_key(g, "knuckle_closed_rad", "gripper."),
                                                         "gripper.knuckle_closed_rad"))
    j = _mapping(_key(root, "joint_limits", ""), "joint_limits")
    lower = _vec(_key(j, "lower", "joint_limits."), 6, "joint_limits.lower")
    upper = _vec(_key(j, "upper", "joint_limits."), 6, "joint_limits.upper")
    for i, (lo, hi) in enumerate(zip(lower, upper, strict=True)):
        if not lo < hi:
            raise InputError(f"joint_limits.lower[{i}]={lo} must be below joint_limits.upper[{i}]={hi}")
    limits = JointLimitsConfig(
        lower=lower, upper=upper,
        velocity=_positive_vec(_key(j, "velocity", "joint_limits."), "joint_limits.velocity"),
        acceleration=_positive_vec(_key(j, "acceleration", "joint_limits."), "joint_limits.acceleration"),
        jerk=_positive_vec(_key(j, "jerk", "joint_limits."), "joint_limits.jerk"))
    margin = _float(_key(root, "safety_margin", ""), "safety_margin")
    if margin < 0:
        raise InputError(f"safety_margin must be >= 0 m, got {margin}")
    raw_obstacles = root.get("obstacles", []) or []
    if not isinstance(raw_obstacles, list):
        raise InputError(f"obstacles must be a list of boxes, got {type(raw_obstacles).__name__}")
    obstacles = []
    for i, item in enumerate(raw_obstacles):
        where = f"obstacles[{i}]"
        o = _mapping(item, where)
        name = _key(o, "name", f"{where}.")
        if not isinstance(name, str) or not name or name in {"table", *[ob.name for ob in obstacles]}:
            raise InputError(f"{where}.name must be a unique non-empty string (not 'table'), got {name!r}")
        size = _vec(_key(o, "size", f"{where}."), 3, f"{where}.size")
        if min(size) <= 0:
            raise InputError(f"{where}.size must be positive edge lengths (m), got {list(size)}")
        obstacles.append(BoxObstacle(name=name, size=size, xyz=_vec(_key(o, "xyz", f"{where}."), 3, f"{where}.xyz"),
                                     rpy=_vec(o.get("rpy", [0.0, 0.0, 0.0]), 3, f"{where}.rpy")))
    return CellConfig(left=mounts["left"], right=mounts["right"], table=table, tool=tool, gripper=gripper,
                      limits=limits, safety_margin=margin, obstacles=tuple(obstacles), kinematics=kinematics,
                      collision_model=root.get("collision_model", "full"),  # both checked by CellConfig
                      placement_rotations=root.get("placement_rotations", "tilt_spin"))


def _kinematics(raw: Any) -> KinematicsConfig:
    """The ``kinematics`` block (absent: the UR5e). d1, d4, d5, d6 > 0 and a2, a3 < 0 (UR convention:
    the arm stretches along -x of its base at q = 0); the tube offsets >= 0."""
    if raw is None:
        return KinematicsConfig()
    k = _mapping(raw, "kinematics")
    model = _key(k, "model", "kinematics.")
    if not isinstance(model, str) or not model.strip():
        raise InputError(f"kinematics.model must be a non-empty name, got {model!r}")
    dh = {}
    for name in DH_NAMES:
        value = _float(_key(k, name, "kinematics."), f"kinematics.{name}")
        if name in ("a2", "a3") and value >= 0:
            raise InputError(f"kinematics.{name} must be < 0 m (UR convention), got {value}")
        if name not in ("a2", "a3") and value <= 0:
            raise InputError(f"kinematics.{name} must be > 0 m, got {value}")
        dh[name] = value
    offsets = {}
    for name, default in (("shoulder_offset", SHOULDER_OFFSET), ("elbow_offset", ELBOW_OFFSET)):
        offsets[name] = _float(k.get(name, default), f"kinematics.{name}")
        if offsets[name] < 0:
            raise InputError(f"kinematics.{name} must be >= 0 m, got {offsets[name]}")
    unknown = sorted(set(k) - {"model", *DH_NAMES, *offsets})
    if unknown:
        raise InputError(f"kinematics: unknown key(s) {', '.join(unknown)} (expected model, "
                         f"{', '.join(DH_NAMES)}, shoulder_offset, elbow_offset)")
    return KinematicsConfig(model=model.strip(), params=URParams(**dh), **offsets)


def _tool(tl: Mapping[str, Any]) -> ToolConfig:
    gripper = tl.get("gripper", ToolConfig.gripper)
    if gripper not in GRIPPERS:
        raise InputError(f"tool.gripper must be one of {', '.join(GRIPPERS)}, got {gripper!r}")
    raw_d6 = tl.get("part_d6", {}) or {}
    if not isinstance(raw_d6, Mapping):
        raise InputError(f"tool.part_d6 must map assembly names to d6 (m), got {type(raw_d6).__name__}")
    part_d6 = tuple((str(name), _positive(v, f"tool.part_d6.{name}")) for name, v in raw_d6.items())
    clearance = tl.get("part_d6_clearance")
    if clearance is not None:
        clearance = _float(clearance, "tool.part_d6_clearance")
        if clearance < 0:
            raise InputError(f"tool.part_d6_clearance must be >= 0 m, got {clearance}")
    return ToolConfig(tcp_xyz=_vec(_key(tl, "tcp_xyz", "tool."), 3, "tool.tcp_xyz"),
                      tcp_rpy=_vec(_key(tl, "tcp_rpy", "tool."), 3, "tool.tcp_rpy"),
                      gripper=gripper, part_d6=part_d6, part_d6_clearance=clearance)


# ----------------------------------------------------------------------------- validation helpers
def _mapping(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise InputError(f"{where} must be a mapping, got {type(value).__name__}")
    return value


def _key(m: Mapping[str, Any], key: str, prefix: str) -> Any:
    if key not in m:
        raise InputError(f"missing key '{prefix}{key}'")
    return m[key]


def _float(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{where} must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise InputError(f"{where} must be finite, got {value!r}")
    return x


def _positive(value: Any, where: str) -> float:
    x = _float(value, where)
    if x <= 0:
        raise InputError(f"{where} must be > 0, got {x}")
    return x


def _vec(value: Any, n: int, where: str) -> Any:
    if not isinstance(value, list | tuple) or len(value) != n:
        raise InputError(f"{where} must be a list of {n} numbers, got {value!r}")
    return tuple(_float(v, f"{where}[{i}]") for i, v in enumerate(value))


def _positive_vec(value: Any, where: str) -> Any:
    v = _vec(value, 6, where)
    for i, x in enumerate(v):
        if x <= 0:
            raise InputError(f"{where}[{i}] must be > 0, got {x}")
    return v
