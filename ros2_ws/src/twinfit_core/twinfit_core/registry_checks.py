"""Checks of the assembly registry's fields and of planning requests: scales, rigid transforms,
poses in the forms the registry file accepts, and mesh paths inside the allowed directories.

Each check returns the validated value or raises :class:`~twinfit_core.errors.InputError` naming
the field.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twinfit_core import se3
from twinfit_core.errors import InputError

FloatArray = NDArray[np.float64]

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
"""Mesh file types trimesh reads that the planner accepts."""

MAX_SCALE = 100.0
"""Largest accepted mesh scale (mesh units -> metres); parts bigger than the cell make no sense."""


def check_scale(value: Any, field_name: str = "scale") -> float:
    """A finite scale in (0, MAX_SCALE]."""
    try:
        scale = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{field_name} must be a number, got {value!r}") from None
    if not math.isfinite(scale) or scale <= 0.0 or scale > MAX_SCALE:
        raise InputError(f"{field_name} must be a finite number in (0, {MAX_SCALE:g}], got {value!r}")
    return scale


def check_transform(T: Any, field_name: str) -> FloatArray:
    """A finite (4, 4) rigid transform."""
    arr = np.asarray(T, dtype=float)
    if arr.shape != (4, 4):
        raise InputError(f"{field_name} must be a 4x4 transform, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{field_name} contains NaN or infinite numbers")
    if not bool(se3.is_rigid(arr, tol=1e-5)):
        raise InputError(f"{field_name} is not a rigid transform (rotation not orthonormal)")
    return arr


def pose_from_xyz_quat(xyz: Sequence[float], quat: Sequence[float], field_name: str) -> FloatArray:
    """A (4, 4) pose from a position and an (x, y, z, w) quaternion; InputError if NaN or not unit."""
    p = np.asarray(xyz, dtype=float).reshape(-1)
    q = np.asarray(quat, dtype=float).reshape(-1)
    if p.shape != (3,) or q.shape != (4,):
        raise InputError(f"{field_name}: expected 3 position numbers and a 4-number quaternion")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        raise InputError(f"{field_name} contains NaN or infinite numbers")
    if np.any(np.abs(p) > 1e3):
        raise InputError(f"{field_name}: position {p.tolist()} is farther than 1 km; units are metres")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-3:
        raise InputError(f"{field_name}: quaternion (x, y, z, w) must have unit length, got norm {norm:.6g}")
    return se3.from_xyz_quat(p, q / norm)


def parse_pose(value: Any, field_name: str) -> FloatArray:
    """A pose of the YAML: 6 numbers (xyz + dataset Euler zyx), 7 numbers (xyz + quat) or a mapping."""
    if isinstance(value, Mapping):
        unknown = set(value) - {"xyz", "quat", "euler_zyx"}
        if unknown or "xyz" not in value or ("quat" in value) == ("euler_zyx" in value):
            raise InputError(f"{field_name}: expected {{xyz: [3], quat: [4]}} or {{xyz: [3], euler_zyx: [3]}}")
        xyz = _numbers(value["xyz"], 3, f"{field_name}.xyz")
        if "quat" in value:
            return pose_from_xyz_quat(xyz, _numbers(value["quat"], 4, f"{field_name}.quat"), field_name)
        return se3.from_xyz_euler_zyx(np.concatenate([xyz, _numbers(value["euler_zyx"], 3, field_name)]))
    if isinstance(value, (list, tuple)):
        if len(value) == 6:
            return check_transform(se3.from_xyz_euler_zyx(_numbers(value, 6, field_name)), field_name)
        if len(value) == 7:
            v = _numbers(value, 7, field_name)
            return pose_from_xyz_quat(v[:3], v[3:], field_name)
    raise InputError(
        f"{field_name}: a pose is [x, y, z, a, b, c], [x, y, z, qx, qy, qz, qw] or {{xyz: ..., quat: ...}}"
    )


def _numbers(value: Any, n: int, field_name: str) -> FloatArray:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise InputError(f"{field_name}: expected a list of {n} numbers, got {value!r}")
    try:
        arr = np.array([float(v) for v in value])
    except (TypeError, ValueError):
        raise InputError(f"{field_name}: expected numbers, got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{field_name} contains NaN or infinite numbers")
    return arr


def check_mesh_path(
    path: str | os.PathLike[str], allowed_dirs: Iterable[Path], field_name: str = "mesh"
) -> Path:
    """The resolved mesh ``path`` if it is an existing mesh file inside one of ``allowed_dirs``."""
    text = os.fspath(path)
    if not text or "\x00" in text:
        raise InputError(f"{field_name}: empty or invalid path")
    allowed = [Path(d) for d in allowed_dirs]
    if not allowed:
        raise InputError(f"{field_name}: mesh paths are disabled (no allowed_mesh_dirs configured)")
    candidate = Path(text).expanduser()
    if not candidate.is_absolute():
        raise InputError(f"{field_name}: {text!r} must be an absolute path")
    try:
        resolved = candidate.resolve(strict=True)
    except (OSError, RuntimeError):
        raise InputError(f"{field_name}: {text!r} does not exist") from None
    inside = False
    for directory in allowed:
        try:
            root = directory.expanduser().resolve(strict=True)
        except (OSError, RuntimeError):
            continue
        if resolved.is_relative_to(root):
            inside = True
            break
    if not inside:
        dirs = ", ".join(str(d) for d in allowed)
        raise InputError(f"{field_name}: {text!r} is outside the allowed mesh directories ({dirs})")
    if not resolved.is_file():
        raise InputError(f"{field_name}: {text!r} is not a file")
    if resolved.suffix.lower() not in MESH_SUFFIXES:
        raise InputError(f"{field_name}: {text!r} is not a mesh file ({', '.join(MESH_SUFFIXES)})")
    return resolved
