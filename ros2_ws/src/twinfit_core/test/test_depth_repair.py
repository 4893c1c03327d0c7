"""Restarts of the clearance LP at a pose too deep (:func:`restart_clearance`): a pose that can be
freed is, and where the passage is narrower than the moving part, post-processing states the
least depth it measured there instead of failing without a reason."""

from __future__ import annotations

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.freeflying.postprocess import PostprocessConfig, postprocess_path, restart_clearance

WALL = 0.02  # the slot's walls: WALL thick, 4 WALL long (the parts' units), BLOCK deep along the path
BLOCK = 0.01  # the moving block's width across the slot; its other sides are 0.8 BLOCK


def _box(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box as vertices and outward-facing triangles."""
    import trimesh

    box = trimesh.creation.box(extents=hi - lo)
    return np.asarray(box.vertices) + 0.5 * (lo + hi), np.asarray(box.faces)


def _slot(gap: float):
    """Two walls ``gap`` apart along x (long along y, BLOCK deep along z) and a block that passes
    between them along z; its width BLOCK across the slot: ``gap < BLOCK`` is a passage narrower
    than the block by ``BLOCK - gap``."""
    from twinfit_core.freeflying.geometry.engine import TightFitEngine
    from twinfit_core.freeflying.geometry.meshes import part_from_arrays
    from twinfit_core.freeflying.search.context import sliding_context

    half = 0.5 * gap
    deep = 0.5 * BLOCK
    a_v, a_f = _box(np.array([-half - WALL, -2 * WALL, -deep]), np.array([-half, 2 * WALL, deep]))
    b_v, b_f = _box(np.array([half, -2 * WALL, -deep]), np.array([half + WALL, 2 * WALL, deep]))
    static = part_from_arrays(np.vstack([a_v, b_v]), np.vstack([a_f, b_f + len(a_v)]), "slot")
    side = 0.8 * BLOCK
    m_v, m_f = _box(np.array([-0.5 * BLOCK, -0.5 * side, -0.5 * side]), np.array([0.5 * BLOCK, 0.5 * side, 0.5 * side]))
    moving = part_from_arrays(m_v, m_f, "block")
    # fields of 0.05 BLOCK and a few thousand samples: enough for flat faces, fast to measure exactly
    engine = TightFitEngine(static, moving, exact_depth="points", resolution=0.05 * BLOCK, surface_samples=2000)
    return engine, sliding_context(engine, np.random.default_rng(0))


def _through(z: np.ndarray, x: float = 0.0) -> np.ndarray:
    """Poses of the block at heights ``z`` (unturned, shifted ``x`` across the slot)."""
    return np.stack([se3.make(np.eye(3), [x, 0.0, float(h)]) for h in z])


def _config(engine, ctx, **changes) -> PostprocessConfig:
    L = engine.scale
    # steps of a quarter BLOCK: a few poses in the slot
    base = dict(max_step_translation=0.25 * BLOCK, max_step_rotation=0.25 * BLOCK / ctx.frame.rho,
                exact_tolerance=0.00025 * L, clearance_floor=ctx.threshold, greedy_shortcut=False,
                shortcut_attempts=0, smooth_iterations=0, field_rounds=0, retract_rounds=2,
                optimize_iterations=10, max_windows=0)
    base.update(changes)
    return PostprocessConfig(**base)


def test_restarts_free_a_pose_pushed_into_a_wall_of_a_wide_enough_slot() -> None:
    """A slot wider than the block by 0.1 BLOCK: the block pushed 0.1 BLOCK sideways, into one
    wall by 0.05 BLOCK, is moved back across the slot, its height (the place along a path
    through the slot) held, to within the allowance."""
    engine, ctx = _slot(1.1 * BLOCK)
    q = _through(np.array([0.0]), x=0.1 * BLOCK)[0]
    allowed = 0.00025 * engine.scale
    depth = float(engine.penetration_exact(q[None])[0])
    assert depth == pytest.approx(0.05 * BLOCK, rel=0.05)
    tangent = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])  # along z: the path through the slot
    found = restart_clearance(engine, q, ctx.frame, tangent, np.random.default_rng(0), allowed, starts=4,
                              spread=3.0 * engine.slack, iterations=60)
    assert found.depth <= allowed
    assert float(engine.penetration_exact(found.pose[None])[0]) == found.depth
    assert found.pose[2, 3] == pytest.approx(q[2, 3], abs=0.1 * engine.slack)  # its place held
    assert found.starts == 1  # the pose itself was enough: no further starts


def test_a_slot_narrower_than_the_block_is_measured_not_passed() -> None:
    """A slot narrower than the block by 2 d (d = 0.05 BLOCK): every pose of the block inside
    overlaps a wall by at least d (centred it touches both by d; shifted or turned, one of them
    deeper). Post-processing a straight path through it fails, and says that the passage admits
    no pose shallower than about d: what the restarts find is the geometry's own least depth."""
    d = 0.05 * BLOCK
    engine, ctx = _slot(BLOCK - 2 * d)
    z = np.linspace(-2 * BLOCK, 2 * BLOCK, 3)
    path = _through(z, x=0.02 * BLOCK)  # off centre: one wall deeper than the least
    config = _config(engine, ctx)
    result = postprocess_path(engine, path, config, frame=ctx.frame, context=ctx, clearance=False)
    assert not result.ok
    bound = result.stats["passage_bound"]
    assert bound["depth"] > result.stats["allowed_penetration"]
    assert bound["depth"] == pytest.approx(d, rel=0.1)
    assert bound["starts"] == config.restarts
    pose = result.path[bound["pose"]]
    assert abs(pose[2, 3]) < BLOCK  # inside the slot
    assert float(engine.penetration_exact(pose[None])[0]) == pytest.approx(bound["depth"], rel=1e-9)
    assert f"the passage at pose {bound['pose']} admits no pose shallower than" in result.message
    assert result.stats["max_penetration"] >= bound["depth"]


def test_without_restarts_the_failure_states_no_bound() -> None:
    """The same narrow slot with the restarts off: the path fails as before, with no measured bound."""
    d = 0.05 * BLOCK
    engine, ctx = _slot(BLOCK - 2 * d)
    path = _through(np.linspace(-2 * BLOCK, 2 * BLOCK, 3), x=0.02 * BLOCK)
    result = postprocess_path(engine, path, _config(engine, ctx, restarts=0), frame=ctx.frame, context=ctx,
                              clearance=False)
    assert not result.ok
    assert "passage_bound" not in result.stats
    assert "admits no pose" not in result.message


def test_16505_bend_restarts_stay_deeper_than_the_goal(assembly_16505) -> None:
    """16505's sleeve at the rod's bend, its place along the rod held (the path tangent): none of
    the restarts finds a pose within the goal's 0.0005 (start depth 0), by exact point depths, so
    the planner reports the passage's measured depth there rather than a path."""
    from twinfit_core.freeflying.geometry.engine import TightFitEngine
    from twinfit_core.freeflying.geometry.twists import twist_between
    from twinfit_core.freeflying.search.context import moving_twist_frame

    a = assembly_16505
    engine = TightFitEngine(a.static, a.moving, exact_depth="points")
    frame = moving_twist_frame(engine)
    bend = se3.make(se3.exp_so3(np.array([0.2975253064441442, 0.2728872791437771, 1.5874845007834542])),
                    [-0.0146297122765173, 0.050406670873171966, 0.6752208644115032])
    allowed = 0.00025 * engine.scale
    # along the rod: a step along the sleeve's hole axis (its z)
    step = bend @ se3.make(np.eye(3), [0.0, 0.0, 0.01])
    tangent = frame.scale(twist_between(bend, step, frame))
    tangent /= np.linalg.norm(tangent)
    found = restart_clearance(engine, bend, frame, tangent, np.random.default_rng(0), allowed, starts=3,
                              spread=3.0 * engine.slack, iterations=40)
    assert found.starts == 3
    assert found.depth > allowed
    assert float(engine.penetration_exact(bend[None])[0]) >= found.depth
