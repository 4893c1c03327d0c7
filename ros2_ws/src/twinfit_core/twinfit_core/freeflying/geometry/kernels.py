"""Compiled loops of the searches' hottest small calls (numba, when installed).

One module because numba compiles and caches these loops together (:func:`_compile` registers
them all at once, and they call each other's compiled helpers).

- :func:`sdf_query_into`: :meth:`SparseSDF.query <twinfit_core.freeflying.geometry.sdf.SparseSDF.query>`
  as one loop over the points, in the numpy code's precision and order (float32 tables and
  coordinates, float64 interpolation weights): the same values to rounding.
- :func:`separating_twist_into`: the projected Gauss–Seidel sweeps of
  :func:`~twinfit_core.freeflying.search.sliding.separating_twist`.
- The one-pose moves of every slide step: :func:`apply_scaled_twist_into`,
  :func:`pose_distance_parts` (up to numpy's arctan, which the caller keeps: its rounding differs
  from libm's), :func:`project_into`, :func:`twist_parts` and :func:`center_quat_into` (the twist
  between two poses, a tree node's keys), :func:`nearby_query_into` and :func:`anchor_samples` (the
  nearby lookup), :func:`lookup_values_into` (the engine's three-level lookup, pose by pose).

Their Python forms spend most of their time in the fixed cost of a few dozen tiny numpy calls;
here each is one call. Products and sums are ordered as numpy's are with OpenBLAS's Haswell
kernels (3x3 products and dot products as fused chains, gemv of six columns as
``(p0 + p2) + (p1 + p3) + fma(a4, x4, p5)``, three-term ``einsum`` as ``(p0 + p2) + p1``), so where
numpy's kernels round alike the two give the same bits and a seed the same search; elsewhere
they agree to rounding and a search may branch differently.

``available()`` tells whether the compiled loops are used; ``TWINFIT_KERNELS=numpy`` turns them
off. Without numba the numpy code runs unchanged: numba is an optional dependency.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

__all__ = ["anchor_samples", "apply_scaled_twist_into", "available", "center_quat_into", "lookup_values_into", "nearby_query_into", "pose_distance_parts",
           "project_into", "sdf_query_into", "separating_twist_into", "twist_parts"]


def _query_loop(p, origin, inv_H, H, hi, cell_flat, s1, s2, B, bricks_flat, far_flat, fs1, fs2,
                inv_h, gradient, out_val, out_grad):  # pragma: no cover - compiled
    n1 = B + 1
    bstride0 = n1 * n1
    n1_3 = n1 * n1 * n1
    fstride0 = fs1 * fs2
    u = np.empty(3, dtype=np.float32)
    uc = np.empty(3, dtype=np.float32)
    ci = np.empty(3, dtype=np.int32)
    f = np.empty(3, dtype=np.float64)
    c = np.empty(8, dtype=np.float32)
    i0 = np.empty(3, dtype=np.int64)
    for n in range(p.shape[0]):
        outside = False
        for a in range(3):
            u[a] = np.float32((p[n, a] - origin[a]) * inv_H)
            v = u[a]
            if not v >= np.float32(0.0):  # also NaN: a cell index in range whatever the input
                v = np.float32(0.0)
            if v > hi[a]:
                v = hi[a]
            uc[a] = v
            if u[a] != v:
                outside = True
            ci[a] = np.int32(v)
        bid = cell_flat[(ci[0] * s1 + ci[1]) * s2 + ci[2]]
        if bid >= 0:
            for a in range(3):
                loc = (np.float64(uc[a]) - np.float64(ci[a])) * B
                k = np.int32(loc)
                if k > B - 1:
                    k = B - 1
                i0[a] = k
                f[a] = loc - k
            base = np.int64(bid) * n1_3 + (i0[0] * n1 + i0[1]) * n1 + i0[2]
            s0, sy, table, scale = bstride0, n1, bricks_flat, inv_h
        else:
            for a in range(3):
                f[a] = np.float64(uc[a]) - np.float64(ci[a])
            base = np.int64(ci[0]) * fstride0 + ci[1] * fs2 + ci[2]
            s0, sy, table, scale = fstride0, fs2, far_flat, inv_H
        # corners x-major, then y, then z: index 4 i + 2 j + k
        for i in range(2):
            for j in range(2):
                for k in range(2):
                    c[4 * i + 2 * j + k] = table[base + i * s0 + j * sy + k]
        fx, fy, fz = f[0], f[1], f[2]
        # z first: cz[2 i + j]; the float32 differences stay float32, as in numpy
        cz00 = c[0] + np.float32(c[1] - c[0]) * fz
        cz01 = c[2] + np.float32(c[3] - c[2]) * fz
        cz10 = c[4] + np.float32(c[5] - c[4]) * fz
        cz11 = c[6] + np.float32(c[7] - c[6]) * fz
        cy0 = cz00 + (cz01 - cz00) * fy
        cy1 = cz10 + (cz11 - cz10) * fy
        val = np.float32(cy0 + (cy1 - cy0) * fx)
        if gradient:
            gx = cy1 - cy0
            dy0 = cz01 - cz00
            dy1 = cz11 - cz10
            gy = dy0 + (dy1 - dy0) * fx
            dz00 = np.float32(c[1] - c[0])
            dz01 = np.float32(c[3] - c[2])
            dz10 = np.float32(c[5] - c[4])
            dz11 = np.float32(c[7] - c[6])
            dzy0 = dz00 + np.float32(dz01 - dz00) * fy
            dzy1 = dz10 + np.float32(dz11 - dz10) * fy
            gz = dzy0 + (dzy1 - dzy0) * fx
            out_grad[n, 0] = np.float64(np.float32(gx * scale))
            out_grad[n, 1] = np.float64(np.float32(gy * scale))
            out_grad[n, 2] = np.float64(np.float32(gz * scale))
        out = np.float64(val)
        if outside:
            v0 = np.float64(np.float32(u[0] - uc[0])) * H
            v1 = np.float64(np.float32(u[1] - uc[1])) * H
            v2 = np.float64(np.float32(u[2] - uc[2])) * H
            dist = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
            out = max(out, 0.0) + dist
            if gradient:
                d = max(dist, 1e-300)
                out_grad[n, 0] = v0 / d
                out_grad[n, 1] = v1 / d
                out_grad[n, 2] = v2 / d
        out_val[n] = out


def _separating_loop(a, b, sq, iterations, xi):  # pragma: no cover - compiled
    m, k = a.shape
    lam = np.zeros(m)
    for _ in range(iterations):
        changed = False
        for i in range(m):
            s = 0.0
            for j in range(k):
                s = _fma(a[i, j], xi[j], s)
            new = max(0.0, lam[i] + (b[i] - s) / sq[i])
            if new != lam[i]:
                d = new - lam[i]
                for j in range(k):
                    xi[j] += d * a[i, j]
                lam[i] = new
                changed = True
        if not changed:
            break


def _matmul3_into(A, B, out):  # pragma: no cover - compiled
    """``A @ B`` of 3x3 blocks as numpy's (OpenBLAS) product rounds it: a fused chain per entry."""
    for i in range(3):
        for j in range(3):
            s = A[i, 0] * B[0, j]
            s = _fma(A[i, 1], B[1, j], s)
            out[i, j] = _fma(A[i, 2], B[2, j], s)


def _matvec3(A, v, i):  # pragma: no cover - compiled
    """Entry ``i`` of ``np.einsum("ij,j->i", A, v)`` for a 3x3 ``A``: numpy sums it (p0 + p2) + p1."""
    return (A[i, 0] * v[0] + A[i, 2] * v[2]) + A[i, 1] * v[1]


def _apply_scaled_twist_loop(q, xs, center, rho, out):  # pragma: no cover - compiled
    """``apply_twist(q, frame.unscale(xs), frame)`` of one pose (sliding.py), operation for operation."""
    x = xs[3] / rho
    y = xs[4] / rho
    z = xs[5] / rho
    theta = math.sqrt(x * x + y * y + z * z)
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2] = -z, y
    K[1, 0], K[1, 2] = z, -x
    K[2, 0], K[2, 1] = -y, x
    if theta < 1e-8:
        a, b = 1.0 - theta * theta / 6.0, 0.5 - theta * theta / 24.0
    else:
        a = math.sin(theta) / theta
        b = (1.0 - math.cos(theta)) / (theta * theta)
    KK = np.empty((3, 3))
    _matmul3_into(K, K, KK)
    Rw = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            Rw[i, j] = ((1.0 if i == j else 0.0) + a * K[i, j]) + b * KK[i, j]
    R = q[:3, :3]
    cw = np.empty(3)
    d = np.empty(3)
    for i in range(3):
        cw[i] = _matvec3(R, center, i) + q[i, 3]
    for i in range(3):
        d[i] = q[i, 3] - cw[i]
    _matmul3_into(Rw, R, out)
    for i in range(3):
        out[i, 3] = (_matvec3(Rw, d, i) + cw[i]) + xs[i]
        out[3, i] = 0.0
    out[3, 3] = 1.0


def _quat_of(m):  # pragma: no cover - compiled
    """``se3._matrix_to_quat_one`` (Shepperd, normalized, ``w >= 0``) of a 3x3 block, operation for
    operation; NaNs when the norm is degenerate (where it raises)."""
    t = m[0, 0] + m[1, 1] + m[2, 2]
    k, best = 0, m[0, 0]
    if m[1, 1] > best:
        k, best = 1, m[1, 1]
    if m[2, 2] > best:
        k, best = 2, m[2, 2]
    if t > best:
        k = 3
    if k == 0:
        s = math.sqrt(max(1 + m[0, 0] - m[1, 1] - m[2, 2], 1e-12)) * 2
        qx, qy, qz, qw = 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s
    elif k == 1:
        s = math.sqrt(max(1 + m[1, 1] - m[0, 0] - m[2, 2], 1e-12)) * 2
        qx, qy, qz, qw = (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s
    elif k == 2:
        s = math.sqrt(max(1 + m[2, 2] - m[0, 0] - m[1, 1], 1e-12)) * 2
        qx, qy, qz, qw = (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s
    else:
        s = math.sqrt(max(1 + t, 1e-12)) * 2
        qx, qy, qz, qw = (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not n >= 1e-12 or not math.isfinite(n):
        return math.nan, math.nan, math.nan, math.nan
    qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
    if qw < 0.0:
        return -qx, -qy, -qz, -qw
    return qx, qy, qz, qw


def _pose_distance_parts(q0, q1, center, out):  # pragma: no cover - compiled
    """``pose_distance`` of two poses (sliding.py) up to the arctan: ``out`` = (centre distance,
    |vector part|, |w|) of the relative rotation's quaternion; NaN when its norm is degenerate."""
    c = np.empty(3)
    for i in range(3):
        c[i] = (_matvec3(q1, center, i) + q1[i, 3]) - (_matvec3(q0, center, i) + q0[i, 3])
    out[0] = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
    m = np.empty((3, 3))
    _matmul3_into(q0[:3, :3].T, q1[:3, :3], m)
    qx, qy, qz, qw = _quat_of(m)
    out[1] = math.sqrt(qx * qx + qy * qy + qz * qz)
    out[2] = abs(qw)


def _twist_parts(q0, q1, center, out):  # pragma: no cover - compiled
    """``twist_between`` of two poses (sliding.py) up to the arctan: ``out`` = (centre displacement
    (3), the relative rotation's quaternion normalized again as ``se3._quat_to_rotvec_one`` does (4),
    its vector part's length); NaN where a norm is degenerate."""
    for i in range(3):
        out[i] = (_matvec3(q1, center, i) + q1[i, 3]) - (_matvec3(q0, center, i) + q0[i, 3])
    m = np.empty((3, 3))
    _matmul3_into(q1[:3, :3], q0[:3, :3].T, m)
    x, y, z, w = _quat_of(m)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n >= 1e-12 or not math.isfinite(n):
        for i in range(3, 8):
            out[i] = math.nan
        return
    x, y, z, w = x / n, y / n, z / n, w / n
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    out[3], out[4], out[5], out[6] = x, y, z, w
    out[7] = math.sqrt(x * x + y * y + z * z)


def _center_quat(q, center, out):  # pragma: no cover - compiled
    """A tree node's keys (tree.py): ``world_center(q)`` (3) and ``matrix_to_quat(q[:3, :3])`` (4)."""
    for i in range(3):
        out[i] = _matvec3(q, center, i) + q[i, 3]
    out[3], out[4], out[5], out[6] = _quat_of(q)


def _dot(a, b):  # pragma: no cover - compiled
    """``a @ b`` of two vectors as numpy's (OpenBLAS ddot) rounds it: a fused chain."""
    s = 0.0
    for j in range(a.shape[0]):
        s = _fma(a[j], b[j], s)
    return s


def _gemv6(a, x):  # pragma: no cover - compiled
    """One entry of numpy's ``a @ x`` for ``a (m >= 2, 6)``: OpenBLAS's transposed gemv on x86-64
    with FMA sums the first four products in pairs, ``(p0 + p2) + (p1 + p3)``, and adds
    ``fma(a4, x4, p5)`` (checked entry by entry on this machine's CPU; ``test_kernels``)."""
    head = (a[0] * x[0] + a[2] * x[2]) + (a[1] * x[1] + a[3] * x[3])
    return head + _fma(a[4], x[4], a[5] * x[5])


def _project_loop(d, a, tol, out):  # pragma: no cover - compiled
    """:func:`~twinfit_core.freeflying.search.sliding.project_twist` (Gram-Schmidt on the violated rows);
    ``out`` holds the projected step. The violations are summed as numpy's ``a @ x`` sums them
    (:func:`_gemv6`; one row: a dot product), so equal rows tie the same way."""
    m, k = a.shape
    basis = np.zeros((k, k))
    nb = 0
    active = np.zeros(m, dtype=np.bool_)
    limit = -tol * max(1.0, math.sqrt(_dot(d, d)))
    for j in range(k):
        out[j] = d[j]
    for _ in range(min(m, k)):
        i_best, v_best = -1, math.inf
        for i in range(m):
            if not active[i]:
                v = _gemv6(a[i], out) if m >= 2 and k == 6 else _dot(a[i], out)
                if v < v_best:
                    i_best, v_best = i, v
        if i_best < 0 or v_best >= limit:
            break
        active[i_best] = True
        e = a[i_best].copy()
        for r in range(nb):
            s = _dot(e, basis[r])
            for j in range(k):
                e[j] = e[j] - s * basis[r, j]
        ne = math.sqrt(_dot(e, e))
        if ne > 1e-9:
            for j in range(k):
                basis[nb, j] = e[j] / ne
            nb += 1
        for j in range(k):
            out[j] = d[j]
        for r in range(nb):
            s = _dot(out, basis[r])
            for j in range(k):
                out[j] = out[j] - s * basis[r, j]
        if nb >= k:
            for j in range(k):
                out[j] = 0.0
            return


def _field_query(x, f, gradient, out_val, out_grad):  # pragma: no cover - compiled
    """:func:`_query_loop` on a field given as its argument tuple (``SparseSDF.kernel_args``)."""
    _query_loop(x, f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8], f[9], f[10], f[11], f[12], gradient,
                out_val, out_grad)


def _points_rt(P, R, t, out):  # pragma: no cover - compiled
    """``P @ R.T + t`` as numpy's matrix product rounds it for ``P (n >= 2, 3)`` (fused chains)."""
    for r in range(P.shape[0]):
        for i in range(3):
            s = P[r, 0] * R[i, 0]
            s = _fma(P[r, 1], R[i, 1], s)
            out[r, i] = _fma(P[r, 2], R[i, 2], s) + t[i]


def _points_r(P, R, t, out):  # pragma: no cover - compiled
    """``P @ R + t`` (numpy's ``P @ swapaxes(R.T)``), rounded the same way."""
    for r in range(P.shape[0]):
        for i in range(3):
            s = P[r, 0] * R[0, i]
            s = _fma(P[r, 1], R[1, i], s)
            out[r, i] = _fma(P[r, 2], R[2, i], s) + t[i]


def _points(P, R, t, static_side, out):  # pragma: no cover - compiled
    """A side's samples in the other part's frame: moving ``R p + t``, static ``R^T y + t`` (``t`` then
    the moving frame's ``-R^T t``)."""
    if static_side:
        _points_r(P, R, t, out)
    else:
        _points_rt(P, R, t, out)


def _nearby_loop(moving, static, q, ti, fs, fm, v_m, g_m, v_s, g_s, grad):  # pragma: no cover - compiled
    """``NearbyLookup._query`` (engine.py) on given samples: the moving samples ``R p + t`` in the
    static part's field ``fs``, the static ones ``R^T y + ti`` (``ti = -R^T t``) in the moving part's
    ``fm`` (each a field's ``SparseSDF.kernel_args``); fills every sample's value and gradient;
    returns the side of the minimum (0 moving, 1 static, -1 none) and its index, and for the moving
    side its body-twist gradient in ``grad``. Points as numpy's matrix products round them (the
    caller keeps one-sample batches of moving samples, which numpy multiplies another way)."""
    R, t = q[:3, :3], q[:3, 3]
    x = np.empty((moving.shape[0], 3))
    y = np.empty((static.shape[0], 3))
    _points_rt(moving, R, t, x)
    _points_r(static, R, ti, y)
    _field_query(x, fs, True, v_m, g_m)
    _field_query(y, fm, True, v_s, g_s)
    i_m, vm = _first_min(v_m)
    i_s, vs = _first_min(v_s)
    if i_m < 0 and i_s < 0:
        return -1, -1
    if i_m >= 0 and (i_s < 0 or vm <= vs):
        for a in range(3):  # np.einsum("ji,j->i", R, g): summed in order
            grad[a] = (q[0, a] * g_m[i_m, 0] + q[1, a] * g_m[i_m, 1]) + q[2, a] * g_m[i_m, 2]
        p0, p1, p2 = moving[i_m, 0], moving[i_m, 1], moving[i_m, 2]
        b0, b1, b2 = grad[0], grad[1], grad[2]
        grad[3] = p1 * b2 - p2 * b1
        grad[4] = p2 * b0 - p0 * b2
        grad[5] = p0 * b1 - p1 * b0
        return 0, i_m
    return 1, i_s


def _anchor_samples(q, ti, c_m, r_m, leaves_m, real_m, c_s, r_s, leaves_s, real_s, fs, fm, lip, slack,
                    two_lip_margin):  # pragma: no cover - compiled
    """The samples ``NearbyLookup._set_anchor`` (engine.py) looks up at an anchor: every leaf of
    both sample trees bounded at its centre (moving leaves in the static part's field ``fs``,
    static ones in ``fm``), the leaves that may hold the minimum within the margin kept, their
    real samples in order. Returns ``(moving samples, static samples)``."""
    R, t = q[:3, :3], q[:3, 3]
    x = np.empty((c_m.shape[0], 3))
    y = np.empty((c_s.shape[0], 3))
    _points_rt(c_m, R, t, x)
    _points_r(c_s, R, ti, y)
    vm, vs = np.empty(c_m.shape[0]), np.empty(c_s.shape[0])
    none = np.empty((0, 3))
    _field_query(x, fs, False, vm, none)
    _field_query(y, fm, False, vs, none)
    cut = min(_least_bound(vm, r_m, lip), _least_bound(vs, r_s, lip)) + two_lip_margin
    return (_gather(vm, r_m, leaves_m, real_m, lip, slack, cut),
            _gather(vs, r_s, leaves_s, real_s, lip, slack, cut))


def _least_bound(v, radii, lip):  # pragma: no cover - compiled
    """``min(v + lip * radii)`` (an upper bound of the least distance), +inf when empty."""
    up = math.inf
    for r in range(v.shape[0]):
        up = min(up, v[r] + lip * radii[r])
    return up


def _gather(v, radii, leaves, real, lip, slack, cut):  # pragma: no cover - compiled
    """``leaves[keep][real[keep]]`` for the leaves with ``v - lip * radii - slack <= cut``."""
    n = 0
    for r in range(v.shape[0]):
        if v[r] - lip * radii[r] - slack <= cut:
            for k in range(leaves.shape[1]):
                n += real[r, k]
    out = np.empty((n, 3))
    n = 0
    for r in range(v.shape[0]):
        if v[r] - lip * radii[r] - slack <= cut:
            for k in range(leaves.shape[1]):
                if real[r, k]:
                    out[n, 0], out[n, 1], out[n, 2] = leaves[r, k, 0], leaves[r, k, 1], leaves[r, k, 2]
                    n += 1
    return out


def _side_leaves(f, gr, c, r, R, t, static_side, vg, upper, lip, slack, keep, vl,
                 leaf_up):  # pragma: no cover - compiled
    """Level two of ``engine._lookup`` on one side: the groups whose bound reaches below ``upper``
    (``keep``), their leaves' centre values (``vl``); returns ``leaf_up`` lowered by their bounds."""
    gs = c.shape[0] // gr.shape[0]
    xl = np.empty((gs, 3))
    vals = np.empty(gs)
    none = np.empty((0, 3))
    for g in range(gr.shape[0]):
        keep[g] = vg[g] - lip * gr[g] - slack <= upper
        if keep[g]:
            _points(c[g * gs:(g + 1) * gs], R, t, static_side, xl)
            _field_query(xl, f, False, vals, none)
            for k in range(gs):
                vl[g * gs + k] = vals[k]
                leaf_up = min(leaf_up, vals[k] + lip * r[g * gs + k])
    return leaf_up


def _side_min(f, r, leaves, R, t, static_side, keep, vl, leaf_up, lip, slack):  # pragma: no cover - compiled
    """Level three on one side: the least sample value of the kept groups' leaves whose bound
    reaches below ``leaf_up``, the first least in leaf order (numpy's ``refine_leaves``)."""
    gs = leaves.shape[0] // keep.shape[0]
    xp = np.empty((leaves.shape[1], 3))
    vp = np.empty(leaves.shape[1])
    none = np.empty((0, 3))
    best = math.inf
    for g in range(keep.shape[0]):
        if not keep[g]:
            continue
        for c in range(g * gs, (g + 1) * gs):
            if vl[c] - lip * r[c] - slack <= leaf_up:
                _points(leaves[c], R, t, static_side, xp)
                _field_query(xp, f, False, vp, none)
                i, vmin = _first_min(vp)
                if i >= 0 and vmin < best:
                    best = vmin
    return best


def _lookup_values(Q, fs, fm, tm_gc, tm_gr, tm_c, tm_r, tm_l, ts_gc, ts_gr, ts_c, ts_r, ts_l, lip, slack,
                   out):  # pragma: no cover - compiled
    """``TightFitEngine._lookup(Q, gradient=False)`` (engine.py) pose by pose: the least field value
    over both sample trees, culled in the same three levels with the same bounds, points rounded
    as numpy's products round them, the first least sample in numpy's order."""
    none = np.empty((0, 3))
    xg_m, xg_s = np.empty((tm_gc.shape[0], 3)), np.empty((ts_gc.shape[0], 3))
    vg_m, vg_s = np.empty(tm_gc.shape[0]), np.empty(ts_gc.shape[0])
    vl_m, vl_s = np.empty(tm_c.shape[0]), np.empty(ts_c.shape[0])
    keep_m, keep_s = np.empty(tm_gc.shape[0], dtype=np.bool_), np.empty(ts_gc.shape[0], dtype=np.bool_)
    ti = np.empty(3)
    for n in range(Q.shape[0]):
        R = Q[n, :3, :3]
        t = Q[n, :3, 3]
        for i in range(3):  # -np.einsum("nij,nj->ni", R^T, t): summed in order
            ti[i] = -((R[0, i] * t[0] + R[1, i] * t[1]) + R[2, i] * t[2])
        # groups: moving samples in the static part's field (R p + t), static ones in the moving part's
        _points_rt(tm_gc, R, t, xg_m)
        _points_r(ts_gc, R, ti, xg_s)
        _field_query(xg_m, fs, False, vg_m, none)
        _field_query(xg_s, fm, False, vg_s, none)
        upper = min(_least_bound(vg_m, tm_gr, lip), _least_bound(vg_s, ts_gr, lip))
        # both sides' leaves bound the pose before either side's samples are looked up
        leaf_up = _side_leaves(fs, tm_gr, tm_c, tm_r, R, t, False, vg_m, upper, lip, slack, keep_m, vl_m, upper)
        leaf_up = _side_leaves(fm, ts_gr, ts_c, ts_r, R, ti, True, vg_s, upper, lip, slack, keep_s, vl_s, leaf_up)
        out[n] = min(_side_min(fs, tm_r, tm_l, R, t, False, keep_m, vl_m, leaf_up, lip, slack),
                     _side_min(fm, ts_r, ts_l, R, ti, True, keep_s, vl_s, leaf_up, lip, slack))


def _first_min(v):  # pragma: no cover - compiled
    """``np.argmin``'s index (the first minimum; the first NaN if any) and value; -1 when the
    minimum is +inf or there is none (the caller's ``math.inf`` for an empty side)."""
    best, i_best = math.inf, -1
    for i in range(v.shape[0]):
        if v[i] != v[i]:
            return i, v[i]
        if v[i] < best or i_best < 0:
            best, i_best = v[i], i
    if i_best >= 0 and best == math.inf:
        return -1, best
    return i_best, best


_fma: Any = None  # the fma intrinsic, once numba is imported (see _compile)
_compiled: dict[str, Any] = {}  # filled once, on first use (importing numba is slow)


def _compile() -> None:
    """Imports numba and wraps the loops (compiled at their first call, cached on disk)."""
    # the loops' callees are module globals: numba looks them up when it compiles a caller
    global _fma, _matmul3_into, _matvec3, _dot, _gemv6, _query_loop, _first_min, _quat_of, _gather, _points_rt
    global _points_r, _points, _field_query, _least_bound, _side_leaves, _side_min
    _compiled["done"] = True
    if os.environ.get("TWINFIT_KERNELS", "numba") == "numpy":
        return
    try:  # optional: without numba the callers run their numpy code
        import numba
        from llvmlite import ir
        from numba.core import types
        from numba.extending import intrinsic
    except ImportError:  # pragma: no cover - exercised where numba is not installed
        return

    @intrinsic
    def fma(typingctx, x, y, z):  # pragma: no cover - compiled
        """``x * y + z`` rounded once (LLVM's fma intrinsic)."""
        sig = types.float64(types.float64, types.float64, types.float64)

        def codegen(context, builder, signature, args):
            f64 = ir.DoubleType()
            fn = builder.module.declare_intrinsic("llvm.fma", [f64], ir.FunctionType(f64, [f64] * 3))
            return builder.call(fn, args)

        return sig, codegen

    _fma = fma  # _separating_loop's callee, looked up when numba compiles it
    # cache=True: compiled once per installation into __pycache__ (or NUMBA_CACHE_DIR), not per process
    njit = numba.njit(cache=True, nogil=True, error_model="numpy")

    def jit(f: Any) -> Any:  # a second _compile (tests clear _compiled) finds the callees compiled
        return njit(getattr(f, "py_func", f))

    _compiled["query"] = _query_loop = jit(_query_loop)
    _compiled["separating"] = jit(_separating_loop)
    # callees first (a caller is compiled against the dispatchers these names hold)
    _matmul3_into, _matvec3, _dot, _gemv6, _quat_of = (jit(f) for f in (_matmul3_into, _matvec3, _dot, _gemv6,
                                                                        _quat_of))
    _first_min, _gather, _least_bound, _field_query = (jit(f) for f in (_first_min, _gather, _least_bound,
                                                                        _field_query))
    _points_rt, _points_r = jit(_points_rt), jit(_points_r)
    _points = jit(_points)
    _side_leaves, _side_min = jit(_side_leaves), jit(_side_min)
    _compiled["apply_twist"] = jit(_apply_scaled_twist_loop)
    _compiled["pose_distance"] = jit(_pose_distance_parts)
    _compiled["twist"] = jit(_twist_parts)
    _compiled["center_quat"] = jit(_center_quat)
    _compiled["project"] = jit(_project_loop)
    _compiled["nearby"] = jit(_nearby_loop)
    _compiled["anchor"] = jit(_anchor_samples)
    _compiled["lookup"] = jit(_lookup_values)

def available() -> bool:
    """Whether the compiled loops are used (numba installed and not turned off)."""
    if "done" not in _compiled:
        _compile()
    return "query" in _compiled


def separating_twist_into(a: np.ndarray, b: np.ndarray, sq: np.ndarray, iterations: int, xi: np.ndarray) -> None:
    """Sweeps of :func:`~twinfit_core.freeflying.search.sliding.separating_twist` on rows ``a (m, k)``
    (float64, C-contiguous), requirements ``b``, squared row norms ``sq``; ``xi (k,)`` starts at
    zero and holds the result."""
    _compiled["separating"](a, b, sq, int(iterations), xi)


def sdf_query_into(p: np.ndarray, field: tuple, gradient: bool, out_val: np.ndarray, out_grad: np.ndarray) -> None:
    """Fills ``out_val (n,)`` and, if ``gradient``, ``out_grad (n, 3)`` for points ``p (n, 3)``
    (float64, C-contiguous); ``field`` is the field's own (flattened) tables,
    ``SparseSDF.kernel_args()``."""
    _compiled["query"](p, *field, gradient, out_val, out_grad)


def apply_scaled_twist_into(q: np.ndarray, xs: np.ndarray, center: np.ndarray, rho: float, out: np.ndarray) -> None:
    """One pose ``q (4, 4)`` moved by the scaled twist ``xs (6,)`` about ``center`` (``rho``): ``out (4, 4)``."""
    _compiled["apply_twist"](q, xs, center, rho, out)


def pose_distance_parts(q0: np.ndarray, q1: np.ndarray, center: np.ndarray, out: np.ndarray) -> None:
    """``out (3,)``: centre distance, |vector part| and |w| of the relative rotation (NaN: degenerate)."""
    _compiled["pose_distance"](q0, q1, center, out)


def project_into(d: np.ndarray, a: np.ndarray, tol: float, out: np.ndarray) -> None:
    """:func:`~twinfit_core.freeflying.search.sliding.project_twist` of ``d (k,)`` off rows ``a (m, k)`` into ``out``."""
    _compiled["project"](d, a, tol, out)


def nearby_query_into(moving: np.ndarray, static: np.ndarray, q: np.ndarray, ti: np.ndarray, fs: tuple,
                      fm: tuple, v_m: np.ndarray, g_m: np.ndarray, v_s: np.ndarray, g_s: np.ndarray,
                      grad: np.ndarray) -> tuple[int, int]:
    """:func:`_nearby_loop`: ``(side, index)`` of the least sample (side 0 moving, 1 static, -1 none)."""
    side, index = _compiled["nearby"](moving, static, q, ti, fs, fm, v_m, g_m, v_s, g_s, grad)
    return int(side), int(index)


def twist_parts(q0: np.ndarray, q1: np.ndarray, center: np.ndarray, out: np.ndarray) -> None:
    """``out (8,)``: centre displacement, the relative rotation's unit quaternion and its vector
    part's length (NaN: degenerate) of ``twist_between``."""
    _compiled["twist"](q0, q1, center, out)


def center_quat_into(q: np.ndarray, center: np.ndarray, out: np.ndarray) -> None:
    """``out (7,)``: the pose's world centre and its rotation's quaternion (NaN: degenerate)."""
    _compiled["center_quat"](q, center, out)


def anchor_samples(q: np.ndarray, ti: np.ndarray, moving_tree: Any, static_tree: Any, fs: tuple, fm: tuple,
                   lip: float, slack: float, two_lip_margin: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_anchor_samples` on two ``SampleTree``s: the moving and static samples kept at an anchor."""
    m, s = moving_tree, static_tree
    return _compiled["anchor"](q, ti, m.centers, m.radii, m.leaves, m.real, s.centers, s.radii, s.leaves, s.real,
                               fs, fm, lip, slack, two_lip_margin)


def lookup_values_into(Q: np.ndarray, fs: tuple, fm: tuple, moving_tree: Any, static_tree: Any, lip: float,
                       slack: float, out: np.ndarray) -> None:
    """:func:`_lookup_values`: ``out (N,)`` the least signed distance at each pose ``Q (N, 4, 4)``."""
    m, s = moving_tree, static_tree
    _compiled["lookup"](Q, fs, fm, m.group_centers, m.group_radii, m.centers, m.radii, m.leaves,
                        s.group_centers, s.group_radii, s.centers, s.radii, s.leaves, lip, slack, out)
