"""Surface samples of the parts and the bounding-ball trees the engine's lookups cull them with.

:func:`sample_surface` places the points where contact starts first (vertices, sharp edges, then
area); :class:`SampleTree` groups them in compact leaves and groups of leaves, so a lookup bounds a
whole ball by the field value at its centre (fields assumed ``FIELD_LIPSCHITZ``-Lipschitz) and
refines only the balls that may hold the minimum (:func:`group_values`, :func:`leaf_values`,
:func:`refine_leaves`: the three levels of the engine's lookup, :mod:`.engine`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twinfit_core.freeflying.geometry.meshes import Part
from twinfit_core.freeflying.geometry.sdf import SparseSDF

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

LEAF = 8  # samples per culling leaf
GROUP = 8  # leaves per culling group (two-level culling: groups, then leaves, then samples)
FIELD_LIPSCHITZ = 1.25  # Lipschitz bound assumed for the interpolated fields (culling)


def surface_area(part: Part) -> float:
    V, F = part.vertices, part.faces
    return float(0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum())


def sample_surface(part: Part, count: int, seed: int = 0) -> FloatArray:
    """About ``count`` surface points where contact starts first: the mesh vertices (up to a
    third), points along sharp edges (dihedral angle > 20 deg; up to a third, evenly spaced) and
    the rest spread over the faces in proportion to area (systematic, deterministic)."""
    rng = np.random.default_rng(seed)
    V, F = part.vertices, part.faces
    n_vert = min(len(V), count // 3)
    verts = V if n_vert == len(V) else V[rng.choice(len(V), n_vert, replace=False)]
    mesh = part.to_trimesh()
    sharp = mesh.face_adjacency_edges[mesh.face_adjacency_angles > np.radians(20.0)]
    edge_pts = np.zeros((0, 3))
    if len(sharp):
        a, b = V[sharp[:, 0]], V[sharp[:, 1]]
        length = np.linalg.norm(b - a, axis=1)
        budget = count // 3
        spacing = max(length.sum() / max(budget, 1), 1e-12)
        per = np.floor(length / spacing).astype(np.int64)  # interior points per edge
        if per.sum() > 0:
            e = np.repeat(np.arange(len(sharp)), per)
            k = np.concatenate([np.arange(1, n + 1) for n in per if n > 0]).astype(float)
            s = k / (per[e] + 1.0)
            edge_pts = a[e] + s[:, None] * (b[e] - a[e])
    n_area = max(count - len(verts) - len(edge_pts), count // 3)
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    cum = np.cumsum(area)
    pos = (np.arange(n_area) + rng.random(n_area)) * (cum[-1] / max(n_area, 1))
    face = np.minimum(np.searchsorted(cum, pos), len(F) - 1)
    u = rng.random((n_area, 2))
    flip = u.sum(axis=1) > 1.0
    u[flip] = 1.0 - u[flip]
    a0 = V[F[face, 0]]
    pts = a0 + u[:, :1] * (V[F[face, 1]] - a0) + u[:, 1:] * (V[F[face, 2]] - a0)
    return np.ascontiguousarray(np.concatenate([verts, edge_pts, pts]))


@dataclass(frozen=True)
class SampleTree:
    """Surface samples grouped in spatially compact leaves of ``LEAF`` points (median splits)."""

    leaves: FloatArray   # (C, LEAF, 3)
    centers: FloatArray  # (C, 3)
    radii: FloatArray    # (C,)
    real: NDArray[np.bool_]  # (C, LEAF): False for the repeats that pad the last leaves
    group_centers: FloatArray  # (G, 3): GROUP consecutive leaves (a subtree) per group
    group_radii: FloatArray    # (G,)

    @classmethod
    def build(cls, points: FloatArray, leaf: int = LEAF) -> SampleTree:
        pts = np.asarray(points, dtype=np.float64)
        n = leaf
        while n < len(pts):
            n *= 2
        ids = np.arange(n) % len(pts)  # pad with repeats (harmless for a minimum)
        groups = pts[ids][None]
        gid = ids[None]
        while groups.shape[1] > leaf:
            axis = np.argmax(np.ptp(groups, axis=1), axis=1)
            key = np.take_along_axis(groups, axis[:, None, None], axis=2)[..., 0]
            order = np.argsort(key, axis=1, kind="stable")
            groups = np.take_along_axis(groups, order[..., None], axis=1)
            gid = np.take_along_axis(gid, order, axis=1)
            g, m, _ = groups.shape
            groups = groups.reshape(2 * g, m // 2, 3)
            gid = gid.reshape(2 * g, m // 2)
        centers = 0.5 * (groups.min(axis=1) + groups.max(axis=1))
        radii = np.linalg.norm(groups - centers[:, None], axis=2).max(axis=1)
        flat = gid.reshape(-1)
        real = np.zeros(flat.shape, dtype=bool)
        real[np.unique(flat, return_index=True)[1]] = True
        per = min(GROUP, len(groups))
        big = groups.reshape(-1, per * leaf, 3)
        g_centers = 0.5 * (big.min(axis=1) + big.max(axis=1))
        g_radii = np.linalg.norm(big - g_centers[:, None], axis=2).max(axis=1)
        return cls(np.ascontiguousarray(groups), centers, radii, real.reshape(gid.shape), g_centers, g_radii)

    @property
    def group_size(self) -> int:
        return len(self.centers) // len(self.group_centers)

    def near(self, field: SparseSDF, R: FloatArray, t: FloatArray, threshold: float,
             slack: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Samples whose field value at ``R p + t`` is ``<= threshold``: own-frame points,
        transformed points, values and field gradients (culled by leaf bounds)."""
        vg, _ = field.query(self.group_centers @ R.T + t, False)
        groups = np.nonzero(vg - FIELD_LIPSCHITZ * self.group_radii - slack <= threshold)[0]
        leaves = (groups[:, None] * self.group_size + np.arange(self.group_size)).ravel()
        vc, _ = field.query(self.centers[leaves] @ R.T + t, False)
        cand = leaves[vc - FIELD_LIPSCHITZ * self.radii[leaves] - slack <= threshold]
        p = self.leaves[cand][self.real[cand]]
        x = p @ R.T + t
        v, g = field.query(x, True)
        assert g is not None
        sel = v <= threshold
        return p[sel], x[sel], v[sel], g[sel]


def compiled_shapes(tree: SampleTree) -> bool:
    """Whether the compiled lookup rounds this tree's points as numpy does: products of two rows or
    more at every level (numpy multiplies a single row another way)."""
    return len(tree.group_centers) > 1 and tree.group_size > 1 and tree.leaves.shape[1] > 1


def group_values(field: SparseSDF, tree: SampleTree, R: FloatArray, t: FloatArray) -> FloatArray:
    """Field values at the group centres ``(N, G)``; points are ``R p + t``."""
    return field.query(np.matmul(tree.group_centers, np.swapaxes(R, 1, 2)) + t[:, None], False)[0]


def leaf_values(field: SparseSDF, tree: SampleTree, R: FloatArray, t: FloatArray, v_group: FloatArray,
                 upper: FloatArray, slack: float) -> tuple[IntArray, IntArray, FloatArray]:
    """Leaves of the groups that may hold the minimum: pose index (P,), leaf ids (P, GROUP) and
    the field at their centres (P, GROUP)."""
    n_idx, g_idx = np.nonzero(v_group - FIELD_LIPSCHITZ * tree.group_radii - slack <= upper[:, None])
    gs = tree.group_size
    leaves = g_idx[:, None] * gs + np.arange(gs)
    c = tree.centers[leaves]  # (P, GROUP, 3)
    v = field.query(np.matmul(c, np.swapaxes(R[n_idx], 1, 2)) + t[n_idx, None], False)[0]
    return n_idx, leaves, v


def refine_leaves(field: SparseSDF, tree: SampleTree, R: FloatArray, t: FloatArray, n_idx: IntArray,
            leaves: IntArray, v_leaf: FloatArray, upper: FloatArray, slack: float, gradient: bool):
    """Min over the leaves that may hold the minimum: value (N,), query point (N, 3), field
    gradient there (N, 3) and the sample in its own frame (N, 3); points are ``R p + t``."""
    N = len(R)
    keep = v_leaf - FIELD_LIPSCHITZ * tree.radii[leaves] - slack <= upper[n_idx][:, None]
    rows, cols = np.nonzero(keep)
    n_idx = n_idx[rows]
    c_idx = leaves[rows, cols]
    vals = np.full(N, np.inf)
    x_best = np.zeros((N, 3))
    g_best = np.zeros((N, 3))
    p_best = np.zeros((N, 3))
    if len(n_idx) == 0:
        return vals, x_best, g_best, p_best
    p = tree.leaves[c_idx]  # (P, L, 3)
    x = np.matmul(p, np.swapaxes(R[n_idx], 1, 2)) + t[n_idx, None]
    v, g = field.query(x, gradient)
    arg = np.argmin(v, axis=1)
    pair_val = v[np.arange(len(n_idx)), arg]
    order = np.lexsort((pair_val, n_idx))
    first = order[np.unique(n_idx[order], return_index=True)[1]]
    poses = n_idx[first]
    vals[poses] = pair_val[first]
    x_best[poses] = x[first, arg[first]]
    p_best[poses] = p[first, arg[first]]
    if gradient:
        assert g is not None
        g_best[poses] = g[first, arg[first]]
    return vals, x_best, g_best, p_best
