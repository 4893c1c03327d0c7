"""Layered-DAG solvers of path-wise IK against brute force on small random graphs."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from twinfit_core.pathwise.evaluators import CollisionEvaluator
from twinfit_core.pathwise.solvers import (
    LayerEdges,
    solve,
    solve_brute_force,
    solve_lazy,
    solve_minmax,
    solve_minsum,
    useful_nodes,
)


def random_dag(rng: np.random.Generator, layers: int, max_nodes: int = 4, p_edge: float = 0.7,
               p_node: float = 0.85) -> tuple[list[np.ndarray], list[np.ndarray]]:
    sizes = rng.integers(1, max_nodes + 1, size=layers)
    valid = [rng.uniform(size=s) < p_node for s in sizes]
    cost = []
    for i in range(layers - 1):
        c = rng.uniform(0.0, 1.0, size=(sizes[i], sizes[i + 1]))
        c[rng.uniform(size=c.shape) > p_edge] = np.inf
        cost.append(c)
    return valid, cost


def reachable_front(valid: list[np.ndarray], cost: list[np.ndarray]) -> int | None:
    """First layer no path from layer 0 reaches (set-based, independent of the DP)."""
    reach = set(np.flatnonzero(valid[0]).tolist())
    if not reach:
        return 0
    for i, c in enumerate(cost):
        reach = {b for a in reach for b in range(c.shape[1]) if np.isfinite(c[a, b]) and valid[i + 1][b]}
        if not reach:
            return i + 1
    return None


def path_values(nodes: np.ndarray, cost: list[np.ndarray]) -> tuple[float, float]:
    w = [cost[i][nodes[i], nodes[i + 1]] for i in range(len(nodes) - 1)]
    return (max(w) if w else 0.0), float(sum(w))


@pytest.mark.parametrize("seed", range(60))
def test_minmax_and_minsum_match_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    valid, cost = random_dag(rng, layers=int(rng.integers(1, 7)))
    for objective, dp in (("minmax", solve_minmax), ("makespan", solve_minsum)):
        got = dp(valid, cost)
        want = solve_brute_force(valid, cost, objective)
        assert got.success == want.success
        if not want.success:
            assert got.failed_layer == reachable_front(valid, cost)
            assert got.failed_layer is not None
            continue
        assert got.nodes is not None
        assert all(valid[i][n] for i, n in enumerate(got.nodes))
        heaviest, total = path_values(got.nodes, cost)
        if objective == "minmax":
            assert got.value == pytest.approx(want.value, abs=1e-12)
            assert got.secondary == pytest.approx(want.secondary, abs=1e-12)  # tie rule: smaller sum
            assert heaviest == pytest.approx(got.value) and total == pytest.approx(got.secondary)
        else:
            assert got.value == pytest.approx(want.value, abs=1e-12)
            assert total == pytest.approx(got.value)


def test_minmax_differs_from_minsum() -> None:
    # two routes: A has edges (0.5, 0.5) = max 0.5 / sum 1.0; B has (0.1, 0.6) = max 0.6 / sum 0.7
    valid = [np.array([True]), np.array([True, True]), np.array([True])]
    cost = [np.array([[0.5, 0.1]]), np.array([[0.5], [0.6]])]
    assert solve_minmax(valid, cost).nodes.tolist() == [0, 0, 0]
    assert solve_minsum(valid, cost).nodes.tolist() == [0, 1, 0]


def test_failure_names_the_first_unreached_layer() -> None:
    valid = [np.ones(2, bool), np.ones(2, bool), np.ones(2, bool), np.ones(2, bool)]
    cost = [np.zeros((2, 2)), np.full((2, 2), np.inf), np.zeros((2, 2))]
    for dp in (solve_minmax, solve_minsum):
        out = dp(valid, cost)
        assert not out.success and out.failed_layer == 2
    assert solve_minmax([np.zeros(3, bool)], []).failed_layer == 0


def test_makespan_objective_respects_the_edge_bound() -> None:
    # weights prefer the edge that the bound removed (inf cost): it must not be used
    valid = [np.array([True]), np.array([True, True]), np.array([True])]
    cost = [np.array([[0.2, np.inf]]), np.array([[0.2], [0.2]])]
    weight = [np.array([[5.0, 0.0]]), np.array([[5.0], [0.0]])]
    out = solve("makespan", valid, cost, weight)
    assert out.nodes.tolist() == [0, 0, 0] and out.value == pytest.approx(10.0)


class RuleWorld:
    """A hand-made collision world: configurations with joint 0 in a band collide, and motions whose
    joint 1 crosses 0.5 collide (so both state and edge checks are exercised)."""

    def __init__(self, band: tuple[float, float]) -> None:
        self.band = band

    def check(self, q: np.ndarray, report_pairs: bool = False):  # noqa: ANN201 - duck-typed CollisionResult
        hit = (q[:, 0] > self.band[0]) & (q[:, 0] < self.band[1])

        class R:
            colliding = hit
            min_distance = np.where(hit, 0.0, 1.0)
            pairs = [("band", "joint_0") if h else None for h in hit] if report_pairs else None

        return R()

    def check_edges(self, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
        return ~((qa[:, 1] - 0.5) * (qb[:, 1] - 0.5) < 0)


@pytest.mark.parametrize("seed", range(25))
def test_lazy_collision_search_equals_brute_force_on_the_pruned_graph(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    layers, S = int(rng.integers(2, 6)), 3
    # node (i, k) has the joint vector values[i, k]; joint 0 decides state collisions, joint 1 edges
    values = np.zeros((layers, S, 12))
    values[:, :, :2] = rng.uniform(0, 1, size=(layers, S, 2))
    valid = rng.uniform(size=(layers, S)) < 0.9
    cost = rng.uniform(0, 1, size=(layers - 1, S, S))
    cost[rng.uniform(size=cost.shape) > 0.8] = np.inf
    world = RuleWorld((0.4, 0.6))
    for objective in ("minmax", "makespan"):
        # ground truth: remove colliding states and edges, then brute force
        v_true = [valid[i] & ~world.check(values[i]).colliding for i in range(layers)]
        c_true = []
        for i in range(layers - 1):
            c = cost[i].copy()
            for a in range(S):
                for b in range(S):
                    if not world.check_edges(values[i, a][None], values[i + 1, b][None])[0]:
                        c[a, b] = np.inf
            c_true.append(c)
        want = solve_brute_force(v_true, c_true, objective)
        out = solve_lazy(objective, valid.copy(), LayerEdges.from_arrays(cost),
                         lambda layers_, nodes: values[layers_, nodes], lambda q: (q, None),
                         CollisionEvaluator(world))
        assert (out.joint_path is not None) == want.success
        if want.success:
            assert out.solution.value == pytest.approx(want.value, abs=1e-12)
        else:  # lazily pruned graph keeps unchecked edges: its front can only reach further
            assert out.failed_layer is not None and out.failed_layer >= reachable_front(v_true, c_true)


@pytest.mark.parametrize("seed", range(60))
def test_chain_runs_match_brute_force(seed: int) -> None:
    # equal-size layers where many steps only join node k to node k (IK-branch chains): the DP does
    # those runs in one vectorized step; compare with brute force, failures included
    rng = np.random.default_rng(1000 + seed)
    layers, S = int(rng.integers(2, 8)), 3
    valid = rng.uniform(size=(layers, S)) < 0.9
    cost = rng.uniform(0, 1, size=(layers - 1, S, S))
    chain = rng.uniform(size=layers - 1) < 0.7
    off = ~np.eye(S, dtype=bool)
    for i in np.flatnonzero(chain):
        cost[i][off] = np.inf
    cost[rng.uniform(size=cost.shape) > 0.85] = np.inf
    for objective, dp in (("minmax", solve_minmax), ("makespan", solve_minsum)):
        got = dp(valid, cost)
        want = solve_brute_force(list(valid), list(cost), objective)
        assert got.success == want.success
        if want.success:
            assert got.value == pytest.approx(want.value, abs=1e-12)
            assert got.secondary == pytest.approx(want.secondary, abs=1e-12) or objective == "makespan"
            heaviest, total = path_values(got.nodes, list(cost))
            assert (heaviest if objective == "minmax" else total) == pytest.approx(got.value)
            assert all(valid[i, n] for i, n in enumerate(got.nodes))
        else:
            assert got.failed_layer == reachable_front(list(valid), list(cost))


@pytest.mark.parametrize("seed", range(30))
def test_pair_graph_matches_the_explicit_product(seed: int) -> None:
    # two arms' graphs (3 nodes, mostly chain steps); the implicit pair graph must give the same optima
    # as the explicit (L-1, 9, 9) product with cost max(c1, c2) and makespan weight max(w1, w2)
    rng = np.random.default_rng(2000 + seed)
    layers, S = int(rng.integers(2, 5)), 3
    arms = []
    for _ in range(2):
        c = rng.uniform(0, 1, size=(layers - 1, S, S))
        for i in np.flatnonzero(rng.uniform(size=layers - 1) < 0.6):
            c[i][~np.eye(S, dtype=bool)] = np.inf
        c[rng.uniform(size=c.shape) > 0.85] = np.inf
        arms.append((c, rng.uniform(0, 1, size=c.shape)))
    (c1, w1), (c2, w2) = arms
    valid = rng.uniform(size=(layers, S * S)) < 0.9
    dense_c = np.maximum(c1[:, :, None, :, None], c2[:, None, :, None, :]).reshape(layers - 1, S * S, S * S)
    dense_w = np.maximum(w1[:, :, None, :, None], w2[:, None, :, None, :]).reshape(layers - 1, S * S, S * S)
    dense_w = np.where(np.isfinite(dense_c), dense_w, np.inf)
    edges = LayerEdges.product(c1, w1, c2, w2, "max")
    got = solve("minmax", valid, edges)
    want = solve_brute_force(list(valid), list(dense_c), "minmax")
    assert got.success == want.success
    if want.success:
        assert got.value == pytest.approx(want.value) and got.secondary == pytest.approx(want.secondary)
    got = solve("makespan", valid, edges)
    want = solve_brute_force(list(valid), list(dense_w), "makespan")
    assert got.success == want.success
    if want.success:
        assert got.value == pytest.approx(want.value)
        assert edges.values(np.arange(layers - 1), got.nodes[:-1], got.nodes[1:], weight=True).sum() == \
            pytest.approx(want.value)
    # blocking an edge of the optimal path removes exactly that edge
    if got.success and layers > 1:
        i, a, b = 0, int(got.nodes[0]), int(got.nodes[1])
        edges.block(np.array([i]), np.array([a]), np.array([b]))
        dense_w[i, a, b] = np.inf
        dense_c[i, a, b] = np.inf
        again = solve("makespan", valid, edges)
        want = solve_brute_force(list(valid), list(dense_w), "makespan")
        assert again.success == want.success
        if want.success:
            assert again.value == pytest.approx(want.value)


@pytest.mark.parametrize("seed", range(40))
def test_useful_nodes_are_exactly_the_nodes_on_complete_paths(seed: int) -> None:
    rng = np.random.default_rng(3000 + seed)
    layers, S = int(rng.integers(1, 6)), 3
    valid = rng.uniform(size=(layers, S)) < 0.85
    cost = rng.uniform(size=(layers - 1, S, S))
    for i in np.flatnonzero(rng.uniform(size=layers - 1) < 0.6):
        cost[i][~np.eye(S, dtype=bool)] = np.inf
    cost[rng.uniform(size=cost.shape) > 0.8] = np.inf
    on_path = np.zeros((layers, S), dtype=bool)
    for nodes in itertools.product(*[np.flatnonzero(v) for v in valid]):
        if all(np.isfinite(cost[i, nodes[i], nodes[i + 1]]) for i in range(layers - 1)):
            on_path[np.arange(layers), list(nodes)] = True
    assert np.array_equal(useful_nodes(valid, cost), on_path)


def test_lazy_search_stops_at_a_first_layer_that_collides_everywhere() -> None:
    """Cheapest first: when every node of layer 0 collides, no other state is checked."""
    layers, S = 6, 3
    values = np.zeros((layers, S, 12))
    values[:, :, 0] = 0.1
    values[0, :, 0] = 0.5  # layer 0 in the colliding band
    cost = np.full((layers - 1, S, S), 0.1)
    collisions = CollisionEvaluator(RuleWorld((0.4, 0.6)))
    out = solve_lazy("minmax", np.ones((layers, S), dtype=bool), LayerEdges.from_arrays(cost),
                     lambda layers_, nodes: values[layers_, nodes], lambda q: (q, None), collisions)
    assert out.joint_path is None and out.failed_layer == 0 and out.reason == "collision"
    assert collisions.states_checked == S and collisions.edges_checked == 0
    # the same graph with a free layer 0 is solved (and more is checked)
    values[0, :, 0] = 0.1
    collisions = CollisionEvaluator(RuleWorld((0.4, 0.6)))
    out = solve_lazy("minmax", np.ones((layers, S), dtype=bool), LayerEdges.from_arrays(cost),
                     lambda layers_, nodes: values[layers_, nodes], lambda q: (q, None), collisions)
    assert out.joint_path is not None and collisions.states_checked > S
