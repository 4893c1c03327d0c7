"""Watertight solids as the boundary of occupied cells of a structured hexahedral grid.

A grid is an array of nodes ``(I + 1, J + 1, K + 1, 3)`` (``J`` nodes when axis 1 is periodic,
as the angle of a cylindrical grid is) and an occupancy of its ``I x J x K`` cells. The surface
is every cell face between an occupied and an empty cell (or the outside), oriented outwards.
Nodes may coincide (cells on an axis, zero-thickness cells): the zero-area triangles they make
are removed when the part is validated, and the coincident nodes merged. This is CSG of boxes,
annular sectors and sheared prisms without a boolean engine: an occupancy on a grid whose nodes
follow the features.

Grids are made coarse (one cell per feature) and refined (:func:`refine`): each coarse interval
is split into equal sub-intervals no longer than a spacing, and the occupancy follows its cell.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


def refine(breaks: FloatArray, spacing: float) -> tuple[FloatArray, IntArray]:
    """Breakpoints split so that no interval is longer than ``spacing``, and for every fine
    interval the index of the coarse interval it lies in."""
    b = np.asarray(breaks, dtype=float)
    counts = np.maximum(1, np.ceil(np.diff(b) / spacing - 1e-9).astype(np.int64))
    fine = [b[:1]]
    for a, z, n in zip(b[:-1], b[1:], counts, strict=True):
        fine.append(np.linspace(a, z, n + 1)[1:])
    return np.concatenate(fine), np.repeat(np.arange(len(counts)), counts)


def fractions(counts: IntArray) -> tuple[IntArray, FloatArray]:
    """For coarse intervals split into ``counts`` parts: per fine node, the coarse interval it
    starts in and its fraction along it (the last node: last interval, fraction 1)."""
    idx = np.repeat(np.arange(len(counts)), counts)
    frac = np.concatenate([np.arange(n) / n for n in counts])
    return np.r_[idx, len(counts) - 1], np.r_[frac, 1.0]


def blend(break_values: FloatArray, counts: IntArray) -> FloatArray:
    """Fine nodes between coarse break values ``(B, ...)`` (interpolated along axis 0)."""
    idx, frac = fractions(counts)
    v = np.asarray(break_values, dtype=float)
    nxt = np.minimum(idx + 1, len(v) - 1)
    f = frac.reshape((-1,) + (1,) * (v.ndim - 1))
    return (1.0 - f) * v[idx] + f * v[nxt]


def boundary(nodes: FloatArray, occupied: BoolArray, periodic: bool = False) -> tuple[FloatArray, IntArray]:
    """Vertices and outward triangles of the occupied cells (axis 1 periodic if ``periodic``)."""
    occ = np.asarray(occupied, dtype=bool)
    nI, nJ, nK = occ.shape
    shape_n = nodes.shape[:3]
    index = np.arange(np.prod(shape_n)).reshape(shape_n)
    padded = np.pad(occ, [(1, 1), (0, 0) if periodic else (1, 1), (1, 1)])
    if periodic:
        padded = np.concatenate([padded[:, -1:], padded, padded[:, :1]], axis=1)
    quads = []
    for axis in range(3):
        # along the periodic axis the face between the last and the first cell once, at node 0
        end = -2 if periodic and axis == 1 else -1
        lo = [slice(0, end) if a == axis else slice(1, -1) for a in range(3)]
        hi = [slice(1, end + 1 if end < -1 else None) if a == axis else slice(1, -1) for a in range(3)]
        a, b = padded[tuple(lo)], padded[tuple(hi)]
        for sign, mask in ((1, a & ~b), (-1, ~a & b)):
            f = np.argwhere(mask)  # face at node index f[axis] along the axis, cell (f) before it
            if not len(f):
                continue
            u, v = (axis + 1) % 3, (axis + 2) % 3

            def corner(du: int, dv: int, f: IntArray = f, u: int = u, v: int = v) -> IntArray:
                c = f.copy()
                c[:, u] += du
                c[:, v] += dv
                if periodic:
                    c[:, 1] %= shape_n[1]
                return index[c[:, 0], c[:, 1], c[:, 2]]

            q = np.stack([corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)], axis=1)
            quads.append(q if sign > 0 else q[:, ::-1])
    Q = np.concatenate(quads)
    tris = np.concatenate([Q[:, [0, 1, 2]], Q[:, [0, 2, 3]]])
    return nodes.reshape(-1, 3), tris.astype(np.int64)


def cartesian(x: FloatArray, y: FloatArray, z: FloatArray, occupied: Callable[[IntArray, IntArray, IntArray], BoolArray],
              spacing: float, y_of_z: Callable[[FloatArray], FloatArray] | None = None
              ) -> tuple[FloatArray, IntArray]:
    """A box grid on breaks ``x, y, z``; ``occupied(ix, iy, iz)`` of the COARSE cells (broadcast
    index arrays). ``y_of_z(z)``: the y breaks at height ``z`` ``(len(y), len(z))`` (sheared walls;
    default the fixed ``y``)."""
    xf, ix = refine(x, spacing)
    zf, iz = refine(z, spacing)
    ycounts = np.maximum(1, np.ceil(np.diff(np.asarray(y, dtype=float)) / spacing - 1e-9).astype(np.int64))
    ybreaks = np.asarray(y, dtype=float)[:, None] * np.ones(len(zf)) if y_of_z is None else y_of_z(zf)
    yf = blend(ybreaks, ycounts)  # (Jf + 1, Kf + 1)
    iy = np.repeat(np.arange(len(ycounts)), ycounts)
    X = np.broadcast_to(xf[:, None, None], (len(xf), yf.shape[0], len(zf)))
    Y = np.broadcast_to(yf[None], X.shape)
    Z = np.broadcast_to(zf[None, None], X.shape)
    occ = occupied(ix[:, None, None], iy[None, :, None], iz[None, None, :])
    occ = np.broadcast_to(occ, (len(ix), len(iy), len(iz)))
    return boundary(np.stack([X, Y, Z], axis=-1), occ)


def cylindrical(r_of: Callable[[FloatArray, FloatArray], FloatArray], theta: FloatArray, z: FloatArray,
                occupied: Callable[[IntArray, IntArray, IntArray], BoolArray], spacing: float,
                radius: float, radial_counts: IntArray | None = None,
                z_fine: FloatArray | None = None) -> tuple[FloatArray, IntArray, FloatArray]:
    """A cylindrical grid: angle breaks ``theta`` (in [-pi, pi), periodic), height breaks ``z``.

    ``r_of(theta_fine, z_fine)`` gives the radial breaks at every fine node ``(B, J, K)``;
    ``occupied(ir, jt, kz)`` of the coarse cells. Angles are refined to arcs of ``spacing`` at
    ``radius``, radial intervals into ``radial_counts`` parts (default 1 each), heights to
    ``spacing`` (or the given ``z_fine``; its coarse cells are then the intervals of ``z``).
    Returns vertices, triangles and the fine angles."""
    th = np.asarray(theta, dtype=float)
    tf, jt = refine(np.r_[th, th[0] + 2 * np.pi], spacing / radius)
    tf = tf[:-1]
    if z_fine is None:
        zf, kz = refine(z, spacing)
    else:
        zf = np.asarray(z_fine, dtype=float)
        kz = np.clip(np.searchsorted(np.asarray(z, dtype=float), 0.5 * (zf[:-1] + zf[1:])) - 1, 0, len(z) - 2)
    rb = r_of(tf, zf)
    counts = np.ones(len(rb) - 1, dtype=np.int64) if radial_counts is None else np.asarray(radial_counts)
    R = blend(rb, counts)  # (If + 1, J, K)
    ir = np.repeat(np.arange(len(counts)), counts)
    T = np.broadcast_to(tf[None, :, None], R.shape)
    Z = np.broadcast_to(zf[None, None], R.shape)
    nodes = np.stack([R * np.cos(T), R * np.sin(T), Z], axis=-1)
    occ = np.broadcast_to(occupied(ir[:, None, None], jt[None, :, None], kz[None, None, :]),
                          (len(ir), len(jt), len(kz)))
    V, F = boundary(nodes, occ, periodic=True)
    return V, F, tf
