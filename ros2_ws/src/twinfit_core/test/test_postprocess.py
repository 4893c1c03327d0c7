"""Post-processing on the built-in bayonet with the real engine: retract, re-interpolation,
shortcuts that keep clearance, and the whole pipeline's exact check."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.freeflying.geometry.twists import twist_between
from twinfit_core.freeflying.postprocess import (
    PostprocessConfig,
    greedy_shortcut,
    path_tangent,
    postprocess_path,
    reinterpolate,
    shortcut,
    smooth,
    step_sizes,
)
from twinfit_core.freeflying.search.clearance import maximize_clearance, maximize_window_clearance


@pytest.fixture(scope="module")
def builtin():
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly
    from twinfit_core.freeflying.geometry.engine import TightFitEngine
    from twinfit_core.freeflying.search.context import sliding_context

    assembly = builtin_assembly()
    engine = TightFitEngine(assembly.static, assembly.moving)
    ctx = sliding_context(engine, np.random.default_rng(0))
    return assembly, engine, ctx


def _lifted(q: np.ndarray, dz: float) -> np.ndarray:
    out = q.copy()
    out[2, 3] += dz
    return out


def _known_disassembly(assembly) -> np.ndarray:
    """Turn the shaft back by 90 degrees in place, then lift it out (waypoints)."""
    q0 = assembly.q_start
    turned = q0 @ se3.make(se3.rot_z(-np.pi / 2), np.zeros(3))
    return np.stack([q0, se3.interpolate(q0, turned, 0.5), turned, _lifted(turned, 0.015), assembly.q_goal])


def _pushed_disassembly(assembly) -> np.ndarray:
    """:func:`_known_disassembly` with its second waypoint 0.1 mm into the plate bottom (lug
    lifted 0.45 mm)."""
    waypoints = _known_disassembly(assembly)
    waypoints[1] = _lifted(waypoints[1], 0.45e-3)
    return waypoints


def _config(engine, ctx, **changes) -> PostprocessConfig:
    """The built-in's post-processing settings (0.005 L steps, 0.02 rad, 0.00025 L allowed)."""
    L = engine.scale
    base = PostprocessConfig(max_step_translation=0.005 * L, max_step_rotation=0.02, exact_tolerance=0.00025 * L,
                             clearance_floor=ctx.threshold)
    return replace(base, **changes)


def test_reinterpolate_bounds_steps_and_keeps_the_waypoints() -> None:
    a = np.eye(4)
    b = se3.make(se3.rot_z(0.5), [0.1, 0.0, 0.02])
    c = se3.make(se3.rot_x(0.1) @ se3.rot_z(0.5), [0.1, 0.05, 0.02])
    path = reinterpolate(np.stack([a, b, c]), 0.004, 0.01)
    dt, dr = step_sizes(path)
    assert dt.max() <= 0.004 + 1e-12 and dr.max() <= 0.01 + 1e-12
    for w in (a, b, c):
        assert np.min(np.abs(path - w).reshape(len(path), -1).max(axis=1)) < 1e-12
    np.testing.assert_allclose(path[0], a)
    np.testing.assert_allclose(path[-1], c)
    # not over-sampled: the longer of the two requirements sets the count per segment
    # a -> b: 0.5 rad / 0.01 = 50 steps (rotation dominates); b -> c: 0.05 / 0.004 -> 13 steps
    assert len(path) == 1 + 50 + 13


def test_retract_pushes_a_penetrating_pose_out(builtin) -> None:
    assembly, engine, ctx = builtin
    # the lug sits 0.35 mm under the plate: lifting by 0.5 mm pushes it 0.15 mm into the plate
    q = _lifted(assembly.q_start, 0.5e-3)
    before = float(engine.penetration_exact(q)[0])
    assert before > 0.1e-3
    out, sd = ctx.retract(q, target=ctx.target)
    after = float(engine.penetration_exact(out)[0])
    assert after <= 0.00025 * engine.scale
    assert sd > float(engine.signed_distance(q)[0])
    assert out[2, 3] < q[2, 3]  # it went back down, out of the plate


def test_shortcut_never_takes_a_chord_through_the_plate(builtin) -> None:
    assembly, engine, ctx = builtin
    up = 0.02
    lo, hi = assembly.static.vertices.min(axis=0), assembly.static.vertices.max(axis=0)
    radius = float(np.max(np.linalg.norm(assembly.moving.vertices[:, :2], axis=1)))
    y_out = max(-lo[1], hi[1]) + radius + 0.003  # beside the plate across its width, at its height
    side = se3.make(np.eye(3), [0.0, -y_out, 0.004])
    far = se3.make(np.eye(3), [0.0, y_out, 0.004])
    over = np.stack([side, _lifted(side, up), _lifted(far, up), far])
    dense = reinterpolate(over, 0.002, 0.02)
    sd = ctx.signed_distance(dense)
    floor = ctx.threshold
    assert sd.min() > floor  # the detour is free

    def certify(q0, q1, fl, sd0, sd1):
        return ctx.certify_segment(q0, q1, fl, 0.002, 0.02, sd0=sd0, sd1=sd1)[0]

    # the direct chord side -> far side crosses the plate and must not be taken
    assert not certify(dense[0], dense[-1], floor, float(sd[0]), float(sd[-1]))
    out, out_sd = shortcut(dense, sd, certify, 80, floor, np.random.default_rng(3))
    assert len(out) < len(dense)  # the straight legs collapsed
    check = reinterpolate(out, 0.002, 0.02)
    vals = ctx.signed_distance(check)
    assert vals.min() >= min(sd.min(), floor) - 1e-9
    assert np.max(check[:, 2, 3]) > 0.004 + 0.5 * up  # still goes over the plate
    assert not np.any(engine.collide_exact(check))


def test_greedy_shortcut_keeps_the_corners_of_a_detour_over_the_plate(builtin) -> None:
    """Dense poses up, across over the plate and down (the detour above): the greedy pass
    keeps a handful of waypoints, every jump certified, the chord through the plate not
    taken, and it measures shorter than the dense path."""
    assembly, engine, ctx = builtin
    lo, hi = assembly.static.vertices.min(axis=0), assembly.static.vertices.max(axis=0)
    radius = float(np.max(np.linalg.norm(assembly.moving.vertices[:, :2], axis=1)))
    y_out = max(-lo[1], hi[1]) + radius + 0.003
    side = se3.make(np.eye(3), [0.0, -y_out, 0.004])
    far = se3.make(np.eye(3), [0.0, y_out, 0.004])
    # the first leg bends and turns on the way up: a corner the pass cuts
    legs = np.stack([side, _lifted(side, 0.01) @ se3.make(se3.rot_z(0.3), np.zeros(3)), _lifted(side, 0.02),
                     _lifted(far, 0.02), far])
    dense = reinterpolate(legs, 0.002, 0.02)
    sd = ctx.signed_distance(dense)
    floor = ctx.threshold
    assert sd.min() > floor
    outcomes: list[bool] = []

    def certify(q0, q1, fl, sd0, sd1):
        outcomes.append(ctx.certify_segment(q0, q1, fl, 0.002, 0.02, sd0=sd0, sd1=sd1)[0])
        return outcomes[-1]

    out, out_sd = greedy_shortcut(dense, sd, certify, floor)
    assert np.array_equal(out[0], dense[0]) and np.array_equal(out[-1], dense[-1])
    assert 3 <= len(out) <= 5  # 73 poses: the corners over the plate stay, the bend on the way up goes
    assert not all(outcomes)  # it did try jumps that fail (through the plate)
    np.testing.assert_allclose(out_sd, ctx.signed_distance(out))
    check = reinterpolate(out, 0.002, 0.02)
    assert ctx.signed_distance(check).min() >= floor - 1e-9  # the jumps stay out of contact
    assert np.max(check[:, 2, 3]) > 0.004 + 0.01  # still over the plate
    assert not np.any(engine.collide_exact(check))
    (t_in, r_in), (t_out, r_out) = (tuple(step_sizes(p)[k].sum() for k in range(2)) for p in (dense, out))
    assert t_out < t_in and r_out < r_in


def test_greedy_shortcut_jumps_only_between_waypoints_no_deeper_than_allowed() -> None:
    """A stub certificate that accepts every jump of at most 5 steps: a waypoint deeper than
    ``deepest`` is neither left nor reached by a jump (the start keeps its first path step; the
    jump from 1 stops at 5 instead of 6), and each jump is asked for ``min(floor, its ends)``."""
    path = se3.make(np.eye(3), np.stack([np.linspace(0.0, 0.9, 10), np.zeros(10), np.zeros(10)], axis=1))
    asked: list[tuple[float, float, float]] = []

    def certify(q0, q1, floor, sd0, sd1):
        asked.append((floor, sd0, sd1))
        return abs(q1[0, 3] - q0[0, 3]) <= 0.5 + 1e-9

    def kept(sd: np.ndarray) -> list[int]:
        out, out_sd = greedy_shortcut(path, sd, certify, 0.002, deepest=-0.0005)
        idx = [int(round(q[0, 3] / 0.1)) for q in out]
        np.testing.assert_array_equal(out_sd, sd[idx])
        return idx

    sd = np.full(10, 0.01)
    sd[0] = -0.001  # the start touches, deeper than a jump may be
    sd[3] = 0.0005
    assert kept(sd) == [0, 1, 6, 9]
    assert all(floor == min(0.002, a, b) and min(a, b) >= -0.0005 for floor, a, b in asked)
    assert any(floor == 0.0005 for floor, _, _ in asked)  # the jump 1 -> 3 was asked for waypoint 3's clearance
    sd[6] = -0.001
    assert kept(sd) == [0, 1, 5, 9]


def test_postprocess_makes_a_slightly_penetrating_path_exactly_valid(builtin) -> None:
    assembly, engine, ctx = builtin
    waypoints = _pushed_disassembly(assembly)
    cfg = _config(engine, ctx, shortcut_attempts=10, smooth_iterations=1)
    result = postprocess_path(engine, waypoints, cfg, context=ctx)
    assert result.stats["max_penetration_before"] > 0.05e-3
    assert result.ok, result.message
    pen = engine.penetration_exact(result.path)
    assert float(pen.max()) <= result.stats["allowed_penetration"]
    np.testing.assert_allclose(result.path[0], assembly.q_start)
    np.testing.assert_allclose(result.path[-1], assembly.q_goal)
    dt, dr = step_sizes(result.path)
    assert dt.max() <= cfg.max_step_translation * (1 + 1e-9) and dr.max() <= 0.02 * (1 + 1e-9)
    assert result.stats["poses"] == len(result.path)


def _pushed_into_the_wall(assembly, depth: float) -> np.ndarray:
    """The shaft moved by ``clearance + depth`` towards -x of the plate: into the hole wall."""
    from twinfit_core.freeflying.builtin_assembly import CLEARANCE

    return se3.make(np.eye(3), [-(CLEARANCE + depth), 0.0, 0.0]) @ assembly.q_start


def test_maximize_clearance_frees_a_pose_and_holds_the_fixed_direction(builtin) -> None:
    assembly, engine, ctx = builtin
    q = _pushed_into_the_wall(assembly, 0.2e-3)
    assert float(engine.penetration_exact(q)[0]) > 0.15e-3
    along_axis = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])  # hold the shaft's place along the hole
    opt = maximize_clearance(engine, q, ctx.frame, fixed=along_axis[None], target=0.1e-3)
    assert opt.signed_distance >= 0.1e-3
    assert float(engine.penetration_exact(opt.pose)[0]) == 0.0 and not engine.collide_exact(opt.pose)[0]
    assert float(engine.signed_distance_dense(opt.pose)[0]) == pytest.approx(opt.signed_distance, abs=1e-12)
    moved = ctx.frame.scale(twist_between(q, opt.pose, ctx.frame))
    assert abs(float(moved @ along_axis)) < 0.05 * float(np.linalg.norm(moved))
    assert float(np.linalg.norm(moved[:3])) < 4 * (0.2e-3 + 0.1e-3)  # a local move, not a detour
    assert moved[0] > 0.2e-3  # back out of the -x wall
    # only sideways (y) left free: the round hole's wall only gets deeper that way, so the
    # pose is already the optimum and stays as deep (never worse)
    start = float(engine.signed_distance_dense(q)[0])
    held = maximize_clearance(engine, q, ctx.frame, fixed=np.eye(6)[[0, 2, 3, 4, 5]], iterations=15)
    assert start - 1e-12 <= held.signed_distance < start + 0.02e-3 < 0.0
    # exact point-mesh values: frees it as well, judged without the fields' error
    exact = maximize_clearance(engine, q, ctx.frame, fixed=along_axis[None], target=0.1e-3, exact=True)
    assert float(engine.sample_distance_exact(exact.pose)[0]) == pytest.approx(exact.signed_distance, abs=1e-12)
    assert exact.signed_distance >= 0.1e-3 and not engine.collide_exact(exact.pose)[0]


def test_a_window_of_poses_is_freed_together_and_bends_smoothly(builtin) -> None:
    """Five consecutive poses in the hole, pushed into its wall by 0.1-0.3 mm: the
    window's LP frees them all, none moving along the held direction, neighbours (and the fixed
    poses outside the window) at most ``continuity`` apart in every twist component."""
    assembly, engine, ctx = builtin
    depths = np.array([0.1e-3, 0.2e-3, 0.3e-3, 0.2e-3, 0.1e-3])
    poses = np.stack([_pushed_into_the_wall(assembly, d) for d in depths])
    before = engine.signed_distance_dense(poses)
    assert float(np.min(before)) < -0.25e-3
    tangents = np.tile([0.0, 0.0, 1.0, 0.0, 0.0, 0.0], (5, 1))  # the pull's direction, as in the test above
    continuity = 0.15e-3
    opt = maximize_window_clearance(engine, poses, ctx.frame, tangents=tangents, continuity=continuity,
                                    target=0.05e-3, iterations=60)
    assert opt.pose.shape == (5, 4, 4)
    after = engine.signed_distance_dense(opt.pose)
    assert float(np.min(after)) == pytest.approx(opt.signed_distance, abs=1e-12)
    assert opt.signed_distance >= 0.05e-3 and not np.any(engine.collide_exact(opt.pose))
    moves = np.array([ctx.frame.scale(twist_between(a, b, ctx.frame)) for a, b in zip(poses, opt.pose, strict=True)])
    for move, tangent in zip(moves, tangents, strict=True):
        assert abs(float(move @ tangent)) < 1e-6 + 0.02 * float(np.linalg.norm(move))
    # twists compose nonlinearly: the linear bound holds up to a small fraction
    steps = np.diff(np.concatenate([np.zeros((1, 6)), moves, np.zeros((1, 6))]), axis=0)
    assert float(np.max(np.abs(steps))) <= 1.05 * continuity
    # one pose alone, the same pushes: it may go anywhere its neighbours cannot follow; the window
    # is bounded, so the middle pose moved no more than its share of the bend (3 steps from an end)
    assert float(np.max(np.abs(moves[2]))) <= 3.05 * continuity


def test_path_tangent_is_the_unit_scaled_twist_between_the_neighbours(builtin) -> None:
    _, _, ctx = builtin
    path = np.stack([se3.make(np.eye(3), [0.0, 0.0, 0.001 * k]) for k in range(4)])
    tan = path_tangent(path, 1, ctx.frame)
    np.testing.assert_allclose(tan, [0, 0, 1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(path_tangent(path, 3, ctx.frame), tan, atol=1e-12)  # one-sided at the end


def test_postprocess_optimizer_rounds_alone_make_the_path_valid(builtin) -> None:
    assembly, engine, ctx = builtin
    waypoints = _pushed_disassembly(assembly)
    cfg = _config(engine, ctx, greedy_shortcut=False, shortcut_attempts=0, smooth_iterations=0, field_rounds=0)
    result = postprocess_path(engine, waypoints, cfg, context=ctx)
    assert result.stats["max_penetration_before"] > 0.05e-3
    assert result.ok, result.message
    assert result.stats["optimized_poses"] > 0
    assert float(engine.penetration_exact(result.path).max()) <= result.stats["allowed_penetration"]
    np.testing.assert_allclose(result.path[0], assembly.q_start)
    np.testing.assert_allclose(result.path[-1], assembly.q_goal)


# 16505: the moving part is a sleeve (round hole of radius ~0.06 along its mesh z axis through
# HOLE_CENTRE, 0.24 long) on the static part, a round rod (radius ~0.048) bent near both ends: any
# disassembly slides the sleeve over one of the two bends. BEND_POSE: a pose of a planner path
# in the bend at the +z end, where the sleeve binds at three points.
HOLE_CENTRE = np.array([-0.051, 0.0037, 0.0])
BEND_POSE = se3.make(se3.exp_so3(np.array([0.2975253064441442, 0.2728872791437771, 1.5874845007834542])),
                     [-0.0146297122765173, 0.050406670873171966, 0.6752208644115032])


@pytest.fixture(scope="module")
def dataset_16505(assembly_16505):
    from twinfit_core.freeflying import TightFitEngine
    from twinfit_core.freeflying.search.context import moving_twist_frame

    a = assembly_16505
    engine = TightFitEngine(a.static, a.moving)
    return a, engine, moving_twist_frame(engine)


def _progress_row(q: np.ndarray, frame) -> np.ndarray:
    """Scaled-twist row of the hole centre's velocity along the hole axis: held at 0, the
    sleeve keeps its place along the rod and may turn, tilt and shift across it."""
    R = q[:3, :3]
    centre = R @ HOLE_CENTRE + q[:3, 3]
    axis = R[:, 2]
    return np.concatenate([axis, np.cross(centre - frame.world_center(q), axis) / frame.rho])


def test_16505_bend_cannot_be_passed_within_the_goal_tolerance(dataset_16505) -> None:
    """The goal (exact depth <= start + 0.0005, 16505 starts free) is out of reach at the bend:
    with its place along the rod held, the best pose over the other 5 DOF is a local optimum
    deeper than 0.0005, by the field and by exact point-mesh distances, and coal confirms the
    overlap; let slide along the rod, the same optimizer frees the sleeve at once."""
    a, engine, frame = dataset_16505
    assert float(engine.sdf_moving.query(HOLE_CENTRE[None])[0][0]) > 0.05  # the centre is inside the hole
    allowed = 0.00025 * engine.scale  # the goal: 0.0005 in dataset units
    assert float(engine.penetration_exact(a.q_start)[0]) == 0.0
    start = float(engine.signed_distance_dense(BEND_POSE)[0])
    assert start < -allowed
    held = maximize_clearance(engine, BEND_POSE, frame, fixed=_progress_row(BEND_POSE, frame)[None], iterations=60)
    assert held.converged
    assert start < held.signed_distance < -allowed  # better than the planner's pose, still too deep
    assert float(engine.sample_depth_exact(held.pose)[0]) > allowed
    assert engine.collide_exact(held.pose)[0]
    free = maximize_clearance(engine, BEND_POSE, frame, target=allowed, iterations=60)
    assert free.signed_distance >= allowed and not engine.collide_exact(free.pose)[0]


def test_dataset_06397_bend_is_passed_within_the_goal_tolerance() -> None:
    """06397's threaded path (``data/06397_threaded_raw.npz``: a raw path of ``plan_free_flying``
    before post-processing) with the planner's post-processing: each pose along the bend starts
    from the previous pose's move, so the run of poses is freed together (freed one at a time,
    each from where it is, a pose at the bend would stay too deep: its neighbours cannot follow).
    The whole path within the start's depth + 0.0005 (the goal), checked exactly, and not much
    more rotation than the raw path."""
    from pathlib import Path

    from twinfit_core.freeflying import datasets_root, load_dataset_assembly
    from twinfit_core.freeflying.auto import PlannerConfig, postprocess_config
    from twinfit_core.freeflying.geometry.engine import TightFitEngine
    from twinfit_core.freeflying.search.context import moving_twist_frame, sliding_context

    root = datasets_root()
    if root is None or not (root / "general" / "06397").is_dir():
        pytest.skip("dataset ../shared/datasets/tight-assemblies not found")
    a = load_dataset_assembly(root / "general" / "06397")
    engine = TightFitEngine(a.static, a.moving)
    with np.load(Path(__file__).parent / "data" / "06397_threaded_raw.npz") as z:
        raw = z["path"]
    config = PlannerConfig(seed=0)
    L = engine.scale
    frame = moving_twist_frame(engine, config.rotation_length)
    tol = 0.001 * L
    tol = max(tol, -float(engine.signed_distance(raw[:1])[0]) + 0.5 * tol)  # as the planner: the start touches
    ctx = sliding_context(engine, np.random.default_rng(0), frame=frame, contact_factor=config.contact_factor,
                          tolerance=tol, retract_iterations=config.retract_iterations,
                          max_cluster_k=config.max_cluster_k, contact_model="sampled")
    post_config = postprocess_config(config, L, frame, ctx.threshold)
    result = postprocess_path(engine, raw, post_config, frame=frame, context=ctx)
    assert result.ok, result.message
    stats = result.stats
    assert stats["allowed_penetration"] == pytest.approx(stats["start_penetration"] + 0.0005)
    assert stats["max_penetration"] <= stats["allowed_penetration"]
    # each pose starts from its neighbour's move and the LP does not turn them in free directions,
    # so the poses along the bend do not turn against each other
    raw_rotation = float(step_sizes(raw)[1].sum())
    assert stats["path_length_rotation"] <= 1.25 * raw_rotation
    pen = engine.penetration_exact(result.path)
    assert float(np.max(pen[1:])) <= stats["allowed_penetration"]
    dt, dr = step_sizes(result.path)
    assert float(dt.max()) <= post_config.max_step_translation * (1 + 1e-9)
    assert float(dr.max()) <= post_config.max_step_rotation * (1 + 1e-9)
    np.testing.assert_allclose(result.path[0], raw[0])
    np.testing.assert_allclose(result.path[-1], raw[-1])


def test_exact_clearance_lp_frees_a_09301_pose_its_uncertified_values_held_at_a_false_optimum() -> None:
    """``data/09301_stalled_poses.npz``: three consecutive poses of a post-processed path, the
    middle one deeper than the goal's 0.0005 by exact point distances. With the candidate
    search's values inside the part and the fields' normals, the exact clearance LP would stop
    there without a step (a false optimum); with certified values and exact normals the same call
    frees the pose to the target, its place along the path held."""
    from pathlib import Path

    from twinfit_core.freeflying import datasets_root, load_dataset_assembly
    from twinfit_core.freeflying.geometry.engine import TightFitEngine
    from twinfit_core.freeflying.search.context import moving_twist_frame

    root = datasets_root()
    if root is None or not (root / "general" / "09301").is_dir():
        pytest.skip("dataset ../shared/datasets/tight-assemblies not found")
    a = load_dataset_assembly(root / "general" / "09301")
    engine = TightFitEngine(a.static, a.moving, exact_depth="points")
    frame = moving_twist_frame(engine)
    with np.load(Path(__file__).parent / "data" / "09301_stalled_poses.npz") as z:
        poses = z["path"]
    depth = float(engine.penetration_exact(poses[1:2])[0])
    assert 0.00065 < depth < 0.0007
    tangent = path_tangent(poses, 1, frame)
    target = -0.25 * 0.0005
    opt = maximize_clearance(engine, poses[1], frame, fixed=tangent[None], target=target, iterations=30, exact=True)
    assert opt.signed_distance >= target
    assert float(engine.penetration_exact(opt.pose[None])[0]) <= -target + 1e-12
    assert float(engine.sample_distance_exact(opt.pose[None])[0]) == pytest.approx(opt.signed_distance, abs=1e-15)
    moved = frame.scale(twist_between(poses[1], opt.pose, frame))
    assert abs(float(moved @ tangent)) < 1e-4 * float(np.linalg.norm(moved))  # no slide along the path (to first order)
    assert float(np.linalg.norm(moved)) < 0.01 * engine.scale


def test_row_generation_finds_the_optimum_of_all_rows() -> None:
    from scipy.optimize import linprog
    from twinfit_core.freeflying.search.clearance import _solve_by_row_generation

    rng = np.random.default_rng(3)
    for trial in range(20):
        # max s: d_i + a_i . x >= s (as rows [-a_i, 1] . (x, s) <= d_i), |x| <= r, a twist held
        n_rows = int(rng.integers(5, 2000))
        a = rng.normal(size=(n_rows, 6))
        d = rng.uniform(-1e-3, 4e-3, size=n_rows)
        A = np.hstack([-a, np.ones((n_rows, 1))])
        cost = np.zeros(7)
        cost[-1] = -1.0
        A_eq = np.zeros((1, 7))
        A_eq[0, :6] = rng.normal(size=6)
        bounds = [(-1e-3, 1e-3)] * 6 + [(None, None)]
        full = linprog(cost, A_ub=A, b_ub=d, A_eq=A_eq, b_eq=[0.0], bounds=bounds, method="highs")
        part = _solve_by_row_generation(cost, A, d, np.zeros((0, 7)), np.zeros(0), A_eq, np.zeros(1), bounds)
        assert full.status == 0 and part.status == 0
        assert part.x[-1] == pytest.approx(full.x[-1], abs=1e-10), trial
        assert np.all(A @ part.x - d <= 1e-9)  # every row holds, not just the generated ones


def test_polish_by_points_repairs_what_exact_point_depths_find(builtin) -> None:
    from twinfit_core.freeflying.postprocess import polish_by_points

    assembly, engine, ctx = builtin
    cfg = _config(engine, ctx, greedy_shortcut=False, shortcut_attempts=0, smooth_iterations=0)
    dense = reinterpolate(_pushed_disassembly(assembly), cfg.max_step_translation, cfg.max_step_rotation)
    before = engine.penetration_exact(dense, depth="points")
    tight = replace(cfg, exact_tolerance=0.2 * float(before.max()))
    result = polish_by_points(engine, dense, tight, context=ctx)
    # the depths it reports and judges by are the exact point depths
    assert result.stats["max_penetration_before"] == pytest.approx(float(before.max()), abs=1e-15)
    assert result.ok, result.message
    after = engine.penetration_exact(result.path, depth="points")
    assert float(after.max()) <= result.stats["allowed_penetration"] == pytest.approx(tight.exact_tolerance)
    assert result.stats["max_penetration"] == pytest.approx(float(after[1:].max(initial=0.0)), abs=1e-15)
    np.testing.assert_allclose(result.path[0], assembly.q_start)
    np.testing.assert_allclose(result.path[-1], assembly.q_goal)
    with pytest.raises(ValueError, match="depth"):
        engine.penetration_exact(dense[:1], depth="coal")


def test_rounds_stop_after_two_without_progress_but_not_while_poses_improve(builtin) -> None:
    from twinfit_core.freeflying.postprocess import POLISH_STALL_ROUNDS, polish_by_points

    assembly, engine, ctx = builtin
    # free poses judged against an allowance below zero: no round can lower either measure
    q = assembly.q_goal
    free = np.stack([q, _lifted(q, 0.004)])
    hopeless = _config(engine, ctx, greedy_shortcut=False, shortcut_attempts=0, smooth_iterations=0, field_rounds=0, exact_tolerance=-1e-3)
    every = postprocess_path(engine, free, hopeless, context=ctx)
    assert len(every.stats["worst_by_round"]) == hopeless.retract_rounds and not every.stats["stopped_stalled"]
    stopping = postprocess_path(engine, free, replace(hopeless, stall_rounds=2), context=ctx)
    assert stopping.stats["stopped_stalled"]
    assert len(stopping.stats["worst_by_round"]) == 3  # one to compare with, then two without progress
    assert stopping.stats["max_penetration"] == every.stats["max_penetration"] and not stopping.ok
    polished = polish_by_points(engine, free, hopeless, context=ctx)  # the points polish stops by default
    assert POLISH_STALL_ROUNDS == 2 and polished.stats["stopped_stalled"]
    # rounds that free poses are not cut short: the pushed disassembly is repaired as without the rule
    pushed = _pushed_disassembly(assembly)
    cfg = _config(engine, ctx, greedy_shortcut=False, shortcut_attempts=0, smooth_iterations=0, field_rounds=0, stall_rounds=1)
    result = postprocess_path(engine, pushed, cfg, context=ctx)
    assert result.ok, result.message
    assert not result.stats["stopped_stalled"]
    assert result.stats["bad_by_round"][-1] == 0


def test_smoothing_keeps_a_waypoint_whose_new_segment_would_cross_a_thin_obstacle() -> None:
    """A thin obstacle a quarter of the way along the smoothed waypoint's new segment: the
    waypoint and the new segments' midpoints are clear, the segment is not. Without ``certify``
    smoothing moves the waypoint there; with it the waypoint stays."""
    obstacle, radius = np.array([0.25, 0.125, 0.0]), 0.05

    def signed_distance(poses: np.ndarray) -> np.ndarray:
        poses = np.asarray(poses).reshape(-1, 4, 4)
        return np.linalg.norm(poses[:, :3, 3] - obstacle, axis=1) - radius

    def certify(q0, q1, floor, sd0, sd1) -> bool:  # dense samples: fine enough for this obstacle
        return bool(np.all(signed_distance(se3.interpolate(q0, q1, np.linspace(0.0, 1.0, 401))) >= floor))

    path = np.stack([se3.make(np.eye(3), p) for p in ([0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [2.0, 0.0, 0.0])])
    sd = signed_distance(path)
    assert certify(path[0], path[1], 0.0, sd[0], sd[1])  # the old segment passes the obstacle
    moved, _ = smooth(path, sd, signed_distance, 1, 0.0)
    np.testing.assert_allclose(moved[1, :3, 3], [1.0, 0.5, 0.0])  # halfway to the neighbours' midpoint
    assert not certify(moved[0], moved[1], 0.0, 0.0, 0.0)  # ... through the obstacle
    kept, kept_sd = smooth(path, sd, signed_distance, 1, 0.0, certify)
    np.testing.assert_array_equal(kept, path)
    np.testing.assert_array_equal(kept_sd, sd)
