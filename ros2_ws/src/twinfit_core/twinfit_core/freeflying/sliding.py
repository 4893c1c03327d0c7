"""Sliding along contact and retracting out of penetration (the TR-RRT local moves).

Twist convention of the planner (``xi = (v, w)``, shape ``(..., 6)``): both parts of the
twist are expressed in the STATIC part's frame (the frame of relative poses ``q``), and the
rotation ``w`` (rotation vector, rad) turns the moving part about its own reference point
``c`` (``center``: a point of the moving part, in its mesh frame, normally its centroid).
A material point at ``p`` (static frame) moves with ``v + w x (p - c_w)`` where
``c_w = R c + t``; :func:`apply_twist` applies a twist exactly (``c_w`` moves by ``v``).
The planner works with *scaled* twists ``(v, rho * w)`` so that both halves are lengths
(``rho`` is the characteristic radius of the moving part); the Euclidean norm of a scaled
twist is the step size ``eta`` of the issue.

A contact (point ``p``, normal ``n`` pointing where moving the moving part increases the
distance) constrains a twist linearly: ``n . (v + w x (p - c_w)) >= 0``, i.e.
``a . xi_scaled >= 0`` with ``a = (n, ((p - c_w) x n) / rho)`` (the contact's screw).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core import se3
from twinfit_core.freeflying import kernels
from twinfit_core.freeflying.kmeans import cluster_by_silhouette

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TwistFrame:
    """Where rotations of the moving part pivot (``center``, mesh frame) and how they weigh."""

    center: FloatArray  # (3,)
    rho: float  # characteristic radius (length per radian)

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", np.asarray(self.center, dtype=float).reshape(3))

    def world_center(self, q: ArrayLike) -> FloatArray:
        q = np.asarray(q, dtype=float)
        return np.einsum("...ij,j->...i", q[..., :3, :3], self.center) + q[..., :3, 3]

    def scale(self, xi: ArrayLike) -> FloatArray:
        """Physical twist ``(v, w)`` -> scaled ``(v, rho w)``."""
        xi = np.array(xi, dtype=float)
        xi[..., 3:] *= self.rho
        return xi

    def unscale(self, xs: ArrayLike) -> FloatArray:
        xs = np.array(xs, dtype=float)
        xs[..., 3:] /= self.rho
        return xs


def apply_twist(q: ArrayLike, xi: ArrayLike, frame: TwistFrame) -> FloatArray:
    """Moves poses ``q (..., 4, 4)`` by physical twists ``xi (..., 6)`` (see module doc)."""
    q = np.asarray(q, dtype=float)
    xi = np.asarray(xi, dtype=float)
    if q.shape == (4, 4) and xi.shape == (6,) and kernels.available():
        return apply_scaled_twist(q, xi, frame, rho=1.0)  # dividing by 1 is exact: the same pose
    Rw = se3.exp_so3(xi[..., 3:])
    R = q[..., :3, :3]
    cw = frame.world_center(q)
    rot = Rw @ R
    trans = np.einsum("...ij,...j->...i", Rw, q[..., :3, 3] - cw) + cw + xi[..., :3]
    return se3.make(rot, trans)


def apply_scaled_twist(q: FloatArray, xs: FloatArray, frame: TwistFrame, rho: float | None = None) -> FloatArray:
    """``apply_twist(q, frame.unscale(xs), frame)`` of one pose ``(4, 4)`` and scaled twist ``(6,)``:
    the search's step, by the compiled loop when there is one (the same values to rounding)."""
    rho = frame.rho if rho is None else rho
    if kernels.available():
        out = np.empty((4, 4))
        kernels.apply_scaled_twist_into(q, np.asarray(xs, dtype=float), frame.center, float(rho), out)
        return out
    xi = np.array(xs, dtype=float)
    xi[3:] /= rho
    return apply_twist(q, xi, frame)


def twist_between(q0: ArrayLike, q1: ArrayLike, frame: TwistFrame) -> FloatArray:
    """The physical twist with ``apply_twist(q0, xi) == q1``: centre displacement and rotation vector."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    if q0.shape == q1.shape == (4, 4) and kernels.available():
        parts = np.empty(8)
        kernels.twist_parts(q0, q1, frame.center, parts)
        if parts[7] == parts[7]:  # else degenerate: the numpy form raises as it did
            x, y, z, w, s = (float(v) for v in parts[3:])
            # se3._quat_to_rotvec_one from here on: numpy's arctan kept
            angle = 2.0 * float(np.arctan2(np.float64(s), np.float64(w)))
            scale = 2.0 if s < 1e-12 else angle / s
            return np.array([parts[0], parts[1], parts[2], x * scale, y * scale, z * scale])
    w = se3.log_so3(q1[..., :3, :3] @ np.swapaxes(q0[..., :3, :3], -1, -2))
    v = frame.world_center(q1) - frame.world_center(q0)
    return np.concatenate([v, w], axis=-1)


def pose_distance(q0: ArrayLike, q1: ArrayLike, frame: TwistFrame) -> FloatArray:
    """Weighted SE(3) distance ``|delta c| + rho * angle`` (broadcasts)."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    if q0.shape == q1.shape == (4, 4):
        return _pose_distance_one(q0, q1, frame)
    dc = np.linalg.norm(frame.world_center(q1) - frame.world_center(q0), axis=-1)
    rel = np.swapaxes(q0[..., :3, :3], -1, -2) @ q1[..., :3, :3]
    return dc + frame.rho * se3.rotation_angle(rel)


def _pose_distance_one(q0: FloatArray, q1: FloatArray, frame: TwistFrame) -> np.float64:
    """:func:`pose_distance` of two poses: the same operations, the norm and sums on floats
    (the same values to rounding), without the batch handling (the search asks ~100 of these per iteration);
    by the compiled loop up to numpy's arctan when there is one."""
    if kernels.available():
        parts = np.empty(3)
        kernels.pose_distance_parts(q0, q1, frame.center, parts)
        if parts[1] == parts[1]:  # not NaN (a degenerate rotation raises below, as it did)
            angle = float(np.float64(2.0 * np.arctan2(float(parts[1]), float(parts[2]))))
            return np.float64(float(parts[0]) + frame.rho * angle)
    x, y, z = (float(v) for v in frame.world_center(q1) - frame.world_center(q0))
    dc = math.sqrt(x * x + y * y + z * z)
    return np.float64(dc + frame.rho * float(se3.rotation_angle(q0[:3, :3].T @ q1[:3, :3])))


def contact_screws(points: ArrayLike, normals: ArrayLike, q: ArrayLike, frame: TwistFrame) -> FloatArray:
    """Scaled constraint rows ``a (K, 6)``: a twist is admissible when ``a . xi_scaled >= 0``."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    n = np.asarray(normals, dtype=float).reshape(-1, 3)
    r = p - frame.world_center(q)
    return np.concatenate([n, np.cross(r, n) / frame.rho], axis=1)


def cluster_constraints(rows: FloatArray, distances: FloatArray, rng: np.random.Generator,
                        k_max: int = 6) -> tuple[FloatArray, FloatArray]:
    """Groups contact screws by k-means (k by silhouette) into unit rows and their least distance.

    Returns ``(rows (k, 6), distances (k,))``: each row has the direction of its cluster's
    mean unit screw and the mean length of its raw screws, so ``row . xi_scaled`` still
    approximates the change of that contact's distance. Clustering works on the unit screws
    (the normal plus its moment arm), so two contacts with the same normal on opposite
    sides of the part, which constrain rotation differently, stay apart.
    """
    rows = np.asarray(rows, dtype=float)
    distances = np.asarray(distances, dtype=float)
    if rows.shape[0] == 0:
        return np.zeros((0, 6)), np.zeros(0)
    lengths = np.linalg.norm(rows, axis=1)
    unit = rows / np.maximum(lengths[:, None], 1e-12)
    clustering = cluster_by_silhouette(unit, rng, k_max=k_max)
    out_rows, out_d = [], []
    for j in range(clustering.k):
        members = clustering.labels == j
        if not np.any(members):
            continue
        mean = unit[members].mean(axis=0)
        norm = np.linalg.norm(mean)
        if norm < 1e-9:  # opposite contacts cancelled: keep both extremes
            out_rows.extend(rows[members][:2])
            out_d.extend([distances[members].min()] * min(2, int(members.sum())))
            continue
        out_rows.append(mean / norm * lengths[members].mean())
        out_d.append(distances[members].min())
    return np.asarray(out_rows), np.asarray(out_d)


def project_twist(step: ArrayLike, rows: ArrayLike, tol: float = 1e-12) -> FloatArray:
    """Projects a scaled twist off the contact constraints it violates (Gram–Schmidt).

    Repeatedly adds the most violated row (``a . step < 0``) to an active set,
    orthonormalises the active set (Gram–Schmidt) and removes the step's components
    along it: the result slides tangentially to every active contact. Rows the
    projected step already satisfies stay inactive, so it may still move away from them.
    Returns the zero twist when the active rows span the whole space.
    """
    d = np.asarray(step, dtype=float).copy()
    a = np.asarray(rows, dtype=float).reshape(-1, d.shape[0])
    if d.shape == (6,) and kernels.available():
        out = np.empty_like(d)
        kernels.project_into(d, np.ascontiguousarray(a), float(tol), out)
        return out
    basis: list[FloatArray] = []
    active: set[int] = set()
    x = d
    for _ in range(min(a.shape[0], d.shape[0])):
        viol = a @ x
        viol[list(active)] = np.inf
        i = int(np.argmin(viol))
        if viol[i] >= -tol * max(1.0, float(np.linalg.norm(d))):
            break
        active.add(i)
        e = a[i].copy()
        for b in basis:
            e -= (e @ b) * b
        ne = np.linalg.norm(e)
        if ne > 1e-9:
            basis.append(e / ne)
        x = d.copy()
        for b in basis:
            x -= (x @ b) * b
        if len(basis) >= d.shape[0]:
            return np.zeros_like(d)
    return x


def separating_twist(rows: ArrayLike, required: ArrayLike, iterations: int = 60) -> FloatArray:
    """Least-norm scaled twist with ``rows @ xi >= required`` (projected Gauss–Seidel on the dual)."""
    a = np.asarray(rows, dtype=float)
    norms2 = np.maximum(np.sum(a * a, axis=1), 1e-12)
    if kernels.available():
        xi = np.zeros(a.shape[1])
        kernels.separating_twist_into(np.ascontiguousarray(a), np.asarray(required, dtype=float).reshape(-1),
                                      norms2, iterations, xi)
        return xi
    # Python floats and a list of rows: the same arithmetic as on numpy scalars, less overhead
    b = np.asarray(required, dtype=float).tolist()
    sq = norms2.tolist()
    a_rows = list(a)
    lam = [0.0] * len(a_rows)
    xi = np.zeros(a.shape[1])
    for _ in range(iterations):
        changed = False
        for i, a_i in enumerate(a_rows):
            new = max(0.0, lam[i] + (b[i] - float(a_i @ xi)) / sq[i])
            if new != lam[i]:
                xi += (new - lam[i]) * a_i
                lam[i] = new
                changed = True
        if not changed:  # a fixed point: every further sweep is the same (exactly)
            break
    return xi
