"""Collision world: known colliding / free / grazing configurations, edges, and an independent
reference (pinocchio's placement of the URDF collision geometry + coal distances) that the fast
numpy/coal world must agree with."""

from __future__ import annotations

import math
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest
import trimesh
from twinfit_core import se3
from twinfit_core.bench.collision_bench import bench_parts, bench_world, near_configurations
from twinfit_core.cell.config import ARMS, BoxObstacle, default_cell_config
from twinfit_core.cell.geometry import FINGER_RADIUS, FINGER_TIP_BEYOND_TCP, ur5e_link_capsules
from twinfit_core.cell.urdf import cell_urdf
from twinfit_core.collision.primitives import segment_box_distance, segment_segment_distance
from twinfit_core.collision.world import CellCollisionWorld
from twinfit_core.errors import InputError
from twinfit_core.kinematics.ur5e import JOINT_NAMES, fk, fk_frames, ik

UP = np.array([0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0])  # arm straight up
MARGIN = 0.01
ROOT = Path(__file__).resolve().parents[4]  # the repository (config/paths/builtin.csv)
LOWEST_BELOW_TCP = FINGER_TIP_BEYOND_TCP + FINGER_RADIUS  # finger pads end 16 mm beyond the TCP


@pytest.fixture(scope="module")
def cfg():
    return default_cell_config()


@pytest.fixture(scope="module")
def world(cfg):
    return CellCollisionWorld(cfg)


def _both(ql, qr):
    return np.concatenate([ql, qr])


def _ik_world(cfg, arm, T_world_tcp, prefer_elbow_up=True):
    """Elbow-up IK solution for a TCP pose in the world."""
    sol, valid = ik(se3.inverse(cfg.arm(arm).base_pose) @ T_world_tcp, tool=cfg.tool.tool0_tcp)
    assert valid.any(), "test pose must be reachable"
    elbow_z = fk_frames(sol)[..., 2, 2, 3]
    k = int(np.argmax(np.where(valid, elbow_z, -np.inf)))
    return sol[k]


def _tcp_down(x, y, z):
    return se3.make(se3.rot_x(math.pi), [x, y, z])


# ----------------------------------------------------------------------------- primitives
def _cap_tf(p0, p1):
    z = (p1 - p0) / np.linalg.norm(p1 - p0)
    x = np.cross([0.3, 0.5, 0.8], z)
    x /= np.linalg.norm(x)
    return coal.Transform3s(np.stack([x, np.cross(z, x), z], 1), (p0 + p1) / 2)


def test_closed_form_distances_match_coal():
    rng = np.random.default_rng(1)
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    for i in range(400):
        a0, a1, b0, b1 = rng.uniform(-0.3, 0.3, (4, 3))
        if i % 5 == 0:
            b1 = b0 + (a1 - a0) * 0.7  # parallel segments
        r1, r2 = 0.01, 0.02
        res.clear()
        ref = coal.distance(coal.Capsule(r1, np.linalg.norm(a1 - a0)), _cap_tf(a0, a1),
                            coal.Capsule(r2, np.linalg.norm(b1 - b0)), _cap_tf(b0, b1), req, res)
        d = segment_segment_distance(a0, a1, b0, b1) - r1 - r2
        assert d == pytest.approx(ref, abs=1e-9) if ref > 0 else d <= 1e-9
        half = rng.uniform(0.02, 0.2, 3)
        res.clear()
        ref = coal.distance(coal.Capsule(r1, np.linalg.norm(a1 - a0)), _cap_tf(a0, a1), coal.Box(*(2 * half)),
                            coal.Transform3s(), req, res)
        d = segment_box_distance(a0, a1, half) - r1
        assert d == pytest.approx(ref, abs=1e-9) if ref > 0 else d <= 1e-9


# ----------------------------------------------------------------------------- known configurations
def test_known_free_configuration(world):
    r = world.check(_both(UP, UP), report_pairs=True)
    assert not r.colliding[0] and r.pairs == [None]
    assert r.min_distance[0] > MARGIN


def test_arm_into_table(world, cfg):
    q = np.array([0.0, 0.6, 0.0, 0.0, 0.0, 0.0])  # shoulder lift down: the elbow goes below z = 0
    assert (cfg.right.base_pose @ fk_frames(q)[2])[2, 3] < 0
    r = world.check(_both(UP, q), report_pairs=True)
    assert r.colliding[0] and r.min_distance[0] == 0.0
    assert "table" in r.pairs[0] and r.pairs[0][0].startswith("right/")


def test_forearm_into_the_other_arm(world):
    q = np.array([0.0, -0.25, 0.0, 0.0, 0.0, 0.0])  # both arms stretched towards each other
    r = world.check(_both(q, q), report_pairs=True)
    assert r.colliding[0]
    a, b = r.pairs[0]
    assert {a.split("/")[0], b.split("/")[0]} == {"left", "right"}
    assert "forearm" in a + b


def test_self_collision_of_non_adjacent_links(world):
    folded = np.array([0.0, -1.2, 3.0, 1.57, 1.57, 0.0])  # elbow folded: wrist 2 onto the upper arm
    r = world.check(_both(UP, folded), report_pairs=True)
    assert r.colliding[0]
    assert r.pairs[0] == ("right/upper_arm", "right/wrist_2")
    # the same links in the left arm
    r = world.check(_both(folded, UP), report_pairs=True)
    assert r.pairs[0] == ("left/upper_arm", "left/wrist_2")


def test_gripper_into_the_other_part(cfg):
    world = CellCollisionWorld(cfg)
    b1 = trimesh.creation.box((0.05, 0.04, 0.08))
    world.set_part("left", b1.vertices, b1.faces, se3.make(np.eye(3), [0, 0, 0.02]), opening=0.04)
    world.set_gripper_opening("right", 0.02)
    T_left = se3.make(se3.rot_y(math.pi / 2), [-0.15, 0.4, 0.25])  # left TCP z towards +x
    ql = _ik_world(cfg, "left", T_left)
    # right TCP faces the left one, 0.05 m along the left TCP z: its pads (0.02 apart) cut into B1's end
    T_right = T_left @ se3.make(se3.rot_y(math.pi), [0, 0, 0.05])
    qr = _ik_world(cfg, "right", T_right)
    r = world.check(_both(ql, qr), report_pairs=True)
    assert r.colliding[0]
    assert r.pairs[0][0] == "B1" and r.pairs[0][1].startswith("right/finger")
    # the same arms 0.1 m further apart along the approach: free
    qr_far = _ik_world(cfg, "right", T_left @ se3.make(se3.rot_y(math.pi), [0, 0, 0.15]))
    assert not world.check(_both(ql, qr_far)).colliding[0]
    # and without the part the close configuration is free: the part made the difference
    world.remove_part("B1")
    assert not world.check(_both(ql, qr)).colliding[0]


def test_a_part_may_touch_only_its_own_fingers(cfg):
    world = CellCollisionWorld(cfg)
    box = trimesh.creation.box((0.05, 0.04, 0.08))
    # fingers 0.04 apart hold the 0.04-wide box: touching its own fingers is allowed
    world.set_part("right", box.vertices, box.faces, se3.make(np.eye(3), [0, 0, 0.02]), opening=0.04)
    assert world.static_collisions == []
    assert not world.check(_both(UP, UP)).colliding[0]
    # a grasp pushing the part into the palm collides with the gripper body at every configuration
    world.set_part("right", box.vertices, box.faces, se3.make(np.eye(3), [0, 0, -0.02]), opening=0.04)
    assert [(a, b) for a, b, _ in world.static_collisions] == [("B2", "right/gripper_body")]
    r = world.check(np.stack([_both(UP, UP)] * 3), report_pairs=True)
    assert r.colliding.all() and r.pairs[0] == ("B2", "right/gripper_body")


def test_grazing_the_table_just_above_and_below_the_margin(world, cfg):
    for delta, expect in ((1e-4, False), (-1e-4, True)):
        h = LOWEST_BELOW_TCP + MARGIN + delta
        qr = _ik_world(cfg, "right", _tcp_down(0.1, 0.35, h))
        r = world.check(_both(UP, qr), distance_horizon=0.05, report_pairs=True)
        assert r.colliding[0] == expect
        assert r.min_distance[0] == pytest.approx(MARGIN + delta, abs=1e-9)
        if expect:
            assert r.pairs[0][1] == "table" and "finger" in r.pairs[0][0]


def test_grazing_a_fixed_part_with_the_gripper_mesh_path(cfg):
    world = CellCollisionWorld(cfg)
    box = trimesh.creation.box((0.2, 0.2, 0.06))  # wider than the open fingers (0.13 m)
    world.set_fixed_part("fixture_part", box.vertices, box.faces, se3.make(np.eye(3), [0.1, 0.35, 0.03]))
    assert world.static_collisions == []  # resting on the table is allowed by default
    for delta, expect in ((2e-4, False), (-2e-4, True)):
        qr = _ik_world(cfg, "right", _tcp_down(0.1, 0.35, 0.06 + LOWEST_BELOW_TCP + MARGIN + delta))
        r = world.check(_both(UP, qr), report_pairs=True)
        assert r.colliding[0] == expect, delta
        if expect:
            assert r.pairs[0][0] == "fixture_part" and "finger" in r.pairs[0][1]
        exact = world.check(_both(UP, qr), distance_horizon=0.05)  # mesh distance, not collide()
        assert exact.min_distance[0] == pytest.approx(MARGIN + delta, abs=1e-7)
    with pytest.raises(InputError):
        world.set_fixed_part("x", box.vertices, box.faces, np.full((4, 4), np.nan))


def test_grazing_a_part_beside_the_forearm_hull_path(cfg):
    world = CellCollisionWorld(cfg)
    qr = np.array([0.0, -0.9, 0.9, -1.57, -1.57, 0.0])  # forearm horizontal
    F = cfg.right.base_pose @ fk_frames(qr)[3]
    fore = next(c for c in ur5e_link_capsules() if c.name == "forearm")
    p0, p1 = (F[:3, :3] @ np.asarray(p) + F[:3, 3] for p in (fore.p0, fore.p1))
    u = (p1 - p0) / np.linalg.norm(p1 - p0)
    n = -F[:3, 2]  # away from the upper arm's and the wrist's offset side
    size = 0.06
    box = trimesh.creation.box((size, size, size))
    R = np.stack([n, u, np.cross(n, u)], axis=1)
    for delta, expect in ((1e-4, False), (-1e-4, True)):
        centre = (p0 + p1) / 2 + n * (fore.radius + MARGIN + delta + size / 2)
        world.set_fixed_part("block", box.vertices, box.faces, se3.make(R, centre), allowed=())
        r = world.check(_both(UP, qr), distance_horizon=0.05, report_pairs=True)
        assert r.colliding[0] == expect
        assert r.min_distance[0] == pytest.approx(MARGIN + delta, abs=1e-7)
        if expect:
            assert r.pairs[0] == ("block", "right/forearm")


def test_check_arm_equals_check_with_the_other_arm_fixed(world):
    rng = np.random.default_rng(4)
    q = rng.uniform(-math.pi, math.pi, (50, 6))
    a = world.check_arm(q, "right", UP)
    b = world.check(np.concatenate([np.tile(UP, (50, 1)), q], axis=1))
    np.testing.assert_array_equal(a.colliding, b.colliding)
    # one arm's forward kinematics against both arms': the same distances to rounding (1e-12 m)
    np.testing.assert_allclose(a.min_distance, b.min_distance, rtol=0, atol=1e-12)


def test_bad_inputs(world):
    with pytest.raises(InputError, match=r"shape \(N, 12\)"):
        world.check(np.zeros((3, 6)))
    with pytest.raises(InputError, match="NaN"):
        world.check(np.full(12, np.nan))
    with pytest.raises(InputError):
        world.set_part("middle", np.zeros((8, 3)), np.zeros((12, 3)), np.eye(4))
    with pytest.raises(InputError, match="vertices"):
        world.set_part("left", np.zeros((2, 3)), np.zeros((12, 3)), np.eye(4))
    with pytest.raises(InputError, match="opening"):
        world.set_gripper_opening("left", 0.2)
    assert not world.check(_both(UP, UP)).colliding[0]  # a rejected call leaves the world as it was
    with pytest.raises(InputError):
        CellCollisionWorld(default_cell_config(), margin=-1.0)


# ----------------------------------------------------------------------------- edges
def test_edge_with_free_endpoints_and_a_colliding_middle(cfg):
    q = np.array([0.0, -0.9, 0.9, -1.57, -1.57, 0.0])
    F = cfg.right.base_pose @ fk_frames(q)[3]
    mid_forearm = F[:3, :3] @ np.array([0.2, 0, 0.007]) + F[:3, 3]
    # a 4 mm thin post where the forearm passes at pan = 0
    post = BoxObstacle("post", (0.004, 0.004, 0.6), (float(mid_forearm[0]), float(mid_forearm[1]), 0.3))
    cell = type(cfg)(left=cfg.left, right=cfg.right, obstacles=(post,))
    world = CellCollisionWorld(cell)
    qa, qb, qm = q.copy(), q.copy(), q.copy()
    qa[0], qb[0] = -0.6, 0.6
    r = world.check(np.stack([_both(UP, qa), _both(UP, qb), _both(UP, qm)]), report_pairs=True)
    assert list(r.colliding) == [False, False, True]
    assert r.pairs[2] == ("right/forearm", "obstacle/post")
    free = world.check_edges(np.stack([_both(UP, qa), _both(UP, qa)]), np.stack([_both(UP, qb), _both(UP, qa)]))
    assert list(free) == [False, True]
    # the resolution follows the bound: sum_j R_j |dq_j| per arm
    n = world.edge_segments(_both(UP, qa), _both(UP, qb))[0]
    assert n == math.ceil(2 * world.lever_arms("right")[0] * 1.2 / (2 * MARGIN))


def test_free_edges_are_free_everywhere_when_densely_sampled(cfg):
    """The edge guarantee: with tolerance = margin, a free edge has clearance >= 0 along it."""
    world = bench_world()
    exact = CellCollisionWorld(world.config, margin=0.0)  # pure contact check for the dense samples
    for arm, (V, F, grasp, opening) in bench_parts().items():
        exact.set_part(arm, V, F, grasp, opening=opening)
    rng = np.random.default_rng(7)
    q = near_configurations(world, 120, rng)
    q = q[~world.check(q).colliding][:60]
    qa, qb = q[:-1:2], q[1::2]  # edges between free configurations
    free = world.check_edges(qa, qb)
    assert free.sum() >= 10 and (~free).sum() >= 2  # both outcomes: some edges sweep through something
    s = np.linspace(0.0, 1.0, 1001)
    for i in np.flatnonzero(free)[:10]:
        dense = qa[i] + s[:, None] * (qb[i] - qa[i])
        assert not exact.check(dense).colliding.any()
    # an edge marked colliding has a sample within the margin although both its endpoints are free
    for i in np.flatnonzero(~free):
        n = world.edge_segments(qa[i], qb[i])[0]
        samples = qa[i] + np.linspace(0, 1, n + 1)[:, None] * (qb[i] - qa[i])
        hits = world.check(samples).colliding
        assert hits.any() and not hits[0] and not hits[-1]


# ----------------------------------------------------------------------------- independent reference
def _reference(cfg, configs, parts=None, margin=MARGIN):
    """Min distance and collision flags from pinocchio's URDF geometry placements + coal distances.

    Pair policy re-stated independently: self pairs of links in the same or adjacent DH frames and
    the base/shoulder against the table are skipped; a part may touch its own gripper's fingers.
    """
    frame = {"base_link_inertia": 0, "shoulder_link": 1, "upper_arm_link": 2, "forearm_link": 3,
             "wrist_1_link": 4, "wrist_2_link": 5, "wrist_3_link": 6, "robotiq_85_base_link": 6}
    openings = {arm: w for arm, (_, _, _, w) in (parts or {}).items()}
    xml = cell_urdf(cfg, openings=openings)
    model = pin.buildModelFromXML(xml)
    geom = pin.buildGeomFromUrdfString(model, xml, pin.GeometryType.COLLISION)
    data, gdata = model.createData(), pin.GeometryData(geom)
    objs = []  # (arm, frame, is_finger, name, geometry index)
    for i, o in enumerate(geom.geometryObjects):
        name = o.name.rsplit("_", 1)
        link, idx = name[0], int(name[1])
        if link in ("table",) or link.startswith("obstacle_"):
            objs.append((None, None, False, link, i))
            continue
        arm, bare = link.split("_", 1)
        objs.append((arm, frame[bare], bare == "robotiq_85_base_link" and idx >= 6, link, i))
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    meshes = {}
    for arm, (V, F, grasp, _) in (parts or {}).items():
        m = coal.BVHModelOBBRSS()
        m.beginModel(len(F), len(V))
        m.addVertices(np.asarray(V, float))
        m.addTriangles(np.asarray(F, np.int64))
        m.endModel()
        meshes[arm] = (m, grasp)
    out = []
    for qc in configs:
        q = pin.neutral(model)
        for a, arm in enumerate(ARMS):
            for j, jn in enumerate(JOINT_NAMES):
                q[model.joints[model.getJointId(f"{arm}_{jn}")].idx_q] = qc[6 * a + j]
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        pin.updateGeometryPlacements(model, data, geom, gdata)
        tfs = [coal.Transform3s(gdata.oMg[i].rotation, gdata.oMg[i].translation) for i in range(len(objs))]
        best = np.inf
        for x in range(len(objs)):
            ax, fx, _, lx, ix = objs[x]
            for y in range(x + 1, len(objs)):
                ay, fy, _, ly, iy = objs[y]
                if ax is None and ay is None:
                    continue
                if ax == ay and abs(fx - fy) <= 1:
                    continue
                static = lx if ay is not None else ly
                moving_frame = fy if ax is None else (fx if ay is None else None)
                if static == "table" and moving_frame is not None and moving_frame <= 1:
                    continue
                res.clear()
                d = coal.distance(geom.geometryObjects[ix].geometry, tfs[ix], geom.geometryObjects[iy].geometry,
                                  tfs[iy], req, res)
                best = min(best, d)
        for arm, (mesh, grasp) in meshes.items():
            T = data.oMf[model.getFrameId(f"{arm}_tcp")].homogeneous @ grasp
            tf = coal.Transform3s(T[:3, :3].copy(), T[:3, 3].copy())
            for ao, _, finger, _, i in objs:
                if ao == arm and finger:
                    continue
                res.clear()
                best = min(best, coal.distance(geom.geometryObjects[i].geometry, tfs[i], mesh, tf, req, res))
        out.append(best)
    d = np.array(out)
    return d <= margin, np.maximum(d, 0.0)


def test_world_agrees_with_the_independent_reference_without_parts(cfg):
    world = CellCollisionWorld(cfg)
    rng = np.random.default_rng(11)
    q = np.concatenate([near_configurations(bench_world(), 40, rng), rng.uniform(-math.pi, math.pi, (20, 12))])
    ref_hit, ref_d = _reference(cfg, q)
    r = world.check(q, early_exit=False, distance_horizon=10.0)
    np.testing.assert_array_equal(r.colliding, ref_hit)
    np.testing.assert_allclose(r.min_distance, ref_d, atol=1e-7)
    assert 5 <= ref_hit.sum() <= len(q) - 5


def test_world_with_parts_never_misses_a_reference_collision():
    world = bench_world()
    parts = bench_parts()
    rng = np.random.default_rng(12)
    # TCPs 0.14 m apart: the parts come close to the other gripper
    q = near_configurations(world, 80, rng, separation=0.14)
    ref_hit, _ = _reference(world.config, q, parts)
    r = world.check(q, report_pairs=True)
    assert not (ref_hit & ~r.colliding).any(), "missed collision"
    # the only extra hits come from the (conservative) convex hull against far links
    extra = r.colliding & ~ref_hit
    assert extra.sum() <= 0.1 * len(q)
    for i in np.flatnonzero(extra):
        assert r.pairs[i][0] in ("B1", "B2")
    assert ref_hit.sum() >= 3 and (~ref_hit).sum() >= 20
    # part collisions are exercised: the world without parts misses some of the reference's hits
    bare = CellCollisionWorld(world.config)
    for arm in ARMS:
        bare.set_gripper_opening(arm, parts[arm][3])
    only_parts = ref_hit & ~bare.check(q).colliding
    assert only_parts.sum() >= 2
    assert all(r.pairs[i][0] in ("B1", "B2") for i in np.flatnonzero(only_parts))


def test_fk_of_the_tcp_used_by_parts_matches_kinematics(cfg):
    # the part frame of a held part: base @ fk(q) @ tool @ grasp (the same chain the planner uses)
    world = bench_world()
    q = near_configurations(world, 3, np.random.default_rng(2))
    frames = world._frames(q)
    for a, arm in enumerate(ARMS):
        np.testing.assert_allclose(frames[:, a, 6], cfg.arm(arm).base_pose @ fk(q[:, 6 * a:6 * a + 6]), atol=1e-12)


def test_edges_with_known_free_endpoints_give_the_same_answer(cfg):
    """``endpoints_free=True`` skips only the ends: same verdict for free-ended edges, colliding
    middles still caught."""
    q = np.array([0.0, -0.9, 0.9, -1.57, -1.57, 0.0])
    F = cfg.right.base_pose @ fk_frames(q)[3]
    mid_forearm = F[:3, :3] @ np.array([0.2, 0, 0.007]) + F[:3, 3]
    post = BoxObstacle("post", (0.004, 0.004, 0.6), (float(mid_forearm[0]), float(mid_forearm[1]), 0.3))
    world = CellCollisionWorld(type(cfg)(left=cfg.left, right=cfg.right, obstacles=(post,)))
    rng = np.random.default_rng(3)
    qa = np.tile(_both(UP, q), (200, 1))
    qb = qa.copy()
    qa[:, 6] = rng.uniform(-0.8, 0.8, 200)
    qb[:, 6] = rng.uniform(-0.8, 0.8, 200)
    qb[:, 7:12] += rng.normal(0, 0.05, (200, 5))
    ends_free = ~world.check(qa).colliding & ~world.check(qb).colliding
    assert ends_free.sum() > 100
    qa, qb = qa[ends_free], qb[ends_free]
    full = world.check_edges(qa, qb)
    assert 0 < (~full).sum() < len(full)  # some middles collide, some edges are free
    assert np.array_equal(world.check_edges(qa, qb, endpoints_free=True), full)


def test_cached_mesh_verdicts_never_change_an_answer():
    """The capsule-vs-mesh verdicts reused between nearby poses give exactly the direct answers
    (collision flags and distances), on an assembly path and on configurations scattered around it,
    colliding ones included, and they are really reused."""
    from twinfit_core.experiment import read_relative_path, resolve_assembly
    from twinfit_core.pathwise import PathwiseConfig, make_world, solve
    from twinfit_core.pathwise.region import default_region, sample_placement
    from twinfit_core.pipeline import build_problem

    problem = build_problem(resolve_assembly("builtin"), read_relative_path(ROOT / "config/paths/builtin.csv"),
                            default_cell_config())
    cached, direct = make_world(problem), make_world(problem)
    direct._verdicts = None
    paths = []
    for i in range(40):
        pl = sample_placement(problem, "dual_cpw", default_region(problem), 0, i)
        r = solve("dual_cpw", problem, pl, PathwiseConfig(path_error_points=0), direct)
        if r.success:
            paths.append(r.joint_path)
        if len(paths) == 3:
            break
    assert len(paths) == 3
    rng = np.random.default_rng(0)
    q = np.concatenate(paths)
    scattered = q + rng.normal(0, 0.05, q.shape)  # grippers near (and into) the other part
    nearby = scattered + rng.normal(0, 2e-5, q.shape)  # within the slack of the first visit
    colliding = 0
    for batch in (q, 0.5 * (q[:-1] + q[1:]), scattered, scattered, nearby, q + rng.normal(0, 0.1, q.shape)):
        a, b = cached.check(batch), direct.check(batch)
        assert np.array_equal(a.colliding, b.colliding)
        assert np.array_equal(a.min_distance, b.min_distance)
        colliding += int(a.colliding.sum())
    assert colliding > 100
    assert cached._verdicts.reused > cached._verdicts.entries > 0
    # the cache is void once the geometry changes
    cached.set_gripper_opening("right", 0.0)
    assert cached._verdicts.entries == 0


def test_mesh_verdicts_are_reused_only_within_their_slack():
    """A reference verdict applies to a pose only while no capsule point can have moved by the slack."""
    from twinfit_core.collision.verdicts import MeshVerdicts

    v = MeshVerdicts(slack=0.002)
    ref = se3.make(se3.rot_z(0.3), [0.0101, 0.0203, 0.0305])
    key, verdict = v.lookup(("B1", 3), ref, 0.05)
    assert verdict is None
    v.add(key, ref, MeshVerdicts.FREE)
    assert v.lookup(("B1", 3), ref, 0.05)[1] == MeshVerdicts.FREE
    assert v.lookup(("B2", 3), ref, 0.05)[1] is None  # another part or capsule: its own references
    moved = ref.copy()
    moved[:3, 3] += [0.0003, -0.0002, 0.0004]  # 0.54 mm
    assert v.lookup(("B1", 3), moved, 0.05)[1] == MeshVerdicts.FREE
    far = ref.copy()
    far[:3, 3] += [0.0, 0.0, 0.0025]
    assert v.lookup(("B1", 3), far, 0.05)[1] is None
    # a rotation about the capsule centre moves its far points by 2 sin(angle / 2) rho: 0.5 / 2.5 mm
    assert v.lookup(("B1", 3), ref @ se3.make(se3.rot_x(0.01), [0, 0, 0]), 0.05)[1] == MeshVerdicts.FREE
    assert v.lookup(("B1", 3), ref @ se3.make(se3.rot_x(0.05), [0, 0, 0]), 0.05)[1] is None
    v.clear()
    assert v.entries == 0 and v.lookup(("B1", 3), ref, 0.05)[1] is None
