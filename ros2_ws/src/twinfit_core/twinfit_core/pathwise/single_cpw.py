"""Single-arm CPW-IK: R1 (left) holds B1 still at the placement, R2 (right) moves B2 along the path.

Layer ``i`` = the IK branches of R2 for ``p2_i = p1_0 @ q_i`` (R1's pose and R2's start first, then
one vectorized IK batch for R1's pose and every pose of the path, before any collision check);
edges = joint steps within delta; DP (min-max or makespan); then lazy collision checks of the chosen
path (states and joint-linear edges against the full cell model, with R1 at its configuration),
re-solving around what collides.

R1's configuration: its IK solutions for ``p1_0`` are tried in branch order (each at the in-limit
representation nearest to zero); the first whose collision-checked path keeps the kinematic optimum
wins at once, otherwise the best over all of them (by the objective) is returned. When none works,
the failure of the configuration that got furthest along the path is reported.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from twinfit_core.kinematics import closest_representation, within_limits
from twinfit_core.pathwise import metrics
from twinfit_core.pathwise.evaluators import CollisionEvaluator, branch_edges, step_limit
from twinfit_core.pathwise.problem import PathwiseConfig, PathwiseProblem, PathwiseResult, Placement
from twinfit_core.pathwise.samplers import arm_limits, assign_representations, sample_ik, velocity_limits
from twinfit_core.pathwise.solvers import GraphSearchOutcome, LayerEdges, solve, solve_lazy


def kinematic_failure_reason(layer: int, layer_valid: np.ndarray, arm: str = "") -> str:
    prefix = f"{arm} arm " if arm else ""
    if not layer_valid.any():
        return f"{prefix}unreachable at layer {layer}"
    return f"{prefix}joint jump at layer {layer}"


def solve_single_cpw(problem: PathwiseProblem, placement: Placement, config: PathwiseConfig,
                     world: Any | None = None) -> PathwiseResult:
    t0 = time.perf_counter()
    cell = problem.cell
    path = problem.relative_path
    p1 = placement.static_pose
    p2 = p1 @ path  # (L, 4, 4)
    base_metrics: dict[str, Any] = {"waypoints": int(path.shape[0])}
    # cheapest test first: R1 at the placement and R2 at the start, before the whole path's IK
    (_, start1), (_, start2) = sample_ik(cell, [("left", p1[None], problem.left_grasp),
                                                ("right", p2[:1], problem.right_grasp)])
    if not start1[0].any():
        return PathwiseResult.failure("static arm cannot reach the placement (unreachable at layer 0)", 0,
                                      base_metrics)
    if not start2[0].any():
        return PathwiseResult.failure(kinematic_failure_reason(0, start2[0]), 0, base_metrics)
    (sol1, valid1), (sol2, valid2) = sample_ik(cell, [("left", p1[None], problem.left_grasp),
                                                     ("right", p2, problem.right_grasp)])
    if not valid1[0].any():
        return PathwiseResult.failure("static arm cannot reach the placement (unreachable at layer 0)", 0,
                                      base_metrics)
    D = metrics.deviation_radius_m(problem, p2, "right") if config.deviation_tolerance_m else None
    delta = step_limit(config, D)
    edges = branch_edges(sol2, valid2, delta, config.joint_norm)
    kin = solve(config.objective, valid2, edges.cost, edges.max_move)
    if not kin.success:
        k = int(kin.failed_layer or 0)
        return PathwiseResult.failure(kinematic_failure_reason(k, valid2[k]), k, base_metrics)

    limits = arm_limits(cell)
    collisions = CollisionEvaluator(world, config.check_collisions)
    candidates = [closest_representation(sol1[0, b], np.zeros(6), limits) for b in np.flatnonzero(valid1[0])]
    candidates = [c for c in candidates if bool(within_limits(c, limits))]
    best: tuple[GraphSearchOutcome, np.ndarray] | None = None
    last_fail: GraphSearchOutcome | None = None
    iterations = 0
    for q1 in candidates:

        def configs(layers: np.ndarray, nodes: np.ndarray, q1: np.ndarray = q1) -> np.ndarray:
            q2 = sol2[layers, nodes]
            return np.concatenate([np.broadcast_to(q1, q2.shape), q2], axis=1)

        def assign(q: np.ndarray, q1: np.ndarray = q1) -> tuple[np.ndarray | None, int | None]:
            right, bad = assign_representations(q[:, 6:], limits)
            if right is None:
                return None, bad
            return np.concatenate([np.broadcast_to(q1, right.shape), right], axis=1), None

        out = solve_lazy(config.objective, valid2.copy(), LayerEdges.from_arrays(edges.cost, edges.max_move),
                         configs, assign, collisions)
        iterations += out.iterations
        if out.joint_path is None:
            if last_fail is None or int(out.failed_layer or 0) > int(last_fail.failed_layer or 0):
                last_fail = out  # report the R1 configuration that got furthest
            continue
        if best is None or out.solution.value < best[0].solution.value:
            best = (out, q1)
        if out.solution.value <= kin.value:
            break
    base_metrics.update(iterations=iterations, states_checked=collisions.states_checked,
                        edges_checked=collisions.edges_checked, joint_step_limit_rad=delta)
    if best is None:
        if last_fail is None:
            return PathwiseResult.failure("static arm: no in-limit configuration at the placement", 0, base_metrics)
        k = int(last_fail.failed_layer or 0)
        base_metrics["seconds"] = time.perf_counter() - t0
        base_metrics.update(collisions.failure_metrics(last_fail.reason))
        return PathwiseResult.failure(f"{last_fail.reason} at layer {k}", k, base_metrics)
    out, _ = best
    joint_path = out.joint_path
    assert joint_path is not None
    m = dict(base_metrics)
    m.update(metrics.path_metrics(problem, joint_path, velocity_limits(cell), config.joint_norm,
                                  config.path_error_points, config.path_error_samples))
    m.update(objective_value=out.solution.value, seconds=time.perf_counter() - t0)
    return PathwiseResult(success=True, reason="", failed_layer=None, joint_path=joint_path,
                          static_poses=np.broadcast_to(p1, p2.shape).copy(), moving_poses=p2, metrics=m)
