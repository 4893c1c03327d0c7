"""The escape along the contact geometry on generated parts: a bolt unscrews out of its nut without
penetrating, a peg comes straight out of its bore, and a bayonet, whose pins hold it, ends stuck."""

from __future__ import annotations

import numpy as np
from twinfit_core import se3
from twinfit_core.exact_depth import EXACT_TOLERANCE_FRACTION
from twinfit_core.freeflying.generated import generated_assembly
from twinfit_core.freeflying.geometry.engine import TightFitEngine, search_engine
from twinfit_core.freeflying.search.contact_escape import EscapeConfig, EscapeResult, contact_escape
from twinfit_core.freeflying.search.context import moving_twist_frame, sliding_context

FREE = 0.02  # free when this clear, in L (the planner's connect clearance)


def _escape(name: str) -> tuple[TightFitEngine, EscapeResult, np.ndarray]:
    """The escape of a generated instance on the planner's search engine and context."""
    assembly = generated_assembly(name).assembly
    engine = TightFitEngine(assembly.static, assembly.moving)
    search = search_engine(engine, 2048)
    ctx = sliding_context(search, np.random.default_rng(0), frame=moving_twist_frame(search))
    config = EscapeConfig(free_distance=FREE * engine.scale, time_budget_s=900.0)  # never the limit here
    return engine, contact_escape(ctx, assembly.q_start, assembly.q_goal, config), assembly.q_start


def _rotation(path: np.ndarray) -> float:
    """Total turn along a path (rad)."""
    return float(np.sum(se3.rotation_angle(np.swapaxes(path[:-1, :3, :3], -1, -2) @ path[1:, :3, :3])))


def test_bolt_unscrews_out_of_its_nut_without_penetrating() -> None:
    engine, result, q_start = _escape("screw_c0.01_f500_s0")
    L = engine.scale
    assert result.success, result.message
    path = result.path
    np.testing.assert_allclose(path[0], q_start, atol=1e-12)
    # a thread: more than a full turn on the way out, and the end is clear of the nut
    assert _rotation(path) > 2.0 * np.pi
    assert float(engine.signed_distance(path[-1:])[0]) >= 0.9 * FREE * L
    pen = engine.penetration_exact(path[::2])
    assert float(pen.max()) <= float(pen[0]) + EXACT_TOLERANCE_FRACTION * L


def test_peg_comes_straight_out_of_its_bore() -> None:
    engine, result, q_start = _escape("peg_c0.002_f500_s0")
    assert result.success, result.message
    path = result.path
    assert _rotation(path) < np.radians(2.0)
    moves = np.diff(path[:, :3, 3], axis=0)
    moves = moves[np.linalg.norm(moves, axis=1) > 0]
    axis = (path[-1, :3, 3] - q_start[:3, 3]) / np.linalg.norm(path[-1, :3, 3] - q_start[:3, 3])
    # every step along the one line out
    assert float(np.min(moves @ axis / np.linalg.norm(moves, axis=1))) > 0.99
    pen = engine.penetration_exact(path)
    assert float(pen.max()) <= float(pen[0]) + EXACT_TOLERANCE_FRACTION * engine.scale


def test_bayonet_held_by_its_pins_ends_stuck() -> None:
    engine, result, _ = _escape("bayonet_c0.002_f500_s0")
    # it decides by itself, well within the budget: no candidate, or each stuck or circling
    assert not result.success and result.stats["status"] == "stuck", result.message
    assert {t["status"] for t in result.stats["tried"]} <= {"stuck", "circling"}
    pen = engine.penetration_exact(result.path)
    assert float(pen.max()) <= float(pen[0]) + EXACT_TOLERANCE_FRACTION * engine.scale
