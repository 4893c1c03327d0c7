"""One-pose signed distances and gradients along a slide, from the samples kept at an anchor pose.

A slide or a retract asks for one pose at a time, each a small step from the last; the full
lookup of :class:`~.engine.TightFitEngine` pays its three culling levels on every call. A
:class:`NearbyLookup` bounds every leaf once at an anchor, keeps the samples that may become the
minimum within a travel margin, and gives the full lookup's result (to rounding) from those alone.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from twinfit_core import se3
from twinfit_core.freeflying.geometry import kernels
from twinfit_core.freeflying.geometry.samples import FIELD_LIPSCHITZ
from twinfit_core.freeflying.geometry.twists import TwistFrame, pose_distance

if TYPE_CHECKING:
    from twinfit_core.freeflying.geometry.engine import TightFitEngine

FloatArray = NDArray[np.float64]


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
    (fields Lipschitz with ``FIELD_LIPSCHITZ``, up to the interpolation ``slack``).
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
        upper = min(float(np.min(vm + FIELD_LIPSCHITZ * tm.radii)), float(np.min(vs + FIELD_LIPSCHITZ * ts.radii)))
        # leaves that may hold the minimum anywhere within the margin (a sample starting above
        # the minimum + 2 LIP margin ends above the minimum + LIP margin, which is the most the
        # minimum can grow by)
        cut = upper + 2.0 * FIELD_LIPSCHITZ * self.margin
        keep_m = np.nonzero(vm - FIELD_LIPSCHITZ * tm.radii - e.slack <= cut)[0]
        keep_s = np.nonzero(vs - FIELD_LIPSCHITZ * ts.radii - e.slack <= cut)[0]
        moving = tm.leaves[keep_m][tm.real[keep_m]]
        static = ts.leaves[keep_s][ts.real[keep_s]]
        return self._keep(q, moving, static)

    def _set_anchor_compiled(self, q: FloatArray) -> tuple[float, FloatArray]:
        """:meth:`_set_anchor` with the leaves bounded and gathered by the compiled loop (the same
        samples: the same products, sums and comparisons; ``test_kernels``)."""
        e = self.engine
        moving, static = kernels.anchor_samples(q, -(q[:3, :3].T @ q[:3, 3]), e.tree_moving, e.tree_static,
                                                e.sdf_static.kernel_args(), e.sdf_moving.kernel_args(), FIELD_LIPSCHITZ, e.slack,
                                                2.0 * FIELD_LIPSCHITZ * self.margin)
        return self._keep(q, moving, static)

    def _keep(self, q: FloatArray, moving: FloatArray, static: FloatArray) -> tuple[float, FloatArray]:
        """The anchor's own lookup on the samples that may hold the minimum within the margin;
        keeps those that may still become it."""
        e = self.engine
        value, grad, v_m, v_s = self._query(q, moving, static)
        cut = value + 2.0 * FIELD_LIPSCHITZ * self.margin + e.slack  # the same rule, sample by sample
        self._moving = moving[v_m <= cut]
        self._static = static[v_s <= cut]
        self._bound = value + FIELD_LIPSCHITZ * self.margin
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
