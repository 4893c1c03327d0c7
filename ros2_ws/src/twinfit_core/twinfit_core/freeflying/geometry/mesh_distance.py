"""Exact signed point-mesh distances near a triangle mesh, and the mesh features they need.

:class:`MeshDistance` finds each point's nearest triangle among those of its nearest surface
samples (kd-tree) and signs the distance by the angle-weighted pseudo-normal of the nearest
feature (face, edge or vertex; Baerentzen & Aanaes 2005). The distance fields
(:mod:`.sdf`) are built from these values, and the exact checks re-measure samples with them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import coal
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from twinfit_core.freeflying.budget import OutOfTime

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class MeshDistance:
    """Exact signed point-mesh distance for points near the surface (kd-tree of samples)."""

    vertices: FloatArray
    faces: IntArray
    feature_normals: FloatArray  # (F, 7, 3): face, vertex 0..2, edge 01, 12, 20 pseudo-normals
    samples: FloatArray
    sample_face: IntArray
    tree: cKDTree
    neighbors: IntArray  # (F, 3): the face across edge 01, 12, 20 (itself on open edges)
    bvh: coal.BVHModelOBBRSS | None = None  # the same triangles in coal (exact nearest triangle)

    @classmethod
    def build(cls, vertices: FloatArray, faces: IntArray, spacing: float, seed: int = 0,
              bvh: coal.BVHModelOBBRSS | None = None,
              should_stop: Callable[[], bool] | None = None) -> MeshDistance:
        """``bvh``: a coal BVH of exactly these triangles in this order (:func:`bvh_mesh`);
        with it :meth:`least_signed` certifies minima with :meth:`signed_nearest`. The build
        takes seconds on parts of 100k faces (samples at ``spacing``, their kd-tree);
        ``should_stop()`` true between its steps raises
        :class:`~twinfit_core.freeflying.budget.OutOfTime`."""
        def check() -> None:
            if should_stop is not None and should_stop():
                raise OutOfTime("the time budget ended while building the exact point-mesh distances")
        V = np.asarray(vertices, dtype=np.float64)
        F = np.asarray(faces, dtype=np.int64)
        normals = feature_pseudo_normals(V, F)
        check()
        samples, sample_face = surface_samples_with_faces(V, F, spacing, seed)
        check()
        tree = cKDTree(samples)
        check()
        return cls(V, F, normals, samples, sample_face, tree, face_neighbors(F), bvh)

    def signed(self, points: FloatArray, k: int = 3, chunk: int = 40_000,
               max_distance: float = np.inf) -> FloatArray:
        """Signed distance (negative inside) of ``points (P, 3)`` near the mesh.

        Candidates are the faces of the ``k`` nearest surface samples and the three faces
        adjacent to the nearest one (random samples leave gaps on long thin faces); points
        farther than ``max_distance`` from every sample take a slower unbounded query.
        """
        return self._candidates(points, k, chunk, max_distance, gradient=False)[0]

    def signed_gradient(self, points: FloatArray, k: int = 3, chunk: int = 40_000,
                        max_distance: float = np.inf) -> tuple[FloatArray, FloatArray]:
        """:meth:`signed` and the distance's unit gradient ``(P, 3)`` at each point: the
        direction from the nearest triangle point to the point, times the sign (the feature's
        pseudo-normal where the point lies on the surface). A linearization on exact values
        needs these: the distance fields' gradients, one cell wide, can point elsewhere."""
        return self._candidates(points, k, chunk, max_distance, gradient=True)

    def _candidates(self, points: FloatArray, k: int, chunk: int, max_distance: float,
                    gradient: bool) -> tuple[FloatArray, FloatArray]:
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.empty(len(pts))
        grad = np.empty((len(pts), 3) if gradient else (0, 3))
        k = min(k, len(self.samples))
        for s in range(0, len(pts), chunk):
            p = pts[s:s + chunk]
            workers = -1 if len(p) > 4096 else 1  # threads cost more than they save on small batches
            _, idx = self.tree.query(p, k=k, workers=workers, distance_upper_bound=max_distance)
            idx = idx.reshape(len(p), k)
            missing = idx[:, 0] >= len(self.samples)
            if np.any(missing):
                idx[missing] = self.tree.query(p[missing], k=k, workers=workers)[1].reshape(-1, k)
            idx = np.where(idx >= len(self.samples), idx[:, :1], idx)
            tri = self.sample_face[idx]  # (P, k)
            tri = np.concatenate([tri, self.neighbors[tri[:, 0]]], axis=1)
            kk = tri.shape[1]
            pp = np.repeat(p, kk, axis=0)
            d2, closest, feature = closest_point_on_triangles(pp, self.vertices, self.faces, tri.ravel())
            d2 = d2.reshape(len(p), kk)
            best = np.argmin(d2, axis=1)
            rows = np.arange(len(p)) * kk + best
            n = self.feature_normals[tri.ravel()[rows], feature[rows]]
            value, g = _signed_and_gradient(p, closest[rows], n, d2[np.arange(len(p)), best], gradient)
            out[s:s + chunk] = value
            if gradient:
                grad[s:s + chunk] = g
        return out, grad

    def signed_all_faces(self, points: FloatArray, chunk: int = 2_000_000) -> FloatArray:
        """Signed distance of ``points (P, 3)`` against EVERY triangle (no candidate search:
        exact, ``O(P F)``; for re-checking a few points)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n_faces = len(self.faces)
        out = np.empty(len(pts))
        per = max(1, chunk // max(n_faces, 1))
        all_faces = np.arange(n_faces)
        for s in range(0, len(pts), per):
            p = pts[s:s + per]
            tri = np.tile(all_faces, len(p))
            d2, closest, feature = closest_point_on_triangles(np.repeat(p, n_faces, axis=0), self.vertices,
                                                              self.faces, tri)
            d2 = d2.reshape(len(p), n_faces)
            best = np.argmin(d2, axis=1)
            rows = np.arange(len(p)) * n_faces + best
            n = self.feature_normals[tri[rows], feature[rows]]
            side = np.einsum("ij,ij->i", p - closest[rows], n)
            out[s:s + per] = np.where(side < 0.0, -1.0, 1.0) * np.sqrt(d2[np.arange(len(p)), best])
        return out

    def signed_nearest(self, points: FloatArray) -> FloatArray:
        """:meth:`signed_all_faces` with the nearest triangle found by coal's BVH distance
        (a point against the mesh: exact, ``O(log F)`` instead of every triangle); the sign
        from that triangle's feature pseudo-normal. Needs :attr:`bvh`."""
        return self.signed_gradient_nearest(points)[0]

    def signed_gradient_nearest(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`signed_nearest` and the distance's unit gradient (as :meth:`signed_gradient`)."""
        if self.bvh is None:
            raise ValueError("MeshDistance.signed_nearest needs the mesh's coal BVH (build(..., bvh=...))")
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        tri = np.empty(len(pts), dtype=np.int64)
        point = coal.Sphere(0.0)
        identity = coal.Transform3s()
        request = coal.DistanceRequest()
        result = coal.DistanceResult()
        at = coal.Transform3s()
        for i, p in enumerate(pts):
            result.clear()
            at.setTranslation(p)
            coal.distance(self.bvh, identity, point, at, request, result)
            tri[i] = result.b1
        d2, closest, feature = closest_point_on_triangles(pts, self.vertices, self.faces, tri)
        return _signed_and_gradient(pts, closest, self.feature_normals[tri, feature], d2)

    def certified_signed_gradient(self, points: FloatArray,
                                  field_values: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
        """:meth:`signed_gradient`, with every point that it or ``field_values`` puts inside the
        mesh measured again by :meth:`signed_nearest` (exact; without a BVH by every triangle).
        Inside, the candidate search can pick a farther triangle and report a point far deeper
        than it is; out of the mesh its values are upper bounds, which a step judged by exact
        values cannot be misled by."""
        d, g = self.signed_gradient(points)
        doubtful = d < 0.0
        if field_values is not None:
            doubtful |= np.asarray(field_values) < 0.0
        idx = np.flatnonzero(doubtful)
        if len(idx):
            pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)[idx]
            if self.bvh is not None:
                d[idx], g[idx] = self.signed_gradient_nearest(pts)
            else:
                d[idx] = self.signed_all_faces(pts)  # rare (no BVH): the candidates' gradients stay
        return d, g

    def _signed_exact(self, points: FloatArray) -> FloatArray:
        return self.signed_nearest(points) if self.bvh is not None else self.signed_all_faces(points)

    def least_signed(self, points: FloatArray, field_values: FloatArray | None = None) -> float:
        """Exact least signed distance over ``points``: :meth:`signed` for all of them, then
        :meth:`signed_nearest` (or, without a BVH, :meth:`signed_all_faces`) for the
        candidates in increasing order of :meth:`signed`.

        Inside the mesh :meth:`signed` measures against a subset of the triangles, so it never
        reports a point shallower than it is (its value is a lower bound of the exact one):
        the exact minimum is found once the next candidate's value is no lower than the least
        exact value so far. Points that ``field_values`` (an independent estimate, e.g. a
        distance field) puts inside while :meth:`signed` does not (a sign taken from a wrong
        triangle) are measured exactly as well. Out of the mesh (no negative value) the least
        :meth:`signed` value is returned (an upper bound; coal's distance is exact there)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            return np.inf
        approx = self.signed(pts)
        best = np.inf
        if field_values is not None:
            doubtful = np.flatnonzero((np.asarray(field_values) < 0.0) & (approx >= 0.0))
            if len(doubtful):
                exact = self._signed_exact(pts[doubtful])
                approx[doubtful] = exact
                best = float(np.min(exact))
        order = np.argsort(approx)
        if approx[order[0]] >= 0.0:
            return float(approx[order[0]])
        for start in range(0, len(order), 8):
            idx = order[start:start + 8]
            if approx[idx[0]] >= best:
                break
            best = min(best, float(np.min(self._signed_exact(pts[idx]))))
        return best


def _signed_and_gradient(p: FloatArray, closest: FloatArray, normals: FloatArray, d2: FloatArray,
                         gradient: bool = True) -> tuple[FloatArray, FloatArray]:
    """Signed distance (the sign from the nearest feature's pseudo-normal) and its unit
    gradient: from the nearest point to ``p`` times the sign, the pseudo-normal on the surface
    (``gradient=False``: an empty ``(0, 3)`` array instead)."""
    away = p - closest
    sign = np.where(np.einsum("ij,ij->i", away, normals) < 0.0, -1.0, 1.0)
    dist = np.sqrt(d2)
    if not gradient:
        return sign * dist, np.zeros((0, 3))
    on_surface = dist <= 1e-12
    g = sign[:, None] * away / np.where(on_surface, 1.0, dist)[:, None]
    g[on_surface] = normals[on_surface]
    return sign * dist, g / np.maximum(np.linalg.norm(g, axis=1), 1e-300)[:, None]


def face_neighbors(F: IntArray) -> IntArray:
    """``(F, 3)`` face across each edge (01, 12, 20); the face itself where the edge is open
    (or shared by more than two faces: one of them)."""
    edges = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = edges[:, 0] * (int(F.max()) + 1) + edges[:, 1]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    out = np.repeat(np.arange(len(F)), 3)  # default: itself
    same_next = np.nonzero(ks[1:] == ks[:-1])[0]
    a, b = order[same_next], order[same_next + 1]
    out[a] = b // 3
    out[b] = a // 3
    return out.reshape(len(F), 3)


def face_normals_and_areas(V: FloatArray, F: IntArray) -> tuple[FloatArray, FloatArray]:
    cr = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    norm = np.linalg.norm(cr, axis=1)
    return cr / np.maximum(norm, 1e-300)[:, None], 0.5 * norm


def feature_pseudo_normals(V: FloatArray, F: IntArray) -> FloatArray:
    """``(F, 7, 3)``: face normal, angle-weighted vertex normals, edge normals (sum of 2 faces)."""
    fn, _ = face_normals_and_areas(V, F)
    # vertex pseudo-normals: sum of incident face normals weighted by the corner angle
    vn = np.zeros_like(V)
    for c in range(3):
        e1 = V[F[:, (c + 1) % 3]] - V[F[:, c]]
        e2 = V[F[:, (c + 2) % 3]] - V[F[:, c]]
        cosang = np.einsum("ij,ij->i", e1, e2) / np.maximum(
            np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-300)
        ang = np.arccos(np.clip(cosang, -1.0, 1.0))
        np.add.at(vn, F[:, c], fn * ang[:, None])
    # edge pseudo-normals: edges (0,1), (1,2), (2,0) of each face
    edges = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, inv = np.unique(edges[:, 0] * (len(V) + 1) + edges[:, 1], return_inverse=True)
    en = np.zeros((inv.max() + 1, 3))
    np.add.at(en, inv, np.repeat(fn, 3, axis=0))
    out = np.empty((len(F), 7, 3))
    out[:, 0] = fn
    out[:, 1:4] = vn[F]
    out[:, 4:7] = en[inv].reshape(len(F), 3, 3)
    return out


def surface_samples_with_faces(V: FloatArray, F: IntArray, spacing: float,
                               seed: int = 0) -> tuple[FloatArray, IntArray]:
    """Points on the surface about ``spacing`` apart (random per face, in proportion to area),
    every face centroid, and points ``spacing`` apart along each face's edges; with their faces."""
    _, area = face_normals_and_areas(V, F)
    rng = np.random.default_rng(seed)
    counts = np.floor(area / spacing**2 + rng.random(len(F))).astype(np.int64)
    face = np.repeat(np.arange(len(F)), counts)
    u = rng.random((len(face), 2))
    flip = u.sum(axis=1) > 1.0
    u[flip] = 1.0 - u[flip]
    a = V[F[face, 0]]
    pts = a + u[:, :1] * (V[F[face, 1]] - a) + u[:, 1:] * (V[F[face, 2]] - a)
    centroids = V[F].mean(axis=1)
    # evenly spaced points along every face's edges (long thin faces get no gaps)
    a_idx = F.reshape(-1)
    b_idx = F[:, [1, 2, 0]].reshape(-1)
    length = np.linalg.norm(V[b_idx] - V[a_idx], axis=1)
    per = np.floor(length / spacing).astype(np.int64)
    e = np.repeat(np.arange(len(a_idx)), per)
    start = np.cumsum(per) - per
    k = np.arange(len(e)) - np.repeat(start, per) + 1.0
    t = k / (per[e] + 1.0)
    edge_pts = V[a_idx[e]] + t[:, None] * (V[b_idx[e]] - V[a_idx[e]])
    return (np.concatenate([centroids, pts, edge_pts]),
            np.concatenate([np.arange(len(F)), face, e // 3]))


def closest_point_on_triangles(p: FloatArray, V: FloatArray, F: IntArray,
                               tri: IntArray) -> tuple[FloatArray, FloatArray, IntArray]:
    """Closest points of triangles ``tri`` to points ``p`` (pairwise, Ericson's regions).

    Returns squared distance, closest point and the feature code (0 face interior, 1..3 vertex
    0..2, 4 edge 01, 5 edge 12, 6 edge 20), which indexes :func:`feature_pseudo_normals`.
    """
    a = V[F[tri, 0]]
    b = V[F[tri, 1]]
    c = V[F[tri, 2]]
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    tiny = 1e-300
    reg_a = (d1 <= 0) & (d2 <= 0)
    reg_b = (d3 >= 0) & (d4 <= d3)
    reg_c = (d6 >= 0) & (d5 <= d6)
    reg_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    reg_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    reg_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    feature = np.select([reg_a, reg_b, reg_ab, reg_c, reg_ac, reg_bc], [1, 2, 4, 3, 6, 5], 0)
    # edge parameters (safe divisions; only used where the region applies)
    t_ab = d1 / np.where(np.abs(d1 - d3) > tiny, d1 - d3, 1.0)
    t_ac = d2 / np.where(np.abs(d2 - d6) > tiny, d2 - d6, 1.0)
    e = (d4 - d3) + (d5 - d6)
    t_bc = (d4 - d3) / np.where(np.abs(e) > tiny, e, 1.0)
    den = va + vb + vc
    den = np.where(np.abs(den) > tiny, den, 1.0)
    v = vb / den
    w = vc / den
    # barycentric weights (wa, wb, wc) per region
    wb = np.select([feature == 1, feature == 2, feature == 3, feature == 4, feature == 6, feature == 5],
                   [0.0, 1.0, 0.0, t_ab, 0.0, 1.0 - t_bc], v)
    wc = np.select([feature == 1, feature == 2, feature == 3, feature == 4, feature == 6, feature == 5],
                   [0.0, 0.0, 1.0, 0.0, t_ac, t_bc], w)
    closest = a + wb[:, None] * ab + wc[:, None] * ac
    diff = p - closest
    return np.einsum("ij,ij->i", diff, diff), closest, feature
