"""Pair motion: the held pair's world motion chosen at every step, not only the share of it.

Only the relative pose ``p1^-1 p2`` is prescribed along the path; where the pair is in the cell is
free. GPW-IK and the cumulative split move both parts along the relative motion itself (a 1-D
family per step). Here B1's body motion ``xi`` of every step is a free 6-D twist, B2 following so
that ``p1^-1 p2 = q_i`` holds exactly. To first order the joint moves of the step are
``dq1 = A1 xi`` and ``dq2 = A2 (Ad(q_{i-1}^-1) xi + dq_rel)`` (``A`` the inverse part Jacobians),
and the step's makespan ``max(|dq1|, |dq2|)_inf`` is convex in ``xi``: :func:`minimax_twists`
solves all steps' problems at once (a p-norm continuation of the L-inf norm, batched Newton). The
twists are chained into exact part poses and solved by closed-form IK on each arm's branch, and
the Jacobians are re-taken at the new configurations (:func:`pair_motion_path`, a fixed point that
keeps the best path found).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from twinfit_core import se3
from twinfit_core.cell.config import CellConfig
from twinfit_core.pathwise.metrics import makespan_rad
from twinfit_core.pathwise.samplers import part_poses, sample_ik, wrapped_difference

JACOBIAN_STEP_RAD = 1e-6
P_SCHEDULE = (4.0, 8.0, 16.0, 32.0, 64.0)
"""p-norms that approach the L-inf norm of the joint moves; at p = 64 the max is within 1/64 of
its logarithm's spread, finer than the joint steps' own rounding matters for the makespan."""
NEWTON_STEPS = 3
BRANCH_JUMP_RAD = 0.5
"""A step of one branch larger than this is a branch change (at a singularity), not a motion."""
STEP_FRACTIONS = (1.0, 0.5, 0.25)
"""How far a round moves from the best twists towards the new optimum: the linearization holds
near the configurations it was taken at, so a step that raises the makespan is halved."""
BLEND_SHARES = (0.75, 0.5, 0.25)
"""Shares of the optimized twists (the rest the start's) tried when every candidate is refused."""


def body_twists(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Twists ``(t, w)`` of ``D = P^-1 Q`` (``(..., 4, 4)`` each): its translation and rotation vector,
    so that :func:`twist_exp` gives ``D`` back exactly (to first order a body twist)."""
    D = se3.inverse(P) @ Q
    return np.concatenate([D[..., :3, 3], se3.log_so3(D[..., :3, :3])], axis=-1)


def twist_exp(xi: np.ndarray) -> np.ndarray:
    """The transform ``(..., 4, 4)`` of twists ``(t, w)`` (``(..., 6)``): rotation ``exp(w)``, translation ``t``."""
    T = np.broadcast_to(np.eye(4), (*xi.shape[:-1], 4, 4)).copy()
    T[..., :3, :3] = se3.exp_so3(xi[..., 3:])
    T[..., :3, 3] = xi[..., :3]
    return T


def adjoint(T: np.ndarray) -> np.ndarray:
    """Adjoint ``(..., 6, 6)`` of transforms ``(..., 4, 4)`` acting on twists ``(v, w)``."""
    R, p = T[..., :3, :3], T[..., :3, 3]
    A = np.zeros((*T.shape[:-2], 6, 6))
    A[..., :3, :3] = R
    A[..., :3, 3:] = se3.skew(p) @ R
    A[..., 3:, 3:] = R
    return A


def inverse_part_jacobians(cell: CellConfig, arm: str, q: np.ndarray, grasp: np.ndarray) -> np.ndarray:
    """``(L, 6, 6)`` joint moves per unit body twist of the held part at ``q (L, 6)`` (pseudo-inverse,
    so a singular configuration gives large but finite moves)."""
    h = JACOBIAN_STEP_RAD
    P = part_poses(cell, arm, q, grasp)
    Qs = part_poses(cell, arm, q[:, None, :] + h * np.eye(6)[None], grasp)
    J = np.swapaxes(body_twists(P[:, None], Qs), -1, -2) / h
    return np.linalg.pinv(J, rcond=1e-9)


def minimax_twists(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``xi (L, 6)`` approximately minimizing ``max_i |A xi + b|_i`` per step (``A (L, R, 6)``, ``b (L, R)``)."""
    AtA = np.einsum("lri,lrj->lij", A, A)
    xi = -np.linalg.solve(AtA + 1e-15 * np.eye(6), np.einsum("lri,lr->li", A, b)[..., None])[..., 0]

    def value(x: np.ndarray, p: float, s: np.ndarray) -> np.ndarray:
        r = np.abs(np.einsum("lri,li->lr", A, x) + b) / s[:, None]
        return (r ** p).sum(axis=1)

    for p in P_SCHEDULE:
        for _ in range(NEWTON_STEPS):
            r = np.einsum("lri,li->lr", A, xi) + b
            s = np.maximum(np.abs(r).max(axis=1), 1e-300)
            z = r / s[:, None]
            g = np.einsum("lr,lri->li", p * np.sign(z) * np.abs(z) ** (p - 1.0), A) / s[:, None]
            H = np.einsum("lr,lri,lrj->lij", p * (p - 1.0) * np.abs(z) ** (p - 2.0), A, A) / (s ** 2)[:, None, None]
            d = -np.linalg.solve(H + 1e-12 * np.eye(6) * np.trace(H, axis1=1, axis2=2)[:, None, None] / 6.0,
                                 g[..., None])[..., 0]
            best, f_best = xi, value(xi, p, s)
            for alpha in (1.0, 0.5, 0.25, 0.125):
                cand = xi + alpha * d
                f = value(cand, p, s)
                take = f < f_best
                best = np.where(take[:, None], cand, best)
                f_best = np.where(take, f, f_best)
            xi = best
    return xi


def chained_poses(start: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """``(L, 4, 4)``: ``start`` followed by ``start exp(xi_1) ... exp(xi_k)`` (``xi (L-1, 6)``)."""
    steps = twist_exp(xi)
    out = np.empty((xi.shape[0] + 1, 4, 4))
    out[0] = start
    for k in range(xi.shape[0]):
        out[k + 1] = out[k] @ steps[k]
    return out


def follow_branch(solutions: np.ndarray, valid: np.ndarray, start: np.ndarray) -> np.ndarray | None:
    """Unwrapped joint path ``(L, 6)`` from ``start`` through the IK solutions ``(L, 8, 6)`` of the
    branch nearest ``start`` (a branch index means the same along a continuous path); where that
    branch is invalid or jumps, the nearest valid solution of every layer. None where a layer has none."""
    first = np.abs(wrapped_difference(start[None], solutions[0])).max(axis=1)
    branch = int(np.argmin(np.where(valid[0], first, np.inf)))
    if valid[:, branch].all():
        d = wrapped_difference(solutions[:-1, branch], solutions[1:, branch])
        if np.abs(d).max() <= BRANCH_JUMP_RAD and first[branch] <= BRANCH_JUMP_RAD:
            out = np.empty((solutions.shape[0], 6))
            out[0] = start
            out[1:] = start + np.cumsum(d, axis=0) + wrapped_difference(start, solutions[0, branch])
            return out
    out = np.empty((solutions.shape[0], 6))
    out[0] = start
    for k in range(1, solutions.shape[0]):
        d = wrapped_difference(out[k - 1][None], solutions[k])
        size = np.where(valid[k], np.abs(d).max(axis=1), np.inf)
        j = int(np.argmin(size))
        if not np.isfinite(size[j]):
            return None
        out[k] = out[k - 1] + d[j]
    return out


def optimal_twists(cell: CellConfig, relative_path: np.ndarray, grasps: tuple[np.ndarray, np.ndarray],
                   joint_path: np.ndarray) -> np.ndarray:
    """B1's body twists ``(L-1, 6)`` that minimize each step's makespan at ``joint_path``'s
    configurations (to first order)."""
    g1, g2 = grasps
    q = np.asarray(relative_path, dtype=float)
    A1 = inverse_part_jacobians(cell, "left", joint_path[:-1, :6], g1)
    A2 = inverse_part_jacobians(cell, "right", joint_path[:-1, 6:], g2)
    rel_step = body_twists(q[:-1], q[1:])
    A = np.concatenate([A1, A2 @ adjoint(se3.inverse(q[:-1]))], axis=1)
    b = np.concatenate([np.zeros((q.shape[0] - 1, 6)), np.einsum("lij,lj->li", A2, rel_step)], axis=1)
    return minimax_twists(A, b)


def path_twists(cell: CellConfig, joint_path: np.ndarray, grasp: np.ndarray) -> np.ndarray:
    """B1's body twists ``(L-1, 6)`` along ``joint_path`` (its left arm)."""
    p1 = part_poses(cell, "left", joint_path[:, :6], grasp)
    return body_twists(p1[:-1], p1[1:])


def path_of_twists(cell: CellConfig, relative_path: np.ndarray, grasps: tuple[np.ndarray, np.ndarray],
                   start: np.ndarray, xi: np.ndarray) -> np.ndarray | None:
    """The exact joint path ``(L, 12)`` from ``start (12,)`` when B1 moves by ``xi`` and B2 follows
    the relative path; None where an arm has no IK solution."""
    g1, g2 = grasps
    p1 = chained_poses(part_poses(cell, "left", start[:6], g1), xi)
    (s1, v1), (s2, v2) = sample_ik(cell, [("left", p1, g1), ("right", p1 @ np.asarray(relative_path), g2)])
    left = follow_branch(s1, v1, start[:6])
    right = follow_branch(s2, v2, start[6:])
    if left is None or right is None:
        return None
    return np.concatenate([left, right], axis=1)


def improve_pair_motion(cell: CellConfig, relative_path: np.ndarray, grasps: tuple[np.ndarray, np.ndarray],
                        joint_path: np.ndarray, acceptable: Callable[[np.ndarray], bool], *, rounds: int,
                        deadline: float) -> tuple[np.ndarray | None, int]:
    """A path with a smaller makespan than ``joint_path`` that is ``acceptable`` (limits, delta,
    collisions), or None; and the number of rounds done.

    Every round takes the optimal twists at the best path so far and moves towards them as far as
    the makespan keeps falling (full step, then halves); the candidates are then tried best first,
    and when all are refused, blends of the best one with the start's twists (nearer the start's
    world motion, which is acceptable).
    """
    q = np.asarray(relative_path, dtype=float)
    start = joint_path[0]
    base = path_twists(cell, joint_path, grasps[0])
    best_xi, best_path, best_value = base, joint_path, makespan_rad(joint_path)
    accepted: list[tuple[float, np.ndarray, np.ndarray]] = []
    done = 0
    while done < rounds and time.perf_counter() < deadline:
        done += 1
        target = optimal_twists(cell, q, grasps, best_path)
        for step in STEP_FRACTIONS:
            xi = best_xi + step * (target - best_xi)
            path = path_of_twists(cell, q, grasps, start, xi)
            if path is not None and makespan_rad(path) < best_value - 1e-12:
                best_xi, best_path, best_value = xi, path, makespan_rad(path)
                accepted.append((best_value, xi, path))
                break
        else:
            break
    for _value, _xi, path in sorted(accepted, key=lambda a: a[0]):
        if time.perf_counter() > deadline:
            return None, done
        if acceptable(path):
            return path, done
    if accepted:
        xi = accepted[-1][1]
        for share in BLEND_SHARES:
            if time.perf_counter() > deadline:
                break
            path = path_of_twists(cell, q, grasps, start, share * xi + (1.0 - share) * base)
            if path is not None and makespan_rad(path) < makespan_rad(joint_path) - 1e-12 and acceptable(path):
                return path, done
    return None, done
