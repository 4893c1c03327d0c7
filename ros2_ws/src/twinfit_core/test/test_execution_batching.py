"""The executability check's batched collision checks and pruned timing give the answers of the
plain ones: a sampled trajectory's first colliding edge, edge verdicts remembered per world, the
route search checked a few iterations at a time, the timing's attempts skipped only when they
cannot win -- on the default cell's real collision world, the demo plan and a real plan."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from twinfit_core import pipeline
from twinfit_core.cell.config import default_cell_config
from twinfit_core.collision import edges
from twinfit_core.collision.edges import EdgeCache, first_colliding_edge
from twinfit_core.collision.world import CellCollisionWorld
from twinfit_core.execution import path_timing, routes
from twinfit_core.execution.operation import DEFAULT_HOME, OperationConfig
from twinfit_core.execution.path_timing import TimingConfig
from twinfit_core.execution.routes import search_route
from twinfit_core.execution.timing import point_to_point, ur5e_limits
from twinfit_core.experiment import ExecutionCheckFactory, _with_edge_cache
from twinfit_core.freeflying.builtin_assembly import builtin_assembly

DATA = Path(__file__).resolve().parent / "data"
HOME = np.array(DEFAULT_HOME + DEFAULT_HOME)
LIMITS = ur5e_limits()


@pytest.fixture(scope="module")
def world() -> CellCollisionWorld:
    return CellCollisionWorld(default_cell_config())


def _into_the_table() -> np.ndarray:
    """A sampled transfer (ruckig, 0.01 s) of the left arm's shoulder lift from home down through
    the table and back up on the other side: free at both ends, colliding in the middle."""
    goal = HOME.copy()
    goal[1] = -0.5
    return point_to_point(HOME, goal, LIMITS).positions


def test_the_first_colliding_edge_of_a_trajectory_is_the_per_edge_checks(world):
    q = _into_the_table()
    per_edge = world.check_edges(q[:-1], q[1:])
    assert not per_edge.all() and per_edge[0]  # it starts free and collides later
    assert first_colliding_edge(world, q) == int(np.argmin(per_edge))
    # from a colliding point on, and a free stretch
    k = int(np.argmin(per_edge))
    assert first_colliding_edge(world, q[k + 1:]) == int(np.argmin(world.check_edges(q[k + 1:-1], q[k + 2:])))
    assert first_colliding_edge(world, q[:k]) == -1
    assert first_colliding_edge(world, q[:1]) == -1


def test_refinement_order_does_not_change_the_verdicts(world, monkeypatch):
    rng = np.random.default_rng(3)
    qa = HOME + rng.normal(0.0, 0.6, (60, 12))
    qb = HOME + rng.normal(0.0, 0.6, (60, 12))
    want = world.check_edges(qa, qb)
    assert want.any() and not want.all()
    for refine in (2, 8, 64):
        monkeypatch.setattr(edges, "REFINE", refine)
        np.testing.assert_array_equal(world.check_edges(qa, qb), want)


def test_the_edge_cache_answers_as_the_world_and_forgets_when_the_world_changes():
    world = CellCollisionWorld(default_cell_config())
    rng = np.random.default_rng(4)
    qa = HOME + rng.normal(0.0, 0.6, (40, 12))
    qb = HOME + rng.normal(0.0, 0.6, (40, 12))
    cache = EdgeCache(world)
    want = world.check_edges(qa, qb)
    np.testing.assert_array_equal(cache(qa, qb), want)
    assert cache.misses == 40 and len(cache) == 40
    # again, repeated and shuffled: from memory
    order = rng.permutation(np.r_[np.arange(40), np.arange(40)])
    np.testing.assert_array_equal(cache(qa[order], qb[order]), want[order])
    assert cache.misses == 40 and cache.hits == 80
    levers = world.lever_arms("right")
    world.set_gripper_opening("right", 0.0)  # the fingers move: remembered verdicts are void
    np.testing.assert_array_equal(cache(qa, qb), world.check_edges(qa, qb))
    assert cache.misses == 80
    assert np.all(world.lever_arms("right") <= levers + 1e-12)


def test_the_batched_route_search_finds_the_route_of_the_one_by_one_search(world, monkeypatch):
    """With batches of one the loop is the plain RRT-connect (one iteration, one check)."""
    rng = np.random.default_rng(7)
    found = 0
    for seed in range(60):
        qa = np.clip(HOME + rng.normal(0.0, 1.2, 12), -3.0, 3.0)
        qb = np.clip(HOME + rng.normal(0.0, 1.2, 12), -3.0, 3.0)
        if not world.check_edges(np.array([qa, qb]), np.array([qa, qb])).all():
            continue
        monkeypatch.setattr(routes, "SEARCH_BATCH", 1)
        plain = search_route(qa, qb, world.check_edges, iterations=120, seed=seed)
        monkeypatch.setattr(routes, "SEARCH_BATCH", 8)
        batched = search_route(qa, qb, EdgeCache(world), iterations=120, seed=seed)
        assert (plain is None) == (batched is None)
        if plain is not None:
            found += 1
            assert len(plain) == len(batched)
            for a, b in zip(plain, batched, strict=True):
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
            assert world.check_edges(np.array(batched[:-1]), np.array(batched[1:])).all()
        if found >= 2:
            break
    assert found >= 1


def test_the_timing_returns_its_fastest_attempt(monkeypatch):
    """Attempts skipped because they cannot win: the timing is still the fastest single attempt."""
    path = path_timing._dedupe(np.load(DATA / "abc_dual_cpw_joint_path.npz")["joint_path"][:240])
    cfg = TimingConfig()
    whole = path_timing._parameterize_whole(path, LIMITS, cfg)
    singles = [path_timing._parameterize_whole(path, LIMITS, TimingConfig(acceleration_scales=(s,),
                                                                          window_factors=(w,)))
               for s in cfg.acceleration_scales for w in cfg.window_factors]
    best = min(singles, key=lambda t: t.trajectory.duration)
    assert whole.trajectory.duration == pytest.approx(best.trajectory.duration, rel=0, abs=1e-9)
    np.testing.assert_allclose(whole.trajectory.positions, best.trajectory.positions, rtol=0, atol=1e-12)
    assert whole.report.ok


def test_the_cached_execution_check_gives_the_verdicts_of_the_plain_one(demo_plan):
    cell = default_cell_config()
    bayonet = builtin_assembly()
    end = pipeline.plan_operation_end(demo_plan, bayonet, cell)
    cached = _with_edge_cache(end)
    assert isinstance(cached.collision_free, EdgeCache) and cached.world is end.world
    moved = demo_plan.joint_path.copy()
    moved[:, 1] += 0.4  # the left arm's shoulder lift lowered: into the table
    for path in (demo_plan.joint_path, moved):
        want = pipeline.execution_problem(path, cell, operation=OperationConfig(), after_release=end)
        assert pipeline.execution_problem(path, cell, operation=OperationConfig(), after_release=cached) == want
    again = pipeline.execution_problem(demo_plan.joint_path, cell, operation=OperationConfig(), after_release=cached)
    assert again == "" and cached.collision_free.hits > 0
    # the factory wraps the end it builds
    assert ExecutionCheckFactory(cell).cache_edges and not ExecutionCheckFactory(cell, cache_edges=False).cache_edges
