"""Tight-fit collision engine: sparse signed distance fields for the search, coal for the final word.

Poses ``q`` are RELATIVE: the moving part's mesh pose in the static part's mesh frame,
``q = inv(static_pose) @ moving_pose``, shape ``(N, 4, 4)`` (a single ``(4, 4)`` is accepted).

Approximate queries, vectorized over poses x samples: each part has a
:class:`~twinfit_core.freeflying.geometry.sdf.SparseSDF` and fixed surface samples
(:mod:`.samples`); a pose's signed distance is the minimum over the moving part's samples in the
static field and the static part's samples in the moving field (negative: the deepest sampled
penetration). It misses penetrations narrower than the sample spacing, and the fields'
interpolation error is about ``h/2`` at edges. One-pose queries of a slide go through a
:class:`~.nearby.NearbyLookup` (:meth:`TightFitEngine.nearby_lookup`), the same results cheaper.

Exact queries (coal BVH, one call per pose): :meth:`TightFitEngine.collide_exact`,
:meth:`TightFitEngine.distance_exact`, :meth:`TightFitEngine.penetration_exact`; in between,
:meth:`TightFitEngine.sample_distance_exact` re-measures the dense samples nearest to contact by
exact point-mesh distances, and :meth:`TightFitEngine.dense_contacts` gives the dense contacts
the clearance LP (:mod:`~twinfit_core.freeflying.search.clearance`) linearizes.

Twists: :meth:`TightFitEngine.signed_distance_grad` is the gradient with respect to a BODY twist
``xi = (v, w)`` of the moving part, ``q_new = q @ exp(xi)``: ``v`` a translation in the moving
part's mesh frame, ``w`` a rotation vector about its mesh origin, in its frame.

Fields are cached on disk (``cache_dir``, default ``$TWINFIT_CACHE`` or ``~/.cache/twinfit``) as
``sdf-<sha256 of mesh + parameters>.npz``; the cache is pruned oldest-first to
``$TWINFIT_CACHE_MAX_MB`` (default 4096 MB).
"""

from __future__ import annotations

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
from twinfit_core.freeflying.geometry import kernels
from twinfit_core.freeflying.geometry.field_cache import cached_field, default_cache_dir
from twinfit_core.freeflying.geometry.mesh_distance import MeshDistance
from twinfit_core.freeflying.geometry.meshes import Part
from twinfit_core.freeflying.geometry.nearby import NearbyLookup
from twinfit_core.freeflying.geometry.protocol import SearchEngine
from twinfit_core.freeflying.geometry.samples import (
    FIELD_LIPSCHITZ,
    SampleTree,
    compiled_shapes,
    group_values,
    leaf_values,
    refine_leaves,
    sample_surface,
    surface_area,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MIN_SAMPLES = 4096  # automatic sample count per part: area / spacing^2 within these bounds
MAX_SAMPLES = 16_384
DENSE_SAMPLE_LIMIT = 131_072
MIN_H_PER_SQRT_AREA = 1.0 / np.sqrt(200_000)  # automatic resolution: h >= sqrt(area / 200000)
_CHUNK_POINTS = 400_000  # points per vectorized field lookup (bounds memory)


def auto_resolution(part: Part, scale: float) -> float:
    """Fine SDF spacing: ``scale / 1000``, coarser for large surfaces (bounded build time and
    memory: about ``6.4 area / h^2`` <= 1.3 M exact point-mesh distances per part)."""
    area = float(part.report.area) if part.report.area > 0 else surface_area(part)
    return float(max(scale / 1000.0, np.sqrt(area) * MIN_H_PER_SQRT_AREA))


def _collision_request() -> coal.CollisionRequest:
    # coal's default break_distance (1e-3) makes it compute distance lower bounds for every
    # bounding-volume pair closer than 1 mm: far slower on a sub-millimetre fit in metres.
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
                 should_stop: Callable[[], bool] | None = None, share: TightFitEngine | None = None) -> None:
        """Each part's field is built under its :attr:`Part.limits` (``max_field_bytes``, checked
        from the grid before anything is allocated: an :class:`InputError` beyond it). ``log``
        is told a line before and after each field's build and every few seconds during it
        (minutes for large parts); ``should_stop()`` true abandons a build under way
        (:class:`~twinfit_core.freeflying.budget.OutOfTime`; nothing is cached). ``share``: an
        engine of the same parts and resolution whose fields and coal meshes this one uses
        (the same objects the disk cache would give again, without reading them)."""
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
            if share is not None and getattr(share, role) is part and share.resolution.get(role) == h:
                field = share.sdf_static if role == "static" else share.sdf_moving
                self.build_seconds[role], self.loaded_from_cache[role] = 0.0, share.loaded_from_cache[role]
                self.resolution[role] = h
                fields.append(field)
                continue
            field, cached = cached_field(part, h, self.cache_dir, log, should_stop)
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
                counts[role] = int(np.clip(surface_area(part) / spacing**2, MIN_SAMPLES, MAX_SAMPLES))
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
        if share is not None and share.static is static and share.moving is moving:
            self._bvh_static, self._bvh_moving = share._bvh_static, share._bvh_moving
        else:
            self._bvh_static = bvh_mesh(static.vertices, static.faces)
            self._bvh_moving = bvh_mesh(moving.vertices, moving.faces)
        self._identity = coal.Transform3s()
        self._exact_distances: tuple[MeshDistance, MeshDistance] | None = None
        # the engine whose exact point-mesh distances this one uses (same parts and coal meshes)
        self._share = (share if share is not None and self._bvh_static is share._bvh_static
                       and self.resolution == share.resolution else None)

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
        if not gradient and kernels.available() and compiled_shapes(tm) and compiled_shapes(ts):
            vals = np.empty(N)
            kernels.lookup_values_into(np.ascontiguousarray(Q, dtype=float), self.sdf_static.kernel_args(),
                                       self.sdf_moving.kernel_args(), tm, ts, FIELD_LIPSCHITZ, self._slack, vals)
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
            vgm = group_values(self.sdf_static, tm, R, t)
            vgs = group_values(self.sdf_moving, ts, Rt, ti)
            upper = np.minimum((vgm + FIELD_LIPSCHITZ * tm.group_radii).min(axis=1),
                               (vgs + FIELD_LIPSCHITZ * ts.group_radii).min(axis=1))
            nm, lm, vlm = leaf_values(self.sdf_static, tm, R, t, vgm, upper, slack)
            ns, ls, vls = leaf_values(self.sdf_moving, ts, Rt, ti, vgs, upper, slack)
            np.minimum.at(upper, nm, (vlm + FIELD_LIPSCHITZ * tm.radii[lm]).min(axis=1))
            np.minimum.at(upper, ns, (vls + FIELD_LIPSCHITZ * ts.radii[ls]).min(axis=1))
            vm, xm, gm, pm = refine_leaves(self.sdf_static, tm, R, t, nm, lm, vlm, upper, slack, gradient)
            vs, xs, gs, ps = refine_leaves(self.sdf_moving, ts, Rt, ti, ns, ls, vls, upper, slack, gradient)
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
        measured against its nearest triangle, so no inside sample carries a candidate search's
        too-deep value), and the normals those distances' own gradients (from the nearest
        triangle point), not the fields'. Samples are culled by the field with one resolution of
        slack, so none whose exact value is within ``threshold`` is missed while the fields'
        error stays below their resolution.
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

    def prepare_exact(self, should_stop: Callable[[], bool] | None = None) -> float:
        """Builds, once, what the exact depths by points (:meth:`sample_distance_exact`) need: both
        parts' exact point-mesh distances (seconds on parts of 100k faces; else the first call
        builds them). ``should_stop()`` true between the steps of the build raises
        :class:`~twinfit_core.freeflying.budget.OutOfTime` (nothing is kept). Returns the seconds
        it took."""
        t = time.perf_counter()
        self._mesh_distances(should_stop)
        return time.perf_counter() - t

    def _mesh_distances(self, should_stop: Callable[[], bool] | None = None) -> tuple[MeshDistance, MeshDistance]:
        if self._exact_distances is None and self._share is not None:  # the same parts, spacing and meshes
            self._exact_distances = self._share._mesh_distances(should_stop)
        if self._exact_distances is None:
            spacing = min(self.resolution.values())  # candidates only: least_signed certifies the minimum
            static = MeshDistance.build(self.static.vertices, self.static.faces, spacing, bvh=self._bvh_static,
                                        should_stop=should_stop)
            moving = MeshDistance.build(self.moving.vertices, self.moving.faces, spacing, bvh=self._bvh_moving,
                                        should_stop=should_stop)
            self._exact_distances = (static, moving)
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
        in the decision (coal) only: accurate to about the field resolution. ``"points"``: the
        samples' depths are exact point-mesh distances (:meth:`sample_depth_exact`, several
        times slower a colliding pose); only overlaps narrower than the sample spacing stay
        approximate.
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


def search_engine(engine: SearchEngine, samples: int | None) -> SearchEngine:
    """A copy of a :class:`TightFitEngine` with ``samples`` surface samples per part for the search.

    The search's signed distances are approximate anyway (post-processing and the exact checks
    use the full engine); fewer samples make each query several times cheaper. The fields and
    coal meshes are the engine's own (same resolution; ``share``). Other engines, and engines
    with no more samples than that, are used as given.
    """
    if samples is None or not isinstance(engine, TightFitEngine):
        return engine
    if min(len(engine.samples_static), len(engine.samples_moving)) <= samples:
        return engine
    resolution = getattr(engine, "resolution", {})
    h = max(resolution.values()) if resolution and len(set(resolution.values())) == 1 else None
    return TightFitEngine(engine.static, engine.moving, resolution=h, cache_dir=engine.cache_dir,
                          surface_samples=samples, share=engine)
