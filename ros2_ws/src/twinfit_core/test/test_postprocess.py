"""Post-processing on the built-in bayonet with the real engine: retract, re-interpolation,
shortcuts that keep clearance, and the whole pipeline's exact check."""

from __future__ import annotations

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.freeflying.postprocess import (
    PostprocessConfig,
    postprocess_path,
    reinterpolate,
    shortcut,
    step_sizes,
)


@pytest.fixture(scope="module")
def builtin():
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly
    from twinfit_core.freeflying.engine import TightFitEngine
    from twinfit_core.freeflying.planner import SlidingContext, moving_twist_frame

    assembly = builtin_assembly()
    engine = TightFitEngine(assembly.static, assembly.moving)
    frame = moving_twist_frame(engine)
    L = engine.scale
    ctx = SlidingContext(engine, frame, 0.005 * L, 0.25, 0.001 * L, np.random.default_rng(0))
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


def test_postprocess_makes_a_slightly_penetrating_path_exactly_valid(builtin) -> None:
    assembly, engine, ctx = builtin
    waypoints = _known_disassembly(assembly)
    # push one waypoint 0.1 mm into the plate bottom (lug lifted 0.45 mm)
    waypoints[1] = _lifted(waypoints[1], 0.45e-3)
    L = engine.scale
    cfg = PostprocessConfig(max_step_translation=0.005 * L, max_step_rotation=0.02, exact_tolerance=0.00025 * L,
                            clearance_floor=ctx.threshold, shortcut_attempts=10, smooth_iterations=1)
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
