"""Tight-fit engine on real meshes: sparse SDF vs exact coal distance, signs, depths, gradients,
contacts, exact checks and the on-disk cache (built-in bayonet; dataset 16505 when present)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from twinfit_core import se3
from twinfit_core.freeflying import TightFitEngine, builtin_assembly
from twinfit_core.freeflying.builtin_assembly import CLEARANCE
from twinfit_core.freeflying.geometry.meshes import part_from_arrays
from twinfit_core.freeflying.geometry.sdf import build_sparse_sdf

H_BAYONET = 2e-4  # SDF spacing for the tests (m); the default is finer


@pytest.fixture(scope="module")
def bayonet():
    a = builtin_assembly()
    return a, TightFitEngine(a.static, a.moving, resolution=H_BAYONET)


def _perturbed(q0: np.ndarray, n: int, sigma_t: float, sigma_r: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xi = rng.normal(size=(n, 6)) * np.r_[[sigma_t] * 3, [sigma_r] * 3]
    return q0 @ se3.make(se3.exp_so3(xi[:, 3:]), xi[:, :3])


def _shifted(q0: np.ndarray, d) -> np.ndarray:
    """Translate the moving part by ``d`` in the STATIC frame."""
    return se3.make(np.eye(3), d) @ q0


def test_sparse_sdf_of_a_box_matches_the_analytic_distance() -> None:
    box = trimesh.creation.box((1.0, 0.5, 0.3))
    h = 0.02
    field = build_sparse_sdf(box.vertices, box.faces, h=h)
    p = np.random.default_rng(0).uniform(-0.8, 0.8, (20000, 3))
    q = np.abs(p) - [0.5, 0.25, 0.15]
    exact = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
    val, grad = field.query(p, gradient=True)
    assert np.all(np.sign(val) == np.sign(exact))  # flood-fill sign far away, pseudo-normals near
    near = np.abs(exact) < field.band
    assert np.abs(val - exact)[near].max() < 0.5 * h
    inside_face = near & (np.sum(q < -3 * h, axis=1) == 2)  # one face nearest, edges far
    assert np.abs(val - exact)[inside_face].max() < 1e-5  # linear near one face: exact
    assert np.allclose(np.linalg.norm(grad[inside_face], axis=1), 1.0, atol=1e-3)


def test_assembled_pose_distance_matches_coal(bayonet) -> None:
    a, e = bayonet
    exact = float(e.distance_exact(a.q_start)[0])
    assert 0.3e-3 < exact <= CLEARANCE + 1e-9
    assert float(e.signed_distance(a.q_start)[0]) == pytest.approx(exact, abs=0.3 * H_BAYONET)
    assert not e.collide_exact(a.q_start)[0]


def test_signed_distance_vs_coal_at_near_contact_poses(bayonet) -> None:
    a, e = bayonet
    Q = _perturbed(a.q_start, 200, 0.4e-3, 0.01, seed=1)
    sd = e.signed_distance(Q)
    hit = e.collide_exact(Q)
    assert 0 < hit.sum() < len(Q)
    free = ~hit
    err = sd[free] - e.distance_exact(Q[free])
    assert np.abs(err).max() < 0.5 * H_BAYONET
    assert np.all(sd[hit] < 0.1 * H_BAYONET)  # colliding poses are (at most grazing) negative


def test_known_push_gives_the_overlap_depth(bayonet) -> None:
    a, e = bayonet
    depth = 0.3e-3
    # pushing -x: the shaft enters the solid hole wall (the slot is at +x); -z: the head lands on
    # the plate; +z: the lug hits the plate from below. Each overlaps by ``depth``.
    for d in ([-(CLEARANCE + depth), 0, 0], [0, 0, -(CLEARANCE + depth)], [0, 0, CLEARANCE + depth]):
        q = _shifted(a.q_start, d)
        assert e.collide_exact(q)[0]
        assert float(e.signed_distance(q)[0]) == pytest.approx(-depth, abs=0.5 * H_BAYONET)
        assert float(e.penetration_exact(q)[0]) == pytest.approx(depth, abs=0.5 * H_BAYONET)
    assert float(e.penetration_exact(a.q_start)[0]) == 0.0


def test_exact_sample_distance_matches_coal_and_the_known_depths(bayonet) -> None:
    a, e = bayonet
    # free near-contact poses: the least exact point-mesh distance over the dense samples is
    # coal's mesh distance up to the sample spacing (never below it)
    rng = np.random.default_rng(3)
    xi = rng.normal(size=(40, 6)) * np.r_[[1e-4] * 3, [2e-3] * 3]
    Q = a.q_start @ se3.make(se3.exp_so3(xi[:, 3:]), xi[:, :3])
    free = Q[~e.collide_exact(Q)]
    assert len(free) > 20
    exact, coal_d = e.sample_distance_exact(free), e.distance_exact(free)
    assert np.all(exact >= coal_d - 1e-9) and np.all(exact - coal_d < 2e-6)
    assert np.all(np.abs(e.signed_distance_dense(free) - coal_d) < 0.5 * H_BAYONET)
    # known overlaps: the exact depth is the push
    depth = 0.3e-3
    for d in ([-(CLEARANCE + depth), 0, 0], [0, 0, -(CLEARANCE + depth)], [0, 0, CLEARANCE + depth]):
        q = _shifted(a.q_start, d)
        assert float(e.sample_depth_exact(q)[0]) == pytest.approx(depth, abs=2e-6)
        assert float(e.signed_distance_dense(q)[0]) == pytest.approx(-float(e.penetration_exact(q)[0]), abs=1e-12)
    assert float(e.sample_depth_exact(a.q_start)[0]) == 0.0
    # the engine measuring depth by points: penetration_exact is the exact sample depth
    pushes = [_shifted(a.q_start, [-(CLEARANCE + dd), 0, 0]) for dd in (0.1e-3, 0.2e-3, 0.3e-3)]
    Q = np.stack([a.q_start, *pushes, _shifted(a.q_start, [0, 0, 0.05])])
    by_field = e.penetration_exact(Q)
    e.exact_depth = "points"
    try:
        by_points = e.penetration_exact(Q)
    finally:
        e.exact_depth = "field"
    assert by_points[0] == 0.0 and by_points[-1] == 0.0
    np.testing.assert_allclose(by_points[1:4], e.sample_depth_exact(Q[1:4]), atol=0.0)
    np.testing.assert_allclose(by_points[1:4], [0.1e-3, 0.2e-3, 0.3e-3], atol=2e-6)
    assert np.all(np.abs(by_field[1:4] - by_points[1:4]) < 0.5 * H_BAYONET)
    with pytest.raises(ValueError, match="exact_depth"):
        TightFitEngine(a.static, a.moving, resolution=H_BAYONET, exact_depth="coal")


def test_least_signed_is_the_all_triangles_minimum_even_with_sparse_candidates() -> None:
    from twinfit_core.freeflying.geometry.mesh_distance import MeshDistance

    plate = builtin_assembly().static
    # sparse candidate samples (5 mm on a part with 3 mm features): the candidate search may
    # miss the nearest triangle, the certified minimum may not
    md = MeshDistance.build(plate.vertices, plate.faces, spacing=5e-3)
    rng = np.random.default_rng(7)
    V = plate.vertices[rng.choice(len(plate.vertices), 300)]
    pts = V + rng.normal(scale=0.6e-3, size=V.shape)
    brute = md.signed_all_faces(pts)
    inside = brute < 0
    assert 20 < inside.sum() < 280
    approx = md.signed(pts)
    wrong = np.flatnonzero(np.abs(approx - brute) > 1e-9)
    assert len(wrong) > 0  # the candidate search does miss triangles here
    for chosen in (np.arange(len(pts)), np.flatnonzero(inside)[:40], wrong):
        assert md.least_signed(pts[chosen]) == pytest.approx(float(brute[chosen].min()), abs=1e-15)
    assert np.all(approx[inside] <= brute[inside] + 1e-15)  # never shallower inside
    # coal's nearest triangle gives the same signed distances, points on vertices and edges too
    from twinfit_core.collision.bvh import bvh_mesh

    with_bvh = MeshDistance.build(plate.vertices, plate.faces, spacing=5e-3, bvh=bvh_mesh(plate.vertices, plate.faces))
    F = plate.faces[rng.choice(len(plate.faces), 40)]
    edges = 0.5 * (plate.vertices[F[:, 0]] + plate.vertices[F[:, 1]]) + rng.normal(scale=1e-5, size=(40, 3))
    probe = np.concatenate([pts, edges])
    brute_probe = md.signed_all_faces(probe)
    nearest = with_bvh.signed_nearest(probe)
    np.testing.assert_allclose(nearest, brute_probe, atol=1e-15)
    assert np.all(np.sign(nearest) == np.sign(brute_probe))
    for chosen in (np.arange(len(pts)), np.flatnonzero(inside)[:40], wrong):
        assert with_bvh.least_signed(pts[chosen]) == pytest.approx(float(brute[chosen].min()), abs=1e-15)
    with pytest.raises(ValueError, match="BVH"):
        md.signed_nearest(pts[:1])
    # the fine default (half the field spacing) agrees with every triangle point by point
    fine = MeshDistance.build(plate.vertices, plate.faces, spacing=0.5 * H_BAYONET)
    np.testing.assert_allclose(fine.signed(pts), brute, atol=1e-12)


def test_signed_gradient_is_the_exact_distance_direction_and_certified_inside() -> None:
    """The gradient the exact clearance LP linearizes with is the exact distance's (finite
    differences against every triangle), and the certified values inside the mesh are the
    all-triangles values even where the candidate search picks a farther triangle."""
    from twinfit_core.collision.bvh import bvh_mesh
    from twinfit_core.freeflying.geometry.mesh_distance import MeshDistance

    plate = builtin_assembly().static
    md = MeshDistance.build(plate.vertices, plate.faces, spacing=5e-3, bvh=bvh_mesh(plate.vertices, plate.faces))
    rng = np.random.default_rng(11)
    V = plate.vertices[rng.choice(len(plate.vertices), 400)]
    pts = V + rng.normal(scale=0.6e-3, size=V.shape)
    brute = md.signed_all_faces(pts)
    d, g = md.signed_gradient(pts)
    np.testing.assert_allclose(d, md.signed(pts), rtol=0, atol=1e-15)  # another code path: to rounding
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-12)
    inside = brute < 0
    wrong_inside = inside & (np.abs(d - brute) > 1e-9)
    assert wrong_inside.sum() >= 3  # the sparse candidates do report points too deep here
    assert np.all(d[inside] <= brute[inside] + 1e-15)
    dc, gc = md.certified_signed_gradient(pts)
    np.testing.assert_allclose(dc[inside], brute[inside], atol=1e-15)
    np.testing.assert_array_equal(dc[~inside & (d >= 0)], d[~inside & (d >= 0)])
    # central differences of the all-triangles distance along x, y, z
    eps = 1e-7
    fd = np.stack([(md.signed_all_faces(pts + eps * e) - md.signed_all_faces(pts - eps * e)) / (2 * eps)
                   for e in np.eye(3)], axis=1)
    right = (np.abs(dc - brute) < 1e-12) & (np.abs(brute) > 1e-5)
    agree = np.linalg.norm(fd[right] - gc[right], axis=1) < 1e-4
    assert agree.mean() > 0.95, agree.mean()  # the rest: points equidistant to two features
    assert np.all(np.linalg.norm(fd[wrong_inside] - gc[wrong_inside], axis=1)[:] < 1e-4)
    assert np.median(np.linalg.norm(fd[wrong_inside] - g[wrong_inside], axis=1)) > 1e-2  # the candidates' were off


def test_dense_contacts_exact_are_each_samples_distance_to_the_other_part(bayonet) -> None:
    """``dense_contacts(exact=True)``: every contact inside the other part has its sample's
    signed distance to that part against all triangles, the others an upper bound of it, and
    the normals that distance's gradient."""
    from twinfit_core.freeflying.geometry.mesh_distance import MeshDistance

    a, e = bayonet
    q = _shifted(a.q_start, [-(CLEARANCE + 0.15e-3), 0.05e-3, 0])
    pts, nrm, dist = e.dense_contacts(q, 0.1e-3, exact=True)
    R, t = q[:3, :3], q[:3, 3]
    static = MeshDistance.build(a.static.vertices, a.static.faces, spacing=1e-3)
    moving = MeshDistance.build(a.moving.vertices, a.moving.faces, spacing=1e-3)
    to_static = static.signed_all_faces(pts)
    local = (pts - t) @ R
    to_moving = moving.signed_all_faces(local)
    on_moving = np.abs(to_moving) < 1e-9  # a moving sample: its distance is to the static part
    on_static = np.abs(to_static) < 1e-9
    assert on_moving.sum() > 5 and on_static.sum() > 5 and not np.any(on_moving & on_static)
    assert np.all(on_moving | on_static)
    truth = np.where(on_moving, to_static, to_moving)
    inside = truth < 0
    assert inside.sum() > 5 and float(dist.min()) < -0.1e-3
    np.testing.assert_allclose(dist[inside], truth[inside], atol=1e-12)  # certified inside
    assert np.all(dist[~inside] >= truth[~inside] - 1e-15)  # out of the part: upper bounds
    assert np.mean(np.abs(dist - truth) < 1e-9) > 0.9
    # the normal: moving the MOVING part along it increases the distance at unit rate
    eps = 1e-7
    rate = np.where(on_moving, (static.signed_all_faces(pts + eps * nrm) - static.signed_all_faces(pts - eps * nrm)),
                    (moving.signed_all_faces(local - eps * (nrm @ R)) - moving.signed_all_faces(local + eps * (nrm @ R))))
    rate /= 2 * eps
    assert np.mean(np.abs(rate[inside] - 1.0) < 1e-4) > 0.95


def test_dense_contacts_exact_values_and_batched_queries(bayonet) -> None:
    a, e = bayonet
    q = _shifted(a.q_start, [-(CLEARANCE + 0.1e-3), 0, 0])
    pts, nrm, dist = e.dense_contacts(q, 0.1e-3)
    pts_x, nrm_x, dist_x = e.dense_contacts(q, 0.1e-3, exact=True)
    assert len(pts) > 10 and len(pts_x) > 10
    assert np.all(dist <= 0.1e-3) and np.all(dist_x <= 0.1e-3)
    assert np.allclose(np.linalg.norm(nrm_x, axis=1), 1.0)
    assert float(dist_x.min()) == pytest.approx(float(e.sample_distance_exact(q)[0]), abs=1e-12)
    assert np.median(nrm_x[:, 0]) > 0.8  # the -x wall (round: the normals fan out) pushes to +x
    # many poses per call give the same values as one pose per call
    Q = _perturbed(a.q_start, 12, 2e-4, 3e-3, seed=5)
    batched = e.signed_distance_dense(Q)
    single = np.array([e.signed_distance_dense(qi)[0] for qi in Q])
    np.testing.assert_allclose(batched, single, atol=1e-12)
    sd, g = e.signed_distance_grad(Q)
    for i in (0, 7):
        sd_i, g_i = e.signed_distance_grad(Q[i])
        assert sd_i[0] == pytest.approx(sd[i], abs=1e-12)
        np.testing.assert_allclose(g_i[0], g[i], atol=1e-9)


def test_gradient_matches_finite_differences_and_retracts(bayonet) -> None:
    a, e = bayonet
    q = _shifted(a.q_start, [-(CLEARANCE + 0.2e-3), 0, 0])
    val, grad = e.signed_distance_grad(q)
    assert val[0] < 0
    eps = 2e-5
    for k in range(3):  # translations: all tied minimal samples share this derivative
        xi = np.zeros(6)
        xi[k] = eps
        plus = q @ se3.make(np.eye(3), xi[:3])
        minus = q @ se3.make(np.eye(3), -xi[:3])
        fd = (e.signed_distance(plus)[0] - e.signed_distance(minus)[0]) / (2 * eps)
        assert fd == pytest.approx(grad[0, k], abs=0.1)
    # body frame: the moving part is twisted by 90 deg, so +x of the plate is -y of the shaft
    assert grad[0, :3] @ (q[:3, :3].T @ [1.0, 0, 0]) > 0.9
    # gradient ascent (retract) leaves the penetration
    for _ in range(20):
        val, grad = e.signed_distance_grad(q)
        if val[0] > 0.02e-3:
            break
        step = grad[0] / max(np.linalg.norm(grad[0]), 1e-12) * max(-val[0], 0.0) + grad[0] * 1e-5
        q = q @ se3.make(se3.exp_so3(step[3:] / 1.0), step[:3])
    assert val[0] > 0
    assert not e.collide_exact(q)[0]


def test_contacts_and_normals_push_apart(bayonet) -> None:
    a, e = bayonet
    q = _shifted(a.q_start, [-(CLEARANCE - 0.05e-3), 0, 0])  # 0.05 mm from the -x wall
    pts, nrm, dist = e.contacts(q, threshold=0.1e-3)
    assert len(pts) > 10 and np.all(dist <= 0.1e-3)
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0)
    assert np.median(nrm[:, 0]) > 0.9 and np.all(pts[:, 0] < 0)  # at the -x wall, pushing to +x
    moved = _shifted(q, 0.02e-3 * np.median(nrm, axis=0))
    assert e.signed_distance(moved)[0] > e.signed_distance(q)[0] + 0.01e-3
    none = e.contacts(_shifted(a.q_start, [0, 0, 0.1]), threshold=0.1e-3)[0]
    assert len(none) == 0


def test_exact_checks_on_known_poses(bayonet) -> None:
    a, e = bayonet
    far = _shifted(a.q_start, [0, 0, 0.1])
    overlap = _shifted(a.q_start, [0.004, 0, 0])
    inside = a.q_start @ se3.make(np.eye(3), [0, 0, 0.002])  # lug lifted into the plate
    assert list(e.collide_exact(np.stack([a.q_start, far, overlap, inside]))) == [False, False, True, True]
    d = e.distance_exact(np.stack([far, overlap]))
    assert d[0] > 0.05 and d[1] == 0.0
    assert e.signed_distance(far)[0] == pytest.approx(d[0], rel=0.05)


def test_cache_is_reused(tmp_path: Path) -> None:
    box = trimesh.creation.box((0.03, 0.02, 0.01))
    peg = trimesh.creation.box((0.01, 0.01, 0.02))
    static = part_from_arrays(box.vertices, box.faces, name="box")
    moving = part_from_arrays(peg.vertices, peg.faces, name="peg")
    first = TightFitEngine(static, moving, resolution=5e-4, cache_dir=tmp_path)
    assert first.loaded_from_cache == {"static": False, "moving": False}
    assert len(list(tmp_path.glob("sdf-*.npz"))) == 2
    second = TightFitEngine(static, moving, resolution=5e-4, cache_dir=tmp_path)
    assert second.loaded_from_cache == {"static": True, "moving": True}
    assert np.array_equal(first.sdf_static.bricks, second.sdf_static.bricks)
    other = TightFitEngine(static, moving, resolution=6e-4, cache_dir=tmp_path)  # new key
    assert other.loaded_from_cache == {"static": False, "moving": False}
    q = se3.make(np.eye(3), [0.0, 0.0, 0.0151])
    assert second.signed_distance(q)[0] == pytest.approx(0.0001, abs=1e-5)


@pytest.fixture(scope="module")
def dataset_16505(assembly_16505):
    a = assembly_16505
    return a, TightFitEngine(a.static, a.moving, resolution=0.004)


def test_dataset_16505_sdf_vs_coal(dataset_16505) -> None:
    a, e = dataset_16505
    h = 0.004
    start = float(e.signed_distance(a.q_start)[0])
    assert start == pytest.approx(0.003, abs=0.25 * h)  # the README's +0.003
    Q = _perturbed(a.q_start, 150, 0.005, 0.01, seed=2)
    sd = e.signed_distance(Q)
    hit = e.collide_exact(Q)
    assert 10 < hit.sum() < 140
    exact = e.distance_exact(Q[~hit])
    assert np.abs(sd[~hit] - exact).max() < 0.3 * h
    deep = e.penetration_exact(Q[hit]) > 0.25 * h
    # the search samples (spacing 2h) can miss a narrow overlap that the dense ones find
    assert deep.sum() > 20 and np.mean(sd[hit][deep] < 0) > 0.95
    assert np.all(sd[hit] < 0.1 * h)


def test_deeply_interpenetrating_assembled_pose_is_rejected(bayonet) -> None:
    from twinfit_core.errors import InputError
    from twinfit_core.freeflying import check_assembled

    a, e = bayonet
    assert check_assembled(e, a.q_start) == 0.0
    sunk = a.q_start @ se3.make(np.eye(3), [0.0, 0.0, 0.0025])  # lug 2 mm up into the plate
    with pytest.raises(InputError, match=r"interpenetrate by 0\.00[12]"):
        check_assembled(e, sunk)
    touching = se3.make(np.eye(3), [-(CLEARANCE + 0.05e-3), 0, 0]) @ a.q_start
    assert 0.0 < check_assembled(e, touching) < 0.2e-3


def test_nearby_lookup_equals_the_full_lookup_along_a_slide(bayonet) -> None:
    """One pose at a time along a random walk through contact (steps like a slide's): the
    nearby lookup gives the full lookup's value (to 1e-12 of the parts' size) and gradient (unit
    vectors, to 1e-9), from fewer anchors. The two are different code paths, so they may round
    differently on another CPU."""
    a, e = bayonet
    L = e.scale
    rng = np.random.default_rng(3)
    q = _shifted(a.q_start, [-(CLEARANCE + 0.1e-3), 0, 0])  # in contact, slightly penetrating
    walk = []
    for i in range(400):
        xi = rng.normal(size=6) * np.r_[[0.002 * L] * 3, [0.004] * 3]
        if i % 100 == 99:
            xi *= 20.0  # a jump: a new extension elsewhere
        moved = q @ se3.make(se3.exp_so3(xi[3:]), xi[:3])
        walk.append(moved)
        if e.signed_distance(moved)[0] > -0.3e-3:  # stays near the contact, like a slide
            q = moved
    nearby = e.nearby_lookup()
    depths = []
    for q in walk:
        value, grad = nearby.signed_distance_grad(q)
        full_value, full_grad = e.signed_distance_grad(q)
        assert value == pytest.approx(full_value[0], abs=1e-12 * L)
        np.testing.assert_allclose(grad, full_grad[0], rtol=0, atol=1e-9)
        depths.append(value)
    assert min(depths) < 0.0 < max(depths)  # the walk met contact and left it
    assert nearby.calls == len(walk)
    assert 4 <= nearby.anchors < 0.6 * len(walk)  # the jumps re-anchor; most poses reuse samples
