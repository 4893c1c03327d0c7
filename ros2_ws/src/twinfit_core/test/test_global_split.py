"""The global split: its DP against brute force on small hand-made graphs, never worse than GPW-IK on
the built-in assembly, joint limits and delta on the final path, determinism, the time budget."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.kinematics import within_limits
from twinfit_core.pathwise import PathwiseConfig, solve
from twinfit_core.pathwise.global_split import pair_values, split_graph, split_poses
from twinfit_core.pathwise.region import default_region, sample_placement
from twinfit_core.pathwise.samplers import arm_limits, part_poses
from twinfit_core.pathwise.solvers import solve_brute_force, solve_minsum

DELTA = 0.3


def _small_arm(rng: np.random.Generator, layers: int, branches: int, splits: int) -> tuple[np.ndarray, np.ndarray]:
    """Node configurations of one arm (random walks, some nodes invalid) ``(L, B, S, 6)``, ``(L, B, S)``."""
    q = np.cumsum(rng.normal(0.0, 0.12, size=(layers, branches, splits, 6)), axis=0)
    valid = rng.uniform(size=(layers, branches, splits)) > 0.15
    return q, valid


def _brute(q1: np.ndarray, q2: np.ndarray, valid: np.ndarray) -> float:
    """Smallest makespan over every node sequence (each arm within DELTA per step)."""
    L, S = valid.shape
    best = np.inf
    for nodes in itertools.product(*[np.flatnonzero(valid[i]) for i in range(L)]):
        total = 0.0
        for i in range(L - 1):
            d1 = np.abs(q1[i + 1, nodes[i + 1]] - q1[i, nodes[i]])
            d2 = np.abs(q2[i + 1, nodes[i + 1]] - q2[i, nodes[i]])
            if d1.max() > DELTA or d2.max() > DELTA:
                total = np.inf
                break
            total += max(d1.max(), d2.max())
        best = min(best, total)
    return best


@pytest.mark.parametrize("seed", range(4))
def test_split_graph_dp_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    q1, v1 = _small_arm(rng, 5, 1, 3)
    q2, v2 = _small_arm(rng, 5, 1, 3)
    q1, q2, valid = q1[:, 0], q2[:, 0], v1[:, 0] & v2[:, 0]
    node_valid, edges = split_graph(q1, q2, valid, DELTA)
    dp = solve_minsum(node_valid, edges, weight=True)
    weights = [np.where(np.isfinite(edges.values(np.full(9, i), *np.divmod(np.arange(9), 3))),
                        edges.values(np.full(9, i), *np.divmod(np.arange(9), 3), weight=True), np.inf).reshape(3, 3)
               for i in range(4)]
    bf = solve_brute_force(list(valid), weights, "makespan")
    expected = _brute(q1, q2, valid)
    assert dp.success == np.isfinite(expected) == bf.success
    if dp.success:
        assert dp.value == pytest.approx(expected) == pytest.approx(bf.value)


@pytest.mark.parametrize("seed", range(3))
def test_pair_values_match_brute_force_over_all_branch_pairs(seed: int) -> None:
    rng = np.random.default_rng(10 + seed)
    q1, v1 = _small_arm(rng, 4, 8, 3)
    q2, v2 = _small_arm(rng, 4, 8, 3)
    values = pair_values(q1, q2, v1, v2, DELTA)
    assert values.shape == (8, 8)
    for b1, b2 in itertools.product(range(8), range(8)):
        expected = _brute(q1[:, b1], q2[:, b2], v1[:, b1] & v2[:, b2])
        assert values[b1, b2] == pytest.approx(expected) if np.isfinite(expected) else np.isinf(values[b1, b2])


def test_split_poses_keep_the_relative_path() -> None:
    rng = np.random.default_rng(0)
    q = se3.make(np.stack([se3.rot_x(a) for a in np.linspace(0, 0.5, 6)]), rng.normal(0, 0.05, size=(6, 3)))
    p1_0 = se3.make(se3.rot_z(0.3), [0.1, 0.2, 0.3])
    u = np.broadcast_to(np.linspace(0.0, 1.0, 4), (6, 4))
    p1, p2 = split_poses(q, p1_0, u)
    assert np.abs(se3.inverse(p1) @ p2 - q[:, None]).max() < 1e-9
    assert np.abs(p1[0] - p1_0).max() < 1e-9  # every split starts at the placement
    assert np.abs(p1[:, 0] - p1_0).max() < 1e-9  # u = 0: R1 holds still
    assert np.abs(p2[:, -1] - p2[0, -1]).max() < 1e-9  # u = 1: R2 holds still


@pytest.fixture(scope="module")
def builtin(builtin_problem: tuple) -> tuple:
    return builtin_problem


def _placements(problem, count: int):  # noqa: ANN001, ANN202
    region = default_region(problem)
    return [sample_placement(problem, "global_split", region, 0, i) for i in range(count)]


def test_never_worse_than_gpw_and_executable(builtin: tuple) -> None:
    problem, world = builtin
    config = PathwiseConfig(objective="makespan")
    limits = arm_limits(problem.cell)
    valid = 0
    for placement in _placements(problem, 6):
        g = solve("gpw", problem, placement, config, world)
        r = solve("global_split", problem, placement, config, world)
        assert r.success == g.success
        if not g.success:
            continue
        valid += 1
        assert r.metrics["makespan_deg"] <= g.metrics["makespan_deg"] + 1e-9
        jp = r.joint_path
        delta = r.metrics["joint_step_limit_rad"]
        assert np.abs(np.diff(jp, axis=0)).reshape(-1, 2, 6).max() <= delta + 1e-9
        assert within_limits(jp[:, :6], limits).all() and within_limits(jp[:, 6:], limits).all()
        rel = se3.inverse(part_poses(problem.cell, "left", jp[:, :6], problem.left_grasp)) @ part_poses(
            problem.cell, "right", jp[:, 6:], problem.right_grasp)
        assert np.abs(rel - problem.relative_path).max() < 1e-6
        assert not world.check(jp).colliding.any() and world.check_edges(jp[:-1], jp[1:]).all()
        assert r.metrics["path_error_m"] <= r.metrics["path_error_bound_m"]
    assert valid >= 2


def test_deterministic_and_budget_falls_back_to_gpw(builtin: tuple) -> None:
    problem, world = builtin
    config = PathwiseConfig(objective="makespan")
    placement = next(p for p in _placements(problem, 6) if solve("gpw", problem, p, config, world).success)
    a = solve("global_split", problem, placement, config, world)
    b = solve("global_split", problem, placement, config, world)
    assert np.array_equal(a.joint_path, b.joint_path)
    g = solve("gpw", problem, placement, config, world)
    tiny = solve("global_split", problem, placement, dataclasses.replace(config, split_time_budget_s=1e-9), world)
    assert np.array_equal(tiny.joint_path, g.joint_path)
    assert tiny.metrics["split_rounds_done"] == 0 and tiny.metrics["split_pairs_tried"] == 0
