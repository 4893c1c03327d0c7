"""Sparse (narrow-band) signed distance field of a closed triangle mesh.

Layout: the mesh's padded bounding box is cut into cubic *cells* of ``brick`` x ``brick`` x
``brick`` fine grid steps (edge ``H = brick * h``). Cells near the surface (within ``band``
of a surface sample, dilated by one cell) hold a *brick*: the ``(brick + 1)^3`` fine node values
(float32) at spacing ``h``, computed exactly (point-triangle distance to the nearest triangles,
sign from angle-weighted pseudo-normals, Baerentzen & Aanaes 2005). All other cells are far from
the surface; their value comes from a coarse grid at spacing ``H`` (exact at brick corners, else
``|d(nearest brick node)| + distance to it``, an upper bound) and their sign from a flood fill of
the cells from the grid border (connected to the border = outside). Outside the box the
value is the value at the nearest box point plus the distance to the box.

Accuracy: inside bricks the field is the trilinear interpolant of exact node values, exact
wherever the distance is linear (near a single face) and off by up to about ``h / 2`` near
edges and corners and on medial surfaces. The far field is a rough (over-)estimate with the
right sign. The mesh is assumed closed (watertight, consistently oriented): holes smaller
than a cell are bridged by the flood fill, larger ones make the far field's sign wrong.

Queries (:meth:`SparseSDF.query`) are vectorized over points (numpy gathers, float32 tables).

Memory: the build holds dense arrays over all cells (labels, distance transform, coarse values)
and, per brick, its nodes' exact distances. :func:`field_grid` estimates the build's peak from
the grid it would cut (before anything is allocated); :func:`build_sparse_sdf` refuses a build
beyond ``max_bytes`` with the numbers, first from the grid, then once the bricks are counted.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import coal
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.spatial import cKDTree

from twinfit_core.errors import InputError
from twinfit_core.freeflying import kernels

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

FORMAT_VERSION = 2  # bump when the field changes (part of the cache key)
_OUTSIDE = -1
_INSIDE = -2
# peak build memory per unit (tracemalloc of builds of sparse and dense meshes, rounded up):
# the dense stage over all cells, a brick's nodes and their exact distances, a surface sample
BYTES_PER_CELL = 80
BYTES_PER_BRICK = 4000
BYTES_PER_SAMPLE = 120
NODE_BLOCK = 160_000  # brick nodes per call of the exact distances in a build (ticks between)


@dataclass(frozen=True)
class FieldGrid:
    """The grid :func:`build_sparse_sdf` would cut for a mesh, and what building it costs."""

    cells: tuple[int, int, int]
    h: float
    extent: tuple[float, float, float]
    samples: int  # surface samples of the exact distances (estimated)
    bricks: int | None = None  # once counted (None: before the samples are placed)

    @property
    def cell_count(self) -> int:
        return int(np.prod(np.asarray(self.cells, dtype=np.float64)))

    @property
    def bytes(self) -> int:
        """Estimated peak memory of the build (bricks: all cells at most until counted)."""
        bricks = self.bricks if self.bricks is not None else 0
        return int(BYTES_PER_CELL * self.cell_count + BYTES_PER_BRICK * bricks + BYTES_PER_SAMPLE * self.samples)

    def check(self, max_bytes: int | None, name: str = "mesh") -> None:
        """Raises :class:`InputError` with the numbers when the build would exceed ``max_bytes``."""
        if max_bytes is None or self.bytes <= max_bytes:
            return
        from twinfit_core.freeflying.meshes import format_bytes

        ext = " x ".join(f"{e:.4g}" for e in self.extent)
        cells = " x ".join(str(c) for c in self.cells)
        bricks = "" if self.bricks is None else f", {self.bricks} bricks"
        raise InputError(
            f"the distance field of {name} would need about {format_bytes(self.bytes)} ({cells} cells{bricks} at "
            f"spacing {self.h:.4g} over a box of {ext}), more than the limit of {format_bytes(max_bytes)} "
            "(max_field_mb): a few small faces far apart span a large box; check the mesh and its scale, or raise "
            "the limit")


def field_grid(vertices: FloatArray, faces: IntArray, h: float, brick: int = 2,
               band: float | None = None) -> FieldGrid:
    """The grid of :func:`build_sparse_sdf` (same arguments) without building anything."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    if not (np.isfinite(h) and h > 0):
        raise InputError(f"distance-field spacing must be a positive number, got {h}")
    H = h * int(brick)
    band = 0.5 * H if band is None else float(band)
    pad = band + 2.0 * H
    extent = V.max(axis=0) - V.min(axis=0)
    cells = np.ceil((extent + 2.0 * pad) / H) + 1
    _, area = face_normals_and_areas(V, F)
    edges = np.linalg.norm(V[F[:, [1, 2, 0]]] - V[F], axis=2).sum()
    samples = float(area.sum()) / h**2 + len(F) + float(edges) / h
    return FieldGrid(cells=tuple(int(min(c, 2**62)) for c in cells), h=float(h),  # type: ignore[arg-type]
                     extent=tuple(float(e) for e in extent), samples=int(min(samples, 2**62)))  # type: ignore[arg-type]


# --------------------------------------------------------------------------- exact distances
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
              bvh: coal.BVHModelOBBRSS | None = None) -> MeshDistance:
        """``bvh``: a coal BVH of exactly these triangles in this order (:func:`bvh_mesh`);
        with it :meth:`least_signed` certifies minima with :meth:`signed_nearest`."""
        V = np.asarray(vertices, dtype=np.float64)
        F = np.asarray(faces, dtype=np.int64)
        normals = feature_pseudo_normals(V, F)
        samples, sample_face = surface_samples_with_faces(V, F, spacing, seed)
        return cls(V, F, normals, samples, sample_face, cKDTree(samples), face_neighbors(F), bvh)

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
        (a point against the mesh: exact, ``O(log F)``, about 30 us a point against 18 ms
        for all 30,848 triangles of 09301's static part); the sign from that triangle's
        feature pseudo-normal. Needs :attr:`bvh`."""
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
        than it is (09301: -0.00275 for a sample 0.00068 deep); out of the mesh its values are
        upper bounds, which a step judged by exact values cannot be misled by."""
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


# --------------------------------------------------------------------------- the sparse field
@dataclass(frozen=True, eq=False)
class SparseSDF:
    """Narrow-band signed distance field; see the module docstring."""

    origin: FloatArray          # (3,) position of fine node (0, 0, 0)
    h: float                    # fine spacing
    brick: int                  # fine steps per cell edge
    band: float                 # bricks cover at least this distance from the surface
    cell_index: NDArray[np.int32]   # (cx, cy, cz): brick id >= 0, -1 outside, -2 inside
    bricks: NDArray[np.float32]     # (nb, B+1, B+1, B+1)
    far: NDArray[np.float32]        # (cx+1, cy+1, cz+1) coarse values at spacing H

    @property
    def cells(self) -> tuple[int, int, int]:
        return tuple(int(n) for n in self.cell_index.shape)  # type: ignore[return-value]

    @property
    def nbytes(self) -> int:
        return int(self.cell_index.nbytes + self.bricks.nbytes + self.far.nbytes)

    def query(self, points: FloatArray, gradient: bool = False) -> tuple[FloatArray, FloatArray | None]:
        """Signed distance at ``points (..., 3)`` and optionally its gradient ``(..., 3)``."""
        pts = np.asarray(points)
        shape = pts.shape[:-1]
        p = pts.reshape(-1, 3)
        B = self.brick
        H = self.h * B
        lo, hi = self._cell_bounds
        if kernels.available():
            return self._query_compiled(p, shape, gradient)
        u = ((p - self.origin) * (1.0 / H)).astype(np.float32)
        uc = np.clip(u, 0.0, hi)
        outside = (u[:, 0] != uc[:, 0]) | (u[:, 1] != uc[:, 1]) | (u[:, 2] != uc[:, 2])
        ci = uc.astype(np.int32)
        flat = (ci[:, 0] * self.cell_index.shape[1] + ci[:, 1]) * self.cell_index.shape[2] + ci[:, 2]
        bid = self._cell_flat[flat]
        fine = bid >= 0
        n_fine = int(np.count_nonzero(fine))
        val = np.empty(len(p), dtype=np.float32)
        grad = np.empty((len(p), 3), dtype=np.float32) if gradient else None
        if n_fine:
            sel = fine if n_fine < len(p) else slice(None)
            loc = (uc[sel] - ci[sel]) * B
            i0 = np.minimum(loc.astype(np.int32), B - 1)
            f = loc - i0
            n1 = B + 1
            base = bid[sel].astype(np.int64) * n1**3 + (i0[:, 0] * n1 + i0[:, 1]) * n1 + i0[:, 2]
            v, g = _trilinear(self._bricks_flat, base, self._brick_offsets, f, gradient)
            val[sel] = v
            if gradient:
                grad[sel] = g * (1.0 / self.h)
        if n_fine < len(p):
            sel = ~fine
            i0 = ci[sel]
            f = uc[sel] - i0
            sy, sz = self.far.shape[1] * self.far.shape[2], self.far.shape[2]
            base = i0[:, 0].astype(np.int64) * sy + i0[:, 1] * sz + i0[:, 2]
            v, g = _trilinear(self._far_flat, base, self._far_offsets, f, gradient)
            val[sel] = v
            if gradient:
                grad[sel] = g * (1.0 / H)
        out_val = val.astype(np.float64)
        out_grad = grad.astype(np.float64) if gradient else None
        if np.any(outside):
            vec = (u[outside] - uc[outside]).astype(np.float64) * H
            dist = np.linalg.norm(vec, axis=1)
            out_val[outside] = np.maximum(out_val[outside], 0.0) + dist
            if gradient:
                out_grad[outside] = vec / np.maximum(dist, 1e-300)[:, None]
        return out_val.reshape(shape), (out_grad.reshape(shape + (3,)) if gradient else None)

    def kernel_args(self) -> tuple[Any, ...]:
        """The compiled loops' view of this field (:mod:`~twinfit_core.freeflying.kernels`): origin,
        ``1 / H``, ``H`` (a cell's edge), the cells' upper bounds, the flattened tables and their
        strides, ``1 / h``; computed once, with the field."""
        return self._kernel_args  # type: ignore[attr-defined]

    def _query_compiled(self, p: FloatArray, shape: tuple[int, ...],
                        gradient: bool) -> tuple[FloatArray, FloatArray | None]:
        """:meth:`query` by the compiled loop of :mod:`.kernels` (the same values to rounding)."""
        p = np.ascontiguousarray(p, dtype=np.float64)
        val = np.empty(len(p))
        grad = np.empty((len(p), 3)) if gradient else np.empty((0, 3))
        kernels.sdf_query_into(p, self.kernel_args(), gradient, val, grad)
        return val.reshape(shape), (grad.reshape(shape + (3,)) if gradient else None)

    def __post_init__(self) -> None:
        cells = np.asarray(self.cell_index.shape, dtype=np.float32)
        object.__setattr__(self, "_cell_bounds", (np.zeros(3, np.float32), (cells - 1e-3).astype(np.float32)))
        object.__setattr__(self, "_bricks_flat", self.bricks.reshape(-1))
        object.__setattr__(self, "_far_flat", self.far.reshape(-1))
        object.__setattr__(self, "_cell_flat", self.cell_index.reshape(-1))
        n1 = self.brick + 1
        object.__setattr__(self, "_brick_offsets", _corner_offsets((n1 * n1, n1, 1)))
        fs = self.far.shape
        object.__setattr__(self, "_far_offsets", _corner_offsets((fs[1] * fs[2], fs[2], 1)))
        H = self.h * self.brick
        cs = self.cell_index.shape
        object.__setattr__(self, "_kernel_args", (
            self.origin, 1.0 / H, H, self._cell_bounds[1], self._cell_flat, int(cs[1]), int(cs[2]), int(self.brick),
            self._bricks_flat, self._far_flat, int(fs[1]), int(fs[2]), 1.0 / self.h))

    # ----------------------------------------------------------------- persistence
    def save(self, path: Path) -> None:
        """Write to ``path`` (``.npz``, uncompressed) atomically."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as fh:
            np.savez(fh, version=np.int64(FORMAT_VERSION), origin=self.origin, h=np.float64(self.h),
                     brick=np.int64(self.brick), band=np.float64(self.band), cell_index=self.cell_index,
                     bricks=self.bricks, far=self.far)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> SparseSDF:
        with np.load(Path(path)) as z:
            if int(z["version"]) != FORMAT_VERSION:
                raise ValueError(f"{path}: SDF format {int(z['version'])}, expected {FORMAT_VERSION}")
            return cls(origin=z["origin"].astype(np.float64), h=float(z["h"]), brick=int(z["brick"]),
                       band=float(z["band"]), cell_index=z["cell_index"], bricks=z["bricks"], far=z["far"])


_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=np.int64)


def _corner_offsets(strides: tuple[int, int, int]) -> IntArray:
    return _CORNERS @ np.asarray(strides, dtype=np.int64)


def _trilinear(table: NDArray[np.float32], base: IntArray, offsets: IntArray,
               f: NDArray[np.float32], gradient: bool) -> tuple[NDArray[np.float32], NDArray[np.float32] | None]:
    c = table[base[:, None] + offsets]  # (P, 8) corners, x-major then y then z
    fx, fy, fz = f[:, 0:1], f[:, 1:2], f[:, 2:3]
    cz = c[:, 0::2] + (c[:, 1::2] - c[:, 0::2]) * fz      # (P, 4): (x0y0, x0y1, x1y0, x1y1)
    cy = cz[:, 0::2] + (cz[:, 1::2] - cz[:, 0::2]) * fy   # (P, 2): (x0, x1)
    val = cy[:, 0] + (cy[:, 1] - cy[:, 0]) * fx[:, 0]
    if not gradient:
        return val, None
    gx = cy[:, 1] - cy[:, 0]
    dy = cz[:, 1::2] - cz[:, 0::2]                          # (P, 2) d/dy at x0, x1
    gy = dy[:, 0] + (dy[:, 1] - dy[:, 0]) * fx[:, 0]
    dz = c[:, 1::2] - c[:, 0::2]                            # (P, 4) d/dz at the 4 (x, y) edges
    dzy = dz[:, 0::2] + (dz[:, 1::2] - dz[:, 0::2]) * fy
    gz = dzy[:, 0] + (dzy[:, 1] - dzy[:, 0]) * fx[:, 0]
    return val, np.stack([gx, gy, gz], axis=1)


def build_sparse_sdf(vertices: FloatArray, faces: IntArray, h: float, brick: int = 2,
                     band: float | None = None, seed: int = 0, max_bytes: int | None = None,
                     name: str = "mesh", tick: Callable[[str, int, int], None] | None = None) -> SparseSDF:
    """Build the field of a closed mesh at fine spacing ``h`` (see the module docstring);
    :class:`InputError` before the allocations when the build would need more than ``max_bytes``
    (:class:`FieldGrid`; ``name`` is the mesh in the message). ``tick(step, done, total)`` is
    called between the blocks of exact distances (most of the time) and the dense steps; it may
    raise to abandon the build (a deadline)."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    B = int(brick)
    H = h * B
    band = 0.5 * H if band is None else float(band)
    grid = field_grid(V, F, h, B, band)
    grid.check(max_bytes, name)
    exact = MeshDistance.build(V, F, spacing=h, seed=seed)
    pad = band + 2.0 * H
    lo = V.min(axis=0) - pad
    hi = V.max(axis=0) + pad
    cells = np.ceil((hi - lo) / H).astype(np.int64) + 1
    # cells within band of the surface: cells holding a surface sample, dilated
    occ = np.zeros(cells, dtype=bool)
    ci = np.floor((exact.samples - lo) / H).astype(np.int64)
    occ[ci[:, 0], ci[:, 1], ci[:, 2]] = True
    reach = int(np.ceil((band + h) / H))
    occ = ndimage.binary_dilation(occ, structure=np.ones((3, 3, 3), bool), iterations=reach)
    # flood fill of the free cells from the border: not connected to it = inside
    labels, _ = ndimage.label(~occ)
    border = np.unique(np.concatenate([
        labels[0].ravel(), labels[-1].ravel(), labels[:, 0].ravel(), labels[:, -1].ravel(),
        labels[:, :, 0].ravel(), labels[:, :, -1].ravel()]))
    inside_cell = (~occ) & ~np.isin(labels, border[border > 0])
    cell_index = np.where(inside_cell, _INSIDE, _OUTSIDE).astype(np.int32)
    nb = int(np.count_nonzero(occ))
    FieldGrid(grid.cells, grid.h, grid.extent, len(exact.samples), nb).check(max_bytes, name)
    brick_cells = np.argwhere(occ)
    cell_index[occ] = np.arange(nb, dtype=np.int32)  # argwhere order == boolean-mask order
    # exact values at the unique fine nodes of all bricks
    n1 = B + 1
    local = np.stack(np.meshgrid(np.arange(n1), np.arange(n1), np.arange(n1), indexing="ij"), -1).reshape(-1, 3)
    fdims = cells * B + 1
    keys = np.empty((nb, n1**3), dtype=np.int64)
    step = 20_000
    for s in range(0, nb, step):
        nodes = brick_cells[s:s + step, None, :] * B + local[None]
        keys[s:s + step] = (nodes[..., 0] * fdims[1] + nodes[..., 1]) * fdims[2] + nodes[..., 2]
    ukeys, inv = np.unique(keys.ravel(), return_inverse=True)
    del keys
    node_ijk = np.stack(np.unravel_index(ukeys, tuple(fdims)), axis=1)
    values = np.empty(len(node_ijk))
    for s in range(0, len(node_ijk), NODE_BLOCK):  # blocks: the same values, with ticks between
        if tick is not None:
            tick("exact distances", s, len(node_ijk))
        values[s:s + NODE_BLOCK] = exact.signed(lo + node_ijk[s:s + NODE_BLOCK] * h,
                                                max_distance=2.0 * (H * 1.8 + band + h))
    if tick is not None:
        tick("coarse grid", len(node_ijk), len(node_ijk))
    bricks = values[inv].astype(np.float32).reshape(nb, n1, n1, n1)
    # coarse grid: exact at brick corners, elsewhere |d(nearest brick corner)| + its distance
    cdims = tuple(int(n) for n in cells + 1)
    known = np.zeros(cdims, dtype=bool)
    coarse_val = np.zeros(cdims, dtype=np.float64)
    corner_keys = ukeys[np.all(node_ijk % B == 0, axis=1)]
    cijk = np.stack(np.unravel_index(corner_keys, tuple(fdims)), axis=1) // B
    corner_vals = values[np.searchsorted(ukeys, corner_keys)]
    known[cijk[:, 0], cijk[:, 1], cijk[:, 2]] = True
    coarse_val[cijk[:, 0], cijk[:, 1], cijk[:, 2]] = corner_vals
    dist, nearest = ndimage.distance_transform_edt(~known, sampling=H, return_indices=True)
    mag = np.abs(coarse_val[nearest[0], nearest[1], nearest[2]]) + dist
    del nearest
    # sign of nodes with no brick around: that of their (all free, same-side) cells
    inside_node = np.zeros(cdims, dtype=bool)
    for i, j, k in _CORNERS:
        inside_node[i:i + cells[0], j:j + cells[1], k:k + cells[2]] |= inside_cell
    far = np.where(known, coarse_val, np.where(inside_node, -mag, mag)).astype(np.float32)
    return SparseSDF(origin=lo, h=float(h), brick=B, band=band, cell_index=cell_index,
                     bricks=bricks, far=far)
