"""The built-in bayonet: watertight parts of the stated sizes, a clearance <= 0.5 mm measured
exactly with coal, a straight pull-out that collides (rotation is needed) and a valid path."""

from __future__ import annotations

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.freeflying import TightFitEngine, builtin_assembly, builtin_grasps
from twinfit_core.freeflying.builtin_assembly import CLEARANCE, LIFT, TWIST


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
        assert 0.01 < float(np.max(part.extent)) < 0.05  # a few centimetres
    assert np.allclose(a.static.extent, [0.04, 0.04, 0.008])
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
        assert np.all(pts[:, 2] > -0.012)  # the part lies ahead of the fingertips, not behind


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
