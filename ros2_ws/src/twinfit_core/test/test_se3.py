"""se3: the shared pose toolbox against scipy's independent implementation."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from twinfit_core import se3

TOL = 1e-12  # rotations, quaternions, rotation vectors (unitless) and poses of unit size: far above rounding


@pytest.fixture
def rotations() -> Rotation:
    return Rotation.random(500, random_state=3)


def test_quaternion_matrix_round_trip_matches_scipy(rotations):
    q = rotations.as_quat()  # scipy is (x, y, z, w) too
    np.testing.assert_allclose(se3.quat_to_matrix(q), rotations.as_matrix(), atol=1e-12)
    ours = se3.matrix_to_quat(rotations.as_matrix())
    q = np.where(q[:, 3:] < 0, -q, q)
    np.testing.assert_allclose(ours, q, atol=1e-12)
    assert np.all(ours[:, 3] >= 0)


def test_matrix_to_quat_near_pi_rotations():
    R = Rotation.from_rotvec(np.array([[np.pi - 1e-9, 0, 0], [0, np.pi, 0], [1, 1, 1]]) *
                             np.array([[1], [1], [np.pi / np.sqrt(3)]])).as_matrix()
    np.testing.assert_allclose(se3.quat_to_matrix(se3.matrix_to_quat(R)), R, atol=1e-9)


def test_dataset_euler_convention_is_scipy_zyx():
    e = np.random.default_rng(0).uniform(-3, 3, (200, 3))
    expected = Rotation.from_euler("zyx", e).as_matrix()
    np.testing.assert_allclose(se3.euler_zyx(e[:, 0], e[:, 1], e[:, 2]), expected, atol=1e-12)
    back = se3.matrix_to_euler_zyx(expected)
    np.testing.assert_allclose(se3.euler_zyx(*back.T), expected, atol=1e-12)
    # R = Rx(c) Ry(b) Rz(a): a point on x rotated by a alone about z
    T = se3.from_xyz_euler_zyx([1, 2, 3, np.pi / 2, 0, 0])
    np.testing.assert_allclose(se3.transform_points(T, [[1, 0, 0]])[0], [1, 3, 3], atol=1e-12)


def test_exp_log_and_angle(rotations):
    rv = rotations.as_rotvec()
    np.testing.assert_allclose(se3.exp_so3(rv), rotations.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(se3.log_so3(rotations.as_matrix()), rv, atol=1e-9)
    np.testing.assert_allclose(se3.rotation_angle(rotations.as_matrix()), rotations.magnitude(), atol=1e-12)
    assert se3.rotation_angle(np.eye(3)) == 0.0


def test_inverse_compose_and_rigidity(rotations):
    T = se3.make(rotations.as_matrix(), np.random.default_rng(1).normal(size=(500, 3)))
    np.testing.assert_allclose(se3.inverse(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    assert se3.is_rigid(T).all()
    bad = T.copy()
    bad[0, 0, 0] = np.nan
    bad[1, :3, :3] *= 2.0
    assert not se3.is_rigid(bad)[:2].any()


def test_interpolation_is_geodesic_midpoint(rotations):
    T = se3.make(rotations.as_matrix(), np.random.default_rng(2).normal(size=(500, 3)))
    mid = se3.interpolate(T[:-1], T[1:], 0.5)
    d0, a0 = se3.distance(T[:-1], mid)
    d1, a1 = se3.distance(mid, T[1:])
    np.testing.assert_allclose(d0, d1, atol=1e-12)
    np.testing.assert_allclose(a0, a1, atol=1e-9)
    _, total = se3.distance(T[:-1], T[1:])
    np.testing.assert_allclose(a0 + a1, total, atol=1e-9)
    np.testing.assert_allclose(se3.interpolate(T[0], T[1], 0.0), T[0], atol=1e-12)
    np.testing.assert_allclose(se3.interpolate(T[0], T[1], 1.0), T[1], atol=1e-12)


def test_zero_quaternion_is_rejected():
    with pytest.raises(ValueError, match="zero or non-finite"):
        se3.quat_to_matrix([0, 0, 0, 0])


def test_one_matrix_gives_the_batched_quaternion_and_angle():
    # the search calls these one pose at a time; their float fast path (math on floats) and the
    # batched numpy code are different code paths, equal to rounding (1e-12, unitless)
    rng = np.random.default_rng(7)
    w = rng.normal(size=(3000, 3))
    w *= (rng.uniform(0.0, np.pi, 3000) / np.linalg.norm(w, axis=1))[:, None]
    w[:1000] *= 10.0 ** rng.uniform(-9.0, -2.0, (1000, 1)) / np.pi  # near the identity
    w[1000:1500] *= np.pi / np.linalg.norm(w[1000:1500], axis=1)[:, None]  # at pi
    R = se3.exp_so3(w)
    R[1500:2000] = R[1500:2000] @ se3.exp_so3(1e-3 * rng.normal(size=(500, 3)))  # not orthonormal exactly
    q_batch = se3.matrix_to_quat(R)
    a_batch = se3.rotation_angle(R)
    for i in range(len(R)):
        np.testing.assert_allclose(se3.matrix_to_quat(R[i]), q_batch[i], rtol=0, atol=TOL)
        assert se3.rotation_angle(R[i]) == pytest.approx(a_batch[i], abs=TOL)
    assert se3.rotation_angle(np.eye(4)) == 0.0  # a pose works too
    with pytest.raises(ValueError):
        se3.matrix_to_quat(np.full((3, 3), np.nan))


def test_one_vector_paths_give_the_batched_values():
    # exp_so3, quat_to_rotvec (log_so3), cross3 and interpolate between two poses have float
    # fast paths for one input; each must return what the batched code returns, to rounding
    rng = np.random.default_rng(11)
    w = rng.normal(size=(3000, 3))
    w *= (rng.uniform(0.0, np.pi, 3000) / np.linalg.norm(w, axis=1))[:, None]
    w[:1000] *= 10.0 ** rng.uniform(-12.0, -2.0, (1000, 1)) / np.pi  # tiny, across the 1e-8 switch
    w[1000:1100] = 0.0
    w[1100:1500] *= np.pi / np.linalg.norm(w[1100:1500], axis=1)[:, None]  # at pi
    R_batch = se3.exp_so3(w)
    quats = rng.normal(size=(3000, 4))
    quats[:500, :3] *= 1e-13  # near the identity: the 1e-12 switch of the rotation vector
    quats[500:1000, 3] *= -1.0
    v_batch = se3.quat_to_rotvec(quats)
    a, b = rng.normal(size=(3000, 3)), rng.normal(size=(3000, 3))
    c_batch = np.cross(a, b)
    for i in range(len(w)):
        np.testing.assert_allclose(se3.exp_so3(w[i]), R_batch[i], rtol=0, atol=TOL)
        np.testing.assert_allclose(se3.quat_to_rotvec(quats[i]), v_batch[i], rtol=0, atol=TOL)
        np.testing.assert_allclose(se3.cross3(a[i], b[i]), c_batch[i], rtol=0, atol=TOL)
    np.testing.assert_allclose(se3.log_so3(R_batch[5]), se3.log_so3(R_batch[None, 5])[0], rtol=0, atol=TOL)
    # the tree's centre distances, by columns
    for scale in (1e-9, 1.0, 1e3):
        v = scale * rng.normal(size=(5000, 3))
        np.testing.assert_allclose(se3.norm3(v), np.linalg.norm(v, axis=-1), rtol=TOL)
    np.testing.assert_allclose(se3.norm3(v[0]), np.linalg.norm(v[0]), rtol=TOL)
    with pytest.raises(ValueError):
        se3.quat_to_rotvec(np.zeros(4))
    q0 = se3.make(R_batch[2000], [0.1, 0.2, 0.3])
    q1 = se3.make(R_batch[2001] @ R_batch[2000], [-0.4, 0.0, 0.5])
    s = np.sort(rng.random(37))
    np.testing.assert_allclose(se3.interpolate(q0, q1, s),
                               se3.interpolate(np.broadcast_to(q0, (37, 4, 4)), np.broadcast_to(q1, (37, 4, 4)), s),
                               rtol=0, atol=TOL)
