"""Part meshes: loading (OBJ, STL, PLY, GLB/GLTF through trimesh), validation and repair.

A :class:`Part` is an immutable triangle mesh in metres (or the input's units times ``scale``)
with a :class:`MeshReport` of what was repaired and what the collision engine will assume.
Bad input raises :class:`~twinfit_core.errors.InputError` with a one-line reason:
unreadable file, no triangles, NaN/inf vertices. Degenerate (zero-area) and duplicate faces
are removed and reported. A mesh that is not watertight is kept with a warning: the engine
treats its surface as closed (see :mod:`twinfit_core.freeflying.sdf`).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray

from twinfit_core.errors import InputError

FloatArray = NDArray[np.float64]

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")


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


def load_part(path: str | Path, scale: float = 1.0, name: str | None = None) -> Part:
    """Load, validate and repair a mesh file; vertices are multiplied by ``scale``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"mesh file {path} does not exist")
    if not (np.isfinite(scale) and scale > 0):
        raise InputError(f"mesh scale must be a positive number, got {scale}")
    try:
        loaded = trimesh.load(str(path), process=False, force="mesh")
    except Exception as exc:  # trimesh raises many kinds for corrupt files
        raise InputError(f"cannot read mesh {path}: {type(exc).__name__}: {exc}".splitlines()[0]) from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise InputError(f"cannot read mesh {path}: no triangles found")
    return part_from_arrays(loaded.vertices, loaded.faces, name=name or path.stem, scale=scale,
                            source=str(path))


def part_from_arrays(vertices: ArrayLike, faces: ArrayLike, name: str, scale: float = 1.0,
                     source: str | None = None) -> Part:
    """Validate and repair a mesh given as arrays (what :func:`load_part` does after reading)."""
    where = source or name
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces)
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
    return Part(name=name, vertices=Vout, faces=Fout, report=report)


def _repeated_index(F: NDArray[np.int64]) -> NDArray[np.bool_]:
    return (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])


def _open_edge_count(F: NDArray[np.int64]) -> int:
    edges = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int(np.sum(counts != 2))
