"""Tests of the search pieces for the hard assemblies: screw interpolation, batched pose
validity, the bidirectional RRT-Connect (a bar that must turn to pass a window in a wall) and
the channel-following direction and node choice of the sliding planner."""

from __future__ import annotations

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.errors import InputError
from twinfit_core.freeflying.geometry.twists import TwistFrame, pose_distance


# --------------------------------------------------------------------------- geometry
def _frame_mesh(outer: float, wx: float, wy: float, thickness: float) -> tuple[np.ndarray, np.ndarray]:
    """A square wall (``outer`` wide, in the xy plane) with a ``wx`` x ``wy`` window: watertight."""
    o, ix, iy, h = outer / 2, wx / 2, wy / 2, thickness / 2
    ring_o = [(-o, -o), (o, -o), (o, o), (-o, o)]
    ring_i = [(-ix, -iy), (ix, -iy), (ix, iy), (-ix, iy)]
    V = np.array([(x, y, z) for z in (-h, h) for ring in (ring_o, ring_i) for x, y in ring], dtype=float)
    # indices: bottom outer 0-3, bottom inner 4-7, top outer 8-11, top inner 12-15
    F = []
    for k in range(4):
        n = (k + 1) % 4
        bo, bi, to, ti = k, 4 + k, 8 + k, 12 + k
        bo2, bi2, to2, ti2 = n, 4 + n, 8 + n, 12 + n
        F += [(to, to2, ti2), (to, ti2, ti)]  # top face (+z)
        F += [(bo, bi2, bo2), (bo, bi, bi2)]  # bottom face (-z)
        F += [(bo, bo2, to2), (bo, to2, to)]  # outer wall (outwards)
        F += [(bi, ti2, bi2), (bi, ti, ti2)]  # window wall (towards the window centre)
    return V, np.array(F, dtype=np.int64)


@pytest.fixture(scope="module")
def window(tmp_path_factory):
    """A 0.3 m wall with a 0.12 x 0.06 window and a 0.09 x 0.025 x 0.025 bar lying along y:
    the bar passes only after turning about z (by 68 degrees at least)."""
    import trimesh
    from twinfit_core.freeflying.geometry.engine import TightFitEngine
    from twinfit_core.freeflying.geometry.meshes import part_from_arrays
    from twinfit_core.freeflying.search.context import moving_twist_frame

    V, F = _frame_mesh(0.3, 0.12, 0.06, 0.02)
    wall = part_from_arrays(V, F, name="wall")
    bar_mesh = trimesh.creation.box((0.025, 0.09, 0.025))
    bar = part_from_arrays(bar_mesh.vertices, bar_mesh.faces, name="bar")
    engine = TightFitEngine(wall, bar, resolution=0.003, cache_dir=tmp_path_factory.mktemp("sdf"))
    q_start = se3.make(np.eye(3), [0.0, 0.0, -0.08])
    q_goal = se3.make(np.eye(3), [0.0, 0.0, 0.08])
    return engine, q_start, q_goal, moving_twist_frame(engine)


# --------------------------------------------------------------------------- screw interpolation
def test_screw_interpolation_moves_the_centre_on_a_line_and_bounds_point_travel() -> None:
    from twinfit_core.freeflying.search.connect import densify, screw_interpolate, subdivisions_for

    frame = TwistFrame(center=np.array([0.1, 0.0, -0.05]), rho=0.2)
    q0 = se3.make(se3.euler_zyx(0.2, 0.1, -0.3), [0.3, -0.1, 0.2])
    q1 = se3.make(se3.euler_zyx(1.7, -0.4, 0.5), [-0.2, 0.4, 0.1])
    s = np.linspace(0.0, 1.0, 11)
    poses = screw_interpolate(q0, q1, s, frame)
    np.testing.assert_allclose(poses[0], q0, atol=1e-12)
    np.testing.assert_array_equal(poses[-1], q1)
    c = frame.world_center(poses)
    np.testing.assert_allclose(c, frame.world_center(q0) + s[:, None] * (frame.world_center(q1)
                                                                          - frame.world_center(q0)), atol=1e-12)
    # constant rotation rate about one axis
    ang = se3.rotation_angle(np.swapaxes(poses[:-1, :3, :3], 1, 2) @ poses[1:, :3, :3])
    np.testing.assert_allclose(ang, ang[0], atol=1e-9)
    # no point within rho of the centre travels further than the weighted distance
    rng = np.random.default_rng(0)
    pts = frame.center + rng.normal(size=(200, 3))
    pts = frame.center + (pts - frame.center) / np.linalg.norm(pts - frame.center, axis=1)[:, None] * 0.2
    d = float(pose_distance(poses[3], poses[4], frame))
    travel = np.linalg.norm(se3.transform_points(poses[4], pts) - se3.transform_points(poses[3], pts), axis=1)
    assert float(travel.max()) <= d * (1 + 1e-9)
    ends = np.stack([q0, q1])
    dense = densify(ends, subdivisions_for(ends, 0.05, frame), frame)
    steps = pose_distance(dense[:-1], dense[1:], frame)
    assert float(steps.max()) <= 0.05 * (1 + 1e-9) and len(dense) == int(np.ceil(pose_distance(q0, q1, frame) / 0.05)) + 1


# --------------------------------------------------------------------------- validity and RRT-Connect
def test_pose_validity_exact_and_with_a_depth_tolerance(window) -> None:
    from twinfit_core.freeflying.search.connect import PoseValidity

    engine, q_start, _, _ = window
    q_in_wall = se3.make(np.eye(3), [0.1, 0.0, 0.0])  # the bar inside the wall's solid part
    graze = se3.make(np.eye(3), [0.0, 0.0, -(0.01 + 0.0125) + 0.001])  # bar top 1 mm into the wall
    exact = PoseValidity(engine, engine, None)
    np.testing.assert_array_equal(exact(np.stack([q_start, q_in_wall, graze])), [True, False, False])
    tolerant = PoseValidity(engine, engine, 0.002)
    np.testing.assert_array_equal(tolerant(np.stack([q_start, q_in_wall, graze])), [True, False, True])
    assert tolerant.poses_checked == 3


def test_connect_turns_the_bar_through_the_window(window) -> None:
    from twinfit_core.freeflying.search.connect import ConnectConfig, PoseValidity, _Mover, plan_connect

    engine, q_start, q_goal, frame = window
    valid = PoseValidity(engine, engine, None)
    assert _Mover(valid, frame, 0.002).advance(q_start, q_goal, np.inf)[0] < 1.0  # the pull is blocked
    seen: list[dict] = []
    cfg = ConnectConfig(seed=1, time_budget_s=120.0, resolution=0.002, sample_margin=0.1)
    result = plan_connect(engine, q_start, q_goal, frame, cfg, progress=seen.append)
    assert result.success, result.message
    path = result.path
    np.testing.assert_allclose(path[0], q_start, atol=1e-12)
    np.testing.assert_allclose(path[-1], q_goal, atol=1e-12)
    assert not np.any(engine.collide_exact(path))
    assert float(np.max(pose_distance(path[:-1], path[1:], frame))) <= 0.002 * (1 + 1e-9)
    # where the bar's centre crosses the wall's mid plane it is either in the window, turned by
    # 68 degrees or more, or beyond the wall's edge (going round it is a valid path too)
    c = frame.world_center(path)
    k = int(np.argmax(np.diff(np.sign(c[:, 2])) != 0))
    if abs(c[k, 0]) < 0.06 and abs(c[k, 1]) < 0.03:
        bar_axis = path[k, :3, :3] @ np.array([0.0, 1.0, 0.0])
        assert abs(bar_axis[1]) < np.cos(np.radians(68.0))
    else:
        assert max(abs(c[k, 0]), abs(c[k, 1])) > 0.15
    assert seen and {"iterations", "tree_size", "best_distance_to_goal"} <= set(seen[-1])

def test_connect_is_deterministic_per_seed(window) -> None:
    from twinfit_core.freeflying.search.connect import ConnectConfig, plan_connect

    engine, q_start, q_goal, frame = window

    def run(seed: int):
        return plan_connect(engine, q_start, q_goal, frame,
                            ConnectConfig(seed=seed, max_iterations=60, resolution=0.002, sample_margin=0.1))

    a, b, c = run(3), run(3), run(4)
    assert a.tree_sizes == b.tree_sizes and sum(a.tree_sizes) > 2
    np.testing.assert_array_equal(a.path, b.path)
    assert a.tree_sizes != c.tree_sizes or not np.array_equal(a.path, c.path)


def test_connect_budget_gives_a_clean_not_found_with_a_partial_path(window) -> None:
    from twinfit_core.freeflying.search.connect import ConnectConfig, plan_connect

    engine, q_start, q_goal, frame = window
    result = plan_connect(engine, q_start, q_goal, frame, ConnectConfig(seed=0, max_iterations=2,
                                                                        resolution=0.002, sample_margin=0.1))
    assert not result.success and "iteration limit" in result.message
    np.testing.assert_allclose(result.path[0], q_start)
    assert not np.any(engine.collide_exact(result.path))
    end = float(pose_distance(result.path[-1], q_goal, frame))
    assert end == pytest.approx(result.best_distance_to_goal)
    assert end <= float(pose_distance(q_start, q_goal, frame))


# --------------------------------------------------------------------------- channel following
def test_follow_direction_bends_towards_the_step_made() -> None:
    from twinfit_core.freeflying.geometry.twists import apply_twist
    from twinfit_core.freeflying.search.rrt import follow_direction

    frame = TwistFrame(center=np.zeros(3), rho=0.5)
    q0 = np.eye(4)
    previous = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])  # pushing along +z
    # the contact turned the step into +x (a bend in the channel)
    q1 = apply_twist(q0, np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0]), frame)
    d = follow_direction(q0, q1, previous, frame, inertia=0.5)
    np.testing.assert_allclose(d, np.array([1.0, 0.0, 1.0, 0, 0, 0]) / np.sqrt(2.0), atol=1e-9)
    assert np.linalg.norm(follow_direction(q0, q1, previous, frame, inertia=0.0) - [1, 0, 0, 0, 0, 0]) < 1e-9
    # a rotation made (scaled by rho) shows in the rotation half
    q2 = apply_twist(q0, np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.02]), frame)
    d = follow_direction(q0, q2, previous, frame, inertia=0.0)
    np.testing.assert_allclose(d, [0, 0, 0, 0, 0, 1.0], atol=1e-9)
    # no step made: the previous direction stays
    np.testing.assert_array_equal(follow_direction(q0, q0, previous, frame, 0.5), previous)


def test_far_node_choice_prefers_the_channel_end() -> None:
    from twinfit_core.freeflying.search.rrt import _pick_far_from
    from twinfit_core.freeflying.search.tree import PoseTree

    frame = TwistFrame(center=np.zeros(3), rho=0.1)
    zs = np.linspace(0.0, 1.0, 30)
    tree = PoseTree(se3.make(np.eye(3), [0.0, 0.0, zs[0]]), frame, capacity=8)
    for z in zs[1:]:
        tree.add(se3.make(np.eye(3), [0.0, 0.0, z]), tree.size - 1)
    rng = np.random.default_rng(0)
    picks = [_pick_far_from(tree, np.eye(4), frame, 5, rng) for _ in range(200)]
    assert min(picks) >= 25  # one of the 5 farthest
    counts = np.bincount(picks, minlength=30)
    assert counts[29] > counts[28] > counts[27] > counts[26]  # favouring the farthest


def test_feel_step_keeps_the_straight_way_when_free_and_turns_or_stops_at_a_wall(window) -> None:
    from twinfit_core.freeflying.search.context import sliding_context

    engine, _, _, frame = window
    ctx = sliding_context(engine, np.random.default_rng(0), frame=frame, step=0.002, tolerance=0.002)
    up = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    in_window = se3.make(se3.rot_z(np.pi / 2), [0.0, 0.0, 0.0])
    calls = ctx.engine_calls
    q, sd = ctx.feel_step(in_window, up, 0.002, 16)
    assert ctx.engine_calls == calls + 1  # all feelers in one query
    np.testing.assert_allclose(q[:3, 3], [0.0, 0.0, 0.002], atol=1e-12)  # the unperturbed step
    # flat against the wall's bottom face, pushing straight up: whatever it returns stays out
    touching = se3.make(np.eye(3), [0.0, 0.05, -(0.01 + 0.0125)])
    out = ctx.feel_step(touching, up, 0.002, 16)
    if out is not None:
        q, sd = out
        assert sd >= -0.5 * 0.002 and float(engine.signed_distance(q[None])[0]) == pytest.approx(sd)
        assert q[2, 3] - touching[2, 3] < 0.002 * 0.99  # not the blocked straight step


def test_plan_free_flying_with_connect_gives_a_checked_post_processed_path(window) -> None:
    from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying, resolve_algorithm, threads_first

    engine, q_start, q_goal, _ = window
    cfg = PlannerConfig(seed=1, time_budget_s=120.0, algorithm="connect", sample_margin=0.1)
    result = plan_free_flying(engine, q_start, q_goal, cfg)
    assert result.success, result.message
    assert result.stats["algorithm"] == "connect" and result.stats["found"]
    np.testing.assert_allclose(result.path[0], q_start, atol=1e-12)
    np.testing.assert_allclose(result.path[-1], q_goal, atol=1e-12)
    assert float(np.max(engine.penetration_exact(result.path))) <= 0.00025 * engine.scale + 1e-12
    # "auto" picks connect only with clearance at the assembled pose
    assert resolve_algorithm(PlannerConfig(algorithm="auto"), 0.02 * engine.scale, engine.scale) == "connect"
    assert resolve_algorithm(PlannerConfig(algorithm="auto"), 0.001 * engine.scale, engine.scale) == "sliding"
    # 0.01 L of clearance is still the sliding search's (PlannerConfig's note)
    assert resolve_algorithm(PlannerConfig(algorithm="auto"), 0.01 * engine.scale, engine.scale) == "sliding"
    # threading first: under "auto" only below 0.005 L, always when asked for
    assert threads_first(PlannerConfig(algorithm="auto"), 0.004 * engine.scale, engine.scale)
    assert not threads_first(PlannerConfig(algorithm="auto"), 0.005 * engine.scale, engine.scale)
    assert threads_first(PlannerConfig(algorithm="threading"), 0.05 * engine.scale, engine.scale)
    assert not threads_first(PlannerConfig(algorithm="sliding"), 0.0, engine.scale)
    with pytest.raises(InputError):
        resolve_algorithm(PlannerConfig(algorithm="bogus"), 0.0, 1.0)


def test_channel_following_is_on_by_default_only_when_the_parts_start_in_contact(window) -> None:
    from twinfit_core.freeflying.auto import AUTO_FOLLOW_RATE, PlannerConfig, plan_free_flying

    engine, q_start, q_goal, _ = window
    touching = se3.make(np.eye(3), [0.0, 0.05, -(0.01 + 0.0125)])  # flat against the wall
    # the sliding RRT itself (under "auto" the escape along the contacts would go first)
    cfg = PlannerConfig(seed=0, max_iterations=6, postprocess=False, follow_feelers=8, algorithm="sliding")
    touch = plan_free_flying(engine, touching, q_goal, cfg)
    free = plan_free_flying(engine, q_start, q_goal, cfg)
    assert touch.stats["follow_rate"] == AUTO_FOLLOW_RATE and free.stats["follow_rate"] == 0.0
    assert touch.iterations == 6 and touch.tree_size > 1
    # the tree's poses stay within the search tolerance
    assert np.all(engine.signed_distance(touch.path) >= -touch.stats["penetration_tolerance"] - 1e-12)
