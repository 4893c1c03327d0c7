"""UR5e forward kinematics, frames and joint-space helpers (twinfit_core.kinematics.ur5e)."""

from __future__ import annotations

import argparse
import math
import sys
import types

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.bench import kinematics as bench
from twinfit_core.kinematics import ur5e


@pytest.fixture(scope="module")
def ur_analytic_ik():
    return pytest.importorskip("ur_analytic_ik")  # the test-only oracle


@pytest.fixture(scope="module")
def configs() -> np.ndarray:
    return np.random.default_rng(7).uniform(-2 * np.pi, 2 * np.pi, size=(500, 6))


def test_fk_matches_ur_analytic_ik(configs, ur_analytic_ik):
    ours = ur5e.fk(configs)
    oracle = np.array([ur_analytic_ik.ur5e.forward_kinematics(*q) for q in configs])
    assert ours.shape == (500, 4, 4)
    np.testing.assert_allclose(ours, oracle, atol=1e-12)
    assert ur5e.fk(configs[0]).shape == (4, 4)
    np.testing.assert_allclose(ur5e.fk(configs[0]), oracle[0], atol=1e-12)


def test_fk_known_configuration():
    # q = 0: arm stretched along base -x, wrist offsets along -y / -z (UR convention).
    T = ur5e.fk(np.zeros(6))
    p = ur5e.UR5E
    np.testing.assert_allclose(T[:3, 3], [p.a2 + p.a3, -(p.d4 + p.d6), p.d1 - p.d5], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)


def test_fk_with_tool_is_flange_times_tool(configs):
    tool = se3.make(se3.rot_x(0.3) @ se3.rot_z(-1.1), [0.01, -0.02, 0.16])
    np.testing.assert_allclose(ur5e.fk(configs, tool=tool), ur5e.fk(configs) @ tool, atol=1e-12)


def test_fk_frames_structure(configs):
    frames = ur5e.fk_frames(configs[:50])
    assert frames.shape == (50, 7, 4, 4)
    np.testing.assert_allclose(frames[:, 0], np.broadcast_to(np.eye(4), (50, 4, 4)))
    np.testing.assert_allclose(frames[:, 6], ur5e.fk(configs[:50]), atol=1e-12)
    assert np.all(se3.is_rigid(frames))
    p = ur5e.UR5E
    o = frames[..., :3, 3]
    gap = np.linalg.norm(np.diff(o, axis=1), axis=-1)  # |o_i - o_{i-1}|, i = 1..6
    lengths = [p.d1, abs(p.a2), abs(p.a3), p.d4, p.d5, p.d6]
    np.testing.assert_allclose(gap, np.broadcast_to(lengths, gap.shape), atol=1e-12)


def test_fk_frames_are_the_dh_frames(configs):
    """Frame i-1's z axis is joint i's axis: moving joint i rotates frames >= i about it, and only them."""
    q = configs[:20]
    frames = ur5e.fk_frames(q)
    h = 1e-6
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        moved = ur5e.fk_frames(q + dq)
        np.testing.assert_allclose(moved[:, : i + 1], frames[:, : i + 1], atol=1e-12)
        axis = frames[:, i, :3, 2]
        origin = frames[:, i, :3, 3]
        for j in range(i + 1, 7):
            velocity = (moved[:, j, :3, 3] - frames[:, j, :3, 3]) / h
            expected = np.cross(axis, frames[:, j, :3, 3] - origin)
            np.testing.assert_allclose(velocity, expected, atol=1e-5)


def _urdf_rpy(xyz, rpy) -> np.ndarray:
    r, p, y = rpy
    return se3.make(se3.rot_z(y) @ se3.rot_y(p) @ se3.rot_x(r), xyz)


def test_frames_match_the_ur_description_chain(configs):
    """The UR ROS 2 description's chain (ur_macro.xacro + ur5e default_kinematics.yaml, nominal values).

    base_link -> base_link_inertia is Rz(pi); the joints' origins are the yaml's; wrist_3_link ->
    flange is rpy(0, -pi/2, -pi/2) and flange -> tool0 rpy(pi/2, 0, pi/2); base_link -> base Rz(pi).
    """
    pi = math.pi
    joints = [((0, 0, 0.1625), (0, 0, 0)), ((0, 0, 0), (pi / 2, 0, 0)), ((-0.425, 0, 0), (0, 0, 0)),
              ((-0.3922, 0, 0.1333), (0, 0, 0)), ((0, -0.0997, 0), (pi / 2, 0, 0)),
              ((0, 0.0996, 0), (pi / 2, pi, pi))]
    base_link_base = _urdf_rpy((0, 0, 0), (0, 0, pi))
    np.testing.assert_allclose(base_link_base, ur5e.T_BASE_LINK_BASE, atol=1e-12)
    for q in configs[:30]:
        T = _urdf_rpy((0, 0, 0), (0, 0, pi))  # base_link -> base_link_inertia
        for (xyz, rpy), qi in zip(joints, q, strict=True):
            T = T @ _urdf_rpy(xyz, rpy) @ se3.make(se3.rot_z(qi), np.zeros(3))
        flange = T @ _urdf_rpy((0, 0, 0), (0, -pi / 2, -pi / 2))
        tool0 = flange @ _urdf_rpy((0, 0, 0), (pi / 2, 0, pi / 2))
        # fk works in `base` and returns tool0 (= wrist_3_link)
        np.testing.assert_allclose(se3.inverse(base_link_base) @ tool0, ur5e.fk(q), atol=1e-12)
        np.testing.assert_allclose(se3.inverse(base_link_base) @ T, ur5e.fk(q), atol=1e-12)
        flange_in_base = se3.inverse(base_link_base) @ flange
        np.testing.assert_allclose(ur5e.fk(q) @ ur5e.T_TOOL0_FLANGE_LINK, flange_in_base, atol=1e-12)


def test_joint_names_and_limits():
    assert ur5e.JOINT_NAMES[0] == "shoulder_pan_joint" and ur5e.JOINT_NAMES[-1] == "wrist_3_joint"
    assert ur5e.joint_names("left_") == [f"left_{n}" for n in ur5e.JOINT_NAMES]
    lim = ur5e.UR5E_LIMITS
    np.testing.assert_allclose(lim.upper, [2 * np.pi, 2 * np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi])
    np.testing.assert_allclose(lim.lower, -lim.upper)
    np.testing.assert_allclose(lim.velocity, np.pi)
    np.testing.assert_allclose(lim.acceleration, 5.0)
    with pytest.raises(ValueError, match="lower limit"):
        ur5e.JointLimits(lower=np.ones(6), upper=np.zeros(6), velocity=np.ones(6))
    with pytest.raises(ValueError, match="6 finite"):
        ur5e.JointLimits(lower=-np.ones(5), upper=np.ones(5), velocity=np.ones(5))
    with pytest.raises(ValueError, match="6 finite"):
        ur5e.JointLimits(lower=-np.ones(6), upper=np.array([1, 1, 1, 1, 1, np.nan]), velocity=np.ones(6))


def test_within_limits():
    q = np.zeros((4, 6))
    q[1, 2] = 3.2  # elbow beyond pi
    q[2, 0] = 6.2  # shoulder within 2 pi
    q[3, 5] = np.nan
    np.testing.assert_array_equal(ur5e.within_limits(q), [True, False, True, False])
    assert ur5e.within_limits(q[1], tol=0.1)


def test_closest_representation_examples():
    q = np.full(6, 3.0)
    ref = np.full(6, -3.0)
    got = ur5e.closest_representation(q, ref)
    expected = np.full(6, 3.0 - 2 * np.pi)
    expected[2] = 3.0  # the elbow (+-pi) has no other representation
    np.testing.assert_allclose(got, expected)
    # broadcast: one q against many references
    refs = np.array([[0.0] * 6, [-6.0] * 6, [6.0] * 6])
    got = ur5e.closest_representation(np.full(6, 1.0), refs)
    assert got.shape == (3, 6)
    np.testing.assert_allclose(got[0], 1.0)
    np.testing.assert_allclose(got[1], [1 - 2 * np.pi, 1 - 2 * np.pi, 1.0, 1 - 2 * np.pi, 1 - 2 * np.pi,
                                        1 - 2 * np.pi])
    np.testing.assert_allclose(got[2], 1.0)
    # out-of-range input is brought into range
    np.testing.assert_allclose(ur5e.closest_representation(np.full(6, 9.0), np.zeros(6))[2], 9.0 - 2 * np.pi)


def test_expand_representations(configs):
    q = np.array([1.0, -1.0, 1.0, 0.5, -3.0, 3.1])
    reps, valid = ur5e.expand_representations(q)
    assert reps.shape == (64, 6) and valid.shape == (64,)
    assert valid.sum() == 32  # two representations for each joint except the elbow
    assert np.all(ur5e.within_limits(reps[valid]))
    assert not np.any(ur5e.within_limits(reps[~valid]))
    k = (reps - q) / (2 * np.pi)
    np.testing.assert_allclose(k, np.round(k), atol=1e-12)
    assert len({tuple(np.round(r, 9)) for r in reps[valid]}) == 32
    np.testing.assert_allclose(ur5e.fk(reps[valid]), np.broadcast_to(ur5e.fk(q), (32, 4, 4)), atol=1e-12)
    # batched, and the closest representation is among the expanded ones
    reps_b, valid_b = ur5e.expand_representations(configs[:10])
    assert reps_b.shape == (10, 64, 6)
    ref = np.random.default_rng(3).uniform(-6, 6, size=(10, 6))
    closest = ur5e.closest_representation(configs[:10], ref)
    for i in range(10):
        d = np.abs(reps_b[i][valid_b[i]] - closest[i]).max(axis=-1)
        assert d.min() < 1e-12
        best = np.abs(reps_b[i][valid_b[i]] - ref[i]).sum(axis=-1).min()
        assert np.abs(closest[i] - ref[i]).sum() <= best + 1e-12
    # elbow exactly at pi: -pi and pi both valid
    _, valid_pi = ur5e.expand_representations(np.array([0.0, 0.0, np.pi, 0.0, 0.0, 0.0]))
    assert valid_pi.sum() == 64
    nan_reps, nan_valid = ur5e.expand_representations(np.full(6, np.nan))
    assert not nan_valid.any()


def test_branch_helpers():
    assert ur5e.branch_index(1, 0, 1) == 5
    assert ur5e.branch_parts(6) == (1, 1, 0)
    assert ur5e.branch_label(0) == "left/up/noflip"
    assert ur5e.branch_label(7) == "right/down/flip"
    with pytest.raises(ValueError):
        ur5e.branch_parts(8)


def test_bench_kinematics_quick_and_collision_hook(monkeypatch):
    calls = []

    def run_collision(args):
        calls.append(args)
        return {"summary": {"collision_configs_per_s": 1234.0},
                "rows": [{"case": "collision (fake)", "per_s": 1234.0, "checked": 7}],
                "columns": ["checked"]}

    fake = types.ModuleType("twinfit_core.bench.collision_bench")
    fake.run_collision = run_collision
    monkeypatch.setitem(sys.modules, "twinfit_core.bench.collision_bench", fake)
    args = argparse.Namespace(quick=True, seeds=None)
    result = bench.run(args)
    summary = result["summary"]
    assert calls == [args]
    assert summary["collision_configs_per_s"] == 1234.0
    assert result["rows"][-1]["case"] == "collision (fake)" and "checked" in result["columns"]
    for key in ("ik_poses_per_s", "fk_configs_per_s"):
        assert summary[key] > 0
    assert summary["ik_max_fk_error_m"] < 1e-9
    if summary["ik_oracle_poses_per_s"] is not None:
        assert summary["ik_solutions_missing_vs_oracle"] == 0
        assert summary["ik_oracle_solutions"] > 10_000
