"""Batched closed-form UR5e IK (twinfit_core.kinematics.ur5e.ik) and the ``twinfit ik`` command."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
from twinfit_core import cli, se3
from twinfit_core.kinematics import ur5e

TOOL = se3.make(np.eye(3), [0.0, 0.0, 0.16])


@pytest.fixture(scope="module")
def oracle():
    return pytest.importorskip("ur_analytic_ik").ur5e  # the test-only oracle


@pytest.fixture(scope="module")
def random_case():
    q = np.random.default_rng(11).uniform(-np.pi, np.pi, size=(3000, 6))
    T = ur5e.fk(q)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning may leak out
        solutions, valid = ur5e.ik(T)
    return q, T, solutions, valid


def _angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(np.remainder(a - b + np.pi, 2 * np.pi) - np.pi)


def _assert_fk_exact(solutions, valid, T, tool=None, tol=1e-9):
    back = ur5e.fk(solutions, tool=tool)
    target = np.broadcast_to(T[..., None, :, :], back.shape)
    pos = np.linalg.norm(back[..., :3, 3] - target[..., :3, 3], axis=-1)
    rot = se3.rotation_angle(np.swapaxes(back[..., :3, :3], -1, -2) @ target[..., :3, :3])
    assert np.all(pos[valid] < tol), pos[valid].max()
    assert np.all(rot[valid] < tol), rot[valid].max()


def test_ik_round_trip(random_case):
    q, T, solutions, valid = random_case
    assert solutions.shape == (3000, 8, 6) and valid.shape == (3000, 8) and valid.dtype == bool
    assert np.all(np.isfinite(solutions))
    assert np.all(np.abs(solutions) <= np.pi + 1e-12)
    assert valid.any(axis=1).all()
    _assert_fk_exact(solutions, valid, T)
    np.testing.assert_array_equal(solutions[~valid], 0.0)


def test_generating_configuration_is_found_at_its_branch(random_case):
    q, _, solutions, valid = random_case
    k = ur5e.branch_of(q)
    rows = np.arange(len(q))
    assert valid[rows, k].all()
    assert _angle_diff(solutions[rows, k], q).max() < 1e-7
    # all eight branches occur in a uniform sample
    assert set(np.unique(k)) == set(range(8))


def test_every_oracle_solution_is_found(random_case, oracle):
    _, T, solutions, valid = random_case
    missing = 0
    total = 0
    for i in range(len(T)):
        for ref in oracle.inverse_kinematics(np.ascontiguousarray(T[i])):
            total += 1
            d = _angle_diff(solutions[i], ref).max(axis=-1)
            if not np.any(valid[i] & (d < 1e-7)):
                missing += 1
    assert total > 15000
    assert missing == 0
    # on these generic poses we report no more solutions than the oracle either
    assert valid.sum() == total


def test_branch_labels_describe_the_posture():
    """shoulder 0 = wrist point on frame 1's -x side; elbow 0 = elbow above the shoulder -> wrist-1 line."""
    q = np.random.default_rng(8).uniform(-np.pi, np.pi, size=(2000, 6))
    k = ur5e.branch_of(q)
    shoulder, elbow, wrist = k >> 2, (k >> 1) & 1, k & 1
    frames = ur5e.fk_frames(q)
    o1, o2, o3, o5 = (frames[:, i, :3, 3] for i in (1, 2, 3, 5))
    x1 = frames[:, 1, :3, 0]
    u5 = np.einsum("ni,ni->n", o5 - o1, x1)
    np.testing.assert_array_equal(shoulder, (u5 > 0).astype(int))
    np.testing.assert_array_equal(wrist, (q[:, 4] % (2 * np.pi) > np.pi).astype(int))
    # physical elbow-up: o2 above the line o1 -> o3 (in the arm plane, "above" = towards +z)
    line = o3 - o1
    horizontal = np.einsum("ni,ni->n", line, x1)
    up_normal = np.stack([-line[:, 2] * x1[:, 0], -line[:, 2] * x1[:, 1], horizontal], axis=-1)
    up_normal *= np.sign(horizontal)[:, None]
    above = np.einsum("ni,ni->n", o2 - o1, up_normal) > 0
    wrist_in_front = np.sign(horizontal) == np.sign(u5)  # the usual case, see the module docstring
    assert wrist_in_front.mean() > 0.8
    np.testing.assert_array_equal(elbow[wrist_in_front] == 0, above[wrist_in_front])


def test_branch_is_stable_under_small_moves():
    """A configuration of branch k, moved slightly, is still solved at branch k (and only near there)."""
    rng = np.random.default_rng(5)
    q0 = rng.uniform(-np.pi, np.pi, size=(400, 6))
    solutions, valid = ur5e.ik(ur5e.fk(q0))
    for k in range(8):
        base = solutions[valid[:, k], k]
        # stay away from singularities, where two branches meet
        frames = ur5e.fk_frames(base)
        shoulder_u = np.einsum("ni,ni->n", frames[:, 5, :3, 3], frames[:, 1, :3, 0])  # p5 . x1
        ok = (np.abs(np.sin(base[:, 2])) > 0.05) & (np.abs(np.sin(base[:, 4])) > 0.05)
        ok &= np.abs(shoulder_u) > 0.03
        base = base[ok]
        assert len(base) > 50
        for step in (1e-6, 1e-3, 1e-2):
            moved = base + rng.uniform(-step, step, size=base.shape)
            sol, val = ur5e.ik(ur5e.fk(moved))
            assert val[:, k].all()
            d = _angle_diff(sol[:, k], moved).max(axis=-1)
            assert d.max() < 1e-7, (k, step, d.max())
            np.testing.assert_array_equal(ur5e.branch_of(moved), k)


def test_branch_continuous_along_a_path():
    """IK of a smooth Cartesian path: each branch's solution moves continuously (no jumps)."""
    q_start = np.array([0.3, -1.2, 1.4, -1.6, -1.4, 0.2])
    q_end = np.array([0.9, -0.9, 1.1, -1.2, -1.1, 0.8])
    s = np.linspace(0.0, 1.0, 200)[:, None]
    path = ur5e.fk((1 - s) * q_start + s * q_end)
    solutions, valid = ur5e.ik(path)
    k0 = int(ur5e.branch_of(q_start))
    assert valid[:, k0].all()
    step = _angle_diff(solutions[1:, k0], solutions[:-1, k0]).max()
    assert step < 0.02
    for k in range(8):
        if valid[:, k].all():
            assert _angle_diff(solutions[1:, k], solutions[:-1, k]).max() < 0.1


def test_tcp_tool_is_applied():
    q = np.random.default_rng(2).uniform(-np.pi, np.pi, size=(200, 6))
    T_tcp = ur5e.fk(q, tool=TOOL)
    sol, val = ur5e.ik(T_tcp, tool=TOOL)
    _assert_fk_exact(sol, val, T_tcp, tool=TOOL)
    k = ur5e.branch_of(q)
    rows = np.arange(len(q))
    assert _angle_diff(sol[rows, k], q).max() < 1e-7
    # forgetting the tool (treating the TCP pose as flange pose) is caught: TCP off by ~0.16 m
    wrong, wrong_val = ur5e.ik(T_tcp)
    back = ur5e.fk(wrong, tool=TOOL)
    err = np.linalg.norm(back[..., :3, 3] - T_tcp[:, None, :3, 3], axis=-1)[wrong_val]
    assert err.min() > 0.1
    # a wrong TCP length is caught too
    other = se3.make(np.eye(3), [0.0, 0.0, 0.17])
    sol_o, val_o = ur5e.ik(T_tcp, tool=other)
    back = ur5e.fk(sol_o, tool=TOOL)
    err = np.linalg.norm(back[..., :3, 3] - T_tcp[:, None, :3, 3], axis=-1)[val_o]
    np.testing.assert_allclose(err, 0.01, atol=1e-9)


def test_unreachable_and_non_finite_poses():
    poses = np.broadcast_to(np.eye(4), (4, 4, 4)).copy()
    poses[0, :3, 3] = [5.0, 0.0, 0.3]  # far out of reach
    poses[1, :3, 3] = [0.0, 0.0, 0.5]  # wrist point on the base axis (inside the d4 shoulder cylinder)
    poses[1, :3, :3] = se3.rot_x(np.pi)  # tool pointing down: wrist point on the axis too
    poses[2, 0, 3] = np.nan
    poses[3, :3, 3] = [np.inf, 0.0, 0.0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sol, val = ur5e.ik(poses)
        sol_t, val_t = ur5e.ik(poses, tool=TOOL)
    assert not val.any() and not val_t.any()
    assert np.all(sol == 0.0) and np.all(sol_t == 0.0)


@pytest.mark.parametrize("q5", [0.0, np.pi, 1e-13])
def test_wrist_singularity_gives_valid_exact_solutions(q5):
    rng = np.random.default_rng(9)
    q = rng.uniform(-np.pi, np.pi, size=(200, 6))
    q[:, 4] = q5
    T = ur5e.fk(q)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sol, val = ur5e.ik(T)
        sol_r, val_r = ur5e.ik(T, singular_q6=q[:, 5])
    assert np.all(np.isfinite(sol))
    assert val.any(axis=1).all()
    _assert_fk_exact(sol, val, T)
    _assert_fk_exact(sol_r, val_r, T)
    # where the wrist is singular, q6 is the requested one (0 by default, else the reference's q6),
    # unless that puts the wrist-1 point out of the elbow's reach (then another q6 is taken)
    at_singular = val & (np.abs(np.sin(sol[..., 4])) < 1e-9)
    assert at_singular.sum() >= 400  # the generating shoulder branch: both wrist bits, both elbows
    assert np.mean(np.abs(sol[..., 5][at_singular]) < 1e-12) > 0.8
    at_singular_r = val_r & (np.abs(np.sin(sol_r[..., 4])) < 1e-9)
    expected = np.broadcast_to(q[:, 5:6], val_r.shape)[at_singular_r]
    assert np.mean(_angle_diff(sol_r[..., 5][at_singular_r], expected) < 1e-12) > 0.8
    # with the reference's q6 the generating configuration itself is recovered
    k = ur5e.branch_of(q)
    rows = np.arange(len(q))
    assert _angle_diff(sol_r[rows, k], q).max() < 1e-6


def test_wrist_singularity_when_the_default_q6_is_out_of_reach():
    """Nearly stretched arm, q5 = 0: q6 = 0 would put the wrist-1 point out of reach; another q6 is used."""
    q = np.array([0.3, -1.0, 0.05, 0.4, 0.0, 2.5])
    T = ur5e.fk(q)
    sol, val = ur5e.ik(T)
    k = int(ur5e.branch_of(q))
    assert val[k]
    assert abs(sol[k, 5]) > 0.1  # not the requested 0: that one is unreachable
    _assert_fk_exact(sol, val, T)
    sol_r, val_r = ur5e.ik(T, singular_q6=2.5)  # the generating q6 is reachable and kept
    assert val_r[k] and _angle_diff(sol_r[k], q).max() < 1e-9


def test_shoulder_singularity():
    """Wrist point on the surface of the d4 cylinder: both shoulder branches coincide, still exact."""
    p = ur5e.UR5E
    q2, q234 = -np.pi / 2, 0.3
    q23 = np.arccos(-(p.a2 * np.cos(q2) + p.d5 * np.sin(q234)) / p.a3)  # wrist point has u = 0 in frame 1
    q = np.array([0.4, q2, q23 - q2, q234 - q23, 0.7, -0.2])
    T = ur5e.fk(q)
    p5 = T[:3, 3] - p.d6 * T[:3, 2]
    assert abs(np.hypot(p5[0], p5[1]) - p.d4) < 1e-12
    sol, val = ur5e.ik(T)
    assert val.sum() >= 4
    _assert_fk_exact(sol, val, T)
    assert _angle_diff(sol[val][:, 0], q[0]).max() < 1e-6  # both shoulder branches give q1


def test_batch_shapes_and_dtypes():
    q = np.random.default_rng(4).uniform(-np.pi, np.pi, size=(2, 3, 6))
    T = ur5e.fk(q)
    sol, val = ur5e.ik(T)
    assert sol.shape == (2, 3, 8, 6) and val.shape == (2, 3, 8)
    one, one_val = ur5e.ik(T[1, 2])
    assert one.shape == (8, 6) and one_val.shape == (8,)
    np.testing.assert_allclose(one, sol[1, 2])
    sol32, val32 = ur5e.ik(T.astype(np.float32))
    np.testing.assert_array_equal(val32, val)
    _assert_fk_exact(sol32, val32, T, tol=1e-5)
    with pytest.raises(ValueError):
        ur5e.ik(np.eye(3))


# --------------------------------------------------------------------------- CLI
def _run_cli(capsys, *argv):
    code = cli.main(["ik", *map(str, argv)])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_json_solutions_reach_the_tcp(capsys):
    q = np.array([0.3, -1.2, 1.4, -1.6, -1.4, 0.2])
    xyz, quat = se3.to_xyz_quat(ur5e.fk(q, tool=TOOL))
    code, out, _ = _run_cli(capsys, *xyz, *quat, "--arm", "right", "--json")
    assert code == 0
    data = json.loads(out)
    assert data["joint_names"][0] == "right_shoulder_pan_joint"
    assert len(data["solutions"]) == 8
    target = ur5e.fk(q, tool=TOOL)
    for entry in data["solutions"]:
        np.testing.assert_allclose(ur5e.fk(entry["positions"], tool=TOOL), target, atol=1e-9)
        s, e, w = ur5e.branch_parts(entry["branch"])
        assert (entry["shoulder"], entry["elbow"], entry["wrist"]) == (
            ur5e.SHOULDER_LABELS[s], ur5e.ELBOW_LABELS[e], ur5e.WRIST_LABELS[w])
    k = int(ur5e.branch_of(q))
    by_branch = {entry["branch"]: entry["positions"] for entry in data["solutions"]}
    np.testing.assert_allclose(by_branch[k], q, atol=1e-9)


def test_cli_flange_and_base_link_frames(capsys):
    q = np.array([-0.5, -1.0, -1.3, 0.4, 1.2, 2.0])
    T = ur5e.fk(q)
    xyz, quat = se3.to_xyz_quat(T)
    code, out, _ = _run_cli(capsys, *xyz, *quat, "--flange", "--json")
    assert code == 0
    for entry in json.loads(out)["solutions"]:
        np.testing.assert_allclose(ur5e.fk(entry["positions"]), T, atol=1e-9)
    xyz_bl, quat_bl = se3.to_xyz_quat(ur5e.T_BASE_LINK_BASE @ T)
    code, out, _ = _run_cli(capsys, *xyz_bl, *quat_bl, "--flange", "--frame", "base_link", "--json")
    assert code == 0
    for entry in json.loads(out)["solutions"]:
        np.testing.assert_allclose(ur5e.fk(entry["positions"]), T, atol=1e-9)


def test_cli_table_in_degrees(capsys):
    q = np.array([0.3, -1.2, 1.4, -1.6, -1.4, 0.2])
    xyz, quat = se3.to_xyz_quat(ur5e.fk(q, tool=TOOL))
    code, out, _ = _run_cli(capsys, *xyz, *quat)
    assert code == 0
    assert "left/up" not in out and "shoulder_pan deg" in out
    assert f"{math.degrees(q[2]):8.3f}".strip() in out  # the elbow angle, in degrees


def test_cli_unreachable_and_bad_input(capsys):
    code, out, err = _run_cli(capsys, 3.0, 0, 0, 0, 0, 0, 1)
    assert code == 1 and "not reachable" in err
    code, _, err = _run_cli(capsys, 0.3, 0.1, "nan", 0, 0, 0, 1)
    assert code == 2 and "z must be finite" in err and "Traceback" not in err
    code, _, err = _run_cli(capsys, 0.3, 0.1, 0.2, 0, 0, 0, 0)
    assert code == 2 and "quaternion" in err
    code, _, err = _run_cli(capsys, 0.3, "abc", 0.2, 0, 0, 0, 1)
    assert code == 2 and "y must be a number" in err
    with pytest.raises(SystemExit) as exc:
        cli.main(["ik", "0.3", "0.1", "0.2", "0", "0", "1"])  # one number short
    assert exc.value.code == 2


def test_cli_takes_the_tcp_from_a_cell_config(capsys, tmp_path):
    cell_config = pytest.importorskip("twinfit_core.cell.config")
    data = cell_config.cell_config_to_dict(cell_config.default_cell_config())
    data["tool"]["tcp_xyz"] = [0.0, 0.01, 0.2]
    path = tmp_path / "cell.yaml"
    path.write_text(json.dumps(data))  # JSON is YAML
    tool = se3.make(np.eye(3), [0.0, 0.01, 0.2])
    q = np.array([0.3, -1.2, 1.4, -1.6, -1.4, 0.2])
    T = ur5e.fk(q, tool=tool)
    xyz, quat = se3.to_xyz_quat(T)
    code, out, _ = _run_cli(capsys, *xyz, *quat, "--cell", path, "--json")
    assert code == 0
    data = json.loads(out)
    np.testing.assert_allclose(data["tool0_tcp"], tool, atol=1e-12)
    for entry in data["solutions"]:
        np.testing.assert_allclose(ur5e.fk(entry["positions"], tool=tool), T, atol=1e-9)
    code, _, err = _run_cli(capsys, *xyz, *quat, "--cell", tmp_path / "missing.yaml")
    assert code == 2 and "cannot read" in err
