"""Global split: the share of the relative motion between the arms chosen over the whole path.

GPW-IK splits each segment greedily so that both arms' efforts of that segment are equal; in a
linear model of the effort that is already the best split of the segment, so what a global choice
can gain is what the greedy one cannot see: where the cumulative split puts the parts in the cell
(the arms' joint effort of later segments depends on their configurations) and the IK branch
sequence. Method:

1. GPW-IK runs first; its failure is the failure here, its success the fallback.
2. A layered graph: layer ``i`` holds one node per cumulative split ``u`` of a grid
   (:func:`split_poses`: B2 at the fraction ``1 - u`` of its single-arm displacement from its start
   pose, B1 following so that ``p1^-1 p2 = q_i``; ``u = 0`` is single-arm, ``u = 1`` R2 holding
   still) with each arm at the IK branch GPW-IK used at that layer, plus GPW-IK's own configuration
   as one more node. An edge needs each arm within delta; its weight is the larger of the two arms'
   largest joint moves, so a min-sum path (:func:`.solvers.solve_lazy`, with its lazy collision
   checks) minimizes the makespan, and is never worse than GPW-IK on the kinematic graph, which
   contains GPW-IK's path.
3. Refinement: the grid is re-centred on the chosen split of every layer and narrowed
   (``split_rounds`` times), a coarse-to-fine optimisation of the continuous splits that keeps the
   current path in the graph (the makespan never increases).

The DP is exact on its graph (the tests compare it with brute force on small graphs). A
discretised cumulative split is a 1-D state per layer, so the graph stays small (``split_grid + 1``
nodes) and its DP costs less than GPW-IK itself. Joint limits (representations) and delta are
checked on the final joint path; GPW-IK's result is returned unless the optimised one is strictly
shorter and valid, or when ``split_time_budget_s`` runs out.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.pathwise import metrics
from twinfit_core.pathwise.evaluators import CollisionEvaluator, joint_distance
from twinfit_core.pathwise.gpw import solve_gpw
from twinfit_core.pathwise.problem import PathwiseConfig, PathwiseProblem, PathwiseResult, Placement
from twinfit_core.pathwise.samplers import (
    arm_limits,
    assign_representations,
    part_poses,
    sample_ik,
    velocity_limits,
    wrap_angles,
    wrapped_difference,
)
from twinfit_core.pathwise.solvers import LayerEdges, solve_lazy

MAX_PAIRS = 4
"""Branch pairs whose kinematic optimum beats GPW-IK that are searched with collisions (cheapest
first): a pair whose best path collides usually has no collision-free detour that still wins."""


def split_poses(relative_path: np.ndarray, static_pose: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World poses ``(p1, p2)`` (each ``(L, M, 4, 4)``) of the cumulative splits ``u (L, M)``.

    ``p2 = p2_0 @ interpolate(I, inv(q_0) q_i, 1 - u)`` (B2 does the fraction ``1 - u`` of the
    motion it would make alone), ``p1 = p2 @ inv(q_i)``; at layer 0 every ``u`` gives the placement.
    """
    q = np.asarray(relative_path, dtype=float)
    u = np.asarray(u, dtype=float)
    L, M = u.shape
    rel = np.broadcast_to((se3.inverse(q[0])[None] @ q)[:, None], (L, M, 4, 4))
    eye = np.broadcast_to(np.eye(4), (L, M, 4, 4))
    p2 = (static_pose @ q[0]) @ se3.interpolate(eye, rel, 1.0 - u)
    p1 = p2 @ se3.inverse(q)[:, None]
    return p1, p2


def split_graph(q1: np.ndarray, q2: np.ndarray, valid: np.ndarray, delta: float,
                norm: str = "max") -> tuple[np.ndarray, LayerEdges]:
    """The layered graph of node configurations ``q1, q2 (L, S, 6)`` with ``valid (L, S)``.

    Edge cost: the larger arm's step in ``norm`` (``inf`` when either arm exceeds ``delta``);
    weight: the larger of the two arms' largest joint moves (the makespan of the segment).
    """
    (c1, w1), (c2, w2) = _arm_steps(q1, norm), _arm_steps(q2, norm)
    ok = valid[:-1, :, None] & valid[1:, None, :] & (c1 <= delta) & (c2 <= delta)
    cost = np.where(ok, np.maximum(c1, c2), np.inf)
    return valid.copy(), LayerEdges.from_arrays(cost, np.where(ok, np.maximum(w1, w2), np.inf))


def _arm_steps(q: np.ndarray, norm: str) -> tuple[np.ndarray, np.ndarray]:
    """Steps between the nodes ``q (L, ..., S, 6)`` of consecutive layers: ``(norm, largest move)``,
    each ``(L-1, ..., S, S)``."""
    d = wrapped_difference(q[:-1, ..., :, None, :], q[1:, ..., None, :, :])
    return joint_distance(d, norm), np.abs(d).max(axis=-1)


def pair_values(q1: np.ndarray, q2: np.ndarray, valid1: np.ndarray, valid2: np.ndarray, delta: float,
                norm: str = "max") -> np.ndarray:
    """Min-sum value of the graph of every branch pair, ``(8, 8)`` (``inf``: no path).

    ``q_a (L, 8, S, 6)`` / ``valid_a (L, 8, S)``: arm ``a``'s nodes per branch; the graph of pair
    ``(b1, b2)`` has the nodes ``(q1[:, b1], q2[:, b2])`` and the edges of :func:`split_graph`.
    """
    (c1, w1), (c2, w2) = _arm_steps(q1, norm), _arm_steps(q2, norm)
    e1 = np.where(valid1[:-1, :, :, None] & valid1[1:, :, None, :] & (c1 <= delta), w1, np.inf)  # (L-1, 8, S, S)
    e2 = np.where(valid2[:-1, :, :, None] & valid2[1:, :, None, :] & (c2 <= delta), w2, np.inf)
    val = np.where(valid1[0][:, None, :] & valid2[0][None, :, :], 0.0, np.inf)  # (8, 8, S)
    for i in range(e1.shape[0]):
        w = np.maximum(e1[i][:, None], e2[i][None, :])  # (8, 8, S, S)
        val = (val[..., :, None] + w).min(axis=-2)
    return val.min(axis=-1)


def solve_global_split(problem: PathwiseProblem, placement: Placement, config: PathwiseConfig,
                       world: Any | None = None) -> PathwiseResult:
    t0 = time.perf_counter()
    gpw = solve_gpw(problem, placement, config, world)
    gpw.metrics["gpw_makespan_deg"] = gpw.metrics.get("makespan_deg")
    gpw.metrics["split_rounds_done"] = 0
    if not gpw.success or gpw.joint_path is None:
        return gpw
    deadline = t0 + float(config.split_time_budget_s)
    cell = problem.cell
    q = problem.relative_path
    L = q.shape[0]
    g1, g2 = problem.left_grasp, problem.right_grasp
    delta = float(gpw.metrics["joint_step_limit_rad"])
    ref = wrap_angles(gpw.joint_path)  # GPW-IK's path on the circle: the extra node of every layer
    M = int(config.split_grid)
    limits = arm_limits(cell)
    collisions = CollisionEvaluator(world, config.check_collisions)
    best_path = gpw.joint_path
    best_value = metrics.makespan_rad(best_path)
    rows = np.arange(L)

    def layers(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Nodes per arm and branch at the splits ``u (L, M)``, GPW-IK's node last: ``(L, 8, M+1, 6)``."""
        p1, p2 = split_poses(q, placement.static_pose, u)
        (s1, v1), (s2, v2) = sample_ik(cell, [("left", p1.reshape(-1, 4, 4), g1),
                                              ("right", p2.reshape(-1, 4, 4), g2)])
        out = []
        for s, v, r in ((s1, v1, ref[:, :6]), (s2, v2, ref[:, 6:])):
            s = np.swapaxes(s.reshape(L, M, 8, 6), 1, 2)
            v = np.swapaxes(v.reshape(L, M, 8), 1, 2).copy()
            v[0, :, 1:] = False  # every split gives the placement at layer 0: one node per branch
            nodes = np.concatenate([s, np.broadcast_to(r[:, None, None, :], (L, 8, 1, 6))], axis=2)
            out += [nodes, np.concatenate([v, np.ones((L, 8, 1), dtype=bool)], axis=2)]
        return out[0], out[1], out[2], out[3]

    def assign(path: np.ndarray) -> tuple[np.ndarray | None, int | None]:
        left, bad1 = assign_representations(path[:, :6], limits)
        right, bad2 = assign_representations(path[:, 6:], limits)
        if left is None or right is None:
            return None, min(b for b in (bad1, bad2) if b is not None)
        return np.concatenate([left, right], axis=1), None

    def search(n1: np.ndarray, n2: np.ndarray, valid: np.ndarray) -> Any:
        node_valid, edges = split_graph(n1, n2, valid, delta, config.joint_norm)

        def configs(layers: np.ndarray, nodes: np.ndarray) -> np.ndarray:
            return np.concatenate([n1[layers, nodes], n2[layers, nodes]], axis=1)

        return solve_lazy("makespan", node_valid, edges, configs, assign, collisions)

    # round 0: the whole range of splits, every branch pair (kinematic values first, cheapest first)
    u = np.broadcast_to(np.linspace(0.0, 1.0, M), (L, M))
    n1, v1, n2, v2 = layers(u)
    values = pair_values(n1, n2, v1, v2, delta, config.joint_norm)
    order = np.argsort(values, axis=None, kind="stable")
    chosen: tuple[int, int, np.ndarray] | None = None
    tried = 0
    for flat in order:
        b1, b2 = divmod(int(flat), 8)
        if not values[b1, b2] < best_value - 1e-12 or tried >= MAX_PAIRS or time.perf_counter() > deadline:
            break
        tried += 1
        out = search(n1[:, b1], n2[:, b2], v1[:, b1] & v2[:, b2])
        if out.joint_path is None or out.solution.nodes is None:
            continue
        if metrics.makespan_rad(out.joint_path) < best_value - 1e-12 and _executable(
                out.joint_path, delta, config.joint_norm, limits):
            best_path, best_value = out.joint_path, metrics.makespan_rad(out.joint_path)
            chosen = (b1, b2, out.solution.nodes)
            break
    rounds = 0
    # refinement: the chosen pair's grid re-centred on its splits and narrowed
    half = 1.0 / (M - 1)
    while chosen is not None and rounds < int(config.split_rounds) and time.perf_counter() < deadline:
        b1, b2, nodes = chosen
        on_grid = nodes < M
        if not on_grid.any():
            break
        centre = np.interp(rows, rows[on_grid], u[rows[on_grid], nodes[on_grid]])
        u = np.clip(centre[:, None] + half * np.linspace(-1.0, 1.0, M)[None, :], 0.0, 1.0)
        n1, v1, n2, v2 = layers(u)
        rounds += 1
        out = search(n1[:, b1], n2[:, b2], v1[:, b1] & v2[:, b2])
        if out.joint_path is None or out.solution.nodes is None:
            break
        value = metrics.makespan_rad(out.joint_path)
        if not (value < best_value - 1e-12 and _executable(out.joint_path, delta, config.joint_norm, limits)):
            break
        best_path, best_value = out.joint_path, value
        chosen = (b1, b2, out.solution.nodes)
        half *= 2.0 / (M - 1)  # the next grid spans two cells of this one
    counters = dict(states_checked=gpw.metrics.get("states_checked", 0) + collisions.states_checked,
                    edges_checked=gpw.metrics.get("edges_checked", 0) + collisions.edges_checked,
                    split_pairs_tried=tried, split_rounds_done=rounds)
    if chosen is None:
        gpw.metrics.update(counters, seconds=time.perf_counter() - t0)
        return gpw
    m = {k: v for k, v in gpw.metrics.items() if k != "predicted_makespan_deg"}
    m.update(metrics.path_metrics(problem, best_path, velocity_limits(cell), config.joint_norm,
                                  config.path_error_points, config.path_error_samples))
    m.update(counters, start_branch_left=int(chosen[0]), start_branch_right=int(chosen[1]),
             seconds=time.perf_counter() - t0)
    return PathwiseResult(success=True, reason="", failed_layer=None, joint_path=best_path,
                          static_poses=part_poses(cell, "left", best_path[:, :6], g1),
                          moving_poses=part_poses(cell, "right", best_path[:, 6:], g2), metrics=m)


def _executable(joint_path: np.ndarray, delta: float, norm: str, limits: Any) -> bool:
    """Both arms inside their joint limits and every step of each arm within delta."""
    lo, hi = np.asarray(limits.lower), np.asarray(limits.upper)
    arms = joint_path.reshape(-1, 2, 6)
    inside = bool(np.all((arms >= lo - 1e-9) & (arms <= hi + 1e-9)))
    steps = joint_distance(np.diff(arms, axis=0), norm)
    return inside and bool(np.all(steps <= delta + 1e-9))
