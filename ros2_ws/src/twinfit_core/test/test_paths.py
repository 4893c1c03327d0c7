"""Path files: round trips in CSV, NPZ and JSON, the dataset's x,y,z,a,b,c form, bad files,
atomic writes, and validating an imported path with the real engine (built-in bayonet)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.errors import InputError
from twinfit_core.freeflying import TightFitEngine, builtin_assembly, read_path, validate_path, write_path
from twinfit_core.freeflying.builtin_assembly import CLEARANCE, LIFT, TWIST


def _poses(n: int = 25, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return se3.make(se3.exp_so3(rng.normal(size=(n, 3))), rng.normal(size=(n, 3)) * 0.1)


@pytest.mark.parametrize("suffix", [".csv", ".npz", ".json"])
def test_round_trip(tmp_path: Path, suffix: str) -> None:
    poses = _poses()
    meta = {"parts": ["plate", "shaft"], "scale": 0.09, "clearance": {"min": 1.5e-4, "max": np.float64(2e-3)},
            "nan": float("nan")}
    path = write_path(tmp_path / f"p{suffix}", poses, meta)
    back, meta_back = read_path(path)
    assert back.shape == poses.shape
    assert np.allclose(back, poses, atol=1e-12)
    assert meta_back["parts"] == ["plate", "shaft"] and meta_back["scale"] == 0.09
    assert meta_back["clearance"]["max"] == 2e-3 and meta_back["nan"] is None
    assert [p.name for p in tmp_path.iterdir()] == [f"p{suffix}"]  # no temporary file left


def test_csv_layout_and_dataset_euler_form(tmp_path: Path) -> None:
    poses = _poses(3)
    text = write_path(tmp_path / "p.csv", poses, {"a": 1}).read_text().splitlines()
    assert text[0] == "# a: 1" and text[1] == "x,y,z,qx,qy,qz,qw"
    xyz, quat = se3.to_xyz_quat(poses[0])
    assert np.allclose([float(v) for v in text[2].split(",")], np.r_[xyz, quat])
    v6 = np.array([[0.1, -0.2, 0.3, 0.4, -0.5, 0.6], [2.0, 2.0, 2.0, 0.0, 0.0, 0.0]])
    p = tmp_path / "rpy.csv"
    p.write_text("x,y,z,a,b,c\n" + "\n".join(",".join(str(x) for x in r) for r in v6) + "\n")
    back, _ = read_path(p)
    a, b, c = v6[0, 3:]
    assert np.allclose(back[0, :3, :3], se3.rot_x(c) @ se3.rot_y(b) @ se3.rot_z(a))
    assert np.allclose(back[:, :3, 3], v6[:, :3])


@pytest.mark.parametrize("content, message", [
    ("x,y,z,qx,qy,qz,qw\n0,0,0,0,0,0,1\n0,0,nan,0,0,0,1\n", "row 2 has a NaN"),
    ("x,y,z,qx,qy,qz,qw\n0,0,0,0,0,0,2\n", "row 1 has a quaternion of norm 2"),
    ("x,y,z,qx,qy,qz,qw\n0,0,0,0,0,1\n", "row 1 has 6 values, expected 7"),
    ("x,y,z,qx,qy,qz,qw\n0,0,zero,0,0,0,1\n", "not a number"),
    ("u,v,w\n1,2,3\n", "neither"),
    ("x,y,z,qx,qy,qz,qw\n", "no poses"),
    ("", "empty path file"),
])
def test_bad_csv(tmp_path: Path, content: str, message: str) -> None:
    p = tmp_path / "bad.csv"
    p.write_text(content)
    with pytest.raises(InputError, match=message):
        read_path(p)


def test_bad_files_other_formats(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        read_path(tmp_path / "missing.csv")
    with pytest.raises(InputError, match="unknown format"):
        read_path(tmp_path / "p.txt")
    j = tmp_path / "p.json"
    j.write_text("{not json")
    with pytest.raises(InputError, match="invalid JSON"):
        read_path(j)
    j.write_text(json.dumps({"poses": [[0, 0, 0, 0, 0]]}))
    with pytest.raises(InputError, match="rows of 7"):
        read_path(j)
    n = tmp_path / "p.npz"
    np.savez(n, poses=np.full((2, 4, 4), np.nan))
    with pytest.raises(InputError, match="not a finite rigid transform"):
        read_path(n)
    n.write_bytes(b"garbage")
    with pytest.raises(InputError, match="not a twinfit path"):
        read_path(n)
    with pytest.raises(InputError, match="shape"):
        write_path(tmp_path / "w.csv", np.zeros((3, 3)), {})
    assert not (tmp_path / "w.csv").exists()


@pytest.fixture(scope="module")
def bayonet():
    a = builtin_assembly()
    return a, TightFitEngine(a.static, a.moving, resolution=2e-4)


def test_validate_an_imported_path(tmp_path: Path, bayonet) -> None:
    a, e = bayonet
    twist = se3.make(se3.rot_z(np.linspace(TWIST, 0.0, 30)), np.zeros((30, 3)))
    z = np.linspace(0.0, LIFT, 60)
    lift = se3.make(np.broadcast_to(np.eye(3), (60, 3, 3)), np.stack([0 * z, 0 * z, z], 1))
    good = np.concatenate([twist, lift])
    path, _ = read_path(write_path(tmp_path / "import.csv", good, {"source": "another planner"}))
    report = validate_path(e, path, max_step_translation=1e-3, max_step_rotation=0.06)
    assert report.ok and report.colliding == 0 and report.long_steps == 0
    assert 0.3e-3 < report.min_distance <= CLEARANCE + 1e-9
    # the straight pull-out (no twist) collides; a coarse path has long steps
    straight = np.concatenate([a.q_start[None], se3.make(np.broadcast_to(a.q_start[:3, :3], (60, 3, 3)),
                                                          np.stack([0 * z, 0 * z, z], 1))])
    bad = validate_path(e, straight, max_step_translation=1e-3, max_step_rotation=0.06)
    assert not bad.ok and bad.colliding > 5 and bad.max_penetration > 1e-3
    assert "collide beyond the tolerance" in bad.problems[0]
    coarse = validate_path(e, good[::10], max_step_translation=1e-3, max_step_rotation=0.06)
    assert not coarse.ok and coarse.long_steps > 0 and coarse.colliding == 0
    # a pose grazing by 0.05 mm passes with a 0.1 mm tolerance and fails without one
    graze = se3.make(np.eye(3), [-(CLEARANCE + 0.05e-3), 0, 0]) @ a.q_start
    assert not validate_path(e, graze[None], 1.0, 1.0).ok
    assert validate_path(e, graze[None], 1.0, 1.0, tolerance=0.1e-3).ok


def test_a_bare_npy_array_of_poses_reads_and_a_bad_one_is_refused(tmp_path: Path) -> None:
    from twinfit_core.freeflying.paths import read_path

    poses = np.stack([se3.make(se3.rot_z(0.1 * i), [0.01 * i, 0.0, 0.0]) for i in range(5)])
    np.save(tmp_path / "p.npy", poses)
    got, meta = read_path(tmp_path / "p.npy")
    np.testing.assert_allclose(got, poses, atol=1e-12)
    assert meta == {}
    np.save(tmp_path / "bad.npy", np.zeros((3, 3)))
    with pytest.raises(InputError, match="poses must have shape"):
        read_path(tmp_path / "bad.npy")
    (tmp_path / "junk.npy").write_bytes(b"not numpy")
    with pytest.raises(InputError, match="not a readable .npy"):
        read_path(tmp_path / "junk.npy")
