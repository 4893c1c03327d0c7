"""The published setup as a cell (``--cell paper``): the UR5 CB kinematics, the part on the tool axis,
the ``arms_only`` collision model, and the command-line choice recorded with plans and experiments."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh
from twinfit_core import se3
from twinfit_core.cell.choice import cell_for_assembly, load_cell_choice, paper_cell_path, part_d6
from twinfit_core.cell.config import (
    cell_config_from_dict,
    cell_config_to_dict,
    default_cell_config,
    load_cell_config,
)
from twinfit_core.cell.geometry import ur5e_link_capsules
from twinfit_core.cell.urdf import cell_urdf
from twinfit_core.collision.world import CellCollisionWorld
from twinfit_core.errors import InputError
from twinfit_core.kinematics.ur5e import UR5E, fk, fk_frames, ik

REPO = Path(__file__).resolve().parents[4]
PAPER = REPO / "config" / "cell_paper.yaml"
BUILTIN_PATH = REPO / "config" / "paths" / "builtin.csv"
UP = np.array([0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0])  # arm straight up


@pytest.fixture(scope="module")
def paper():
    return load_cell_config(PAPER)


def _wrapped(a):
    return np.abs((np.asarray(a) + np.pi) % (2 * np.pi) - np.pi)


# ----------------------------------------------------------------------------- kinematics
def test_ur5_cb_params_round_trip_through_ik(paper):
    params = paper.kinematics.params
    assert (params.d1, params.a2, params.a3, params.d4, params.d5) == (0.074, -0.4251, -0.39215, 0.10915, 0.09465)
    rng = np.random.default_rng(3)
    q = rng.uniform(-math.pi, math.pi, (500, 6))
    q[:, 4] = np.where(np.abs(np.sin(q[:, 4])) < 0.05, 0.5, q[:, 4])  # away from the wrist singularity
    for tool in (None, paper.tool.tool0_tcp):
        sol, valid = ik(fk(q, params, tool), params, tool)
        err = np.where(valid, _wrapped(sol - q[:, None, :]).max(axis=-1), np.inf).min(axis=1)
        assert err.max() < 1e-8  # IK of FK(q) contains q
        back = fk(sol, params, tool)[valid]
        np.testing.assert_allclose(back, np.repeat(fk(q, params, tool), 8, axis=0)[valid.ravel()], atol=1e-9)
    # the UR5e IK does not solve the UR5's poses: the parameters matter
    sol, valid = ik(fk(q[:20], params), UR5E)
    assert np.all(np.where(valid, _wrapped(sol - q[:20, None, :]).max(axis=-1), np.inf).min(axis=1) > 1e-3)


def test_the_part_distance_is_the_references_d6(paper):
    """TCP = part_d6 - d6 beyond the flange: FK with that tool is the reference's chain with d6 = part_d6."""
    from twinfit_core.freeflying import builtin_assembly

    class Named:
        def __init__(self, name):
            self.name = name

    q = np.random.default_rng(0).uniform(-math.pi, math.pi, (50, 6))
    for name, d6 in (("az", 0.2077), ("abc", 0.2480), ("16505", 0.2077), ("06397", 0.2577)):
        cell = cell_for_assembly(paper, Named(name))
        assert cell.tool.tcp_xyz == pytest.approx((0.0, 0.0, d6 - 0.0823))
        reference = replace(paper.kinematics.params, d6=d6)
        np.testing.assert_allclose(fk(q, cell.kinematics.params, cell.tool.tool0_tcp), fk(q, reference), atol=1e-12)
    # another assembly: d6 + 0.05 m + the larger part's radius; the default cell has no per-assembly TCP
    asm = builtin_assembly()
    radius = max(np.linalg.norm(np.asarray(p.vertices)[:, None] - np.asarray(p.vertices)[None], axis=-1).max()
                 for p in (asm.static, asm.moving)) / 2
    assert part_d6(paper, asm) == pytest.approx(0.0823 + 0.05 + radius)
    assert cell_for_assembly(default_cell_config(), asm) == default_cell_config()


# ----------------------------------------------------------------------------- the cell file
def test_the_paper_cell_loads(paper):
    assert paper_cell_path() == PAPER
    assert paper.kinematics.model == "ur5_cb" and paper.collision_model == "arms_only"
    assert paper.tool.gripper == "none" and not paper.tool.has_gripper
    assert dict(paper.tool.part_d6) == {"az": 0.2077, "abc": 0.2480, "16505": 0.2077, "06397": 0.2577}
    assert paper.left == default_cell_config().left and paper.right == default_cell_config().right
    assert cell_config_from_dict(cell_config_to_dict(paper)) == paper
    world = CellCollisionWorld(replace(paper, collision_model="full"))
    assert all(c.kind == "arm" for c in world.capsules)  # no gripper bodies in either model
    assert world.params == paper.kinematics.params
    # the capsules follow the UR5's lengths: the upper-arm tube spans a2, the base sits below d1
    caps = {c.name: c for c in world.capsules[:world._k]}
    assert caps["upper_arm"].length == pytest.approx(0.4251)
    assert caps["base"].p1[2] == pytest.approx(0.074 - (UR5E.d1 - 0.09))
    assert "left_robotiq_85_base_link" in cell_urdf(default_cell_config())
    assert 'name="left_finger_left_pad"' not in cell_urdf(paper)
    # the UR5's arm straight up is free of self-contact, as the UR5e's
    assert not CellCollisionWorld(paper).check(np.concatenate([UP, UP])).colliding[0]


def test_the_default_cell_is_unchanged():
    cell = default_cell_config()
    assert cell.kinematics.params == UR5E and cell.collision_model == "full" and cell.tool.gripper == "robotiq_2f85"
    assert load_cell_config(REPO / "config" / "cell.yaml") == cell
    base = ur5e_link_capsules()[0]
    assert (base.p0, base.p1) == ((0.0, 0.0, 0.03), (0.0, 0.0, 0.09))
    assert load_cell_choice("default") == (cell, "default")
    # a file without the new keys is the UR5e with the full model
    data = cell_config_to_dict(cell)
    del data["kinematics"], data["collision_model"]
    assert cell_config_from_dict(data) == cell


@pytest.mark.parametrize(("mutate", "message"), [
    (lambda d: d["kinematics"].__setitem__("a2", 0.425), "kinematics.a2 must be < 0"),
    (lambda d: d["kinematics"].pop("d4"), "missing key 'kinematics.d4'"),
    (lambda d: d["kinematics"].__setitem__("d6", "long"), "kinematics.d6 must be a number"),
    (lambda d: d["kinematics"].__setitem__("a7", 0.1), "kinematics: unknown key(s) a7"),
    (lambda d: d.__setitem__("collision_model", "parts_only"), "collision_model must be one of full, arms_only"),
    (lambda d: d["tool"].__setitem__("gripper", "2f140"), "tool.gripper must be one of"),
    (lambda d: d["tool"].__setitem__("part_d6", {"az": -0.2}), "tool.part_d6.az must be > 0"),
])
def test_bad_cell_values_give_one_line(mutate, message):
    data = cell_config_to_dict(load_cell_config(PAPER))
    mutate(data)
    with pytest.raises(InputError) as err:
        cell_config_from_dict(data)
    assert message in str(err.value) and "\n" not in str(err.value)


# ----------------------------------------------------------------------------- collision models
def _ik_world(cell, arm, T_world_tcp):
    """An IK solution whose arm links are clear of the table by 5 cm (elbow up)."""
    sol, valid = ik(se3.inverse(cell.arm(arm).base_pose) @ T_world_tcp, cell.kinematics.params, cell.tool.tool0_tcp)
    frames = cell.arm(arm).base_pose @ fk_frames(sol, cell.kinematics.params)
    lowest = frames[..., 1:, 2, 3].min(axis=-1)  # frame origins above the table top
    k = int(np.argmax(np.where(valid & (lowest > 0.05), frames[..., 2, 2, 3], -np.inf)))
    assert valid[k]
    return sol[k]


def test_arms_only_ignores_the_gripper_part_and_table_contacts_that_full_reports():
    full_cell = default_cell_config()
    arms_cell = replace(full_cell, collision_model="arms_only")
    # R2's fingertips 2 mm into the table top, its wrist 0.15 m above it
    q = np.concatenate([UP, _ik_world(full_cell, "right", se3.make(se3.rot_x(math.pi), [0.1, 0.3, 0.003]))])
    full, arms = CellCollisionWorld(full_cell), CellCollisionWorld(arms_cell)
    r = full.check(q, report_pairs=True)
    assert r.colliding[0] and r.pairs[0][1] == "table" and "finger" in r.pairs[0][0]
    assert not arms.check(q).colliding[0]
    assert arms.checks_environment is False and all(c.kind == "arm" for c in arms.capsules)
    assert full.closest_pairs(q, 0.05)[0][0] == 0.0 and arms.closest_pairs(q, 0.05)[0][0] > 0.01
    # a held part reaching into the table, the gripper 5 cm above it
    box = trimesh.creation.box((0.03, 0.03, 0.12))
    grasp = se3.make(np.eye(3), [0.0, 0.0, 0.05])  # the box's centre 5 cm beyond the TCP
    q2 = np.concatenate([UP, _ik_world(full_cell, "right", se3.make(se3.rot_x(math.pi), [0.1, 0.3, 0.1]))])
    for world in (full, arms):
        world.set_part("right", box.vertices, box.faces, grasp, opening=0.04)
    assert full.part_names == arms.part_names == ("B2",)
    r = full.check(q2, report_pairs=True)
    assert r.colliding[0] and r.pairs[0] == ("B2", "table")
    assert not arms.check(q2).colliding[0] and arms.static_collisions == []


def test_arms_only_still_sees_the_arms_touching_each_other():
    cell = replace(default_cell_config(), collision_model="arms_only")
    # both arms stretched towards each other at table height: the forearms/wrists meet in the middle
    stretched = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    r = CellCollisionWorld(cell).check(np.concatenate([stretched, stretched]), report_pairs=True)
    assert r.colliding[0] and r.pairs[0][0].startswith("left/") and r.pairs[0][1].startswith("right/")


# ----------------------------------------------------------------------------- the command line
def test_plan_with_the_paper_cell_records_it(capsys):
    from twinfit_core.cli import main

    rc = main(["plan", "--assembly", "builtin", "--cell", "paper", "--collision-model", "arms_only", "--path",
               str(BUILTIN_PATH), "--algorithm", "gpw", "--valid", "1", "--time-budget", "30", "--workers", "1",
               "--json", "--quiet"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["success"] and out["plan_id"]
    cell = out["cell"]
    assert cell["name"] == "paper" and cell["source"] == str(PAPER) and cell["model"] == "ur5_cb"
    assert cell["collision_model"] == "arms_only" and cell["gripper"] == "none"
    assert cell["dh"]["a3"] == -0.39215 and cell["tcp_xyz"][2] > 0.05


def test_experiment_with_the_paper_cell_records_it_and_searches_in_it(capsys):
    from twinfit_core.cli import main

    records = {}
    for cell in ("default", "paper"):
        rc = main(["experiment", "--assembly", "builtin", "--path", str(BUILTIN_PATH), "--algorithm", "gpw",
                   "--valid", "2", "--max-trials", "6", "--workers", "1", "--json", "--quiet", "--no-report",
                   "--cell", cell, "--collision-model", "full"])
        records[cell] = json.loads(capsys.readouterr().out)
        assert rc == 0 and records[cell]["valid"] == 2
    paper, default = records["paper"]["cell"], records["default"]["cell"]
    assert paper["name"] == "paper" and paper["collision_model"] == "full" and paper["model"] == "ur5_cb"
    assert default["name"] == "default" and default["model"] == "ur5e" and default["gripper"] == "robotiq_2f85"
    # the same placements give other joint paths: the search ran with the UR5's kinematics
    assert records["paper"]["values"]["makespan_deg"] != records["default"]["values"]["makespan_deg"]


@pytest.mark.parametrize(("extra", "message"), [
    (["--cell", "lab"], "--cell must be one of default, paper or a cell YAML file, got 'lab'"),
    (["--cell", "missing.yaml"], "--cell: no such cell file 'missing.yaml'"),
    (["--collision-model", "grippers"], "invalid choice: 'grippers'"),
])
def test_bad_cell_options_give_one_line(extra, message, capsys):
    from twinfit_core.cli import main

    try:
        rc = main(["plan", "--assembly", "builtin", "--path", str(BUILTIN_PATH), "--quiet", *extra])
    except SystemExit as exc:  # argparse: one line, exit 2
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and message in err and err.strip().count("\n") == 0


def test_a_bad_cell_file_gives_one_line(tmp_path, capsys):
    from twinfit_core.cli import main

    data = cell_config_to_dict(load_cell_config(PAPER))
    data["kinematics"]["d1"] = -0.074
    bad = tmp_path / "bad_cell.yaml"
    bad.write_text(json.dumps(data))
    assert main(["plan", "--assembly", "builtin", "--path", str(BUILTIN_PATH), "--quiet", "--cell", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad_cell.yaml: kinematics.d1 must be > 0 m" in err and err.strip().count("\n") == 0
