"""Dual-arm CPW-IK: both arms move in every segment, each doing half of the relative motion.

World poses (independent of any IK choice, so computed first): with ``p2_solo = p1_i @ q_{i+1}``,
``p2_{i+1} = interpolate(p2_i, p2_solo, 1/2)`` and ``p1_{i+1} = p2_{i+1} @ inv(q_{i+1})``. Because
decoupled SE(3) interpolation is left-invariant (``interpolate(A, A M, s) = A interpolate(I, M, s)``),
``p2_{i+1} = p2_i @ H_i`` with ``H_i = interpolate(I, inv(q_i) q_{i+1}, 1/2)``: the step transforms
are computed in one vectorized batch, then accumulated (4x4 products).

Cheapest first: both arms' IK at step 0 alone (most sampled placements fail right there), then the
IK of the whole path in one batch. Layers hold pairs ``(c1, c2)`` of IK branches of R1 and R2 (at
most 64 per layer, no pair explosion since representations are assigned after the search, see
``samplers``); only branches that lie on a complete path of their own arm's graph are paired (exact
pruning: any pair path projects onto such paths), which usually leaves a few branches per arm. An
edge needs each arm within delta; its cost is the norm of the 12-vector step. Same DP and lazy
collision checks as the single-arm algorithm (full cell: arms, grippers, parts, table, each other).
With a deviation tolerance epsilon, delta is at most ``epsilon / (D1 + D2)`` (both arms move: the
relative deviation adds up).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.pathwise import metrics
from twinfit_core.pathwise.evaluators import CollisionEvaluator, branch_edges, step_limit
from twinfit_core.pathwise.problem import PathwiseConfig, PathwiseProblem, PathwiseResult, Placement
from twinfit_core.pathwise.samplers import arm_limits, assign_representations, sample_ik, velocity_limits
from twinfit_core.pathwise.single_cpw import kinematic_failure_reason
from twinfit_core.pathwise.solvers import LayerEdges, solve, solve_lazy, useful_nodes


def dual_world_poses(relative_path: np.ndarray, static_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World poses ``(p1 (L,4,4), p2 (L,4,4))`` of the half-and-half split, starting at ``p1_0``."""
    q = np.asarray(relative_path, dtype=float)
    L = q.shape[0]
    p2 = np.empty((L, 4, 4))
    p2[0] = static_pose @ q[0]
    if L > 1:
        step = se3.inverse(q[:-1]) @ q[1:]
        half = se3.interpolate(np.broadcast_to(np.eye(4), step.shape), step, np.full(L - 1, 0.5))
        acc = p2[0]
        for i in range(L - 1):
            acc = acc @ half[i]
            p2[i + 1] = acc
    p1 = p2 @ se3.inverse(q)
    p1[0] = static_pose
    return p1, p2


def solve_dual_cpw(problem: PathwiseProblem, placement: Placement, config: PathwiseConfig,
                   world: Any | None = None) -> PathwiseResult:
    t0 = time.perf_counter()
    cell = problem.cell
    path = problem.relative_path
    L = path.shape[0]
    base_metrics: dict[str, Any] = {"waypoints": int(L)}
    # cheapest test first: both arms must reach the start (most sampled placements fail right here)
    p1_0 = placement.static_pose
    start = sample_ik(cell, [("left", p1_0[None], problem.left_grasp),
                             ("right", (p1_0 @ path[0])[None], problem.right_grasp)])
    for arm, (_, valid0) in zip(("left", "right"), start, strict=True):
        if not valid0[0].any():
            return PathwiseResult.failure(kinematic_failure_reason(0, valid0[0], arm), 0, base_metrics)
    p1, p2 = dual_world_poses(path, placement.static_pose)
    (sol1, valid1), (sol2, valid2) = sample_ik(cell, [("left", p1, problem.left_grasp),
                                                     ("right", p2, problem.right_grasp)])
    D = None
    if config.deviation_tolerance_m:
        D = metrics.deviation_radius_m(problem, p2, "right") + metrics.deviation_radius_m(problem, p2, "left")
    delta = step_limit(config, D)
    e1 = branch_edges(sol1, valid1, delta, config.joint_norm)
    e2 = branch_edges(sol2, valid2, delta, config.joint_norm)
    # each arm alone first: exact necessary condition, and names the arm that fails
    fail: list[tuple[int, str]] = []
    for arm, valid, e in (("left", valid1, e1), ("right", valid2, e2)):
        s = solve("minmax", valid, e.cost)
        if not s.success:
            k = int(s.failed_layer or 0)
            fail.append((k, kinematic_failure_reason(k, valid[k], arm)))
    if fail:
        k, reason = min(fail)
        return PathwiseResult.failure(reason, k, base_metrics)
    # only branches on some complete path of their own arm can be in a pair path (exact pruning)
    use1, use2 = useful_nodes(valid1, e1.cost), useful_nodes(valid2, e2.cost)
    b1, b2 = np.flatnonzero(use1.any(axis=0)), np.flatnonzero(use2.any(axis=0))
    n2 = len(b2)
    pe = LayerEdges.product(e1.cost[:, b1][:, :, b1], e1.max_move[:, b1][:, :, b1], e2.cost[:, b2][:, :, b2],
                            e2.max_move[:, b2][:, :, b2], config.joint_norm)
    node_valid = (use1[:, b1][:, :, None] & use2[:, b2][:, None, :]).reshape(L, len(b1) * n2)
    limits = arm_limits(cell)

    def configs(layers: np.ndarray, nodes: np.ndarray) -> np.ndarray:
        return np.concatenate([sol1[layers, b1[nodes // n2]], sol2[layers, b2[nodes % n2]]], axis=1)

    def assign(q: np.ndarray) -> tuple[np.ndarray | None, int | None]:
        left, bad1 = assign_representations(q[:, :6], limits)
        right, bad2 = assign_representations(q[:, 6:], limits)
        if left is None or right is None:
            return None, min(b for b in (bad1, bad2) if b is not None)
        return np.concatenate([left, right], axis=1), None

    collisions = CollisionEvaluator(world, config.check_collisions)
    out = solve_lazy(config.objective, node_valid, pe, configs, assign, collisions)
    base_metrics.update(iterations=out.iterations, states_checked=collisions.states_checked,
                        edges_checked=collisions.edges_checked, joint_step_limit_rad=delta)
    if out.joint_path is None:
        k = int(out.failed_layer or 0)
        reason = out.reason if out.reason != "kinematics" else "joint jump"
        base_metrics["seconds"] = time.perf_counter() - t0
        base_metrics.update(collisions.failure_metrics(reason))
        return PathwiseResult.failure(f"{reason} at layer {k}", k, base_metrics)
    m = dict(base_metrics)
    m.update(metrics.path_metrics(problem, out.joint_path, velocity_limits(cell), config.joint_norm,
                                  config.path_error_points, config.path_error_samples))
    m.update(objective_value=out.solution.value, seconds=time.perf_counter() - t0)
    return PathwiseResult(success=True, reason="", failed_layer=None, joint_path=out.joint_path,
                          static_poses=p1, moving_poses=p2, metrics=m)
