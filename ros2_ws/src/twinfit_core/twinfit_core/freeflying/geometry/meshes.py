"""Part meshes: loading (OBJ, STL, PLY, GLB/GLTF through trimesh), validation and repair.

A :class:`Part` is an immutable triangle mesh in metres (or the input's units times ``scale``)
with a :class:`MeshReport` of what was repaired and what the collision engine will assume.
Bad input raises :class:`~twinfit_core.errors.InputError` with a one-line reason:
unreadable file, no triangles, NaN/inf vertices, a file or mesh beyond :class:`MeshLimits`
(checked before the work it bounds: the file size before reading, the counts before repair;
the distance fields' memory is checked by :mod:`twinfit_core.freeflying.geometry.sdf` from the grid). Degenerate (zero-area) and duplicate faces
are removed and reported. A mesh that is not watertight is kept with a warning: the engine
treats its surface as closed (see :mod:`twinfit_core.freeflying.geometry.sdf`).
"""

from __future__ import annotations

import hashlib
import io
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray

from twinfit_core.errors import InputError

FloatArray = NDArray[np.float64]

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
_TEXT_SUFFIXES = (".obj", ".off")  # text-only formats: decoded here, so that no encoding is guessed
MB = 2**20


@dataclass(frozen=True)
class MeshLimits:
    """What a part may cost: its file, its counts and its distance field's build memory.

    The defaults are far above the project's parts (the largest has 30,848 triangles; a field
    build peaks at about 0.3 GB) and below what takes a machine down: a field's dense grid costs
    about 80 bytes a cell, and a few sparse triangles spanning a large box ask for 10 GB.
    """

    max_file_bytes: int = 256 * MB
    max_vertices: int = 2_000_000
    max_faces: int = 4_000_000
    max_field_bytes: int = 3 * 1024 * MB  # one field's build, estimated from its grid

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"mesh limit {f.name} must be a positive integer, got {value!r}")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], where: str = "mesh limits") -> MeshLimits:
        """From ``max_file_mb``, ``max_vertices``, ``max_faces``, ``max_field_mb`` (all optional;
        MB are 2^20 bytes): the form of the registry's ``mesh_limits`` and the CLI flags."""
        known = {"max_file_mb", "max_vertices", "max_faces", "max_field_mb"}
        if not isinstance(values, Mapping):
            raise InputError(f"{where}: expected a mapping with keys {sorted(known)}")
        unknown = set(values) - known
        if unknown:
            raise InputError(f"{where}: unknown keys {sorted(unknown)} (known: {sorted(known)})")
        out: dict[str, int] = {}
        for key, value in values.items():
            if value is None:
                continue
            number = _positive_number(value, f"{where}: {key}")
            if key.endswith("_mb"):
                out[key.replace("_mb", "_bytes")] = int(round(number * MB))
            else:
                out[key] = int(number)
        return cls(**out)


DEFAULT_MESH_LIMITS = MeshLimits()


def _positive_number(value: Any, where: str) -> float:
    if isinstance(value, bool):
        raise InputError(f"{where} must be a positive number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{where} must be a positive number, got {value!r}") from None
    if not (np.isfinite(number) and number >= 1.0 / MB):
        raise InputError(f"{where} must be a positive number, got {value!r}")
    return number


def format_bytes(n: float) -> str:
    """``n`` bytes as "1.5 GB" / "12 MB" (powers of 2^10)."""
    for unit, size in (("GB", 2**30), ("MB", MB), ("kB", 2**10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} bytes"


@dataclass(frozen=True)
class MeshReport:
    """What loading found and did; numbers are after repair."""

    repaired: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    watertight: bool = True
    vertices: int = 0
    faces: int = 0
    bodies: int = 1
    extent: tuple[float, float, float] = (0.0, 0.0, 0.0)
    area: float = 0.0
    volume: float = 0.0


@dataclass(frozen=True, eq=False)
class Part:
    """A rigid part: triangle mesh in its own frame (metres after ``scale``)."""

    name: str
    vertices: FloatArray
    faces: NDArray[np.int64]
    report: MeshReport
    limits: MeshLimits = DEFAULT_MESH_LIMITS  # what it was loaded under; its fields are built under it too

    @property
    def extent(self) -> FloatArray:
        return self.vertices.max(axis=0) - self.vertices.min(axis=0)

    def to_trimesh(self) -> trimesh.Trimesh:
        return trimesh.Trimesh(self.vertices.copy(), self.faces.copy(), process=False)


def mesh_digest(vertices: ArrayLike, faces: ArrayLike, tag: str) -> str:
    """Hex SHA-256 of a mesh (float64 vertices, int64 faces) and ``tag``: the key of on-disk caches."""
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    digest.update(tag.encode())
    return digest.hexdigest()


def load_part(path: str | Path, scale: float = 1.0, name: str | None = None,
              limits: MeshLimits | None = None) -> Part:
    """Load, validate and repair a mesh file; vertices are multiplied by ``scale``."""
    path = Path(path)
    limits = limits or DEFAULT_MESH_LIMITS
    if not path.is_file():
        raise InputError(f"mesh file {path} does not exist")
    if not (np.isfinite(scale) and scale > 0):
        raise InputError(f"mesh scale must be a positive number, got {scale}")
    size = path.stat().st_size
    if size > limits.max_file_bytes:
        raise InputError(f"mesh file {path} is {format_bytes(size)}, more than the limit of "
                         f"{format_bytes(limits.max_file_bytes)} (max_file_mb)")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read mesh {path}: {exc.strerror or exc}") from None
    suffix = path.suffix.lower()
    file_type = suffix.lstrip(".") or "obj"
    try:
        if suffix in _TEXT_SUFFIXES:
            loaded = trimesh.load(io.StringIO(_decode_text(data)), file_type=file_type, process=False, force="mesh")
        else:
            loaded = trimesh.load(io.BytesIO(data), file_type=file_type, process=False, force="mesh")
    except InputError as exc:
        raise InputError(f"cannot read mesh {path}: {exc}") from None
    except Exception as exc:  # trimesh raises many kinds for corrupt files
        raise InputError(f"cannot read mesh {path}: {_load_failure(exc, file_type)}") from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise InputError(f"cannot read mesh {path}: no triangles found")
    return part_from_arrays(loaded.vertices, loaded.faces, name=name or path.stem, scale=scale,
                            source=str(path), limits=limits)


def _decode_text(data: bytes) -> str:
    """A text mesh's bytes as text: UTF-8, else Latin-1 where the bytes look like text (a legacy
    editor's comments); binary data is refused rather than guessed at."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        control = set(range(32)) - {9, 10, 11, 12, 13}
        head = data[:65536]
        bad = next((i for i, b in enumerate(head) if b in control), None)
        if bad is not None:
            raise InputError(f"binary data at byte {bad} (0x{head[bad]:02x}): not a text mesh file") from None
        return data.decode("latin-1")


def _load_failure(exc: BaseException, file_type: str) -> str:
    """One line on why trimesh could not read a file (its errors can be about optional modules
    that guess a text encoding: what the user needs is that the file is not valid)."""
    chain: list[BaseException] = []
    e: BaseException | None = exc
    while e is not None and len(chain) < 8:
        chain.append(e)
        e = e.__cause__ or e.__context__
    if any(isinstance(c, (UnicodeDecodeError, ModuleNotFoundError)) for c in chain):
        return f"not a valid {file_type.upper()} file (neither its binary form nor UTF-8 text)"
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {text}"[:300]


def part_from_arrays(vertices: ArrayLike, faces: ArrayLike, name: str, scale: float = 1.0,
                     source: str | None = None, limits: MeshLimits | None = None) -> Part:
    """Validate and repair a mesh given as arrays (what :func:`load_part` does after reading)."""
    where = source or name
    limits = limits or DEFAULT_MESH_LIMITS
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces)
    if len(V) > limits.max_vertices or F.size // 3 > limits.max_faces:
        raise InputError(f"mesh {where} has {len(V)} vertices and {F.size // 3} faces, more than the limits of "
                         f"{limits.max_vertices} vertices and {limits.max_faces} faces (max_vertices, max_faces)")
    if V.ndim != 2 or V.shape[1:] != (3,) or len(V) == 0 or F.size == 0:
        raise InputError(f"mesh {where} is empty ({len(V)} vertices, {F.size // 3} faces)")
    if F.ndim != 2 or F.shape[1] != 3:
        raise InputError(f"mesh {where}: faces must be triangles, got shape {F.shape}")
    F = F.astype(np.int64)
    bad = ~np.all(np.isfinite(V), axis=1)
    if np.any(bad):
        raise InputError(f"mesh {where} has {int(bad.sum())} vertices with NaN or infinite coordinates")
    if F.min() < 0 or F.max() >= len(V):
        raise InputError(f"mesh {where} has face indices outside 0..{len(V) - 1}")
    repaired: list[str] = []
    warnings: list[str] = []
    mesh = trimesh.Trimesh(V * float(scale), F, process=False)
    n_v = len(mesh.vertices)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    if len(mesh.vertices) < n_v:
        repaired.append(f"merged {n_v - len(mesh.vertices)} duplicate vertices")
    extent = float(np.max(mesh.extents))
    area = mesh.area_faces
    degenerate = (area <= (1e-12 * extent) ** 2) | _repeated_index(mesh.faces)
    if np.any(degenerate):
        mesh.update_faces(~degenerate)
        repaired.append(f"removed {int(degenerate.sum())} degenerate (zero-area) faces")
    keys = np.sort(mesh.faces, axis=1)
    _, first = np.unique(keys, axis=0, return_index=True)
    if len(first) < len(mesh.faces):
        keep = np.zeros(len(mesh.faces), dtype=bool)
        keep[first] = True
        repaired.append(f"removed {len(mesh.faces) - len(first)} duplicate faces")
        mesh.update_faces(keep)
    if len(mesh.faces) == 0:
        raise InputError(f"mesh {where} has no non-degenerate faces")
    n_v = len(mesh.vertices)
    mesh.remove_unreferenced_vertices()
    if len(mesh.vertices) < n_v:
        repaired.append(f"removed {n_v - len(mesh.vertices)} unreferenced vertices")
    watertight = bool(mesh.is_watertight)
    if watertight and not mesh.is_winding_consistent:
        trimesh.repair.fix_winding(mesh)
        repaired.append("made the face winding consistent")
    if watertight and mesh.volume < 0:
        mesh.invert()
        repaired.append("flipped inward-facing normals")
    bodies = int(mesh.body_count)
    if not watertight:
        open_edges = _open_edge_count(mesh.faces)
        warnings.append(
            f"mesh {where} is not watertight ({open_edges} open or non-manifold edges, {bodies} bodies): "
            "the collision engine treats its surface as closed (inside = enclosed by the surface, gaps "
            "narrower than the distance-field band bridged), so distances far from holes may be wrong")
    elif bodies > 1:
        warnings.append(f"mesh {where} has {bodies} separate bodies; they move as one rigid part")
    report = MeshReport(
        repaired=repaired, warnings=warnings, watertight=watertight, vertices=len(mesh.vertices),
        faces=len(mesh.faces), bodies=bodies, extent=tuple(float(x) for x in mesh.extents),
        area=float(mesh.area), volume=float(mesh.volume) if watertight else float("nan"))
    Vout = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    Fout = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    Vout.flags.writeable = False
    Fout.flags.writeable = False
    return Part(name=name, vertices=Vout, faces=Fout, report=report, limits=limits)


def _repeated_index(F: NDArray[np.int64]) -> NDArray[np.bool_]:
    return (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])


def _open_edge_count(F: NDArray[np.int64]) -> int:
    edges = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int(np.sum(counts != 2))
