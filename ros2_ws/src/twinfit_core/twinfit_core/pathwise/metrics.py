"""Metrics of a dual-arm joint path (one module, used by the algorithms, the search and the benchmarks).

- :func:`makespan_deg`: sum over segments of the largest joint rotation of either arm, in degrees
  (the paper's measure: time at a constant maximal joint speed).
- :func:`makespan_s`: sum over segments of ``max_j |dq_j| / v_j`` (each segment at the velocity
  limit of its slowest joint, joint-linear motion).
- :func:`path_error_m`: how far B2's surface strays from the desired relative path while the arms
  move joint-linearly between the waypoints. Defined as the one-sided Hausdorff distance from the
  realized to the desired trajectory, point by point:

  * realized: for segment ``i`` and ``s = k/K`` (``k = 0..K``, ``K = samples_per_segment``), the
    joints ``q(s) = q_i + s (q_{i+1} - q_i)`` give ``Q(s) = p1(s)^-1 p2(s)`` (FK of both arms) and a
    surface point ``x`` of B2 (its frame) is at ``Q(s) x`` in B1's frame;
  * desired: the same point at ``q_des(s) x`` with ``q_des(s) = se3.interpolate(q_i, q_{i+1}, s)``
    (lerp + slerp), sampled at the same ``K`` sub-steps per segment and joined into a polyline;
  * the error is the largest distance from a realized sample to the desired polyline *of the same
    point*; the nearest polyline piece is searched in segments ``i-1, i, i+1`` (an upper bound of the
    distance to the whole polyline, equal to it unless the path comes back near itself).

- :func:`path_error_bound_m`: the joint-space bound of the same error: a joint move ``dq`` moves a
  point at distance ``r_j`` from axis ``j`` by at most ``sum_j r_j |dq_j|``; both segment ends are
  exact, so a point is at most half that from the desired path:
  ``max_i (D1 |dq1_i|_1 + D2 |dq2_i|_1) / 2`` with ``D_arm`` the largest distance of a B2 point from
  the origins of that arm's joint frames at the segment's two ends (first-order, as in the paper).
- :func:`success_rate`: valid placements / trials.
"""

from __future__ import annotations

import numpy as np

from twinfit_core import se3
from twinfit_core.kinematics import fk_frames
from twinfit_core.pathwise.problem import PathwiseProblem
from twinfit_core.pathwise.samplers import part_poses

NO_MESH_CUBE_M = 0.1
"""Without a mesh of B2, its points are the corners of a cube of this edge centred on B2's origin."""


def _joint_path(joint_path: np.ndarray) -> np.ndarray:
    q = np.asarray(joint_path, dtype=float)
    if q.ndim != 2 or q.shape[1] != 12 or q.shape[0] < 1:
        raise ValueError(f"joint_path must have shape (L, 12), got {q.shape}")
    return q


def joint_steps(joint_path: np.ndarray) -> np.ndarray:
    """(L-1, 12) absolute joint moves per segment."""
    q = _joint_path(joint_path)
    return np.abs(np.diff(q, axis=0))


def makespan_rad(joint_path: np.ndarray) -> float:
    s = joint_steps(joint_path)
    return float(s.max(axis=1).sum()) if s.shape[0] else 0.0


def makespan_deg(joint_path: np.ndarray) -> float:
    """Sum over segments of the largest joint rotation of either arm (degrees)."""
    return float(np.rad2deg(makespan_rad(joint_path)))


def makespan_s(joint_path: np.ndarray, velocity_limits: np.ndarray) -> float:
    """Sum over segments of the slowest joint's time ``max_j |dq_j| / v_j`` (``v`` (6,) or (12,))."""
    v = np.asarray(velocity_limits, dtype=float).reshape(-1)
    if v.shape == (6,):
        v = np.concatenate([v, v])
    if v.shape != (12,) or np.any(v <= 0):
        raise ValueError("velocity_limits must be 6 or 12 positive numbers (rad/s)")
    s = joint_steps(joint_path)
    return float((s / v).max(axis=1).sum()) if s.shape[0] else 0.0


def max_joint_step_rad(joint_path: np.ndarray, norm: str = "max") -> float:
    """Largest per-arm joint step of the path in ``norm`` ("max" or "l1")."""
    s = joint_steps(joint_path)
    if not s.shape[0]:
        return 0.0
    per_arm = s.reshape(-1, 2, 6)
    d = per_arm.max(axis=2) if norm == "max" else per_arm.sum(axis=2)
    return float(d.max())


def success_rate(valid: int, trials: int) -> float:
    """``valid / trials`` (0 when nothing was tried)."""
    if trials < 0 or valid < 0 or valid > trials:
        raise ValueError(f"need 0 <= valid <= trials, got valid={valid}, trials={trials}")
    return float(valid) / float(trials) if trials else 0.0


def surface_points(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """``count`` points on a triangle mesh, area-weighted, deterministic for a seed."""
    V = np.asarray(vertices, dtype=float)
    F = np.asarray(faces, dtype=np.intp)
    if count <= 0 or F.size == 0:
        return np.zeros((0, 3))
    tri = V[F]  # (T, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = area.sum()
    rng = np.random.default_rng(seed)
    prob = area / total if total > 0 else np.full(len(F), 1.0 / len(F))
    pick = rng.choice(len(F), size=count, p=prob)
    u, v = rng.uniform(size=(2, count))
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    t = tri[pick]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def moving_part_points(problem: PathwiseProblem, count: int = 16, seed: int = 0) -> np.ndarray:
    """Sample points of B2 in its own frame (the cube corners when there is no mesh).

    Computed once per ``(problem, count, seed)`` (kept in ``problem.memo``); returns a copy."""
    key = ("moving_part_points", int(count), int(seed))
    if key not in problem.memo:
        pts = None
        if problem.moving_part is not None and count > 0:
            pts = surface_points(problem.moving_part[0], problem.moving_part[1], count, seed)
        if pts is None or not pts.shape[0]:
            h = NO_MESH_CUBE_M / 2
            pts = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)])
        problem.memo[key] = pts
    return problem.memo[key].copy()


def _desired_polyline(problem: PathwiseProblem, pts: np.ndarray, K: int) -> tuple[np.ndarray, ...]:
    """``(seg_a, seg_b, at_waypoints)`` of :func:`path_error_m`: the desired polyline pieces of every
    point ``(n_seg * K, P, 3)`` and the points at the waypoints ``(L, P, 3)``. They depend on the
    relative path only, not on the placement: computed once per ``(problem, points, K)``."""
    pts = np.ascontiguousarray(pts, dtype=float)
    key = ("desired_polyline", int(K), pts.shape, pts.tobytes())
    if key not in problem.memo:
        if len(problem.memo) > 16:  # different point sets each call: do not grow without bound
            for k in [k for k in problem.memo if k[0] == "desired_polyline"]:
                del problem.memo[k]
        path = problem.relative_path
        n_seg = path.shape[0] - 1
        s = np.arange(K + 1) / K
        # desired polyline vertices: (n_seg, K+1, P, 3), consecutive segments share their ends
        q_des = se3.interpolate(path[:-1, None], path[1:, None], np.broadcast_to(s, (n_seg, K + 1)))
        desired = se3.transform_points(q_des, pts)
        seg_a = desired[:, :-1].reshape(n_seg * K, *desired.shape[2:])
        seg_b = desired[:, 1:].reshape(n_seg * K, *desired.shape[2:])
        problem.memo[key] = (seg_a, seg_b, se3.transform_points(path, pts))
    return problem.memo[key]


def realized_relative_poses(problem: PathwiseProblem, joint_path: np.ndarray,
                            samples_per_segment: int = 4, interior: bool = False) -> np.ndarray:
    """``Q = p1^-1 p2`` at ``s = k/K``, ``k = 0..K`` of every segment: ``(L-1, K+1, 4, 4)``
    (``interior``: only ``k = 1..K-1``, ``(L-1, K-1, 4, 4)``, the same values)."""
    q = _joint_path(joint_path)
    K = int(samples_per_segment)
    s = np.arange(1, K) / K if interior else np.arange(K + 1) / K
    qs = q[:-1, None, :] + s[None, :, None] * (q[1:, None, :] - q[:-1, None, :])  # (L-1, K+1, 12)
    p1 = part_poses(problem.cell, "left", qs[..., :6], problem.left_grasp)
    p2 = part_poses(problem.cell, "right", qs[..., 6:], problem.right_grasp)
    return se3.inverse(p1) @ p2


def _point_polyline_distance(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points ``x (..., 1, P, 3)`` to segments ``a, b (..., M, P, 3)``, min over M."""
    ab = b - a
    denom = np.einsum("...i,...i->...", ab, ab)
    t = np.einsum("...i,...i->...", x - a, ab) / np.where(denom > 0, denom, 1.0)
    t = np.clip(t, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.linalg.norm(x - closest, axis=-1).min(axis=-2)


def path_error_m(problem: PathwiseProblem, joint_path: np.ndarray, samples_per_segment: int = 4,
                 surface_points: np.ndarray | None = None, chunk: int = 128) -> float:
    """One-sided Hausdorff distance (m) from B2's realized to its desired relative trajectory."""
    q = _joint_path(joint_path)
    path = problem.relative_path
    if path.shape[0] != q.shape[0]:
        raise ValueError(f"joint_path has {q.shape[0]} waypoints, the relative path {path.shape[0]}")
    pts = moving_part_points(problem) if surface_points is None else np.asarray(surface_points, dtype=float)
    n_seg = q.shape[0] - 1
    if n_seg == 0:
        Q = se3.inverse(part_poses(problem.cell, "left", q[:, :6], problem.left_grasp)) @ part_poses(
            problem.cell, "right", q[:, 6:], problem.right_grasp)
        return float(np.linalg.norm(se3.transform_points(Q, pts) - se3.transform_points(path, pts), axis=-1).max())
    K = int(samples_per_segment)
    seg_a, seg_b, desired_ends = _desired_polyline(problem, pts, K)
    # the waypoints themselves (s = 0 of every segment and the last pose)
    ends = se3.transform_points(se3.inverse(part_poses(problem.cell, "left", q[:, :6], problem.left_grasp))
                                @ part_poses(problem.cell, "right", q[:, 6:], problem.right_grasp), pts)
    worst = float(np.linalg.norm(ends - desired_ends, axis=-1).max())
    for start in range(0, n_seg, chunk):
        stop = min(n_seg, start + chunk)
        # interior samples only: both ends of a segment are exact IK solutions of the waypoints
        real = se3.transform_points(realized_relative_poses(problem, q[start:stop + 1], K, interior=True), pts)
        idx = np.arange(start, stop)
        # polyline pieces of the same segment plus one on each side: (c, K + 2)
        window = np.clip(idx[:, None] * K + np.arange(-1, K + 1)[None, :], 0, n_seg * K - 1)
        a = seg_a[window]  # (c, 3K, P, 3)
        b = seg_b[window]
        if K < 2:
            continue
        d = _point_polyline_distance(real[:, :, None], a[:, None], b[:, None])  # (c, K-1, P)
        worst = max(worst, float(d.max()))
    return worst


def _arm_radius(points_world: np.ndarray, frames: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Largest distance of points ``(..., P, 3)`` from the joint-frame origins ``(..., 7, 4, 4)``."""
    origins = se3.transform_points(base, np.zeros((1, 3)))[0] + np.einsum(
        "ij,...kj->...ki", base[:3, :3], frames[..., :6, :3, 3])  # (..., 6, 3) joint frame origins (world)
    d = np.linalg.norm(points_world[..., None, :, :] - origins[..., :, None, :], axis=-1)
    return d.max(axis=(-2, -1))


def path_error_bound_m(problem: PathwiseProblem, joint_path: np.ndarray,
                       surface_points: np.ndarray | None = None) -> float:
    """Joint-space bound ``max_i (D1 |dq1_i|_1 + D2 |dq2_i|_1) / 2`` of :func:`path_error_m` (m)."""
    q = _joint_path(joint_path)
    if q.shape[0] < 2:
        return 0.0
    pts = moving_part_points(problem) if surface_points is None else np.asarray(surface_points, dtype=float)
    p2 = part_poses(problem.cell, "right", q[:, 6:], problem.right_grasp)
    world_pts = se3.transform_points(p2, pts)  # (L, P, 3)
    radius = []
    for arm, sl in (("left", slice(0, 6)), ("right", slice(6, 12))):
        frames = fk_frames(q[:, sl], problem.arm_params)
        r = _arm_radius(world_pts, frames, problem.cell.arm(arm).base_pose)  # (L,)
        radius.append(np.maximum(r[:-1], r[1:]))
    steps = joint_steps(q)
    move = radius[0] * steps[:, :6].sum(axis=1) + radius[1] * steps[:, 6:].sum(axis=1)
    return float(move.max() / 2.0)


def deviation_radius_m(problem: PathwiseProblem, moving_poses: np.ndarray, arm: str = "right",
                       points: np.ndarray | None = None) -> float:
    """D of the paper: largest distance of a B2 point from ``arm``'s base over the given world poses."""
    pts = moving_part_points(problem) if points is None else np.asarray(points, dtype=float)
    world = se3.transform_points(np.asarray(moving_poses, dtype=float), pts)
    origin = problem.cell.arm(arm).base_pose[:3, 3]
    return float(np.linalg.norm(world - origin, axis=-1).max())


def path_metrics(problem: PathwiseProblem, joint_path: np.ndarray, velocity: np.ndarray, norm: str = "max",
                 points: int = 16, samples_per_segment: int = 4) -> dict[str, float]:
    """The standard metrics of a successful result (``path_error_*`` skipped when ``points == 0``)."""
    out = {
        "makespan_deg": makespan_deg(joint_path),
        "makespan_s": makespan_s(joint_path, velocity),
        "max_joint_step_rad": max_joint_step_rad(joint_path, norm),
        "waypoints": int(np.asarray(joint_path).shape[0]),
    }
    if points > 0:
        pts = moving_part_points(problem, points)
        out["path_error_m"] = path_error_m(problem, joint_path, samples_per_segment, pts)
        out["path_error_bound_m"] = path_error_bound_m(problem, joint_path, pts)
    return out
