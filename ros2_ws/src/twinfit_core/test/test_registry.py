"""The assembly registry: YAML validation, mesh-path confinement, request checks (no ROS)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.errors import InputError
from twinfit_core.registry import load_registry, parse_registry
from twinfit_core.registry_checks import check_mesh_path, parse_pose, pose_from_xyz_quat

REPO = Path(__file__).resolve().parents[4]
CONFIG = REPO / "config" / "assemblies.yaml"
TRI_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"  # outward winding


@pytest.fixture()
def mesh_dirs(tmp_path: Path) -> tuple[Path, Path]:
    allowed = tmp_path / "allowed"
    outside = tmp_path / "outside"
    allowed.mkdir()
    outside.mkdir()
    for d in (allowed, outside):
        (d / "a.obj").write_text(TRI_OBJ)
        (d / "b.obj").write_text(TRI_OBJ)
    (allowed / "notes.txt").write_text("not a mesh")
    return allowed, outside


def _registry(allowed: Path, **extra):
    return parse_registry(
        {"allowed_mesh_dirs": [str(allowed)], "assemblies": {"builtin": {"builtin": True}, **extra}},
        datasets_root=None,
    )


def test_repository_registry_loads_and_has_builtin():
    reg = load_registry(CONFIG)
    assert "builtin" in reg.names(available_only=True)
    assert reg.get("builtin").kind == "builtin"
    for name in ("az", "abc", "16505", "06397"):
        assert name in reg.names()
        entry = reg.entries[name]
        assert entry.kind == "dataset" and 0.05 <= entry.scale <= 0.25
        if reg.datasets_root is not None and (reg.datasets_root / "puzzle" / "az").is_dir():
            assert entry.available, entry.unavailable_reason


def test_dataset_entries_unavailable_without_root(tmp_path: Path):
    reg = parse_registry(
        {"assemblies": {"builtin": {"builtin": True}, "az": {"dataset": "puzzle/az"}}},
        datasets_root=tmp_path / "missing",
    )
    assert reg.names(available_only=True) == ["builtin"]
    with pytest.raises(InputError, match="not available"):
        reg.get("az")


def test_unknown_assembly_names_the_known_ones():
    reg = load_registry(CONFIG)
    with pytest.raises(InputError, match="unknown assembly 'nope'.*builtin"):
        reg.request(name="nope")


def test_mesh_paths_inside_allowed_dir_are_accepted(mesh_dirs):
    allowed, _ = mesh_dirs
    reg = _registry(allowed)
    entry = reg.request(static_mesh=str(allowed / "a.obj"), moving_mesh=str(allowed / "b.obj"))
    assert entry.kind == "meshes"
    assert entry.static_mesh == (allowed / "a.obj").resolve()


@pytest.mark.parametrize(
    "make_path, message",
    [
        (lambda a, o: str(o / "a.obj"), "outside the allowed"),
        (lambda a, o: str(a / ".." / "outside" / "a.obj"), "outside the allowed"),
        (lambda a, o: "relative/a.obj", "absolute path"),
        (lambda a, o: str(a / "missing.obj"), "does not exist"),
        (lambda a, o: str(a / "notes.txt"), "not a mesh file"),
        (lambda a, o: str(a), "not a file"),
        (lambda a, o: "", "empty"),
    ],
)
def test_bad_mesh_paths_are_refused(mesh_dirs, make_path, message):
    allowed, outside = mesh_dirs
    with pytest.raises(InputError, match=message):
        check_mesh_path(make_path(allowed, outside), [allowed], "assembly.static_mesh")


def test_symlink_out_of_allowed_dir_is_refused(mesh_dirs):
    allowed, outside = mesh_dirs
    link = allowed / "escape.obj"
    os.symlink(outside / "a.obj", link)
    with pytest.raises(InputError, match="outside the allowed"):
        check_mesh_path(link, [allowed])
    # a symlink whose target is inside is fine
    inner = allowed / "inner.obj"
    os.symlink(allowed / "a.obj", inner)
    assert check_mesh_path(inner, [allowed]) == (allowed / "a.obj").resolve()


def test_request_needs_both_meshes_and_no_dirs_means_disabled(mesh_dirs):
    allowed, _ = mesh_dirs
    reg = _registry(allowed)
    with pytest.raises(InputError, match="both"):
        reg.request(static_mesh=str(allowed / "a.obj"))
    with pytest.raises(InputError, match="registry name"):
        reg.request()
    closed = parse_registry({"assemblies": {"builtin": {"builtin": True}}}, datasets_root=None)
    with pytest.raises(InputError, match="disabled"):
        closed.request(static_mesh=str(allowed / "a.obj"), moving_mesh=str(allowed / "b.obj"))


@pytest.mark.parametrize("scale", [0.0, -1.0, math.nan, math.inf, 1e6])
def test_bad_scale_in_yaml(mesh_dirs, scale):
    allowed, _ = mesh_dirs
    with pytest.raises(InputError, match="scale"):
        _registry(allowed, bad={"builtin": True, "scale": scale})


def test_request_scale_and_poses_replace_defaults(mesh_dirs):
    allowed, _ = mesh_dirs
    reg = _registry(allowed)
    T = se3.from_xyz_quat([0.1, 0.0, 0.2], [0.0, 0.0, 0.0, 1.0])
    entry = reg.request(name="builtin", scale=0.5, poses={"goal_pose": T})
    assert entry.scale == 0.5
    np.testing.assert_allclose(entry.goal_pose, T)
    with pytest.raises(InputError, match="assembly.scale"):
        reg.request(name="builtin", scale=math.nan)
    bad = T.copy()
    bad[0, 3] = math.nan
    with pytest.raises(InputError, match="assembly.goal_pose contains NaN"):
        reg.request(name="builtin", poses={"goal_pose": bad})


def test_pose_forms_agree():
    xyz, abc = [0.1, -0.2, 0.3], [0.4, -0.5, 0.6]
    T6 = parse_pose([*xyz, *abc], "p")
    np.testing.assert_allclose(T6[:3, :3], se3.euler_zyx(*abc), atol=1e-12)
    _, q = se3.to_xyz_quat(T6)
    T7 = parse_pose([*xyz, *q.tolist()], "p")
    Tm = parse_pose({"xyz": xyz, "quat": q.tolist()}, "p")
    Te = parse_pose({"xyz": xyz, "euler_zyx": abc}, "p")
    for other in (T7, Tm, Te):
        np.testing.assert_allclose(other, T6, atol=1e-9)


@pytest.mark.parametrize(
    "value, message",
    [
        ([0, 0, 0, 0, 0, math.nan], "NaN"),
        ([0, 0, 0, 0, 0, 0, 0], "unit length"),
        ([0, 0], "a pose is"),
        ({"xyz": [0, 0, 0]}, "expected"),
        ("up", "a pose is"),
        ([0, 0, "x", 0, 0, 0], "numbers"),
    ],
)
def test_bad_poses(value, message):
    with pytest.raises(InputError, match=message):
        parse_pose(value, "assemblies.yaml: assembly 'x': goal_pose")


def test_pose_from_xyz_quat_checks():
    with pytest.raises(InputError, match="NaN"):
        pose_from_xyz_quat([0, 0, math.nan], [0, 0, 0, 1], "assembly.static_pose")
    with pytest.raises(InputError, match="1 km"):
        pose_from_xyz_quat([0, 0, 5000.0], [0, 0, 0, 1], "assembly.static_pose")
    T = pose_from_xyz_quat([1, 2, 3], [0, 0, 0, 1.0005], "p")  # tiny norm error is normalised
    assert bool(se3.is_rigid(T))


@pytest.mark.parametrize(
    "doc, message",
    [
        ([], "mapping"),
        ({"assemblies": {}}, "map names"),
        ({"assemblies": {"x": {"builtin": True}}, "extra": 1}, "unknown keys"),
        ({"assemblies": {"x": {"builtin": True, "colour": "red"}}}, "unknown keys"),
        ({"assemblies": {"x": {"dataset": "a", "builtin": True}}}, "exactly one"),
        ({"assemblies": {"x": {"static_mesh": "a.obj"}}}, "exactly one"),
        ({"assemblies": {"x": {"dataset": "../../etc"}}}, "below the datasets root"),
        ({"assemblies": {"Bad Name": {"builtin": True}}}, "lower-case"),
        ({"allowed_mesh_dirs": "/tmp", "assemblies": {"x": {"builtin": True}}}, "list"),
    ],
)
def test_bad_registry_documents(doc, message):
    with pytest.raises(InputError, match=message):
        parse_registry(doc, datasets_root=None)


def test_mesh_entry_outside_allowed_dirs_is_listed_unavailable(mesh_dirs):
    allowed, outside = mesh_dirs
    reg = _registry(allowed, ext={"static_mesh": str(outside / "a.obj"), "moving_mesh": str(outside / "b.obj")})
    assert "ext" in reg.names() and "ext" not in reg.names(available_only=True)
    with pytest.raises(InputError, match="outside the allowed"):
        reg.get("ext")


def test_load_registry_reports_bad_yaml(tmp_path: Path):
    p = tmp_path / "a.yaml"
    p.write_text("assemblies: [unclosed\n")
    with pytest.raises(InputError, match="not valid YAML"):
        load_registry(p)
    with pytest.raises(InputError, match="cannot read"):
        load_registry(tmp_path / "missing.yaml")


def test_build_assembly_from_request_meshes(mesh_dirs):
    from twinfit_core.registry import build_assembly

    allowed, _ = mesh_dirs
    reg = _registry(allowed)
    goal = se3.from_xyz_quat([0.0, 0.0, 0.3], [0.0, 0.0, 0.0, 1.0])
    entry = reg.request(static_mesh=str(allowed / "a.obj"), moving_mesh=str(allowed / "b.obj"), scale=0.01,
                        poses={"assembled_pose": np.eye(4), "goal_pose": goal})
    asm = build_assembly(entry)
    assert asm.static.vertices.max() == pytest.approx(0.01)  # the unit tetrahedron, scaled to metres
    np.testing.assert_allclose(asm.goal_pose, goal)
    np.testing.assert_allclose(asm.static_pose, np.eye(4))
    no_poses = reg.request(static_mesh=str(allowed / "a.obj"), moving_mesh=str(allowed / "b.obj"))
    with pytest.raises(InputError, match="need assembled_pose and goal_pose"):
        build_assembly(no_poses)


def test_build_dataset_assembly_uses_registry_scale():
    from twinfit_core.registry import build_assembly

    reg = load_registry(CONFIG)
    if not reg.entries["az"].available:
        pytest.skip("dataset ../shared/datasets/tight-assemblies not found")
    asm = build_assembly(reg.get("az"))
    assert asm.name == "az" and asm.scale == pytest.approx(0.07)
    extent = np.ptp(np.asarray(asm.static.vertices), axis=0).max()
    assert 0.05 < extent < 0.3  # about 2 mesh units * 0.07



def test_builtin_assembly_and_its_stored_path():
    from twinfit_core.registry import build_assembly, load_relative_path

    reg = load_registry(CONFIG)
    entry = reg.get("builtin")
    asm = build_assembly(entry)
    assert asm.name == "builtin" and len(asm.static.faces) > 0 and len(asm.moving.faces) > 0
    path = load_relative_path(entry)
    assert path.shape[1:] == (4, 4) and len(path) > 100
    q0 = np.linalg.inv(asm.static_pose)
    np.testing.assert_allclose(path[0], q0 @ asm.goal_pose, atol=1e-9)  # assembly direction: goal first
    np.testing.assert_allclose(path[-1], q0 @ asm.assembled_pose, atol=1e-9)
    assert load_relative_path(reg.request(name="builtin", poses={"goal_pose": np.eye(4)})) is None
    with pytest.raises(InputError, match="scale cannot be changed"):
        build_assembly(reg.request(name="builtin", scale=0.5))


def test_relative_path_entry_must_exist(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        parse_registry({"assemblies": {"x": {"builtin": True, "relative_path": "missing.csv"}}}, tmp_path,
                       datasets_root=None)
    with pytest.raises(InputError, match="path file"):
        parse_registry({"assemblies": {"x": {"builtin": True, "relative_path": "p.txt"}}}, tmp_path,
                       datasets_root=None)


def test_registry_mesh_limits_bound_request_meshes_and_bad_limits_are_refused(mesh_dirs):
    from twinfit_core.registry import build_assembly

    allowed, _ = mesh_dirs
    doc = {"allowed_mesh_dirs": [str(allowed)], "assemblies": {"builtin": {"builtin": True}},
           "mesh_limits": {"max_faces": 3}}
    reg = parse_registry(doc, datasets_root=None)
    goal = se3.from_xyz_quat([0.0, 0.0, 0.3], [0.0, 0.0, 0.0, 1.0])
    entry = reg.request(static_mesh=str(allowed / "a.obj"), moving_mesh=str(allowed / "b.obj"), scale=0.01,
                        poses={"assembled_pose": np.eye(4), "goal_pose": goal})
    with pytest.raises(InputError, match=r"4 faces, more than the limits .* 3 faces"):
        build_assembly(entry)
    for bad, message in (({"max_faces": -1}, "positive"), ({"max_field_gb": 1}, "unknown keys"),
                         ("big", "expected a mapping")):
        with pytest.raises(InputError, match=message):
            parse_registry({**doc, "mesh_limits": bad}, datasets_root=None)
