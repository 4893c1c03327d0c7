"""Compiled loops of the sliding search's two hottest small calls (numba, when installed).

- :func:`sdf_query_into`: :meth:`SparseSDF.query <twinfit_core.freeflying.sdf.SparseSDF.query>`
  as one loop over the points. The numpy version spends most of a small query (the search asks
  32–200 points a call, tens of thousands of times) in the fixed cost of ~25 array operations.
  Every operation is done in the same precision and order as the numpy code (float32 tables and
  coordinates, float64 interpolation weights): both give the same bits (tested).
- :func:`separating_twist_into`: the projected Gauss–Seidel sweeps of
  :func:`~twinfit_core.freeflying.sliding.separating_twist`, a Python loop over a handful of
  rows. The 6-term dot products are fused multiply-adds in sequence, as numpy's (OpenBLAS)
  ``a @ x`` computes them on x86-64 CPUs with FMA (this machine, CI): the same bits there; on
  a CPU without FMA the two differ by rounding only.

``available()`` tells whether the compiled loops are used; ``TWINFIT_KERNELS=numpy`` in the
environment turns them off (to compare, or where numba misbehaves). Without numba the numpy
code runs, unchanged: numba is an optional dependency.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

__all__ = ["available", "sdf_query_into", "separating_twist_into"]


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


_fma: Any = None  # the fma intrinsic, once numba is imported (see _compile)
_compiled: dict[str, Any] = {}  # filled once, on first use: numba's import alone takes ~0.4 s


def _compile() -> None:
    """Imports numba and wraps the loops (compiled at their first call, cached on disk)."""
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

    global _fma
    _fma = fma  # _separating_loop's callee, looked up when numba compiles it
    # cache=True: compiled once per installation into __pycache__ (or NUMBA_CACHE_DIR), not per process
    jit = numba.njit(cache=True, nogil=True, error_model="numpy")
    _compiled["query"] = jit(_query_loop)
    _compiled["separating"] = jit(_separating_loop)


def available() -> bool:
    """Whether the compiled loops are used (numba installed and not turned off)."""
    if "done" not in _compiled:
        _compile()
    return "query" in _compiled


def separating_twist_into(a: np.ndarray, b: np.ndarray, sq: np.ndarray, iterations: int, xi: np.ndarray) -> None:
    """Sweeps of :func:`~twinfit_core.freeflying.sliding.separating_twist` on rows ``a (m, k)``
    (float64, C-contiguous), requirements ``b``, squared row norms ``sq``; ``xi (k,)`` starts at
    zero and holds the result."""
    _compiled["separating"](a, b, sq, int(iterations), xi)


def sdf_query_into(p: np.ndarray, origin: np.ndarray, H: float, hi: np.ndarray, cell_flat: np.ndarray,
                   cells: tuple[int, int, int], B: int, bricks_flat: np.ndarray, far_flat: np.ndarray,
                   far_shape: tuple[int, int, int], h: float, gradient: bool, out_val: np.ndarray,
                   out_grad: np.ndarray) -> None:
    """Fills ``out_val (n,)`` and, if ``gradient``, ``out_grad (n, 3)`` for points ``p (n, 3)``
    (float64, C-contiguous); the arguments are the field's own (flattened) tables (see SparseSDF)."""
    _compiled["query"](p, origin, 1.0 / H, H, hi, cell_flat, cells[1], cells[2], B, bricks_flat, far_flat,
                       far_shape[1], far_shape[2], 1.0 / h, gradient, out_val, out_grad)
