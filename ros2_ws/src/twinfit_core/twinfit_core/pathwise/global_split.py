"""Global split: how the arms share the relative motion, chosen over the whole path.

GPW-IK splits each segment greedily along the relative motion itself, so that both arms' efforts of
the segment are equal; in a linear model that is already the best split *within that 1-D family*.
The larger freedom is that only ``p1^-1 p2`` is prescribed: the pair's world motion is free. Method:

1. GPW-IK runs first; its failure is the failure here, its success the fallback (never worse).
2. Pair motion (:mod:`.pair_motion`): every step's B1 twist is a free 6-D choice that minimizes the
   step's makespan (a convex minimax, all steps at once), made exact by closed-form IK and
   re-linearized at the new path for a few rounds; the best candidate that passes joint limits,
   delta and the collision model wins. This is where the gain is: the 1-D family cannot move the
   pair so that each arm's motion falls on its cheapest joints.
3. Only when no pair-motion candidate is acceptable: the cumulative-split DP on a layered graph
   (nodes: step x discretised split x the IK branches, edges: the larger arm's largest joint move;
   :func:`.solvers.solve_lazy` with lazy collision checks), refined coarse-to-fine around the chosen
   splits. It is exact on its graph (tests against brute force) and contains GPW-IK's path, but its
   1-D family rarely beats GPW-IK by much.

Everything after GPW-IK shares one deadline: ``split_time_budget_s`` and at most
:data:`SPLIT_TIME_FACTOR` x GPW-IK's own time on the placement; GPW-IK's result stands when it ends.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.pathwise import metrics
from twinfit_core.pathwise.evaluators import CollisionEvaluator, joint_distance
from twinfit_core.pathwise.gpw import solve_gpw
from twinfit_core.pathwise.pair_motion import improve_pair_motion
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

SPLIT_TIME_FACTOR = 2.0
"""The optimisation after GPW-IK may take this multiple of GPW-IK's time on the placement."""
PAIR_MOTION_ROUNDS = 6
"""Fixed-point rounds of the pair-motion stage (each re-linearizes at the best path so far; the
makespan stops falling after a few)."""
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
    # the stage after GPW-IK takes at most SPLIT_TIME_FACTOR x GPW-IK's own time (and its budget)
    deadline = min(t0 + float(config.split_time_budget_s),
                   time.perf_counter() + SPLIT_TIME_FACTOR * (time.perf_counter() - t0))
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

    def acceptable(path: np.ndarray) -> bool:
        assigned, _ = assign(path)
        if assigned is None or not _executable(assigned, delta, config.joint_norm, limits):
            return False
        states = collisions.states_free(assigned)
        return bool(states.all() and collisions.edges_free(assigned[:-1], assigned[1:], endpoints_free=True).all())

    moved, motion_rounds = improve_pair_motion(cell, q, (g1, g2), gpw.joint_path, acceptable,
                                               rounds=PAIR_MOTION_ROUNDS, deadline=deadline)
    if moved is not None:
        assigned, _ = assign(moved)
        if assigned is not None:
            return _result(problem, config, gpw, assigned, collisions, t0, method="pair_motion", pair_motion_rounds=motion_rounds)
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
    if chosen is None:
        gpw.metrics.update(_counters(gpw, collisions), split_method="gpw", pair_motion_rounds=motion_rounds,
                           split_pairs_tried=tried, split_rounds_done=rounds, seconds=time.perf_counter() - t0)
        return gpw
    return _result(problem, config, gpw, best_path, collisions, t0, method="split_dp", pair_motion_rounds=motion_rounds,
                   split_pairs_tried=tried, split_rounds_done=rounds, start_branch_left=int(chosen[0]),
                   start_branch_right=int(chosen[1]))


def _counters(gpw: PathwiseResult, collisions: CollisionEvaluator) -> dict[str, Any]:
    return dict(states_checked=gpw.metrics.get("states_checked", 0) + collisions.states_checked,
                edges_checked=gpw.metrics.get("edges_checked", 0) + collisions.edges_checked)


def _result(problem: PathwiseProblem, config: PathwiseConfig, gpw: PathwiseResult, path: np.ndarray,
            collisions: CollisionEvaluator, t0: float, *, method: str, **extra: Any) -> PathwiseResult:
    """The result of ``path`` (which beat GPW-IK's, ``gpw``), with GPW-IK's search metrics kept."""
    cell = problem.cell
    m = {k: v for k, v in gpw.metrics.items() if k != "predicted_makespan_deg"}
    m.update(metrics.path_metrics(problem, path, velocity_limits(cell), config.joint_norm,
                                  config.path_error_points, config.path_error_samples))
    m.update(_counters(gpw, collisions), split_method=method, **extra, seconds=time.perf_counter() - t0)
    return PathwiseResult(success=True, reason="", failed_layer=None, joint_path=path,
                          static_poses=part_poses(cell, "left", path[:, :6], problem.left_grasp),
                          moving_poses=part_poses(cell, "right", path[:, 6:], problem.right_grasp), metrics=m)


def _executable(joint_path: np.ndarray, delta: float, norm: str, limits: Any) -> bool:
    """Both arms inside their joint limits and every step of each arm within delta."""
    lo, hi = np.asarray(limits.lower), np.asarray(limits.upper)
    arms = joint_path.reshape(-1, 2, 6)
    inside = bool(np.all((arms >= lo - 1e-9) & (arms <= hi + 1e-9)))
    steps = joint_distance(np.diff(arms, axis=0), norm)
    return inside and bool(np.all(steps <= delta + 1e-9))
