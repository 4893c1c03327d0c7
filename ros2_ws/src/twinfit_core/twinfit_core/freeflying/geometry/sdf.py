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

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from twinfit_core.errors import InputError
from twinfit_core.freeflying.geometry import kernels
from twinfit_core.freeflying.geometry.mesh_distance import MeshDistance, face_normals_and_areas
from twinfit_core.freeflying.geometry.meshes import format_bytes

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
NODE_BLOCK = 40_000  # brick nodes per call of the exact distances in a build (ticks between: about a
# second apart at most on parts of 100k faces, so a deadline stops a build that soon)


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
        """The compiled loops' view of this field (:mod:`~twinfit_core.freeflying.geometry.kernels`): origin,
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
    called between the steps of the build and the blocks of exact distances (most of the time); it
    may raise to abandon the build (a deadline). Between two ticks at most one step runs, whose
    time grows with the part's surface samples (its area over ``h^2``): the kd-tree of the samples,
    the band's dilation, one block of ``NODE_BLOCK`` exact distances."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    B = int(brick)
    H = h * B
    band = 0.5 * H if band is None else float(band)
    grid = field_grid(V, F, h, B, band)
    grid.check(max_bytes, name)
    exact = MeshDistance.build(V, F, spacing=h, seed=seed)
    if tick is not None:  # the steps before the exact distances take seconds on large parts
        tick("surface samples", 0, len(exact.samples))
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
    if tick is not None:
        tick("narrow band", 0, int(occ.size))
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
    if tick is not None:
        tick("exact distances", 0, len(ukeys))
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
