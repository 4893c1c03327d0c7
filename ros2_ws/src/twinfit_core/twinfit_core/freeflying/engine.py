"""Tight-fit collision engine: sparse signed distance fields for search, coal for the final word.

Poses ``q`` are RELATIVE: the moving part's mesh pose in the static part's mesh frame,
``q = inv(static_pose) @ moving_pose``, shape ``(N, 4, 4)`` (a single ``(4, 4)`` is accepted).

Approximate queries (fast, vectorized over poses x samples):
  each part has a :class:`~twinfit_core.freeflying.sdf.SparseSDF` and a fixed set of surface
  samples. The signed distance of a pose is the minimum over the moving part's samples looked up
  in the static field and the static part's samples looked up in the moving field (negative =
  the deepest sampled penetration). It misses penetrations narrower than the sample spacing,
  and the fields' interpolation error is about ``h/2`` at edges (exact on flat faces).

Exact queries (coal 3 BVH, one call per pose): :meth:`TightFitEngine.collide_exact`,
:meth:`TightFitEngine.distance_exact` (0 once overlapping). Between the two:
:meth:`TightFitEngine.sample_distance_exact` re-measures the dense samples nearest to contact
with exact point-mesh distances (no field interpolation error; a lower bound of the depth), and
:meth:`TightFitEngine.dense_contacts` gives the dense contacts (field or exact values) that
:func:`~twinfit_core.freeflying.postprocess.maximize_clearance` linearizes.

Batches: every query but :meth:`contacts`/:meth:`dense_contacts` takes many poses per call and
the approximate ones are vectorized over poses x samples; on 16505 (2,048 search samples per
part) one call with 48-150 poses costs about a third per pose of one call per pose (the fixed
numpy cost of the culling levels; ``twinfit bench freeflying`` reports both rates). Searches
that ask one pose at a time, each a small step from the last (a slide, a retract), use a
:class:`NearbyLookup` (:meth:`TightFitEngine.nearby_lookup`): the same results (to rounding) from
the samples kept at the last anchor pose, 2.3x cheaper a call along abc_light's slides.

Twists: :meth:`TightFitEngine.signed_distance_grad` gives the gradient with respect to a BODY
twist ``xi = (v, w)`` of the moving part: ``q_new = q @ exp(xi)``, i.e. ``v`` is a translation
expressed in the moving part's mesh frame and ``w`` a rotation vector about the moving part's
mesh origin, also in its frame (to first order ``q_new = q @ [[I + skew(w), v], [0, 1]]``).

Fields are cached on disk (``cache_dir``, default ``$TWINFIT_CACHE`` or ``~/.cache/twinfit``) as
``sdf-<sha256 of mesh + parameters>.npz``; the cache is pruned oldest-first to
``$TWINFIT_CACHE_MAX_MB`` (default 4096 MB).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import coal
import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core import se3
from twinfit_core.collision.bvh import bvh_mesh
from twinfit_core.exact_depth import check_exact_depth
from twinfit_core.freeflying import kernels
from twinfit_core.freeflying.budget import OutOfTime
from twinfit_core.freeflying.meshes import Part, mesh_digest
from twinfit_core.freeflying.sdf import FORMAT_VERSION, MeshDistance, SparseSDF, build_sparse_sdf, field_grid
from twinfit_core.freeflying.sliding import TwistFrame, pose_distance

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MIN_SAMPLES = 4096  # automatic sample count per part: area / spacing^2 within these bounds
MAX_SAMPLES = 16_384
DENSE_SAMPLE_LIMIT = 131_072
BRICK = 2  # fine steps per SDF cell edge: thinner narrow band than 4, half the exact distances
MIN_H_PER_SQRT_AREA = 1.0 / np.sqrt(200_000)  # automatic resolution: h >= sqrt(area / 200000)
_CHUNK_POINTS = 400_000  # points per vectorized field lookup (bounds memory)
LEAF = 8  # samples per culling leaf
GROUP = 8  # leaves per culling group (two-level culling: groups, then leaves, then samples)
FIELD_LOG_PERIOD_S = 3.0  # progress lines of a field build at most this often
_LIP = 1.25  # Lipschitz bound assumed for the interpolated fields (culling)


def default_cache_dir() -> Path:
    env = os.environ.get("TWINFIT_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "twinfit"


def auto_resolution(part: Part, scale: float) -> float:
    """Fine SDF spacing: ``scale / 1000``, coarser for large surfaces (bounded build time and
    memory: about ``6.4 area / h^2`` <= 1.3 M exact point-mesh distances per part)."""
    area = float(part.report.area) if part.report.area > 0 else _area(part)
    return float(max(scale / 1000.0, np.sqrt(area) * MIN_H_PER_SQRT_AREA))


def _area(part: Part) -> float:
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
        groups = np.nonzero(vg - _LIP * self.group_radii - slack <= threshold)[0]
        leaves = (groups[:, None] * self.group_size + np.arange(self.group_size)).ravel()
        vc, _ = field.query(self.centers[leaves] @ R.T + t, False)
        cand = leaves[vc - _LIP * self.radii[leaves] - slack <= threshold]
        p = self.leaves[cand][self.real[cand]]
        x = p @ R.T + t
        v, g = field.query(x, True)
        assert g is not None
        sel = v <= threshold
        return p[sel], x[sel], v[sel], g[sel]


def _compiled_shapes(tree: SampleTree) -> bool:
    """Whether the compiled lookup rounds this tree's points as numpy does: products of two rows or
    more at every level (numpy multiplies a single row another way)."""
    return len(tree.group_centers) > 1 and tree.group_size > 1 and tree.leaves.shape[1] > 1


def _group_values(field: SparseSDF, tree: SampleTree, R: FloatArray, t: FloatArray) -> FloatArray:
    """Field values at the group centres ``(N, G)``; points are ``R p + t``."""
    return field.query(np.matmul(tree.group_centers, np.swapaxes(R, 1, 2)) + t[:, None], False)[0]


def _leaf_values(field: SparseSDF, tree: SampleTree, R: FloatArray, t: FloatArray, v_group: FloatArray,
                 upper: FloatArray, slack: float) -> tuple[IntArray, IntArray, FloatArray]:
    """Leaves of the groups that may hold the minimum: pose index (P,), leaf ids (P, GROUP) and
    the field at their centres (P, GROUP)."""
    n_idx, g_idx = np.nonzero(v_group - _LIP * tree.group_radii - slack <= upper[:, None])
    gs = tree.group_size
    leaves = g_idx[:, None] * gs + np.arange(gs)
    c = tree.centers[leaves]  # (P, GROUP, 3)
    v = field.query(np.matmul(c, np.swapaxes(R[n_idx], 1, 2)) + t[n_idx, None], False)[0]
    return n_idx, leaves, v


def _refine(field: SparseSDF, tree: SampleTree, R: FloatArray, t: FloatArray, n_idx: IntArray,
            leaves: IntArray, v_leaf: FloatArray, upper: FloatArray, slack: float, gradient: bool):
    """Min over the leaves that may hold the minimum: value (N,), query point (N, 3), field
    gradient there (N, 3) and the sample in its own frame (N, 3); points are ``R p + t``."""
    N = len(R)
    keep = v_leaf - _LIP * tree.radii[leaves] - slack <= upper[n_idx][:, None]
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


class NearbyLookup:
    """One-pose signed distance and gradient for a sequence of poses close to each other.

    A slide or a retract asks for one pose at a time, each a small step from the one before;
    :meth:`TightFitEngine.signed_distance_grad` pays its three culling levels (six field queries)
    on every call. Here, at an *anchor* pose every leaf of both sample trees is bounded (one field
    query per side without gradients), the samples of the leaves that may hold the minimum
    anywhere within ``margin`` of point travel are looked up (one query per side: the anchor's
    own result) and those that may still become the minimum are kept; a pose near the anchor
    then looks up only the kept samples (one query per side). Its result is the full lookup's
    (the same sample, value and gradient, to rounding) when

    - no point of the moving part, and no static point within ``reach`` of the moving part's
      bounding ball, has travelled more than ``margin`` relative to the other part since the
      anchor (bound: travel of the ball's centre + rotation angle x (radius + reach)), and
    - the value found is below ``reach`` less the fields' slack (farther static samples are
      not bounded by the travel) and below the bound every left-out sample keeps;

    otherwise the pose becomes the new anchor. Same assumptions as the full lookup's culling
    (fields Lipschitz with ``_LIP``, up to the interpolation ``slack``).
    """

    def __init__(self, engine: TightFitEngine, margin: float, reach: float) -> None:
        self.engine = engine
        self.margin = float(margin)
        self.reach = float(reach)
        V = np.asarray(engine.moving.vertices, dtype=float)
        center = 0.5 * (V.min(axis=0) + V.max(axis=0))
        radius = float(np.max(np.linalg.norm(V - center, axis=1)))
        # travel of any point concerned: centre travel + angle x (radius + reach)
        self._travel_frame = TwistFrame(center=center, rho=radius + self.reach)
        self.anchors = 0
        self.calls = 0
        self._anchor: FloatArray | None = None
        self._bound = -np.inf
        self._moving = np.zeros((0, 3))
        self._static = np.zeros((0, 3))

    def signed_distance_grad(self, q: FloatArray) -> tuple[float, FloatArray]:
        """Signed distance and body-twist gradient ``(6,)`` at one pose ``(4, 4)`` (the
        conventions of :meth:`TightFitEngine.signed_distance_grad`)."""
        self.calls += 1
        q = np.asarray(q, dtype=float)
        if self._anchor is not None and float(pose_distance(self._anchor, q, self._travel_frame)) <= self.margin:
            value, grad, _, _ = self._query(q, self._moving, self._static)
            if value <= self._bound and value < self.reach - self.engine.slack:
                return value, grad
        return self._set_anchor(q)

    def _set_anchor(self, q: FloatArray) -> tuple[float, FloatArray]:
        e = self.engine
        self.anchors += 1
        tm, ts = e.tree_moving, e.tree_static
        if kernels.available() and len(tm.centers) > 1 and len(ts.centers) > 1:
            return self._set_anchor_compiled(q)
        R, t = q[:3, :3], q[:3, 3]
        vm, _ = e.sdf_static.query(tm.centers @ R.T + t, False)
        vs, _ = e.sdf_moving.query(ts.centers @ R - R.T @ t, False)
        upper = min(float(np.min(vm + _LIP * tm.radii)), float(np.min(vs + _LIP * ts.radii)))
        # leaves that may hold the minimum anywhere within the margin (a sample starting above
        # the minimum + 2 LIP margin ends above the minimum + LIP margin, which is the most the
        # minimum can grow by)
        cut = upper + 2.0 * _LIP * self.margin
        keep_m = np.nonzero(vm - _LIP * tm.radii - e.slack <= cut)[0]
        keep_s = np.nonzero(vs - _LIP * ts.radii - e.slack <= cut)[0]
        moving = tm.leaves[keep_m][tm.real[keep_m]]
        static = ts.leaves[keep_s][ts.real[keep_s]]
        return self._keep(q, moving, static)

    def _set_anchor_compiled(self, q: FloatArray) -> tuple[float, FloatArray]:
        """:meth:`_set_anchor` with the leaves bounded and gathered by the compiled loop (the same
        samples: the same products, sums and comparisons; ``test_kernels``)."""
        e = self.engine
        moving, static = kernels.anchor_samples(q, -(q[:3, :3].T @ q[:3, 3]), e.tree_moving, e.tree_static,
                                                e.sdf_static.kernel_args(), e.sdf_moving.kernel_args(), _LIP, e.slack,
                                                2.0 * _LIP * self.margin)
        return self._keep(q, moving, static)

    def _keep(self, q: FloatArray, moving: FloatArray, static: FloatArray) -> tuple[float, FloatArray]:
        """The anchor's own lookup on the samples that may hold the minimum within the margin;
        keeps those that may still become it."""
        e = self.engine
        value, grad, v_m, v_s = self._query(q, moving, static)
        cut = value + 2.0 * _LIP * self.margin + e.slack  # the same rule, sample by sample
        self._moving = moving[v_m <= cut]
        self._static = static[v_s <= cut]
        self._bound = value + _LIP * self.margin
        self._anchor = q.copy()
        return value, grad

    def _query_compiled(self, q: FloatArray, moving: FloatArray,
                        static: FloatArray) -> tuple[float, FloatArray, FloatArray, FloatArray]:
        """:meth:`_query` by the compiled loop (the same values to rounding: ``test_kernels``)."""
        e = self.engine
        R, t = q[:3, :3], q[:3, 3]
        n, m = len(moving), len(static)
        v_m, g_m, v_s, g_s = np.empty(n), np.empty((n, 3)), np.empty(m), np.empty((m, 3))
        grad = np.zeros(6)
        # static samples: static @ R - R.T @ t as _query computes them (a - b is a + (-b), exactly)
        side, i = kernels.nearby_query_into(np.ascontiguousarray(moving), np.ascontiguousarray(static), q, -(R.T @ t),
                                            e.sdf_static.kernel_args(), e.sdf_moving.kernel_args(), v_m, g_m, v_s,
                                            g_s, grad)
        if side < 0:
            return math.inf, grad, v_m, v_s
        if side == 0:
            return float(v_m[i]), grad, v_m, v_s
        y = self._same_bits_point(q, static[i])
        return float(v_s[i]), np.concatenate([-g_s[i], -se3.cross3(y, g_s[i])]), v_m, v_s

    @staticmethod
    def _same_bits_point(q: FloatArray, y: FloatArray) -> FloatArray:
        """Static sample ``y`` in the moving frame computed exactly as :meth:`TightFitEngine._lookup`
        does (the same operations on the same layouts, so on one machine a search gives the same
        path with either lookup)."""
        Q = q[None]
        Rt = np.swapaxes(Q[:, :3, :3], 1, 2)
        ti = -np.einsum("nij,nj->ni", Rt, Q[:, :3, 3])
        idx = np.zeros(1, dtype=np.int64)
        return (np.matmul(y[None, None], np.swapaxes(Rt[idx], 1, 2)) + ti[idx, None])[0, 0]

    def _query(self, q: FloatArray, moving: FloatArray,
               static: FloatArray) -> tuple[float, FloatArray, FloatArray, FloatArray]:
        """Min over the given samples: value, body-twist gradient and every sample's value."""
        e = self.engine
        R, t = q[:3, :3], q[:3, 3]
        if len(moving) != 1 and kernels.available():  # numpy multiplies one sample another way
            return self._query_compiled(q, moving, static)
        vm = vs = math.inf
        v_m, g_m = e.sdf_static.query(moving @ R.T + t, True)
        v_s, g_s = e.sdf_moving.query(static @ R - R.T @ t, True)
        assert g_m is not None and g_s is not None
        if len(v_m):
            i = int(np.argmin(v_m))
            vm = float(v_m[i])
        if len(v_s):
            j = int(np.argmin(v_s))
            vs = float(v_s[j])
        if vm == math.inf and vs == math.inf:
            return math.inf, np.zeros(6), v_m, v_s
        if vm <= vs:
            # moving sample p: x = R p + t; body twist -> dx = R (v + w x p)
            g_body = np.einsum("ji,j->i", R, g_m[i])  # as the full lookup computes it
            return vm, np.concatenate([g_body, se3.cross3(moving[i], g_body)]), v_m, v_s
        # static sample at y (moving frame): y' = exp(-xi) y -> dy = -(v + w x y)
        y = self._same_bits_point(q, static[j])
        return vs, np.concatenate([-g_s[j], -se3.cross3(y, g_s[j])]), v_m, v_s


def _collision_request() -> coal.CollisionRequest:
    # coal's default break_distance (1e-3) makes it compute distance lower bounds for every
    # bounding-volume pair closer than 1 mm: 50x slower on a 0.35 mm fit in metres.
    req = coal.CollisionRequest()
    req.break_distance = 0.0
    return req


def _as_poses(q: ArrayLike) -> FloatArray:
    Q = np.asarray(q, dtype=np.float64)
    if Q.shape == (4, 4):
        Q = Q[None]
    if Q.ndim != 3 or Q.shape[1:] != (4, 4):
        raise ValueError(f"poses must have shape (N, 4, 4), got {Q.shape}")
    return Q


@dataclass(frozen=True)
class EngineRecipe:
    """What an engine was built from: :meth:`build` in another process gives the same engine
    (the same fields, read from the disk cache the first build wrote, and the same seeded
    samples), without pickling the fields or coal's meshes."""

    static: Part
    moving: Part
    resolution: float | None
    cache_dir: Path
    surface_samples: int | None
    exact_depth: str

    def build(self) -> TightFitEngine:
        return TightFitEngine(self.static, self.moving, resolution=self.resolution, cache_dir=self.cache_dir,
                              surface_samples=self.surface_samples, exact_depth=self.exact_depth)


class TightFitEngine:
    """Collision and distance queries between a static and a moving part (see module docstring)."""

    def __init__(self, static: Part, moving: Part, *, resolution: float | None = None,
                 cache_dir: Path | None = None, surface_samples: int | None = None,
                 exact_depth: str = "field", log: Callable[[str], None] | None = None,
                 should_stop: Callable[[], bool] | None = None) -> None:
        """Each part's field is built under its :attr:`Part.limits` (``max_field_bytes``, checked
        from the grid before anything is allocated: an :class:`InputError` beyond it). ``log``
        is told a line before and after each field's build and every few seconds during it
        (minutes for large parts); ``should_stop()`` true abandons a build under way
        (:class:`~twinfit_core.freeflying.budget.OutOfTime`; nothing is cached)."""
        check_exact_depth(exact_depth, "exact_depth")  # an InputError, a ValueError
        self._asked = (None if resolution is None else float(resolution),
                       None if surface_samples is None else int(surface_samples))
        self.static = static
        self.moving = moving
        self.exact_depth = exact_depth  # how penetration_exact measures depth (see there)
        self.scale = float(max(np.max(static.extent), np.max(moving.extent)))
        self.cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        self.build_seconds: dict[str, float] = {}
        self.loaded_from_cache: dict[str, bool] = {}
        self.resolution: dict[str, float] = {}
        fields = []
        for role, part in (("static", static), ("moving", moving)):
            h = float(resolution) if resolution is not None else auto_resolution(part, self.scale)
            t0 = time.perf_counter()
            field, cached = self._field(part, h, log, should_stop)
            self.build_seconds[role] = time.perf_counter() - t0
            if log is not None:
                how = "loaded from the cache" if cached else "built"
                log(f"distance field of {part.name} {how} in {self.build_seconds[role]:.2f} s "
                    f"({field.nbytes / 2**20:.1f} MB)")
            self.loaded_from_cache[role] = cached
            self.resolution[role] = h
            fields.append(field)
        self.sdf_static, self.sdf_moving = fields
        self._slack = max(self.resolution.values())
        counts = {}
        for role, part in (("static", static), ("moving", moving)):
            if surface_samples is None:
                spacing = max(2.0 * self.resolution[role], self.scale / 1000.0)
                counts[role] = int(np.clip(_area(part) / spacing**2, MIN_SAMPLES, MAX_SAMPLES))
            else:
                counts[role] = int(surface_samples)
        self.samples_static = sample_surface(static, counts["static"], seed=1)
        self.samples_moving = sample_surface(moving, counts["moving"], seed=2)
        self.tree_static = SampleTree.build(self.samples_static)
        self.tree_moving = SampleTree.build(self.samples_moving)
        self.dense_static = sample_surface(static, min(DENSE_SAMPLE_LIMIT, 2 * counts["static"]), seed=3)
        self.dense_moving = sample_surface(moving, min(DENSE_SAMPLE_LIMIT, 2 * counts["moving"]), seed=4)
        self.dense_tree_static = SampleTree.build(self.dense_static)
        self.dense_tree_moving = SampleTree.build(self.dense_moving)
        self._bvh_static = bvh_mesh(static.vertices, static.faces)
        self._bvh_moving = bvh_mesh(moving.vertices, moving.faces)
        self._identity = coal.Transform3s()
        self._exact_distances: tuple[MeshDistance, MeshDistance] | None = None

    @property
    def recipe(self) -> EngineRecipe:
        """How to build this engine again (in another process)."""
        return EngineRecipe(self.static, self.moving, self._asked[0], self.cache_dir, self._asked[1],
                            self.exact_depth)

    @property
    def slack(self) -> float:
        """Allowance for the fields' interpolation error used by the culling (the coarser
        field resolution; the error itself is about half of it at edges)."""
        return self._slack

    # ----------------------------------------------------------------- fields and cache
    def _field(self, part: Part, h: float, log: Callable[[str], None] | None = None,
               should_stop: Callable[[], bool] | None = None) -> tuple[SparseSDF, bool]:
        grid = field_grid(part.vertices, part.faces, h, BRICK)
        grid.check(part.limits.max_field_bytes, part.name)  # also for a cached field: the same answer
        digest = mesh_digest(part.vertices, part.faces, f"h={h!r};brick={BRICK};format={FORMAT_VERSION}")
        path = self.cache_dir / f"sdf-{digest[:32]}.npz"
        if path.is_file():
            try:
                field = SparseSDF.load(path)
                os.utime(path)  # most recently used
                return field, True
            except (OSError, ValueError, KeyError):
                pass  # corrupt or old: rebuild
        if log is not None:
            log(f"building the distance field of {part.name}: {' x '.join(map(str, grid.cells))} cells at "
                f"spacing {h:.4g}, about {grid.samples} surface samples")
        started = time.perf_counter()
        last = [started]

        def tick(step: str, done: int, total: int) -> None:
            now = time.perf_counter()
            if should_stop is not None and should_stop():
                raise OutOfTime(f"the distance field of {part.name} was not finished within the budget "
                                f"({step}: {done} of {total} nodes after {now - started:.1f} s; a finished field "
                                "is cached, so a run with a larger budget builds it once)")
            if log is not None and now - last[0] >= FIELD_LOG_PERIOD_S:
                last[0] = now
                log(f"distance field of {part.name}: {step} {done} of {total} nodes ({now - started:.0f} s)")

        field = build_sparse_sdf(part.vertices, part.faces, h=h, brick=BRICK, max_bytes=part.limits.max_field_bytes,
                                 name=part.name, tick=tick)
        try:
            self.cache_dir.mkdir(parents=True, exist_ok=True)
            field.save(path)
            _prune_cache(self.cache_dir, keep=path)
        except OSError:
            pass  # a read-only cache only costs time
        return field, False

    # ----------------------------------------------------------------- approximate queries
    def _lookup(self, Q: FloatArray, gradient: bool, dense: bool = False):
        """Per-pose min over both sample sets: values (N,), body-twist gradients (N, 6) or None.

        Culling, two levels: group centres, then the leaf centres of the groups that may hold the
        minimum, then the samples of the leaves that may: a ball (centre value ``v``, radius ``r``)
        is refined only when its lower bound ``v - LIP * r - slack`` is below the pose's upper bound
        ``min(v + LIP * r)`` over both sides, so the minimum is (up to the fields' Lipschitz slack)
        the brute-force one.
        """
        tm = self.dense_tree_moving if dense else self.tree_moving
        ts = self.dense_tree_static if dense else self.tree_static
        N = len(Q)
        if not gradient and kernels.available() and _compiled_shapes(tm) and _compiled_shapes(ts):
            vals = np.empty(N)
            kernels.lookup_values_into(np.ascontiguousarray(Q, dtype=float), self.sdf_static.kernel_args(),
                                       self.sdf_moving.kernel_args(), tm, ts, _LIP, self._slack, vals)
            return vals, None
        vals = np.empty(N)
        grads = np.empty((N, 6)) if gradient else None
        per_pose = tm.leaves.size // 3 + ts.leaves.size // 3
        step = max(1, _CHUNK_POINTS // max(per_pose // 4, 1))
        slack = self._slack
        for s in range(0, N, step):
            q = Q[s:s + step]
            R = q[:, :3, :3]
            t = q[:, :3, 3]
            Rt = np.swapaxes(R, 1, 2)
            ti = -np.einsum("nij,nj->ni", Rt, t)
            vgm = _group_values(self.sdf_static, tm, R, t)
            vgs = _group_values(self.sdf_moving, ts, Rt, ti)
            upper = np.minimum((vgm + _LIP * tm.group_radii).min(axis=1),
                               (vgs + _LIP * ts.group_radii).min(axis=1))
            nm, lm, vlm = _leaf_values(self.sdf_static, tm, R, t, vgm, upper, slack)
            ns, ls, vls = _leaf_values(self.sdf_moving, ts, Rt, ti, vgs, upper, slack)
            np.minimum.at(upper, nm, (vlm + _LIP * tm.radii[lm]).min(axis=1))
            np.minimum.at(upper, ns, (vls + _LIP * ts.radii[ls]).min(axis=1))
            vm, xm, gm, pm = _refine(self.sdf_static, tm, R, t, nm, lm, vlm, upper, slack, gradient)
            vs, xs, gs, ps = _refine(self.sdf_moving, ts, Rt, ti, ns, ls, vls, upper, slack, gradient)
            vals[s:s + step] = np.minimum(vm, vs)
            if gradient:
                # moving sample p: x = R p + t; body twist -> dx = R (v + w x p)
                g_body = np.einsum("nji,nj->ni", R, gm)
                gmv = np.concatenate([g_body, np.cross(pm, g_body)], axis=1)
                # static sample at y (moving frame): y' = exp(-xi) y -> dy = -(v + w x y)
                gsv = np.concatenate([-gs, -np.cross(xs, gs)], axis=1)
                grads[s:s + step] = np.where((vm <= vs)[:, None], gmv, gsv)
        return vals, grads

    def nearby_lookup(self, margin: float | None = None, reach: float | None = None) -> NearbyLookup:
        """A :class:`NearbyLookup` for one-pose queries of nearby poses (defaults: ``margin``
        0.01 L of travel between anchors, ``reach`` 0.1 L)."""
        return NearbyLookup(self, 0.01 * self.scale if margin is None else margin,
                            0.1 * self.scale if reach is None else reach)

    def signed_distance(self, q: ArrayLike) -> FloatArray:
        """Approximate min signed distance ``(N,)`` between the parts at relative poses ``q``."""
        return self._lookup(_as_poses(q), gradient=False)[0]

    def signed_distance_grad(self, q: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Signed distance ``(N,)`` and its gradient ``(N, 6)`` w.r.t. a BODY twist ``(v, w)``
        (``q_new = q @ exp(xi)``; see the module docstring). The gradient is that of the
        sample realizing the minimum (a sub-gradient where several samples tie)."""
        vals, grads = self._lookup(_as_poses(q), gradient=True)
        assert grads is not None
        return vals, grads

    def contacts(self, q: ArrayLike, threshold: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Sampled near-contacts at one pose: points ``(K, 3)`` in the static frame, unit normals
        ``(K, 3)`` in the static frame along which moving the MOVING part increases the distance,
        and the signed distances ``(K,)`` (all ``<= threshold``). Both directions are included:
        moving samples in the static field and static samples in the moving field."""
        Q = _as_poses(q)
        if len(Q) != 1:
            raise ValueError("contacts() takes one pose")
        R = Q[0, :3, :3]
        t = Q[0, :3, 3]
        _, xm, dm, gm = self.tree_moving.near(self.sdf_static, R, t, threshold, self._slack)
        ys, _, ds, gs = self.tree_static.near(self.sdf_moving, R.T, -R.T @ t, threshold, self._slack)
        pts = np.concatenate([xm, ys])  # ys: the static samples themselves (static frame)
        nrm = np.concatenate([gm, -(gs @ R.T)])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1), 1e-12)[:, None]
        return pts, nrm, np.concatenate([dm, ds])

    def signed_distance_dense(self, q: ArrayLike) -> FloatArray:
        """:meth:`signed_distance` on the DENSE sample sets (the ones :meth:`penetration_exact`
        measures depth with): batched ``(N,)``, about twice the cost."""
        return self._lookup(_as_poses(q), gradient=False, dense=True)[0]

    def dense_contacts(self, q: ArrayLike, threshold: float,
                       exact: bool = False) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`contacts` on the dense sample sets (same conventions: static-frame points,
        unit normals along which moving the MOVING part increases the distance, values).

        ``exact``: the values are exact point-mesh signed distances instead of the fields'
        (:meth:`MeshDistance.certified_signed_gradient`: every sample inside by either estimate
        measured against its nearest triangle), and the normals those distances' own gradients
        (from the nearest triangle point), not the fields'. Before, inside samples carried the
        candidate search's values, which can be far too deep, and the clearance LP stopped at
        false optima (09301: a pose "converged" at 0.00068 deep, one sample's value -0.00275;
        certified, the LP frees it in five iterations). Samples are culled by the field with
        one resolution of slack, so none whose exact value is within ``threshold`` is missed
        while the fields' error stays below their resolution.
        """
        Q = _as_poses(q)
        if len(Q) != 1:
            raise ValueError("dense_contacts() takes one pose")
        R = Q[0, :3, :3]
        t = Q[0, :3, 3]
        cull = threshold + (self._slack if exact else 0.0)
        _, xm, dm, gm = self.dense_tree_moving.near(self.sdf_static, R, t, cull, self._slack)
        ys, yl, ds, gs = self.dense_tree_static.near(self.sdf_moving, R.T, -R.T @ t, cull, self._slack)
        if exact:
            exact_static, exact_moving = self._mesh_distances()
            if len(xm):
                dm, gm = exact_static.certified_signed_gradient(xm, dm)
            if len(yl):
                ds, gs = exact_moving.certified_signed_gradient(yl, ds)
            km, ks = dm <= threshold, ds <= threshold
            xm, dm, gm, ys, ds, gs = xm[km], dm[km], gm[km], ys[ks], ds[ks], gs[ks]
        pts = np.concatenate([xm, ys])
        nrm = np.concatenate([gm, -(gs @ R.T)])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1), 1e-12)[:, None]
        return pts, nrm, np.concatenate([dm, ds])

    def sample_distance_exact(self, q: ArrayLike) -> FloatArray:
        """Least EXACT signed distance over the dense surface samples of both parts ``(N,)``.

        The dense field minimum ``m`` of each pose is computed first; every sample whose field
        value is within ``m + 2 h`` (``h`` the coarser field resolution, above the fields'
        interpolation error of about ``h / 2``) is re-measured with the exact point-mesh signed
        distance to the other part (nearest triangle, angle-weighted pseudo-normal sign), so the
        result does not carry the fields' error (:meth:`MeshDistance.least_signed`: candidate
        triangles first, then every triangle for the deepest points until the minimum is
        certain). Each sample is a point of one part's surface:
        ``-value`` (when negative) is a LOWER bound of the pose's penetration depth (a
        translation separating the parts moves that point at least that far). It misses
        overlaps narrower than the sample spacing (the coal decision does not).
        """
        Q = _as_poses(q)
        field_min = self.signed_distance_dense(Q)
        exact_static, exact_moving = self._mesh_distances()
        out = np.empty(len(Q))
        for i, qi in enumerate(Q):
            R, t = qi[:3, :3], qi[:3, 3]
            band = float(field_min[i]) + 2.0 * self._slack
            _, xm, dm, _ = self.dense_tree_moving.near(self.sdf_static, R, t, band, self._slack)
            _, yl, ds, _ = self.dense_tree_static.near(self.sdf_moving, R.T, -R.T @ t, band, self._slack)
            vals = [exact_static.least_signed(xm, dm), exact_moving.least_signed(yl, ds)]
            out[i] = float(min(vals)) if np.isfinite(min(vals)) else float(field_min[i])
        return out

    def sample_depth_exact(self, q: ArrayLike) -> FloatArray:
        """Deepest dense surface sample inside the other part by exact point-mesh distance,
        ``(N,) >= 0`` (0 when every sample is outside): ``max(0, -sample_distance_exact(q))``."""
        return np.maximum(-self.sample_distance_exact(q), 0.0)

    def _mesh_distances(self) -> tuple[MeshDistance, MeshDistance]:
        if self._exact_distances is None:
            spacing = min(self.resolution.values())  # candidates only: least_signed certifies the minimum
            self._exact_distances = (
                MeshDistance.build(self.static.vertices, self.static.faces, spacing, bvh=self._bvh_static),
                MeshDistance.build(self.moving.vertices, self.moving.faces, spacing, bvh=self._bvh_moving))
        return self._exact_distances

    # ----------------------------------------------------------------- exact queries
    def _transform(self, q: FloatArray) -> coal.Transform3s:
        return coal.Transform3s(np.ascontiguousarray(q[:3, :3]), np.ascontiguousarray(q[:3, 3]))

    def collide_exact(self, q: ArrayLike) -> NDArray[np.bool_]:
        """Exact mesh-mesh collision (coal BVH, triangles only: a part fully inside the other
        without touching triangles is NOT reported; use the sign of the distances for that)."""
        Q = _as_poses(q)
        out = np.empty(len(Q), dtype=bool)
        req = _collision_request()
        res = coal.CollisionResult()
        for i, qi in enumerate(Q):
            res.clear()
            coal.collide(self._bvh_static, self._identity, self._bvh_moving, self._transform(qi), req, res)
            out[i] = res.isCollision()
        return out

    def distance_exact(self, q: ArrayLike) -> FloatArray:
        """Exact minimum distance between the meshes (coal; 0 once they overlap)."""
        Q = _as_poses(q)
        out = np.empty(len(Q))
        req = coal.DistanceRequest()
        res = coal.DistanceResult()
        for i, qi in enumerate(Q):
            res.clear()
            d = coal.distance(self._bvh_static, self._identity, self._bvh_moving, self._transform(qi), req, res)
            out[i] = max(float(d), 0.0)
        return out

    def penetration_exact(self, q: ArrayLike, depth: str | None = None) -> FloatArray:
        """Penetration depth estimate ``(N,) >= 0``; ``depth`` overrides :attr:`exact_depth`.

        0 where coal finds no collision. Where it does: the deepest point of the DENSE sample
        sets (mesh vertices plus area samples, both directions, up to ``DENSE_SAMPLE_LIMIT``
        points per part) in the distance fields; if those samples all stay outside (a grazing
        overlap between samples), coal's largest per-triangle-pair contact depth instead, capped
        at the field resolution (coal's depth is local to a triangle pair and can be far off).

        ``exact_depth == "field"`` (default): the samples' depths are the fields' values, "exact"
        in the decision (coal) only: accurate to about the field resolution (measured on 16505 at
        h = 0.002: off by up to 0.0008 at the sleeve's hole edges, both ways). ``"points"``: the
        samples' depths are exact point-mesh distances (:meth:`sample_depth_exact`; a colliding
        pose of 09301 / 16505 takes 20.8 / 8.3 ms against the field's 2.9 / 2.0 ms); only
        overlaps narrower than the sample spacing stay approximate.
        """
        Q = _as_poses(q)
        measure = check_exact_depth(self.exact_depth if depth is None else depth, "depth")
        hit = self.collide_exact(Q)
        out = np.zeros(len(Q))
        if not np.any(hit):
            return out
        if measure == "points":
            depth_of = self.sample_depth_exact(Q[hit])
        else:
            vals, _ = self._lookup(Q[hit], gradient=False, dense=True)
            depth_of = np.maximum(-vals, 0.0)
        grazing = np.nonzero(depth_of <= 0.0)[0]
        if len(grazing):
            req = _collision_request()
            req.enable_contact = True
            req.num_max_contacts = 64
            res = coal.CollisionResult()
            hq = Q[hit]
            for j in grazing:
                res.clear()
                coal.collide(self._bvh_static, self._identity, self._bvh_moving, self._transform(hq[j]),
                             req, res)
                if res.numContacts():
                    local = max(abs(c.penetration_depth) for c in res.getContacts())
                    depth_of[j] = min(local, max(self.resolution.values()))
        out[hit] = depth_of
        return out

    def describe(self) -> dict[str, object]:
        """Numbers for reports: resolution, field sizes, build times, samples."""
        return {
            "scale": self.scale,
            "resolution": dict(self.resolution),
            "field_mb": {"static": self.sdf_static.nbytes / 1e6, "moving": self.sdf_moving.nbytes / 1e6},
            "bricks": {"static": int(self.sdf_static.bricks.shape[0]), "moving": int(self.sdf_moving.bricks.shape[0])},
            "build_seconds": dict(self.build_seconds),
            "loaded_from_cache": dict(self.loaded_from_cache),
            "samples": {"static": len(self.samples_static), "moving": len(self.samples_moving)},
        }


def relative_pose(static_pose: ArrayLike, moving_pose: ArrayLike) -> FloatArray:
    """``inv(static_pose) @ moving_pose`` (batched)."""
    return se3.inverse(static_pose) @ np.asarray(moving_pose, dtype=float)


def _prune_cache(cache_dir: Path, keep: Path) -> None:
    limit = float(os.environ.get("TWINFIT_CACHE_MAX_MB", "4096")) * 1e6
    files = sorted(cache_dir.glob("sdf-*.npz"), key=lambda p: p.stat().st_mtime)
    total = sum(p.stat().st_size for p in files)
    for p in files:
        if total <= limit:
            break
        if p == keep:
            continue
        total -= p.stat().st_size
        p.unlink(missing_ok=True)
