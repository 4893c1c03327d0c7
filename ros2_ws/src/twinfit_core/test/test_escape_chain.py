"""The planner's stages chained: where the escape along the contacts gets stuck, the sliding RRT grows
on from the poses it reached, and the path runs start -> escape -> sliding RRT -> goal."""

from __future__ import annotations

import numpy as np
from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying
from twinfit_core.freeflying.generated import generated_assembly
from twinfit_core.freeflying.geometry.engine import TightFitEngine, search_engine
from twinfit_core.freeflying.search.contact_escape import EscapeConfig, contact_escape
from twinfit_core.freeflying.search.context import moving_twist_frame, sliding_context

# a bayonet whose pins stop the pull in their slots: the escape ends stuck part of the way out
STUCK = "bayonet_c0.001_f2k_s4"
FREE = 0.02  # free when this clear, in L (the planner's connect clearance)


def test_sliding_rrt_grows_on_from_a_stuck_escape() -> None:
    assembly = generated_assembly(STUCK).assembly
    engine = TightFitEngine(assembly.static, assembly.moving)
    L = float(engine.scale)

    # the escape alone, on the planner's search engine and context (its start's tolerance too)
    search = search_engine(engine, 2048)
    frame = moving_twist_frame(engine)
    ctx = sliding_context(search, np.random.default_rng(0), frame=frame)
    sd_start = float(ctx.signed_distance(assembly.q_start[None])[0])
    ctx.tolerance = max(ctx.tolerance, -sd_start + 0.5 * ctx.tolerance)
    alone = contact_escape(ctx, assembly.q_start, assembly.q_goal,
                           EscapeConfig(free_distance=FREE * L, time_budget_s=900.0), sd_start=sd_start)
    assert not alone.success and alone.stats["status"] == "stuck", alone.message
    escape = alone.path
    assert len(escape) > 10  # it got some way before the pins stopped it
    # its path ends at its pose nearest the goal: the search after it starts from the furthest point
    centres = frame.world_center(escape)
    gaps = np.linalg.norm(centres - frame.world_center(assembly.q_goal), axis=1)
    assert int(np.argmin(gaps)) == len(escape) - 1 and gaps[-1] < gaps[0]

    # the plan: the same escape, then the sliding RRT grown on from it (an iteration cap, not time)
    config = PlannerConfig(seed=0, time_budget_s=1800.0, max_iterations=2000, postprocess=False)
    result = plan_free_flying(engine, assembly.q_start, assembly.q_goal, config)
    st = result.stats
    assert result.success, result.message
    assert st["escape_status"] == "stuck" and st["chained_from"] == "escape"
    path = result.path
    kept = st["chain_escape_poses"]
    assert kept > 0
    # start, then the escape's own poses, then the tree's, then the segment to the goal
    np.testing.assert_allclose(path[: kept + 1], escape[: kept + 1], atol=1e-12)
    np.testing.assert_allclose(path[-1], assembly.q_goal, atol=1e-9)
    assert kept + st["chain_rrt_poses"] + st["chain_goal_poses"] == len(path) - 1
    # every pose within the search's tolerance
    assert float(search.signed_distance(path).min()) >= -st["penetration_tolerance"] - 1e-12
