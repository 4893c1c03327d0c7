"""The built-in bayonet: watertight parts of the stated sizes, a clearance <= 0.5 mm measured
exactly with coal, a straight pull-out that collides (rotation is needed), a valid path, and grasps
whose 2F-85 (the cell's capsule model) keeps the safety margin from the other part and the other
gripper along the whole disassembly (coal on the capsules, and the real cell collision world)."""

from __future__ import annotations

import coal
import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.cell.config import default_cell_config
from twinfit_core.cell.geometry import PALM_Z, gripper_capsules
from twinfit_core.collision.bvh import bvh_mesh
from twinfit_core.freeflying import TightFitEngine, builtin_assembly, builtin_grasps
from twinfit_core.freeflying.builtin_assembly import CLEARANCE, LIFT, PLATE_THICKNESS, TWIST


@pytest.fixture(scope="module")
def bayonet():
    a = builtin_assembly()
    return a, TightFitEngine(a.static, a.moving, resolution=2e-4)


def _lift(z: np.ndarray, angle: float = 0.0) -> np.ndarray:
    return se3.make(np.broadcast_to(se3.rot_z(angle), (len(z), 3, 3)), np.stack([0 * z, 0 * z, z], axis=1))


def test_parts_are_watertight_and_sized() -> None:
    a = builtin_assembly()
    for part in (a.static, a.moving):
        assert part.report.watertight and part.report.bodies == 1 and not part.report.warnings
        assert part.to_trimesh().is_winding_consistent and part.report.volume > 0
        assert 0.01 < float(np.max(part.extent)) < 0.08  # a few centimetres
    assert np.allclose(a.static.extent, [0.075, 0.04, 0.008])
    assert np.allclose(a.static.vertices.min(axis=0), [-0.055, -0.02, 0.0])
    assert np.allclose(a.moving.extent, [0.018, 0.018, 0.0607], atol=1e-4)  # head 18 mm x 48 mm
    assert a.static.report.repaired == []  # generated outward-facing, nothing to repair
    assert a.moving.report.volume < a.static.report.volume


def test_clearance_measured_exactly(bayonet) -> None:
    a, e = bayonet
    d = float(e.distance_exact(a.q_start)[0])
    assert 0.0 < d <= 0.5e-3
    assert d == pytest.approx(CLEARANCE, abs=0.01e-3)  # chords of the round hole cost microns
    assert not e.collide_exact(a.q_start)[0] and not e.collide_exact(a.q_goal)[0]
    assert np.allclose(a.q_start, se3.make(se3.rot_z(TWIST), np.zeros(3)))


def test_straight_pull_out_collides_so_rotation_is_needed(bayonet) -> None:
    a, e = bayonet
    z = np.linspace(0.0, LIFT, 300)
    assert e.collide_exact(_lift(z, TWIST)).any()  # up: lug hits the plate from below
    assert e.collide_exact(_lift(-z[z < 0.01], TWIST)).any()  # down: head lands on the plate
    for d in ([0.003, 0, 0], [0, -0.003, 0]):  # sideways: the shaft is in the hole
        assert e.collide_exact(se3.make(np.eye(3), d) @ a.q_start)[0]


def test_hand_made_path_is_valid(bayonet) -> None:
    a, e = bayonet
    twist = se3.make(se3.rot_z(np.linspace(TWIST, 0.0, 200)), np.zeros((200, 3)))
    lift = _lift(np.linspace(0.0, LIFT, 400))
    path = np.concatenate([twist, lift])
    assert np.allclose(path[0], a.q_start) and np.allclose(path[-1], a.q_goal)
    assert not e.collide_exact(path).any()
    assert e.distance_exact(path[::15]).min() > 0.3e-3
    dt, dr = se3.distance(path[:-1], path[1:])
    assert dt.max() < 1e-4 and dr.max() < 0.01  # dense enough that no contact hides in a step


def test_grasps_fit_a_2f85() -> None:
    a = builtin_assembly()
    grasps = builtin_grasps()
    assert set(grasps) == {"static", "moving"} and grasps["static"].arm == "left"
    for role, part in (("static", a.static), ("moving", a.moving)):
        g = grasps[role]
        assert se3.is_rigid(g.part_in_tcp) and 0 < g.width <= 0.085
        # in the TCP frame, the part's extent along the closing axis (y) at the TCP is the width
        pts = se3.transform_points(g.part_in_tcp, part.vertices)
        near = np.abs(pts[:, 0]) < 1e-3
        assert np.ptp(pts[near, 1]) == pytest.approx(g.width, rel=0.02)
        assert np.all(pts[:, 2] > PALM_Z + default_cell_config().safety_margin)  # clear of the palm
        assert np.ptp(pts[(pts[:, 2] > -0.035) & (pts[:, 2] < 0.005), 2]) > 0.015  # >= 15 mm between the pads


def test_cli_export_round_trips_through_the_dataset_loader(tmp_path, capsys) -> None:
    from twinfit_core.cli import main
    from twinfit_core.freeflying import load_dataset_assembly

    assert main(["assemblies", "export", "bayonet", str(tmp_path / "bay"), "--json"]) == 0
    assert "properties.json" in capsys.readouterr().out
    back = load_dataset_assembly(tmp_path / "bay")
    a = builtin_assembly()
    assert np.allclose(back.q_start, a.q_start) and np.allclose(back.q_goal, a.q_goal)
    assert np.allclose(back.moving.vertices, a.moving.vertices, atol=1e-9)
    assert back.static.report.watertight and back.moving.report.watertight
    assert main(["assemblies", "export", "no-such", str(tmp_path / "x")]) == 2
    assert "unknown assembly" in capsys.readouterr().err


# --------------------------------------------------------------------------- grippers vs the other part
def _disassembly(n_twist: int = 46, n_lift: int = 36) -> np.ndarray:
    twist = se3.make(se3.rot_z(np.linspace(TWIST, 0.0, n_twist)), np.zeros((n_twist, 3)))
    return np.concatenate([twist, _lift(np.linspace(0.0, LIFT, n_lift))])


def _gripper_in_part(part, grasp) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
    """The cell's 2F-85 capsules, at the opening the planner closes them to, in the part's frame."""
    from twinfit_core.grasps import grip_opening

    tool = default_cell_config().tool.tool0_tcp
    T = se3.inverse(grasp.part_in_tcp) @ se3.inverse(tool)  # part <- tool0
    caps = gripper_capsules(tool, grip_opening(part.vertices, grasp.part_in_tcp))
    return [(c.name, se3.transform_points(T, np.array([c.p0]))[0], se3.transform_points(T, np.array([c.p1]))[0],
             c.radius) for c in caps]


def _capsule(p0: np.ndarray, p1: np.ndarray, r: float, T: np.ndarray) -> tuple[coal.Capsule, coal.Transform3s]:
    a, b = se3.transform_points(T, np.stack([p0, p1]))
    z = (b - a) / np.linalg.norm(b - a)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return coal.Capsule(r, float(np.linalg.norm(b - a))), coal.Transform3s(np.stack([x, np.cross(z, x), z], 1),
                                                                            (a + b) / 2)


def test_each_gripper_keeps_the_margin_from_the_other_part_and_gripper_along_the_disassembly() -> None:
    """coal distances in B1's frame over the disassembly: right gripper (holding B2) vs B1, left
    gripper (holding B1) vs B2, and every left capsule vs every right capsule. Designed for the
    cell's margin + 5 mm; the finger pads come closest."""
    a = builtin_assembly()
    grasps = builtin_grasps()
    margin = default_cell_config().safety_margin
    left = _gripper_in_part(a.static, grasps["static"])  # B1 frame
    right = _gripper_in_part(a.moving, grasps["moving"])  # B2 frame
    b1, b2 = bvh_mesh(a.static.vertices, a.static.faces), bvh_mesh(a.moving.vertices, a.moving.faces)
    eye = coal.Transform3s(np.eye(3), np.zeros(3))
    req = coal.DistanceRequest()
    path = _disassembly()
    assert np.allclose(path[0], a.q_start) and np.allclose(path[-1], a.q_goal)
    worst: dict[str, float] = {}

    def note(key: str, d: float) -> None:
        worst[key] = min(worst.get(key, np.inf), d)

    left_geoms = [(name, *_capsule(p0, p1, r, np.eye(4))) for name, p0, p1, r in left]
    for q in path:
        q_tf = coal.Transform3s(q[:3, :3].copy(), q[:3, 3].copy())
        for name, geom, tf in left_geoms:
            note(f"left/{name} - B2", coal.distance(geom, tf, b2, q_tf, req, coal.DistanceResult()))
        for name, p0, p1, r in right:
            geom, tf = _capsule(p0, p1, r, q)
            note(f"right/{name} - B1", coal.distance(geom, tf, b1, eye, req, coal.DistanceResult()))
            for lname, lgeom, ltf in left_geoms:
                note(f"right/{name} - left/{lname}", coal.distance(geom, tf, lgeom, ltf, req, coal.DistanceResult()))
    closest = min(worst, key=worst.__getitem__)
    assert worst[closest] >= margin + 0.005, (closest, worst[closest])
    # the pads are what comes closest, so the check is about them (not vacuous far-away bodies)
    assert worst["right/finger_left_pad - B1"] < margin + 0.01 and worst["left/finger_left_pad - B2"] < 0.03
    # and at the assembled pose the right pads end above the plate's top by more than the margin
    z_pads = [min(p0[2], p1[2]) - r for name, p0, p1, r in right if name.endswith("_pad")]
    assert min(z_pads) - PLATE_THICKNESS > margin + 0.005


def _world_and_config(drop_right_m: float = 0.0):
    """The real cell collision world with both parts held as the planner holds them, and a joint
    configuration of both arms at a plate placement between the arms (handle towards the left arm)."""
    from twinfit_core.collision.world import CellCollisionWorld
    from twinfit_core.grasps import grip_opening
    from twinfit_core.kinematics.ur5e import ik

    a = builtin_assembly()
    grasps = builtin_grasps()
    cell = default_cell_config()
    world = CellCollisionWorld(cell)
    for arm, part, role in (("left", a.static, "static"), ("right", a.moving, "moving")):
        g = grasps[role].part_in_tcp
        world.set_part(arm, part.vertices, part.faces, g, opening=grip_opening(part.vertices, g))
    p1 = se3.make(np.eye(3), [0.0, 0.0, 0.3])  # plate flat, 0.3 m above the table, handle towards -x
    tcp = {"left": p1 @ se3.inverse(grasps["static"].part_in_tcp),
           "right": se3.make(np.eye(3), [0.0, 0.0, -drop_right_m]) @ p1 @ a.q_start
           @ se3.inverse(grasps["moving"].part_in_tcp)}
    sols = {}
    for arm in ("left", "right"):
        q, ok = ik(se3.inverse(cell.arm(arm).base_pose) @ tcp[arm], tool=cell.tool.tool0_tcp)
        sols[arm] = q[ok]
    assert len(sols["left"]) and len(sols["right"])
    pairs = np.array([np.r_[ql, qr] for ql in sols["left"] for qr in sols["right"]])
    return world, pairs


def test_real_cell_world_holds_the_assembled_bayonet_clear_of_both_grippers() -> None:
    world, q = _world_and_config()
    res = world.check(q, early_exit=False, distance_horizon=0.05, report_pairs=True)
    free = ~res.colliding
    assert free.any()
    assert res.min_distance[free].max() >= world.margin + 0.005
    # the same arms with the right gripper 12 mm lower: its pads come within the margin of the plate
    world_low, q_low = _world_and_config(drop_right_m=0.012)
    res_low = world_low.check(q_low, report_pairs=True)
    assert res_low.colliding.all()
    assert any(p is not None and "B1" in p and any(n.startswith("right/finger") for n in p) for p in res_low.pairs)
