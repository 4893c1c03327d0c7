"""Imported relative paths: step check against the path-wise IK's bounds, densify, exact contact report."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.errors import InputError
from twinfit_core.experiment import read_relative_path
from twinfit_core.freeflying import builtin_assembly, write_path
from twinfit_core.path_import import DENSIFY_FRACTION, check_imported_path, densify, step_bounds, steps
from twinfit_core.pathwise.problem import PathwiseConfig
from twinfit_core.registry import parse_registry

REPO = Path(__file__).resolve().parents[4]
BUILTIN_PATH = REPO / "config" / "paths" / "builtin.csv"
FAR_T, FAR_R = 0.12, 0.59  # a far goal joined straight on: 0.12 m and 0.59 rad from the path's start


@pytest.fixture(scope="module")
def assembly():
    return builtin_assembly()


@pytest.fixture(scope="module")
def joined() -> np.ndarray:
    """The built-in's path with a far goal pose joined straight to its first pose."""
    p = read_relative_path(BUILTIN_PATH)
    far = p[0] @ se3.make(se3.rot_x(FAR_R), [0.0, 0.0, FAR_T])
    return np.concatenate([far[None], p])


def test_bounds_follow_delta_and_the_deviation_radius(assembly):
    b = step_bounds(assembly)
    delta = PathwiseConfig().joint_step_limit_rad
    assert b.rotation_rad == pytest.approx(delta) and b.translation_m == pytest.approx(b.deviation_radius_m * delta)
    half = step_bounds(assembly, pathwise=PathwiseConfig(joint_step_limit_rad=delta / 2))
    assert half.translation_m == pytest.approx(b.translation_m / 2)
    # a deviation tolerance epsilon lowers delta to epsilon / D: the translation bound becomes epsilon
    eps = step_bounds(assembly, pathwise=PathwiseConfig(deviation_tolerance_m=0.01))
    assert eps.translation_m == pytest.approx(0.01) and eps.rotation_rad < delta


def test_own_path_passes_with_its_steps_and_no_contact(assembly):
    p = read_relative_path(BUILTIN_PATH)
    out, check = check_imported_path(p, assembly)
    np.testing.assert_array_equal(out, p)
    dt, dr = steps(p)
    assert check.poses == len(p) and check.poses_added == 0 and not check.densified
    assert check.max_translation_step_m == pytest.approx(dt.max()) and check.max_rotation_step_rad == pytest.approx(dr.max())
    assert check.colliding_poses == 0 and check.max_penetration_m == 0.0
    assert "no part-part contact" in check.summary()


def test_a_big_first_step_is_refused_with_its_size_index_and_the_hint(assembly, joined):
    with pytest.raises(InputError) as err:
        check_imported_path(joined, assembly, where="p.csv")
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("p.csv: 1 steps are beyond what the path-wise IK can take")
    assert "pose 0 -> 1, 120.0 mm and 0.5900 rad" in msg and "--densify" in msg


def test_densify_adds_the_right_count_and_every_step_is_within_the_bound(assembly, joined):
    b = step_bounds(assembly)
    out, check = check_imported_path(joined, assembly, densify_path=True)
    pieces = math.ceil(max(FAR_T / (DENSIFY_FRACTION * b.translation_m), FAR_R / (DENSIFY_FRACTION * b.rotation_rad)))
    assert check.densified and check.poses_added == pieces - 1 == len(out) - len(joined)
    dt, dr = steps(out)
    assert dt.max() <= DENSIFY_FRACTION * b.translation_m * (1 + 1e-9)
    assert dr.max() <= DENSIFY_FRACTION * b.rotation_rad * (1 + 1e-9)
    np.testing.assert_allclose(out[0], joined[0])
    np.testing.assert_allclose(out[pieces:], joined[1:])  # the original poses are kept
    assert check.colliding_poses == 0
    assert f"({pieces - 1} added by --densify)" in check.summary()


def test_densify_of_a_fine_path_adds_nothing():
    p = np.stack([se3.make(se3.rot_z(0.01 * i), [0.001 * i, 0, 0]) for i in range(5)])
    out, added = densify(p, 0.01, 0.1)
    assert added == 0 and np.allclose(out, p)
    with pytest.raises(InputError, match="positive"):
        densify(p, 0.0, 0.1)


def test_a_penetrating_path_is_reported_with_depth_and_index(assembly):
    p = read_relative_path(BUILTIN_PATH)
    k = len(p) - 3  # the shaft inside the keyhole: a sideways shift goes into the plate
    shifted = p.copy()
    shifted[k] = p[k] @ se3.make(np.eye(3), [0.004, 0.0, 0.0])
    _, check = check_imported_path(shifted, assembly)
    assert check.colliding_poses >= 1 and check.max_penetration_index == k and check.max_penetration_m > 1e-4
    assert f"at pose {k}" in check.summary() and "beyond the exact tolerance" in check.summary()


def test_registry_densify_key(tmp_path):
    doc = {"assemblies": {"b": {"builtin": True, "relative_path": str(BUILTIN_PATH), "densify": True}}}
    assert parse_registry(doc).get("b").densify
    with pytest.raises(InputError, match="densify must be true or false"):
        parse_registry({"assemblies": {"b": {"builtin": True, "relative_path": str(BUILTIN_PATH), "densify": "yes"}}})
    with pytest.raises(InputError, match="densify applies to a relative_path"):
        parse_registry({"assemblies": {"b": {"builtin": True, "densify": True}}})


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "twinfit_core.cli", *args], capture_output=True, text=True,
                          timeout=120)


@pytest.fixture(scope="module")
def joined_file(tmp_path_factory, joined) -> Path:
    return write_path(tmp_path_factory.mktemp("paths") / "joined.csv", joined)


@pytest.mark.parametrize("command", ["plan", "experiment"])
def test_cli_refuses_the_big_step_with_exit_2_and_one_line(joined_file, command):
    extra = ["--valid", "1", "--algorithm", "dual_cpw"] + (["--no-report"] if command == "experiment" else [])
    out = _cli(command, "--assembly", "builtin", "--path", str(joined_file), "--json", "--quiet", *extra)
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert "pose 0 -> 1" in out.stderr and "--densify" in out.stderr


def test_cli_densify_without_a_path_is_a_one_line_error():
    out = _cli("plan", "--assembly", "builtin", "--densify", "--quiet")
    assert out.returncode == 2 and "--densify applies to an imported path" in out.stderr


def test_cli_plan_json_reports_the_path_check(joined_file, assembly):
    out = _cli("plan", "--assembly", "builtin", "--path", str(joined_file), "--densify", "--json", "--quiet",
               "--no-collisions", "--time-budget", "3", "--workers", "1")
    assert out.returncode in (0, 1), out.stderr
    check = json.loads(out.stdout)["path_check"]
    b = step_bounds(assembly)
    pieces = math.ceil(max(FAR_T / (DENSIFY_FRACTION * b.translation_m), FAR_R / (DENSIFY_FRACTION * b.rotation_rad)))
    assert check["densified"] and check["poses_added"] == pieces - 1
    assert check["max_rotation_step_rad"] <= DENSIFY_FRACTION * check["step_bound_rotation_rad"] * (1 + 1e-9)
    assert check["colliding_poses"] == 0 and check["max_penetration_index"] == 0
    assert {"max_translation_step_index", "max_rotation_step_index", "max_penetration_m"} <= set(check)


def test_cli_experiment_summary_line(joined_file):
    out = _cli("experiment", "--assembly", "builtin", "--path", str(joined_file), "--densify", "--quiet",
               "--algorithm", "dual_cpw", "--valid", "1", "--max-trials", "3", "--no-report", "--no-collisions",
               "--workers", "1")
    assert out.returncode in (0, 1), out.stderr
    assert "added by --densify" in out.stdout and "no part-part contact" in out.stdout
