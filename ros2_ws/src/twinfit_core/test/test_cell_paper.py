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


# ----------------------------------------------------------------------------- execution in the paper cell
class _Named:
    """An assembly as far as the per-assembly TCP needs it: its registry name."""

    def __init__(self, name: str) -> None:
        self.name = name


@pytest.fixture(scope="module")
def paper_az():
    """``--cell paper`` specialized to az (TCP 0.1254 m beyond the flange)."""
    return cell_for_assembly(load_cell_choice("paper")[0], _Named("az"))


Q_ARM = np.array([0.3, -1.2, 1.4, -1.8, -1.5, 0.2])  # a configuration away from the singularities


def test_straight_tcp_lines_follow_the_paper_arms_fk(paper_az):
    from twinfit_core.execution.operation import tool_z_line

    params, tool = paper_az.kinematics.params, paper_az.tool.tool0_tcp
    q = np.concatenate([Q_ARM, Q_ARM[::-1] * [1, 1, 1, 1, 1, -1]])
    line = tool_z_line(q, paper_az, -0.05, 1000.0, arms=("left", "right"))
    np.testing.assert_allclose(line[0], q, atol=1e-9)
    for cols in (slice(0, 6), slice(6, 12)):
        T0 = fk(q[cols], params, tool)
        T = fk(line[:, cols], params, tool)
        along = (T[:, :3, 3] - T0[:3, 3]) @ T0[:3, 2]  # signed distance along the start's tool z
        off = np.linalg.norm(T[:, :3, 3] - T0[:3, 3] - along[:, None] * T0[:3, 2], axis=1)
        assert off.max() < 1e-6 and along[-1] == pytest.approx(-0.05, abs=1e-6)
        np.testing.assert_allclose(T[:, :3, :3], np.broadcast_to(T0[:3, :3], T[:, :3, :3].shape), atol=1e-6)
        # the UR5e's fk of the same joints is no straight line: the arm model decided the joints
        U = fk(line[:, cols], UR5E, tool)
        u_along = (U[:, :3, 3] - U[0, :3, 3]) @ U[0, :3, 2]
        assert np.linalg.norm(U[:, :3, 3] - U[0, :3, 3] - u_along[:, None] * U[0, :3, 2], axis=1).max() > 1e-4


def test_the_pair_bottom_relative_poses_and_deviation_use_the_paper_arms_fk(paper_az):
    from twinfit_core.execution.deviation import relative_deviation, relative_poses
    from twinfit_core.execution.operation_end import _reverse_right_tcp, pair_bottom

    params, tool = paper_az.kinematics.params, paper_az.tool.tool0_tcp
    pts = np.array([[0.0, 0.0, 0.05], [0.02, -0.03, 0.1], [-0.04, 0.01, 0.0]])
    q_left = np.stack([Q_ARM, Q_ARM + 0.1])
    world = paper_az.left.base_pose @ fk(q_left, params, tool)
    expected = np.min(np.einsum("kij,pj->kpi", world[:, :3, :3], pts)[..., 2] + world[:, None, 2, 3], axis=1)
    np.testing.assert_allclose(pair_bottom(paper_az, q_left, pts), expected, atol=1e-12)

    g1, g2 = se3.make(se3.rot_x(0.4), [0.0, 0.01, 0.03]), se3.make(se3.rot_y(-0.2), [0.02, 0.0, 0.04])
    q_plan = np.concatenate([Q_ARM, Q_ARM + [0.2, 0.1, -0.1, 0.0, 0.3, 0.0]])[None]
    q_real = q_plan + np.array([0.0] * 6 + [0.01, -0.02, 0.0, 0.015, 0.0, 0.0])

    def rel(q):
        b1 = paper_az.left.base_pose @ fk(q[:, :6], params, tool) @ g1
        b2 = paper_az.right.base_pose @ fk(q[:, 6:], params, tool) @ g2
        return se3.inverse(b1) @ b2

    np.testing.assert_allclose(relative_poses(q_real, paper_az, g1, g2), rel(q_real), atol=1e-12)
    dev = relative_deviation(q_real, q_plan, paper_az, g1, g2)
    shift = float(np.linalg.norm(rel(q_real)[0, :3, 3] - rel(q_plan)[0, :3, 3]))
    assert dev.max_translation_m == pytest.approx(shift, abs=1e-12) and shift > 1e-3
    # the default cell's arm puts the parts elsewhere on the same joints
    default = relative_deviation(q_real, q_plan, default_cell_config(), g1, g2)
    assert abs(default.max_translation_m - shift) > 1e-5

    # R2 back along its path until its TCP (paper fk) moved the distance
    path = np.repeat(q_plan, 30, axis=0)
    path[:, 6] += np.linspace(-0.3, 0.0, 30)
    back = _reverse_right_tcp(path, paper_az, 0.05)
    tcp = fk(back[:, 6:], params, tool)[:, :3, 3]
    moved = np.linalg.norm(tcp - tcp[0], axis=1)
    assert moved[-1] >= 0.05 and moved[-2] < 0.05


# ----------------------------------------------------------------------------- grasps without a gripper
def _cube(lo, hi, spacing: float = 0.005) -> np.ndarray:
    axes = [np.linspace(a, b, int(np.ceil((b - a) / spacing)) + 1) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def test_grasps_are_ranked_with_the_cells_tool_without_finger_terms(paper_az):
    from twinfit_core import grasps

    tool = paper_az.tool
    p0, p1, radius, finger = grasps._capsule_arrays(0.05, tool)
    assert not finger.any() and len(radius) == 1  # the wrist only
    np.testing.assert_allclose(p0[0], [0.0, 0.0, -tool.tcp_xyz[2]], atol=1e-12)  # behind the flange
    assert grasps._capsule_arrays(0.05)[3].sum() == 4  # the 2F-85's knuckles and pads

    # B1 a bar held at the TCP, B2 a block beside it where the 2F-85's pads would be
    bar = _cube((-0.01, -0.01, -0.005), (0.01, 0.01, 0.06))
    block = _cube((-0.01, 0.03, -0.03), (0.01, 0.05, 0.0))
    path = np.repeat(np.eye(4)[None], 2, axis=0)
    right = grasps.end_grasp(block, np.array([0.0, -1.0, 0.0]), 0.01)  # from the side away from the bar
    with_fingers = grasps.grasps_clearance(bar, block, path, np.eye(4), right)
    without = grasps.grasps_clearance(bar, block, path, np.eye(4), right, tool=tool)
    assert with_fingers < 0.0 < without

    # the ranking maximizes the tool's own clearance; a cell without a gripper has no release opening
    # to rank by and no fingers to retreat from
    assert grasps.release_needs(paper_az) is None and grasps.release_needs(default_cell_config()) is not None
    assert grasps.retreat_distance(bar, 0.05, np.array([0.0, 0.0, -1.0]), 0.012, tool=tool) == 0.0
    left_t, right_t = grasps.default_grasps(bar, block, path, tool=tool)
    left_f, right_f = grasps.default_grasps(bar, block, path)
    chosen = grasps.grasps_clearance(bar, block, path, left_t, right_t, tool=tool)
    assert chosen > 0.0
    assert chosen >= grasps.grasps_clearance(bar, block, path, left_f, right_f, tool=tool) - 1e-3


def test_choose_grasps_judges_the_assemblys_own_grasps_with_the_cells_tool(paper_az):
    from twinfit_core import grasps

    class Part:
        def __init__(self, vertices):
            self.vertices = vertices

    class Pair:
        """Own grasps whose 2F-85 fingers would reach into the other part (but not the wrist)."""

        def __init__(self):
            self.name = "az"
            self.static = Part(_cube((-0.01, -0.01, -0.005), (0.01, 0.01, 0.06)))
            self.moving = Part(_cube((-0.01, 0.03, -0.03), (0.01, 0.05, 0.0)))
            self.left_grasp = np.eye(4)
            self.right_grasp = grasps.end_grasp(self.moving.vertices, np.array([0.0, -1.0, 0.0]), 0.01)

    pair = Pair()
    path = np.repeat(np.eye(4)[None], 2, axis=0)
    lg, rg = grasps.choose_grasps(pair, path, paper_az)
    np.testing.assert_allclose(lg, pair.left_grasp, atol=1e-12)  # no gripper: nothing collides, kept
    np.testing.assert_allclose(rg, pair.right_grasp, atol=1e-12)
    lg2, rg2 = grasps.choose_grasps(pair, path, default_cell_config())
    assert not (np.allclose(lg2, pair.left_grasp) and np.allclose(rg2, pair.right_grasp))  # the 2F-85 would


def test_the_paper_cell_samples_placements_as_the_reference_code(tmp_path):
    import yaml
    from twinfit_core.cell.choice import load_cell_choice
    from twinfit_core.cell.config import cell_config_from_dict, cell_config_to_dict
    from twinfit_core.errors import InputError
    from twinfit_core.pathwise.region import region_from_cell

    paper, _ = load_cell_choice("paper")
    default, _ = load_cell_choice("default")
    assert region_from_cell(paper).rotations == "euler"
    assert region_from_cell(default).rotations == "tilt_spin"
    data = cell_config_to_dict(paper)
    assert cell_config_from_dict(yaml.safe_load(yaml.safe_dump(data))).placement_rotations == "euler"
    data["placement_rotations"] = "sobol"
    with pytest.raises(InputError, match="placement_rotations"):
        cell_config_from_dict(data)
