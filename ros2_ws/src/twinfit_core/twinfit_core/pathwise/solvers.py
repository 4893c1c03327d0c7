"""Solvers over a layered DAG (descartes_light's "solver" role): dynamic programming and brute force.

A layered graph has layers ``0..L-1``; layer ``i`` has ``S_i`` nodes with a validity mask
``node_valid[i] (S_i,)``, and ``edge_cost[i] (S_i, S_{i+1})`` holds the weight of the edge from node
``a`` of layer ``i`` to node ``b`` of layer ``i+1`` (``inf``: no edge). A path picks one valid node
per layer with finite edges between consecutive picks.

- :func:`solve_minmax`: the path whose heaviest edge is lightest; ties broken by the smaller sum of
  edge weights (lexicographic ``(max, sum)``: a bottleneck DP, then a min-sum DP on the edges not
  heavier than the bottleneck), so the answer is unique in value.
- :func:`solve_minsum`: the path of smallest total weight (the makespan objective; the joint-step
  bound delta is applied by the caller by setting the too-long edges to ``inf``).
- :func:`solve_brute_force`: enumerates every path (tests only; tiny graphs).
- :func:`solve_lazy`: the DP on the kinematic graph with lazy collision checks of the chosen paths.

Graphs whose layers all have ``S`` nodes are held as :class:`LayerEdges`: per step the weights of the
edges ``k -> k`` plus full matrices only for the steps that have other edges. Layers of IK branches
mostly continue branch ``k`` into branch ``k``, so the DP does whole runs of such steps in one
vectorized operation, and the pair graph of two arms (64 nodes) never needs ``(L, 64, 64)`` arrays.

When no path exists, ``failed_layer`` is the first layer that no path from layer 0 reaches (0 if
layer 0 has no valid node). The DP stops there: later layers are never looked at.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

OBJECTIVE_NAMES = ("minmax", "makespan")


@dataclass(frozen=True)
class PathSolution:
    """A DP answer: node index per layer, its objective value and its secondary value."""

    success: bool
    nodes: np.ndarray | None  # (L,) int
    value: float  # minmax: heaviest edge; minsum: total
    secondary: float  # minmax: total weight of the path; minsum: heaviest edge
    failed_layer: int | None


def _check(node_valid: Sequence[np.ndarray], edge_cost: Any) -> int:
    layers = len(node_valid)
    if layers < 1:
        raise ValueError("a layered graph needs at least one layer")
    steps = edge_cost.steps if isinstance(edge_cost, LayerEdges) else len(edge_cost)
    if steps < layers - 1:
        raise ValueError(f"{layers} layers need {layers - 1} edge matrices, got {steps}")
    return layers


@dataclass
class LayerEdges:
    """Edges of a layered graph whose layers all have ``S`` nodes.

    ``diag_cost``/``diag_weight (L-1, S)``: edges ``k -> k`` of every step; ``dense[i] = (cost, weight)``
    (``(S, S)`` each, diagonal included) for the steps ``i`` that have other edges too. ``cost`` is what
    the joint-step bound and min-max use (``inf``: no edge), ``weight`` what the makespan objective
    sums (``inf`` wherever the cost is).
    """

    diag_cost: np.ndarray
    diag_weight: np.ndarray
    dense: dict[int, tuple[np.ndarray, np.ndarray]]

    @property
    def steps(self) -> int:
        return int(self.diag_cost.shape[0])

    @property
    def size(self) -> int:
        return int(self.diag_cost.shape[1])

    @classmethod
    def from_arrays(cls, cost: np.ndarray, weight: np.ndarray | None = None) -> LayerEdges:
        """From full ``(L-1, S, S)`` arrays (copied)."""
        cost = np.array(cost, dtype=float)
        weight = cost.copy() if weight is None else np.where(np.isfinite(cost), weight, np.inf)
        S = cost.shape[1]
        ar = np.arange(S)
        finite = np.isfinite(cost)
        diag = finite.sum(axis=(1, 2)) == finite[:, ar, ar].sum(axis=1)
        dense = {int(i): (cost[i], weight[i]) for i in np.flatnonzero(~diag)}
        return cls(cost[:, ar, ar].copy(), weight[:, ar, ar].copy(), dense)

    @classmethod
    def product(cls, left_cost: np.ndarray, left_weight: np.ndarray, right_cost: np.ndarray,
                right_weight: np.ndarray, norm: str = "max") -> LayerEdges:
        """Pair graph of two independent graphs (node ``k1 * n2 + k2``): an edge needs both; its cost
        is ``max`` (norm "max") or the sum (norm "l1") of the two, its weight the max of the two."""
        comb = np.maximum if norm == "max" else np.add
        n1, n2 = left_cost.shape[1], right_cost.shape[1]
        a1, a2 = np.arange(n1), np.arange(n2)
        steps = left_cost.shape[0]

        def diag_of(c: np.ndarray) -> np.ndarray:
            f = np.isfinite(c)
            return f.sum(axis=(1, 2)) == f[:, np.arange(c.shape[1]), np.arange(c.shape[1])].sum(axis=1)

        lw = np.where(np.isfinite(left_cost), left_weight, np.inf)
        rw = np.where(np.isfinite(right_cost), right_weight, np.inf)
        ld, rd = left_cost[:, a1, a1], right_cost[:, a2, a2]
        dc = comb(ld[:, :, None], rd[:, None, :]).reshape(steps, n1 * n2)
        dw = np.maximum(lw[:, a1, a1][:, :, None], rw[:, a2, a2][:, None, :]).reshape(steps, n1 * n2)
        dense = {}
        S = n1 * n2
        for i in np.flatnonzero(~(diag_of(left_cost) & diag_of(right_cost))):
            c = comb(left_cost[i][:, None, :, None], right_cost[i][None, :, None, :]).reshape(S, S)
            w = np.maximum(lw[i][:, None, :, None], rw[i][None, :, None, :]).reshape(S, S)
            dense[int(i)] = (np.ascontiguousarray(c), np.ascontiguousarray(w))
        return cls(dc, dw, dense)

    def values(self, i: np.ndarray, a: np.ndarray, b: np.ndarray, weight: bool = False) -> np.ndarray:
        """Cost (or weight) of the edges ``a[m] -> b[m]`` of steps ``i[m]``."""
        i, a, b = (np.asarray(x, dtype=np.intp).reshape(-1) for x in (i, a, b))
        d = self.diag_weight if weight else self.diag_cost
        out = np.where(a == b, d[i, a], np.inf)
        for m in np.flatnonzero(np.isin(i, list(self.dense))):
            out[m] = self.dense[int(i[m])][1 if weight else 0][a[m], b[m]]
        return out

    def block(self, i: np.ndarray, a: np.ndarray, b: np.ndarray) -> None:
        """Remove the edges ``a[m] -> b[m]`` of steps ``i[m]``."""
        for ii, aa, bb in zip(np.asarray(i).reshape(-1), np.asarray(a).reshape(-1), np.asarray(b).reshape(-1),
                              strict=True):
            if aa == bb:
                self.diag_cost[ii, aa] = np.inf
                self.diag_weight[ii, aa] = np.inf
            if int(ii) in self.dense:
                c, w = self.dense[int(ii)]
                c[aa, bb] = np.inf
                w[aa, bb] = np.inf


def _as_edges(node_valid: Sequence[np.ndarray], edge_cost: Any) -> tuple[np.ndarray, LayerEdges] | None:
    """``(valid (L, S), LayerEdges)`` when every layer has the same size, else None (generic lists)."""
    layers = len(node_valid)
    if isinstance(node_valid, np.ndarray) and node_valid.ndim == 2:  # (L, S) already: no per-layer loop
        S = int(node_valid.shape[1])
        valid = node_valid if node_valid.dtype == bool else node_valid.astype(bool)
    else:
        sizes = {int(np.shape(v)[0]) for v in node_valid}
        if len(sizes) != 1:
            return None
        S = sizes.pop()
        valid = np.asarray(node_valid, dtype=bool).reshape(layers, S)
    if isinstance(edge_cost, LayerEdges):
        return valid, edge_cost
    if isinstance(edge_cost, np.ndarray) and edge_cost.shape == (layers - 1, S, S):
        return valid, LayerEdges.from_arrays(edge_cost)
    if layers == 1:
        return valid, LayerEdges(np.zeros((0, S)), np.zeros((0, S)), {})
    if any(np.shape(edge_cost[i]) != (S, S) for i in range(layers - 1)):
        return None
    return valid, LayerEdges.from_arrays(np.asarray(edge_cost[: layers - 1], dtype=float).reshape(layers - 1, S, S))


def _dp_lists(node_valid: Sequence[np.ndarray], edge_cost: Sequence[np.ndarray], mode: str, cap: float
              ) -> tuple[np.ndarray | None, list[np.ndarray] | None, int | None]:
    """Forward DP over layers of different sizes (generic, one step at a time)."""
    valid0 = np.asarray(node_valid[0], dtype=bool)
    if not valid0.any():
        return None, None, 0
    val = np.where(valid0, 0.0, np.inf)
    combine = np.maximum if mode == "max" else np.add
    pointers: list[np.ndarray] = []
    for i in range(len(node_valid) - 1):
        cost = np.asarray(edge_cost[i], dtype=float)
        cost = np.where(cost <= cap, cost, np.inf)
        cand = combine(val[:, None], cost)
        arg = cand.argmin(axis=0)
        best = cand[arg, np.arange(cost.shape[1])]
        ok = np.asarray(node_valid[i + 1], dtype=bool) & np.isfinite(best)
        if not ok.any():
            return None, None, i + 1
        val = np.where(ok, best, np.inf)
        pointers.append(arg)
    return val, pointers, None


def _dp_edges(valid: np.ndarray, edges: LayerEdges, mode: str, cap: float, weight: bool
              ) -> tuple[np.ndarray | None, np.ndarray | None, int | None]:
    """Forward DP on a :class:`LayerEdges` graph: runs of k -> k steps in one vectorized operation.

    ``mode`` "max" (bottleneck of the costs) or "sum" (of the weights if ``weight`` else the costs);
    edges whose cost exceeds ``cap`` are left out.
    """
    layers = valid.shape[0]
    if not valid[0].any():
        return None, None, 0
    S = valid.shape[1]
    ar = np.arange(S)
    val = np.where(valid[0], 0.0, np.inf)
    ptr = np.empty((max(layers - 1, 0), S), dtype=np.intp)
    combine = np.maximum if mode == "max" else np.add
    pos = 0
    for d in sorted(edges.dense) + [layers - 1]:
        if d > layers - 1:
            break
        if pos < d:  # steps pos .. d-1 only join k -> k
            c = edges.diag_cost[pos:d]
            w = edges.diag_weight[pos:d] if weight else c
            eff = np.where(valid[pos + 1:d + 1] & (c <= cap) & np.isfinite(c), w, np.inf)
            if mode == "max":
                acc = np.maximum(val[None, :], np.maximum.accumulate(eff, axis=0))
            else:
                acc = val[None, :] + np.cumsum(eff, axis=0)
            alive = np.isfinite(acc).any(axis=1)
            if not alive.all():
                return None, None, pos + 1 + int(np.argmin(alive))
            val = acc[-1]
            ptr[pos:d] = ar
            pos = d
        if d < layers - 1:
            cmat, wmat = edges.dense[d]
            vals = wmat if weight else cmat
            cand = combine(val[:, None], np.where((cmat <= cap) & np.isfinite(cmat), vals, np.inf))
            arg = cand.argmin(axis=0)
            best = cand[arg, ar]
            ok = valid[d + 1] & np.isfinite(best)
            if not ok.any():
                return None, None, d + 1
            val = np.where(ok, best, np.inf)
            ptr[d] = arg
            pos = d + 1
    return val, ptr, None


def _backtrack(pointers: list[np.ndarray] | np.ndarray, last: int) -> np.ndarray:
    nodes = np.empty(len(pointers) + 1, dtype=np.intp)
    nodes[-1] = last
    for i in range(len(pointers) - 1, -1, -1):
        nodes[i] = pointers[i][nodes[i + 1]]
    return nodes


def _path_values(edge_cost: Any, nodes: np.ndarray, weight: bool = False) -> np.ndarray:
    steps = np.arange(len(nodes) - 1)
    if isinstance(edge_cost, LayerEdges):
        return edge_cost.values(steps, nodes[:-1], nodes[1:], weight)
    return np.array([float(edge_cost[i][nodes[i], nodes[i + 1]]) for i in steps])


def solve_minsum(node_valid: Sequence[np.ndarray], edge_cost: Any, cap: float = np.inf,
                 weight: bool = False) -> PathSolution:
    """Min-sum path (shortest path through the layers); ``secondary`` is its heaviest edge cost.

    Edges whose cost exceeds ``cap`` are not used; with ``weight`` (a :class:`LayerEdges`) the
    weights are summed instead of the costs."""
    _check(node_valid, edge_cost)
    graph = _as_edges(node_valid, edge_cost)
    if graph is None:
        val, pointers, failed = _dp_lists(node_valid, edge_cost, "sum", cap)
    else:
        val, pointers, failed = _dp_edges(graph[0], graph[1], "sum", cap, weight)
        edge_cost = graph[1]
    if val is None or pointers is None:
        return PathSolution(False, None, float("inf"), float("inf"), failed)
    last = int(np.argmin(val))
    nodes = _backtrack(pointers, last)
    c = _path_values(edge_cost, nodes)
    return PathSolution(True, nodes, float(val[last]), float(c.max()) if c.size else 0.0, None)


def solve_minmax(node_valid: Sequence[np.ndarray], edge_cost: Any) -> PathSolution:
    """Min-max path, lexicographic: smallest heaviest edge ``m*`` (bottleneck DP), then the smallest
    sum among the paths using only edges ``<= m*`` (min-sum DP on that subgraph)."""
    _check(node_valid, edge_cost)
    graph = _as_edges(node_valid, edge_cost)
    if graph is None:
        val, _, failed = _dp_lists(node_valid, edge_cost, "max", np.inf)
    else:
        val, _, failed = _dp_edges(graph[0], graph[1], "max", np.inf, False)
        node_valid, edge_cost = graph
    if val is None:
        return PathSolution(False, None, float("inf"), float("inf"), failed)
    value = float(val.min())
    sub = solve_minsum(node_valid, edge_cost, cap=value)
    return PathSolution(True, sub.nodes, value, sub.value, None)


def solve(objective: str, node_valid: Sequence[np.ndarray], edge_cost: Any,
          makespan_weight: Sequence[np.ndarray] | None = None) -> PathSolution:
    """Dispatch: ``minmax`` on the costs; ``makespan`` minimizes the sum of the weights
    (``makespan_weight``, or those of a :class:`LayerEdges`, default: the costs) over the edges the
    costs allow (finite)."""
    if objective not in OBJECTIVE_NAMES:
        raise ValueError(f"objective must be one of {OBJECTIVE_NAMES}, got {objective!r}")
    if objective == "minmax":
        return solve_minmax(node_valid, edge_cost)
    if isinstance(edge_cost, LayerEdges):
        return solve_minsum(node_valid, edge_cost, weight=True)
    if makespan_weight is None:
        return solve_minsum(node_valid, edge_cost)
    graph = _as_edges(node_valid, edge_cost)
    if graph is not None and len(node_valid) > 1:
        S = graph[0].shape[1]
        edges = LayerEdges.from_arrays(np.asarray(edge_cost[: len(node_valid) - 1], dtype=float).reshape(-1, S, S),
                                       np.asarray(makespan_weight[: len(node_valid) - 1], dtype=float).reshape(-1, S, S))
        return solve_minsum(graph[0], edges, weight=True)
    weights = [np.where(np.isfinite(np.asarray(c)), np.asarray(w, dtype=float), np.inf)
               for c, w in zip(edge_cost, makespan_weight, strict=False)]
    return solve_minsum(node_valid, weights)


def useful_nodes(node_valid: np.ndarray, edge_cost: np.ndarray) -> np.ndarray:
    """``(L, S)`` True for nodes on some complete path (reachable from layer 0 and reaching the last)."""
    layers, S = node_valid.shape
    if layers == 1:
        return node_valid.astype(bool).copy()
    finite = np.isfinite(edge_cost)
    ar = np.arange(S)
    diag_ok = finite[:, ar, ar]  # (L-1, S)
    chain = finite.sum(axis=(1, 2)) == diag_ok.sum(axis=1)  # steps with k -> k edges only
    other = np.flatnonzero(~chain)

    def sweep(valid: np.ndarray, step_ok: np.ndarray, general: np.ndarray, start: np.ndarray) -> np.ndarray:
        # reach[0] = start; reach[t+1] = valid[t+1] & (k -> k step: reach[t] & step_ok[t]; else matrix)
        reach = np.zeros(valid.shape, dtype=bool)
        reach[0] = start
        pos = 0
        for d in list(general) + [valid.shape[0] - 1]:
            if pos < d:
                run = np.logical_and.accumulate(valid[pos + 1:d + 1] & step_ok[pos:d], axis=0)
                reach[pos + 1:d + 1] = run & reach[pos][None, :]
                pos = d
            if d < valid.shape[0] - 1:
                reach[d + 1] = valid[d + 1] & (reach[d][:, None] & matrices[d]).any(axis=0)
                pos = d + 1
        return reach

    valid = node_valid.astype(bool)
    matrices = {int(i): finite[i] for i in other}
    fwd = sweep(valid, diag_ok, other, valid[0])
    # backward: the same sweep on the reversed graph (transposed step matrices)
    matrices = {layers - 2 - int(i): finite[i].T for i in other}
    rev_other = np.sort(layers - 2 - other)
    bwd = sweep(fwd[::-1], diag_ok[::-1], rev_other, fwd[-1])[::-1]
    return bwd


def solve_brute_force(node_valid: Sequence[np.ndarray], edge_cost: Sequence[np.ndarray],
                      objective: str = "minmax") -> PathSolution:
    """Enumerate every path (exponential: for tests on tiny graphs). Same tie rule as the DPs."""
    layers = _check(node_valid, edge_cost)
    choices = [np.flatnonzero(np.asarray(v, dtype=bool)) for v in node_valid]
    best: tuple[float, float] | None = None
    best_nodes: tuple[int, ...] | None = None
    for nodes in itertools.product(*choices):
        w = [float(edge_cost[i][nodes[i], nodes[i + 1]]) for i in range(layers - 1)]
        if not all(np.isfinite(w)):
            continue
        heaviest, total = (max(w) if w else 0.0), float(sum(w))
        key = (heaviest, total) if objective == "minmax" else (total, heaviest)
        if best is None or key < best:
            best, best_nodes = key, nodes
    if best is None or best_nodes is None:
        return PathSolution(False, None, float("inf"), float("inf"), None)
    return PathSolution(True, np.asarray(best_nodes, dtype=np.intp), best[0], best[1], None)


# --------------------------------------------------------------------------- lazy collision search
@dataclass
class GraphSearchOutcome:
    """Result of :func:`solve_lazy`: the chosen nodes and joint path, or why there is none."""

    solution: PathSolution
    joint_path: np.ndarray | None  # (L, 12), representations assigned (in limits)
    reason: str
    failed_layer: int | None
    iterations: int


def solve_lazy(objective: str, node_valid: np.ndarray, edges: LayerEdges,
               configs: Callable[[np.ndarray, np.ndarray], np.ndarray], assign: Callable[[np.ndarray], tuple[Any, Any]],
               collisions: Any, max_iterations: int = 64, probe_layers: int = 9) -> GraphSearchOutcome:
    """DP on the kinematic graph, then collision checks of the chosen path only (lazy), re-solving
    after removing the colliding states / edges until a path is collision-free or none is left.

    ``node_valid (L, S)`` and ``edges`` are modified in place.
    ``configs(layers (M,), nodes (M,)) -> (M, 12)`` gives the joint vectors of nodes (angles on the
    circle; a state's collision does not depend on the representation); ``assign(path) ->
    (path_in_limits | None, failed_layer)`` picks the representations. ``collisions`` is a
    :class:`~twinfit_core.pathwise.evaluators.CollisionEvaluator`. Outcome reasons: "kinematics"
    (no path even without collisions), "joint limit", "collision", "collision search gave up".

    Heuristics that only change how much is checked, never the answer: all nodes of ``probe_layers``
    evenly spaced layers are checked first (layer 0 before the others: when all of its nodes collide
    the search ends there), and when a node of the path collides, the same node
    index on every layer (its IK-branch chain) is checked in the same batch. The ``failed_layer`` of a
    collision failure is where the search with the collisions found so far stopped (>= the first layer
    that truly cannot be reached).
    """
    layers = node_valid.shape[0]
    state_known = np.zeros(node_valid.shape, dtype=bool)
    edge_known: set[tuple[int, int, int]] = set()
    sol = solve(objective, node_valid, edges)
    kinematic = True  # a failure now is kinematic; after collision pruning it is a collision
    if sol.success and collisions.active and probe_layers > 0:
        # probe: every valid node of a few evenly spaced layers (first and last included)
        probe = np.unique(np.linspace(0, layers - 1, min(layers, probe_layers)).round().astype(np.intp))
        # layer 0 first: when all its nodes collide, no path exists whatever the other layers hold
        for part in (probe[:1], probe[1:]):
            rows, cols = np.nonzero(node_valid[part])
            rows = part[rows]
            ok = collisions.states_free(configs(rows, cols))
            state_known[rows, cols] = True
            node_valid[rows[~ok], cols[~ok]] = False
            if not ok.all():
                kinematic = False
            if not node_valid[0].any():
                break
        if not kinematic:
            sol = solve(objective, node_valid, edges)
    iterations = 0
    layer_idx = np.arange(layers)
    while True:
        if not sol.success or sol.nodes is None:
            reason = "kinematics" if kinematic else "collision"
            return GraphSearchOutcome(sol, None, reason, sol.failed_layer, iterations)
        iterations += 1
        nodes = sol.nodes
        path, bad_layer = assign(configs(layer_idx, nodes))
        if path is None:
            return GraphSearchOutcome(sol, None, "joint limit", bad_layer, iterations)
        if not collisions.active:
            return GraphSearchOutcome(sol, path, "", None, iterations)
        todo = np.flatnonzero(~state_known[layer_idx, nodes])
        free = collisions.states_free(path[todo])
        state_known[todo, nodes[todo]] = True
        hit = todo[~free]
        node_valid[hit, nodes[hit]] = False
        if hit.size:
            # a node that collides usually does so over a stretch of layers: check its whole chain (the
            # same node index -- same IK branch(es) -- on every layer) at once, fewer re-solves
            chain = np.zeros(node_valid.shape, dtype=bool)
            chain[:, np.unique(nodes[hit])] = True
            rows, cols = np.nonzero(chain & node_valid & ~state_known)
            if rows.size:
                ok = collisions.states_free(configs(rows, cols))
                state_known[rows, cols] = True
                node_valid[rows[~ok], cols[~ok]] = False
        # edges whose both ends are free and not yet checked
        seg = layer_idx[:-1]
        ends_ok = node_valid[seg, nodes[:-1]] & node_valid[seg + 1, nodes[1:]]
        cand = np.array([i for i in seg[ends_ok] if (int(i), int(nodes[i]), int(nodes[i + 1])) not in edge_known],
                        dtype=np.intp)
        efree = collisions.edges_free(path[cand], path[cand + 1], endpoints_free=True)
        edge_known.update((int(i), int(nodes[i]), int(nodes[i + 1])) for i in cand)
        ehit = cand[~efree]
        edges.block(ehit, nodes[ehit], nodes[ehit + 1])
        if hit.size == 0 and ehit.size == 0:
            return GraphSearchOutcome(sol, path, "", None, iterations)
        kinematic = False
        if iterations >= max_iterations:
            first = int(min(hit.min() if hit.size else layers, ehit.min() + 1 if ehit.size else layers))
            return GraphSearchOutcome(PathSolution(False, None, float("inf"), float("inf"), first), None,
                                      "collision search gave up", first, iterations)
        sol = solve(objective, node_valid, edges)
