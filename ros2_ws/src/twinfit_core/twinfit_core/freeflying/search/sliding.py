"""Contact constraints of the sliding moves: contact screws, their clustering, projection and separation.

A contact (point ``p``, normal ``n`` pointing where moving the moving part increases the distance)
constrains a scaled twist (:mod:`~twinfit_core.freeflying.geometry.twists`) linearly:
``n . (v + w x (p - c_w)) >= 0``, i.e. ``a . xi_scaled >= 0`` with ``a = (n, ((p - c_w) x n) / rho)``
(the contact's screw). A slide step is projected off the violated screws; a retract is the
least-norm twist that separates them by the distances required.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core.freeflying.geometry import kernels
from twinfit_core.freeflying.geometry.twists import TwistFrame
from twinfit_core.freeflying.search.kmeans import cluster_by_silhouette

FloatArray = NDArray[np.float64]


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
