"""Two-part assemblies: the parts, the static part's pose and the moving part's poses.

All poses are 4x4 mesh poses in one world frame (``p_world = R p_mesh + t``). Planning works in
RELATIVE poses ``q = inv(static_pose) @ moving_pose`` (the moving part in the static part's mesh
frame): :attr:`Assembly.q_start` (assembled) and :attr:`Assembly.q_goal` (disassembled).

Dataset folders (``0.obj`` static, ``1.obj`` moving, ``properties.json`` with ``q1``,
``q2_start``, ``q2_end`` as ``x, y, z, a, b, c``, ``R = Rx(c) Ry(b) Rz(a)``) load with
:func:`load_dataset_assembly`; without ``properties.json`` the meshes are taken as placed
assembled (as CAD exports them) and the goal is :func:`default_goal`. The dataset's root, folders and scales (mesh units -> metres) are the
assembly registry's (:mod:`twinfit_core.datasets`), re-exported here.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twinfit_core import se3
from twinfit_core.datasets import DATASET_ASSEMBLIES, DATASET_SCALES, datasets_root
from twinfit_core.errors import InputError
from twinfit_core.freeflying.geometry.meshes import MeshLimits, Part, load_part

FloatArray = NDArray[np.float64]

__all__ = ["DATASET_ASSEMBLIES", "DATASET_SCALES", "Assembly", "check_assembled", "datasets_root",
           "default_goal", "load_dataset_assembly"]

GOAL_MARGIN = 0.5  # of the two parts' bounding radii, between their bounding spheres at the default goal


@dataclass(frozen=True, eq=False)
class Assembly:
    """A static and a moving part with the static pose, assembled and disassembled moving poses."""

    name: str
    static: Part
    moving: Part
    static_pose: FloatArray
    assembled_pose: FloatArray
    goal_pose: FloatArray
    scale: float = 1.0
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def q_start(self) -> FloatArray:
        """Assembled pose of the moving part relative to the static part."""
        return se3.inverse(self.static_pose) @ self.assembled_pose

    @property
    def q_goal(self) -> FloatArray:
        """Disassembled goal pose of the moving part relative to the static part."""
        return se3.inverse(self.static_pose) @ self.goal_pose


def _centre_radius(part: Part, pose: FloatArray) -> tuple[FloatArray, float]:
    """Centre and radius of a sphere holding ``part`` at ``pose`` (its bounding box's)."""
    lo, hi = part.vertices.min(axis=0), part.vertices.max(axis=0)
    centre = pose[:3, :3] @ (0.5 * (lo + hi)) + pose[:3, 3]
    return centre, 0.5 * float(np.linalg.norm(hi - lo))


def default_goal(static: Part, moving: Part, static_pose: FloatArray, assembled_pose: FloatArray) -> FloatArray:
    """A disassembled goal pose of the moving part: the assembled pose translated, away from the
    static part's centre (up, +z, when the centres meet), until the two bounding spheres are
    apart by :data:`GOAL_MARGIN` of their radii; the planner finds the way out from there."""
    c_s, r_s = _centre_radius(static, static_pose)
    c_m, r_m = _centre_radius(moving, assembled_pose)
    away = c_m - c_s
    offset = float(np.linalg.norm(away))
    u = away / offset if offset > 1e-9 * (r_s + r_m) else np.array([0.0, 0.0, 1.0])
    goal = np.array(assembled_pose, dtype=float, copy=True)
    reach = r_s + r_m
    goal[:3, 3] += u * max((1.0 + GOAL_MARGIN) * reach - offset, GOAL_MARGIN * reach)
    return goal


def _pose6(props: dict[str, Any], key: str, where: Path) -> FloatArray:
    if key not in props:
        raise InputError(f"{where}: missing '{key}' (x, y, z, a, b, c)")
    raw = props[key]
    ok = isinstance(raw, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in raw)
    v = np.asarray(raw, dtype=float) if ok else None
    if v is None or v.shape != (6,) or not np.all(np.isfinite(v)):
        raise InputError(f"{where}: '{key}' must be six finite numbers x, y, z, a, b, c")
    return se3.from_xyz_euler_zyx(v)


def load_dataset_assembly(directory: str | Path, scale: float | None = None,
                          limits: MeshLimits | None = None) -> Assembly:
    """Load ``0.obj``, ``1.obj`` and ``properties.json`` from ``directory``.

    Without ``properties.json`` both parts stay where their meshes put them (assembled) and the
    goal is :func:`default_goal`; ``metadata["assumed"]`` says so. ``scale`` multiplies meshes and translations (default 1.0: the meshes' own units); use
    ``DATASET_SCALES[name]`` for the registry's metres. ``limits``: what the meshes may
    cost (default :data:`~twinfit_core.freeflying.geometry.meshes.DEFAULT_MESH_LIMITS`).
    """
    d = Path(directory)
    if not d.is_dir():
        raise InputError(f"assembly folder {d} does not exist")
    props_path = d / "properties.json"
    if not props_path.exists():
        return _assembled_as_placed(d, scale, limits)
    try:
        props = json.loads(props_path.read_text())
    except FileNotFoundError:
        raise InputError(f"{props_path} not found (needs q1, q2_start, q2_end)") from None
    except (OSError, ValueError) as exc:  # JSONDecodeError, UnicodeDecodeError
        raise InputError(f"cannot read {props_path}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    if not isinstance(props, dict):
        raise InputError(f"{props_path}: expected a JSON object with q1, q2_start, q2_end")
    s = 1.0 if scale is None else float(scale)
    if not (np.isfinite(s) and s > 0):
        raise InputError(f"scale must be a positive number, got {scale}")
    poses = []
    for key in ("q1", "q2_start", "q2_end"):
        T = _pose6(props, key, props_path)
        T[:3, 3] *= s
        poses.append(T)
    static = load_part(d / "0.obj", scale=s, name=f"{d.name}/0", limits=limits)
    moving = load_part(d / "1.obj", scale=s, name=f"{d.name}/1", limits=limits)
    return Assembly(name=d.name, static=static, moving=moving, static_pose=poses[0],
                    assembled_pose=poses[1], goal_pose=poses[2], scale=s,
                    metadata={"source": str(d)})


def _assembled_as_placed(d: Path, scale: float | None, limits: MeshLimits | None) -> Assembly:
    """A folder of two meshes in their assembled placement, the goal :func:`default_goal`."""
    s = 1.0 if scale is None else float(scale)
    if not (np.isfinite(s) and s > 0):
        raise InputError(f"scale must be a positive number, got {scale}")
    static = load_part(d / "0.obj", scale=s, name=f"{d.name}/0", limits=limits)
    moving = load_part(d / "1.obj", scale=s, name=f"{d.name}/1", limits=limits)
    eye = np.eye(4)
    goal = default_goal(static, moving, eye, eye)
    note = (f"no properties.json: the parts are taken as assembled where their meshes are, and the goal "
            f"{float(np.linalg.norm(goal[:3, 3])):.4g} away along "
            f"({', '.join(f'{x:.3f}' for x in goal[:3, 3] / np.linalg.norm(goal[:3, 3]))})")
    return Assembly(name=d.name, static=static, moving=moving, static_pose=eye, assembled_pose=eye.copy(),
                    goal_pose=goal, scale=s, metadata={"source": str(d), "assumed": note})


def check_assembled(engine: Any, q_start: FloatArray, max_depth: float | None = None) -> float:
    """Penetration depth (>= 0) of the assembled relative pose; raises :class:`InputError` when
    it exceeds ``max_depth`` (default 1% of ``engine.scale``): deeply interpenetrating parts are
    not an assembly. Touching (a small overlap, as in some real assemblies) is accepted."""
    limit = 0.01 * float(engine.scale) if max_depth is None else float(max_depth)
    depth = float(engine.penetration_exact(np.asarray(q_start, dtype=float)[None])[0])
    if depth > limit:
        raise InputError(f"the parts interpenetrate by {depth:.6g} at the assembled pose (more than "
                         f"{limit:.6g}): not an assembly; check the poses and the scale")
    return depth
