"""Relative paths of the moving part: read, write and validate (CSV, NPZ, JSON).

A path is ``(N, 4, 4)`` poses of the moving part in the static part's mesh frame (see
:mod:`twinfit_core.freeflying.assembly`), in the input's length unit (metres for real parts).

Formats, chosen by the file suffix:
- ``.csv``: a header, then one pose a row. Written as ``x,y,z,qx,qy,qz,qw`` (translation, unit
  quaternion x, y, z, w with w >= 0). Also read: ``x,y,z,a,b,c``, the dataset's form, where
  ``R = Rx(c) Ry(b) Rz(a)`` in radians (scipy ``Rotation.from_euler('zyx', [a, b, c])``).
  Metadata are written as ``# key: json-value`` comment lines before the header.
- ``.npz``: arrays ``poses (N, 4, 4)`` and ``metadata`` (a JSON string).
- ``.json``: ``{"format": "twinfit-path", "version": 1, "metadata": {...},
  "poses": [[x, y, z, qx, qy, qz, qw], ...]}``.
Writes are atomic (temporary file + rename). Reads check the shape, finite numbers, unit
quaternions (|q| within 1e-3 of 1; then normalized) and rigid matrices, and raise
:class:`~twinfit_core.errors.InputError` naming the file and row.

:func:`validate_path` checks an imported path against a :class:`TightFitEngine`: exact
collision of every pose (with a penetration allowance) and the step between poses.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core import se3
from twinfit_core.errors import InputError
from twinfit_core.fileio import atomic_write_bytes as _atomic_write
from twinfit_core.fileio import to_jsonable as _jsonable

FloatArray = NDArray[np.float64]

QUAT_HEADER = ("x", "y", "z", "qx", "qy", "qz", "qw")
EULER_HEADER = ("x", "y", "z", "a", "b", "c")
SUFFIXES = (".csv", ".npz", ".json")
READ_SUFFIXES = (*SUFFIXES, ".npy")
"""What :func:`read_path` also reads: a bare ``(N, 4, 4)`` ``.npy`` array (no metadata)."""
_QUAT_TOL = 1e-3


def _suffix(path: Path, allowed: tuple[str, ...] = SUFFIXES) -> str:
    s = path.suffix.lower()
    if s not in allowed:
        raise InputError(f"path file {path}: unknown format '{path.suffix}' (use {', '.join(allowed)})")
    return s


def _check_poses(poses: ArrayLike, where: str) -> FloatArray:
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim != 3 or P.shape[1:] != (4, 4) or len(P) == 0:
        raise InputError(f"{where}: poses must have shape (N, 4, 4) with N >= 1, got {P.shape}")
    rigid = se3.is_rigid(P, tol=1e-6)
    if not np.all(rigid):
        raise InputError(f"{where}: pose {int(np.argmin(rigid))} is not a finite rigid transform")
    return P


def write_path(path: str | Path, poses: ArrayLike, metadata: dict[str, Any] | None = None) -> Path:
    """Write ``poses (N, 4, 4)`` with ``metadata`` (JSON-able values) atomically."""
    path = Path(path)
    kind = _suffix(path)
    P = _check_poses(poses, str(path))
    meta = _jsonable(dict(metadata or {}))
    xyz, quat = se3.to_xyz_quat(P)
    rows = np.concatenate([xyz, quat], axis=1)
    if kind == ".csv":
        buf = io.StringIO()
        for k, v in meta.items():
            buf.write(f"# {k}: {json.dumps(v)}\n")
        buf.write(",".join(QUAT_HEADER) + "\n")
        for r in rows:
            buf.write(",".join(repr(float(x)) for x in r) + "\n")
        data = buf.getvalue().encode()
    elif kind == ".json":
        data = json.dumps({"format": "twinfit-path", "version": 1, "metadata": meta,
                           "poses": rows.tolist()}, indent=1).encode()
    else:
        bio = io.BytesIO()
        np.savez(bio, poses=P, metadata=np.array(json.dumps(meta)))
        data = bio.getvalue()
    _atomic_write(path, data)
    return path


def _rows_to_poses(rows: FloatArray, header: tuple[str, ...], where: str) -> FloatArray:
    bad = ~np.all(np.isfinite(rows), axis=1)
    if np.any(bad):
        raise InputError(f"{where}: row {int(np.argmax(bad)) + 1} has a NaN or infinite value")
    if header == EULER_HEADER:
        return se3.from_xyz_euler_zyx(rows)
    norm = np.linalg.norm(rows[:, 3:7], axis=1)
    off = np.abs(norm - 1.0) > _QUAT_TOL
    if np.any(off):
        i = int(np.argmax(off))
        raise InputError(f"{where}: row {i + 1} has a quaternion of norm {norm[i]:.6g}, not a unit quaternion")
    return se3.from_xyz_quat(rows[:, :3], rows[:, 3:7])


def read_path(path: str | Path) -> tuple[FloatArray, dict[str, Any]]:
    """Read a path file; returns ``(poses (N, 4, 4), metadata)``."""
    path = Path(path)
    kind = _suffix(path, READ_SUFFIXES)
    if not path.is_file():
        raise InputError(f"path file {path} does not exist")
    where = str(path)
    if kind == ".npy":  # a bare (N, 4, 4) array of poses, no metadata
        try:
            poses = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            raise InputError(f"{where}: not a readable .npy array ({type(exc).__name__}: {exc})") from None
        return _check_poses(poses, where), {}
    if kind == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                poses = z["poses"]
                meta = json.loads(str(z["metadata"])) if "metadata" in z.files else {}
        except (OSError, ValueError, KeyError, json.JSONDecodeError) as exc:
            raise InputError(f"{where}: not a twinfit path .npz ({type(exc).__name__}: {exc})") from None
        if not isinstance(meta, dict):
            raise InputError(f"{where}: metadata must be a JSON object")
        return _check_poses(poses, where), meta
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read path file {where}: {exc}") from None
    if kind == ".json":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"{where}: invalid JSON ({exc})") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("poses"), list):
            raise InputError(f"{where}: expected an object with a 'poses' list")
        meta = doc.get("metadata") or {}
        if not isinstance(meta, dict):
            raise InputError(f"{where}: metadata must be a JSON object")
        try:
            rows = np.array([[float(v) if v is not None else np.nan for v in r] for r in doc["poses"]],
                            dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{where}: every pose must be a list of numbers") from None
        width = rows.shape[1] if rows.ndim == 2 else -1
        if rows.ndim != 2 or width not in (6, 7) or len(rows) == 0:
            raise InputError(f"{where}: poses must be rows of 7 (x,y,z,qx,qy,qz,qw) or 6 (x,y,z,a,b,c) numbers")
        header = QUAT_HEADER if width == 7 else EULER_HEADER
        return _check_poses(_rows_to_poses(rows, header, where), where), meta
    # CSV
    meta: dict[str, Any] = {}
    lines = text.splitlines()
    body: list[str] = []
    for line in lines:
        if line.startswith("#"):
            key, sep, value = line[1:].partition(":")
            if sep:
                try:
                    meta[key.strip()] = json.loads(value)
                except json.JSONDecodeError:
                    meta[key.strip()] = value.strip()
        elif line.strip():
            body.append(line)
    if not body:
        raise InputError(f"{where}: empty path file (expected a header x,y,z,qx,qy,qz,qw or x,y,z,a,b,c)")
    reader = csv.reader(body)
    header = tuple(h.strip().lower() for h in next(reader))
    if header not in (QUAT_HEADER, EULER_HEADER):
        raise InputError(f"{where}: header {','.join(header)!r} is neither x,y,z,qx,qy,qz,qw nor x,y,z,a,b,c")
    rows_list = []
    for i, row in enumerate(reader, start=1):
        if len(row) != len(header):
            raise InputError(f"{where}: row {i} has {len(row)} values, expected {len(header)}")
        try:
            rows_list.append([float(v) for v in row])
        except ValueError:
            raise InputError(f"{where}: row {i} has a value that is not a number: {','.join(row)}") from None
    if not rows_list:
        raise InputError(f"{where}: no poses after the header")
    rows = np.array(rows_list, dtype=np.float64)
    return _check_poses(_rows_to_poses(rows, header, where), where), meta


@dataclass(frozen=True)
class PathReport:
    """Result of :func:`validate_path`; ``ok`` when every check passed."""

    ok: bool
    poses: int
    colliding: int
    max_penetration: float
    min_distance: float
    max_step_translation: float
    max_step_rotation: float
    long_steps: int
    problems: list[str] = field(default_factory=list)
    penetration: FloatArray | None = None


def validate_path(engine: Any, poses: ArrayLike, max_step_translation: float, max_step_rotation: float,
                  tolerance: float = 0.0) -> PathReport:
    """Check a path with the engine's exact queries.

    Every pose: coal collision; where colliding, the engine's penetration depth must not exceed
    ``tolerance`` (length units; 0 = no contact allowed). Every step: translation at most
    ``max_step_translation``, rotation at most ``max_step_rotation`` (rad).
    """
    P = _check_poses(poses, "path")
    hit = np.asarray(engine.collide_exact(P), dtype=bool)
    pen = np.zeros(len(P))
    if np.any(hit):
        pen[hit] = np.asarray(engine.penetration_exact(P[hit]), dtype=float)
    dist = np.asarray(engine.distance_exact(P[~hit]), dtype=float) if np.any(~hit) else np.zeros(0)
    if len(P) > 1:
        dt, dr = se3.distance(P[:-1], P[1:])
    else:
        dt, dr = np.zeros(0), np.zeros(0)
    long = (dt > max_step_translation * (1 + 1e-9)) | (dr > max_step_rotation * (1 + 1e-9))
    long_steps = int(long.sum())
    too_deep = hit & (pen > tolerance) if tolerance > 0.0 else hit
    problems = []
    if np.any(too_deep):
        i = int(np.argmax(too_deep))
        problems.append(f"{int(too_deep.sum())} poses collide beyond the tolerance {tolerance:g} "
                        f"(first: pose {i}, depth {pen[i]:.6g}; deepest {pen.max():.6g})")
    if long_steps:
        i = int(np.argmax(long))
        problems.append(f"{long_steps} steps exceed {max_step_translation:g} / {max_step_rotation:g} rad "
                        f"(first: {i}->{i + 1}, {dt[i]:.6g} and {dr[i]:.6g} rad)")
    return PathReport(
        ok=not problems, poses=len(P), colliding=int(hit.sum()), max_penetration=float(pen.max(initial=0.0)),
        min_distance=float(dist.min()) if len(dist) else 0.0,
        max_step_translation=float(dt.max(initial=0.0)), max_step_rotation=float(dr.max(initial=0.0)),
        long_steps=long_steps, problems=problems, penetration=pen)
