"""Mesh input: loading through trimesh, validation errors, repairs and warnings (real files)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from twinfit_core.errors import InputError
from twinfit_core.freeflying.geometry.meshes import load_part, part_from_arrays


def _write_obj(path: Path, V: np.ndarray, F: np.ndarray) -> Path:
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in V] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F]
    path.write_text("\n".join(lines) + "\n")
    return path


def _box() -> trimesh.Trimesh:
    return trimesh.creation.box((0.02, 0.03, 0.04))


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply", ".glb"])
def test_formats_load_watertight_and_scaled(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"box{suffix}"
    _box().export(path)
    part = load_part(path, scale=10.0)
    assert part.name == "box"
    assert part.report.watertight and not part.report.warnings
    assert np.allclose(part.extent, [0.2, 0.3, 0.4])
    assert part.report.faces == len(part.faces) == 12
    assert part.report.volume == pytest.approx(0.2 * 0.3 * 0.4)


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        load_part(tmp_path / "nope.obj")
    bad = tmp_path / "garbage.stl"
    bad.write_bytes(b"\x00\x01 definitely not a mesh" * 7)
    with pytest.raises(InputError, match="cannot read mesh|empty"):
        load_part(bad)


def test_empty_mesh(tmp_path: Path) -> None:
    p = tmp_path / "empty.obj"
    p.write_text("# nothing\n")
    with pytest.raises(InputError, match="cannot read|empty"):
        load_part(p)
    with pytest.raises(InputError, match="empty"):
        part_from_arrays(np.zeros((0, 3)), np.zeros((0, 3), int), name="e")


def test_nan_vertices_rejected_with_count(tmp_path: Path) -> None:
    box = _box()
    V = box.vertices.copy()
    V[[1, 4]] = np.nan
    p = _write_obj(tmp_path / "nan.obj", V, box.faces)
    with pytest.raises(InputError, match="2 vertices with NaN"):
        load_part(p)


def test_duplicate_and_degenerate_faces_repaired(tmp_path: Path) -> None:
    box = _box()
    F = np.concatenate([box.faces, box.faces[:3], [[0, 0, 1]], [box.faces[5][[1, 2, 0]]]])
    p = _write_obj(tmp_path / "dup.obj", box.vertices, F)
    part = load_part(p)
    text = " ".join(part.report.repaired)
    assert "removed 4 duplicate faces" in text
    assert "removed 1 degenerate" in text
    assert len(part.faces) == 12 and part.report.watertight


def test_open_mesh_warned_with_assumption(tmp_path: Path) -> None:
    box = _box()
    p = _write_obj(tmp_path / "open.obj", box.vertices, box.faces[:-1])
    part = load_part(p)
    assert not part.report.watertight
    assert len(part.report.warnings) == 1
    assert "not watertight (3 open" in part.report.warnings[0]
    assert "treats its surface as closed" in part.report.warnings[0]


def test_inverted_mesh_is_flipped() -> None:
    box = _box()
    part = part_from_arrays(box.vertices, box.faces[:, ::-1], name="inv")
    assert "flipped inward-facing normals" in part.report.repaired
    assert part.report.volume > 0


def test_bad_scale_and_indices() -> None:
    box = _box()
    with pytest.raises(InputError, match="outside"):
        part_from_arrays(box.vertices, box.faces + 100, name="x")
    with pytest.raises(InputError, match="positive"):
        load_part(Path(__file__), scale=-1.0)
