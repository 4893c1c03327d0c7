"""Closed-form, batched distances between primitives (numpy): segment-segment, segment-box, point-box.

All functions broadcast over leading dimensions and return Euclidean distances between the point
sets (0 when they intersect). A capsule is a segment plus a radius, so capsule distances are these
values minus the radii.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
_EPS = 1e-18


def _dot(a: FloatArray, b: FloatArray) -> FloatArray:
    return np.einsum("...i,...i->...", a, b)


def segment_segment_distance(a0: FloatArray, a1: FloatArray, b0: FloatArray, b1: FloatArray) -> FloatArray:
    """Distance between segments ``a0-a1`` and ``b0-b1`` (``(..., 3)`` each) -> ``(...)``."""
    d1 = a1 - a0
    d2 = b1 - b0
    r = a0 - b0
    a = _dot(d1, d1)
    e = _dot(d2, d2)
    f = _dot(d2, r)
    c = _dot(d1, r)
    b = _dot(d1, d2)
    a_safe = np.maximum(a, _EPS)
    e_safe = np.maximum(e, _EPS)
    denom = a * e - b * b
    # s on the infinite lines (clamped), parallel lines: s = 0
    s = np.where(denom > 1e-14 * np.maximum(a * e, _EPS), np.clip((b * f - c * e) / np.maximum(denom, _EPS), 0.0, 1.0),
                 0.0)
    tnom = b * s + f
    t = np.clip(tnom / e_safe, 0.0, 1.0)
    # re-clamp s for the clamped t
    s = np.where(tnom < 0.0, np.clip(-c / a_safe, 0.0, 1.0), np.where(tnom > e, np.clip((b - c) / a_safe, 0.0, 1.0), s))
    s = np.where(a <= _EPS, 0.0, s)
    t = np.where(e <= _EPS, 0.0, t)
    t = np.where((e > _EPS) & (a <= _EPS), np.clip(f / e_safe, 0.0, 1.0), t)
    diff = (a0 + s[..., None] * d1) - (b0 + t[..., None] * d2)
    return np.sqrt(_dot(diff, diff))


def point_box_distance(p: FloatArray, half: FloatArray) -> FloatArray:
    """Distance of points ``p (..., 3)`` (in the box frame) to the box ``|x_k| <= half_k``."""
    excess = np.maximum(np.abs(p) - half, 0.0)
    return np.sqrt(_dot(excess, excess))


def segment_box_distance(p0: FloatArray, p1: FloatArray, half: FloatArray) -> FloatArray:
    """Exact distance of segments ``p0-p1`` (in the box frame, ``(..., 3)``) to the box ``|x| <= half``.

    ``f(t) = sum_k max(0, |p_k(t)| - h_k)^2`` is convex and piecewise quadratic in ``t``; its pieces
    are delimited by the crossings of the box's slabs. We evaluate the minimum of every piece (its
    stationary point clamped to the piece) and take the smallest.
    """
    half = np.broadcast_to(half, p0.shape)
    d = p1 - p0
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(np.abs(d) > 1e-15, 1.0 / np.where(np.abs(d) > 1e-15, d, 1.0), 0.0)
        cross = np.concatenate([(half - p0) * inv, (-half - p0) * inv], axis=-1)  # (..., 6)
    valid = np.concatenate([np.abs(d) > 1e-15, np.abs(d) > 1e-15], axis=-1)
    cross = np.where(valid, np.clip(cross, 0.0, 1.0), 0.0)
    ts = np.sort(np.concatenate([cross, np.zeros(p0.shape[:-1] + (1,)), np.ones(p0.shape[:-1] + (1,))], -1), -1)
    lo, hi = ts[..., :-1], ts[..., 1:]  # (..., 7) pieces
    mid = 0.5 * (lo + hi)
    pm = p0[..., None, :] + mid[..., None] * d[..., None, :]  # (..., 7, 3)
    hh = half[..., None, :]
    sign = np.where(pm > hh, 1.0, np.where(pm < -hh, -1.0, 0.0))
    dd = d[..., None, :]
    num = np.sum(sign * dd * (sign * p0[..., None, :] - hh), axis=-1)
    den = np.sum((sign != 0) * dd * dd, axis=-1)
    tstar = np.where(den > 1e-30, -num / np.where(den > 1e-30, den, 1.0), mid)
    tstar = np.clip(tstar, lo, hi)
    pt = p0[..., None, :] + tstar[..., None] * dd
    excess = np.maximum(np.abs(pt) - hh, 0.0)
    f = np.sum(excess * excess, axis=-1)
    # endpoints too (pieces of zero length are covered by them)
    e0 = np.maximum(np.abs(p0) - half, 0.0)
    e1 = np.maximum(np.abs(p1) - half, 0.0)
    best = np.minimum(np.min(f, axis=-1), np.minimum(_dot(e0, e0), _dot(e1, e1)))
    return np.sqrt(best)
