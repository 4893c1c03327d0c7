"""GPW-IK: greedy split of every segment between the two arms by their solo effort.

Per segment ``i -> i+1`` from the current configurations ``(c1, c2)`` and part poses ``(p1, p2)``:

1. ``t1`` = the smallest largest-joint-move with which R1 alone realizes ``q_{i+1}`` (B1 to
   ``p2 @ inv(q_{i+1})``, over R1's IK solutions, each joint on the circle), ``t2`` the same for R2
   (B2 to ``p1 @ q_{i+1}``), whose best solution is ``c2*``;
2. ``x = t2 / (t1 + t2)`` (:func:`gpw_split`); R2 moves the fraction ``1 - x`` of its joint
   displacement toward ``c2*`` (joint-space interpolation); FK gives B2's pose ``p2'``;
3. B1 goes to ``p1' = p2' @ inv(q_{i+1})``, R1 takes its IK solution nearest to ``c1``;
4. the step fails (that start dies) when R1 cannot reach ``p1'`` ("unreachable"), or either arm's
   step exceeds delta ("joint jump"); the configurations of all live starts are collision-checked in
   one batch at 16 evenly spaced steps of the sweep (a colliding start dies: "collision"); joint
   limits are checked on the whole path (representations, see ``samplers``), full collision checks
   lazily on the finished paths, best makespan first.

Predicted segment time ``max(x t1, (1-x) t2) = t1 t2 / (t1 + t2)`` (the ``predicted_makespan_deg``
metric); the reported ``makespan_deg`` is measured on the realized joint path. All valid starting
branch pairs (up to 8 x 8) whose start configuration is collision-free run together as one batch per
segment; the finished paths are probed for collisions at a few layers in one batch, then checked in
full, best makespan first; the first collision-free one is returned. If one arm cannot realize a
segment alone, the other does all of it (x = 0 or 1); a segment with ``t1 = t2 = 0`` has x = 1/2.
With a deviation tolerance epsilon, delta is at most ``epsilon / (D1 + D2)``, the D's estimated at
the single-arm world poses ``p1_0 @ q_i``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.pathwise import metrics
from twinfit_core.pathwise.evaluators import CollisionEvaluator, joint_distance, step_limit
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


def gpw_split(t1: np.ndarray | float, t2: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """``(x, segment_time)``: R1's share ``x = t2 / (t1 + t2)`` and ``t1 t2 / (t1 + t2)``.

    ``t = inf`` means that arm cannot do the segment alone (the other does it all); both 0: x = 1/2.
    """
    t1 = np.asarray(t1, dtype=float)
    t2 = np.asarray(t2, dtype=float)
    total = t1 + t2
    with np.errstate(invalid="ignore", divide="ignore"):
        x = np.where(total > 0, t2 / np.where(np.isfinite(total), total, 1.0), 0.5)
        time_ = np.where(total > 0, t1 * t2 / np.where(np.isfinite(total), total, 1.0), 0.0)
    x = np.where(np.isinf(t1) & np.isfinite(t2), 0.0, x)
    x = np.where(np.isinf(t2) & np.isfinite(t1), 1.0, x)
    time_ = np.where(np.isinf(t1) & np.isfinite(t2), t2, time_)
    time_ = np.where(np.isinf(t2) & np.isfinite(t1), t1, time_)
    both = np.isinf(t1) & np.isinf(t2)
    return np.where(both, np.nan, x), np.where(both, np.inf, time_)


def _nearest(sol: np.ndarray, valid: np.ndarray, current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row: the wrapped step to the valid solution with the smallest largest joint move."""
    d = wrapped_difference(current[:, None, :], sol)  # (S, 8, 6)
    move = np.where(valid, np.abs(d).max(axis=-1), np.inf)
    k = np.argmin(move, axis=1)
    rows = np.arange(sol.shape[0])
    return d[rows, k], move[rows, k]


def solve_gpw(problem: PathwiseProblem, placement: Placement, config: PathwiseConfig,
              world: Any | None = None) -> PathwiseResult:
    t0 = time.perf_counter()
    cell = problem.cell
    q = problem.relative_path
    L = q.shape[0]
    g1, g2 = problem.left_grasp, problem.right_grasp
    base_metrics: dict[str, Any] = {"waypoints": int(L)}
    p1_0 = placement.static_pose
    p2_0 = p1_0 @ q[0]
    (s1, v1), (s2, v2) = sample_ik(cell, [("left", p1_0[None], g1), ("right", p2_0[None], g2)])
    starts = [(a, b) for a in np.flatnonzero(v1[0]) for b in np.flatnonzero(v2[0])]
    if not starts:
        arm = "left" if not v1[0].any() else "right"
        return PathwiseResult.failure(f"{arm} arm unreachable at layer 0", 0, base_metrics)
    if config.deviation_tolerance_m:
        p1s = np.broadcast_to(p1_0, q.shape)
        D = (metrics.deviation_radius_m(problem, p1s @ q, "right")  # both arms move: D1 + D2
             + metrics.deviation_radius_m(problem, p1s @ q, "left"))
    else:
        D = None
    delta = step_limit(config, D)
    th1 = np.stack([s1[0, a] for a, _ in starts])
    th2 = np.stack([s2[0, b] for _, b in starts])
    collisions = CollisionEvaluator(world, config.check_collisions)
    free0 = collisions.states_free(np.concatenate([th1, th2], axis=1))  # a colliding start never succeeds
    if not free0.any():
        base_metrics.update(starts=len(starts), states_checked=collisions.states_checked,
                            **collisions.failure_metrics("collision"))
        return PathwiseResult.failure("collision at layer 0", 0, base_metrics)
    starts = [st for st, ok in zip(starts, free0, strict=True) if ok]
    th1, th2 = th1[free0], th2[free0]
    S = len(starts)
    P1 = np.broadcast_to(p1_0, (S, 4, 4))
    P2 = np.broadcast_to(p2_0, (S, 4, 4))
    history = np.zeros((L, S, 12))
    history[0] = np.concatenate([th1, th2], axis=1)
    predicted = np.zeros(S)
    died_at = np.full(S, -1)
    died_why = [""] * S
    alive = np.arange(S)
    inv_q = se3.inverse(q)
    probe_every = max(1, (L - 1) // 16)  # collision probes of all live starts during the sweep

    def solo_requests(b1: np.ndarray, b2: np.ndarray, k: int) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """IK requests of both solo moves of segment ``k -> k+1`` from part poses ``b1``, ``b2``."""
        return [("left", b2 @ inv_q[k + 1], g1), ("right", b1 @ q[k + 1], g2)]

    # one IK call per segment: R1 for B1's partial pose of this segment together with both solo
    # moves of the next segment (their targets only need the part poses, known before R1's IK)
    solo = sample_ik(cell, solo_requests(P1, P2, 0), wrap_angles(np.concatenate([th1[:, 5], th2[:, 5]]))) \
        if L > 1 else []
    for i in range(L - 1):
        if alive.size == 0:
            break
        c1, c2 = th1[alive], th2[alive]
        (r1, rv1), (r2, rv2) = solo
        _, t1 = _nearest(r1, rv1, c1)
        d2, t2 = _nearest(r2, rv2, c2)
        x, seg_time = gpw_split(t1, t2)
        x = np.where(np.isnan(x), 0.0, x)  # (both arms unable: that start dies below)
        n2 = c2 + (1.0 - x)[:, None] * np.where(np.isfinite(t2)[:, None], d2, 0.0)
        b2 = part_poses(cell, "right", n2, g2)
        b1 = b2 @ inv_q[i + 1]
        requests = [("left", b1, g1)]
        q6 = [c1[:, 5]]
        if i + 1 < L - 1:
            requests += solo_requests(b1, b2, i + 1)
            q6 += [c1[:, 5], n2[:, 5]]
        out = sample_ik(cell, requests, wrap_angles(np.concatenate(q6)))
        r1b, rv1b = out[0]
        d1, m1 = _nearest(r1b, rv1b, c1)
        n1 = c1 + np.where(np.isfinite(m1)[:, None], d1, 0.0)
        unreachable = ~np.isfinite(seg_time) | ~np.isfinite(m1)
        jump = (joint_distance(n1 - c1, config.joint_norm) > delta) | (joint_distance(n2 - c2, config.joint_norm)
                                                                       > delta)
        keep = ~(unreachable | jump)
        if (i + 1) % probe_every == 0 and collisions.active and keep.any():
            # a start whose configuration collides here can never succeed: drop it now
            hit = np.zeros_like(keep)
            hit[keep] = ~collisions.states_free(np.concatenate([n1[keep], n2[keep]], axis=1))
        else:
            hit = np.zeros_like(keep)
        for j in np.flatnonzero(~keep | hit):
            s_ = int(alive[j])
            died_at[s_] = i + 1
            died_why[s_] = "unreachable" if unreachable[j] else "joint jump" if jump[j] else "collision"
        keep &= ~hit
        idx = alive[keep]
        th1[idx], th2[idx] = n1[keep], n2[keep]
        predicted[idx] += seg_time[keep]
        history[i + 1, idx] = np.concatenate([n1[keep], n2[keep]], axis=1)
        alive = idx
        solo = [(sol[keep], val[keep]) for sol, val in out[1:]]
    base_metrics["starts"] = S
    if alive.size == 0:
        s = int(np.argmax(died_at))
        k = int(died_at[s])
        base_metrics["seconds"] = time.perf_counter() - t0
        base_metrics.update(collisions.failure_metrics(died_why[s]))
        return PathwiseResult.failure(f"{died_why[s]} at layer {k}", k, base_metrics)
    limits = arm_limits(cell)
    candidates: list[tuple[float, int, np.ndarray]] = []
    limit_fail = 0
    for s in alive:
        left, b1_ = assign_representations(history[:, s, :6], limits)
        right, b2_ = assign_representations(history[:, s, 6:], limits)
        if left is None or right is None:
            limit_fail = max(limit_fail, min(b for b in (b1_, b2_) if b is not None))
            continue
        jp = np.concatenate([left, right], axis=1)
        candidates.append((metrics.makespan_rad(jp), int(s), jp))
    if not candidates:
        base_metrics["seconds"] = time.perf_counter() - t0
        return PathwiseResult.failure(f"joint limit at layer {limit_fail}", limit_fail, base_metrics)
    candidates.sort(key=lambda c: (c[0], c[1]))
    # probe every finished path at a few layers in one batch, drop those that collide there
    probe = np.unique(np.linspace(0, L - 1, min(L, 9)).round().astype(np.intp))
    pf = collisions.states_free(np.concatenate([jp[probe] for _, _, jp in candidates], axis=0))
    pf = pf.reshape(len(candidates), len(probe))
    first_hit = max([int(probe[np.argmin(f)]) for f in pf if not f.all()], default=0)
    candidates = [c for c, f in zip(candidates, pf, strict=True) if f.all()]
    chosen = None  # first_hit: the furthest any finished start got before its first collision
    for _, s, jp in candidates:
        free = collisions.states_free(jp)
        if free.all():
            efree = collisions.edges_free(jp[:-1], jp[1:], endpoints_free=True)
            if efree.all():
                chosen = (s, jp)
                break
            first_hit = max(first_hit, int(np.argmin(efree)) + 1)
        else:
            first_hit = max(first_hit, int(np.argmin(free)))
    base_metrics.update(states_checked=collisions.states_checked, edges_checked=collisions.edges_checked,
                        joint_step_limit_rad=delta, finished_starts=len(candidates))
    if chosen is None:
        base_metrics["seconds"] = time.perf_counter() - t0
        base_metrics.update(collisions.failure_metrics("collision"))
        return PathwiseResult.failure(f"collision at layer {first_hit}", first_hit, base_metrics)
    s, jp = chosen
    p1_path = part_poses(cell, "left", jp[:, :6], g1)
    p2_path = part_poses(cell, "right", jp[:, 6:], g2)
    m = dict(base_metrics)
    m.update(metrics.path_metrics(problem, jp, velocity_limits(cell), config.joint_norm,
                                  config.path_error_points, config.path_error_samples))
    m.update(predicted_makespan_deg=float(np.rad2deg(predicted[s])), start_branch_left=int(starts[s][0]),
             start_branch_right=int(starts[s][1]),
             seconds=time.perf_counter() - t0)
    return PathwiseResult(success=True, reason="", failed_layer=None, joint_path=jp, static_poses=p1_path,
                          moving_poses=p2_path, metrics=m)
