"""Cell configuration (config/cell.yaml), its validation, and the cell-size bounds."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from twinfit_core.cell.bounds import UR5E_ARM_LENGTH, cell_bounds, part_diameter
from twinfit_core.cell.config import (
    cell_config_from_dict,
    cell_config_to_dict,
    default_cell_config,
    load_cell_config,
    write_cell_config,
)
from twinfit_core.errors import InputError
from twinfit_core.kinematics.ur5e import UR5E_LIMITS

REPO = Path(__file__).resolve().parents[4]
SHIPPED = REPO / "config" / "cell.yaml"


def test_shipped_cell_yaml_equals_the_built_in_defaults():
    assert load_cell_config(SHIPPED) == default_cell_config()


def test_default_layout_faces_the_arms_across_the_table():
    cfg = default_cell_config()
    assert cfg.base_distance == pytest.approx(0.9)
    left, right = cfg.left.base_pose, cfg.right.base_pose
    np.testing.assert_allclose(left[:3, 3], [-0.45, 0, 0])
    np.testing.assert_allclose(right[:3, 3], [0.45, 0, 0])
    # at q = 0 a UR arm stretches along -x of its base frame: both point at the table centre
    np.testing.assert_allclose(left[:3, :3] @ [-1, 0, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(right[:3, :3] @ [-1, 0, 0], [-1, 0, 0], atol=1e-12)
    # base_link (REP-103, x forward) = base turned by pi: x forward points at the centre as well
    np.testing.assert_allclose(cfg.left.base_link_pose[:3, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(cfg.right.base_link_pose[:3, 0], [-1, 0, 0], atol=1e-12)
    assert cfg.tool.tool0_tcp[2, 3] == pytest.approx(0.16)
    assert default_cell_config(base_distance=1.2, table_height=0.9).base_distance == pytest.approx(1.2)


def test_default_limits_match_the_kinematics_module():
    lim = default_cell_config().limits.to_joint_limits()
    for name in ("lower", "upper", "velocity", "acceleration"):
        np.testing.assert_array_equal(getattr(lim, name), getattr(UR5E_LIMITS, name))
    assert default_cell_config().limits.jerk == (50.0,) * 6


def test_round_trip_with_obstacles(tmp_path):
    data = cell_config_to_dict(default_cell_config())
    data["obstacles"] = [{"name": "fixture", "size": [0.1, 0.2, 0.3], "xyz": [0.0, 0.3, 0.15]}]
    data["safety_margin"] = 0.02
    cfg = cell_config_from_dict(data)
    path = write_cell_config(cfg, tmp_path / "cell.yaml")
    again = load_cell_config(path)
    assert again == cfg
    assert again.obstacles[0].name == "fixture" and again.safety_margin == 0.02
    assert not list(tmp_path.glob(".*tmp"))  # written via temp file + rename


def _bad(mutate):
    data = copy.deepcopy(cell_config_to_dict(default_cell_config()))
    mutate(data)
    return data


@pytest.mark.parametrize(("mutate", "message"), [
    (lambda d: d["arms"].pop("right"), "missing key 'arms.right'"),
    (lambda d: d["arms"]["left"].pop("base_xyz"), "missing key 'arms.left.base_xyz'"),
    (lambda d: d.pop("table"), "missing key 'table'"),
    (lambda d: d["tool"].pop("tcp_xyz"), "missing key 'tool.tcp_xyz'"),
    (lambda d: d["table"].__setitem__("height", float("nan")), "table.height must be finite"),
    (lambda d: d["tool"]["tcp_xyz"].__setitem__(2, float("inf")), "tool.tcp_xyz[2] must be finite"),
    (lambda d: d["table"].__setitem__("size_x", -1.0), "table.size_x must be > 0"),
    (lambda d: d["table"].__setitem__("size_y", "wide"), "table.size_y must be a number"),
    (lambda d: d["arms"]["right"].__setitem__("base_xyz", [1.0, 2.0]), "arms.right.base_xyz must be a list of 3"),
    (lambda d: d["arms"]["right"].__setitem__("base_xyz", [-0.45, 0.0, 0.0]), "coincide"),
    (lambda d: d["joint_limits"]["velocity"].__setitem__(0, 0.0), "joint_limits.velocity[0] must be > 0"),
    (lambda d: d["joint_limits"]["lower"].__setitem__(2, 4.0), "joint_limits.lower[2]"),
    (lambda d: d["gripper"].__setitem__("default_opening", 0.2), "gripper.default_opening"),
    (lambda d: d.__setitem__("safety_margin", -0.01), "safety_margin must be >= 0"),
    (lambda d: d.__setitem__("obstacles", [{"name": "a", "size": [0.1, 0.0, 0.1], "xyz": [0, 0, 0]}]),
     "obstacles[0].size"),
    (lambda d: d.__setitem__("obstacles", [{"size": [0.1, 0.1, 0.1], "xyz": [0, 0, 0]}]),
     "missing key 'obstacles[0].name'"),
])
def test_bad_config_gives_a_one_line_input_error_naming_the_key(mutate, message):
    with pytest.raises(InputError) as err:
        cell_config_from_dict(_bad(mutate))
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_bad_files(tmp_path):
    with pytest.raises(InputError, match="cannot read cell config"):
        load_cell_config(tmp_path / "missing.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("arms: [1, 2\n")
    with pytest.raises(InputError, match="not valid YAML"):
        load_cell_config(broken)
    nan = tmp_path / "nan.yaml"
    data = cell_config_to_dict(default_cell_config())
    data["safety_margin"] = float("nan")
    nan.write_text(yaml.safe_dump(data))
    with pytest.raises(InputError, match=r"nan.yaml: safety_margin must be finite"):
        load_cell_config(nan)


def test_cell_bounds_formulas():
    b = cell_bounds(0.9, 0.1, 0.06, arm_length=0.85)
    assert pytest.approx(0.16) == b.D
    assert pytest.approx(0.45 + 0.08 + 0.85) == b.C
    assert b.C_min == pytest.approx(0.16 + 0.85)
    assert pytest.approx(0.04 - 0.225 + 0.425) == b.SSD
    # C_min is C at B = D, and C grows with B at rate 1/2
    at_d = cell_bounds(0.16, 0.1, 0.06, arm_length=0.85)
    assert pytest.approx(at_d.C_min) == at_d.C
    assert pytest.approx(0.1) == cell_bounds(1.1, 0.1, 0.06, 0.85).C - b.C
    assert cell_bounds(0.9, 0.1, 0.06).arm_length == UR5E_ARM_LENGTH


def test_cell_bounds_rejects_b_below_d_with_an_explanation():
    with pytest.raises(InputError, match=r"B=0.1 m is smaller than D=d1\+d2=0.16 m"):
        cell_bounds(0.1, 0.1, 0.06)
    for bad in (float("nan"), -1.0, 0.0, float("inf")):
        with pytest.raises(InputError, match="base_distance_B must be a finite number > 0"):
            cell_bounds(bad, 0.1, 0.1)
    with pytest.raises(InputError, match="d2 must be"):
        cell_bounds(1.0, 0.1, float("nan"))


def test_part_diameter_is_the_largest_vertex_distance():
    box = trimesh.creation.box((0.05, 0.04, 0.08))
    assert part_diameter(box.vertices) == pytest.approx(math.sqrt(0.05**2 + 0.04**2 + 0.08**2))
    cyl = trimesh.creation.cylinder(radius=0.025, height=0.07, sections=64)  # > 64 vertices: hull path
    assert part_diameter(cyl.vertices) == pytest.approx(math.hypot(0.05, 0.07), rel=1e-9)
    with pytest.raises(InputError):
        part_diameter(np.zeros((3, 2)))
    with pytest.raises(InputError):
        part_diameter(np.array([[0.0, 0.0, np.nan]]))
