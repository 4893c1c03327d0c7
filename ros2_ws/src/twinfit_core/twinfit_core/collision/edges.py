"""Swept checks of straight joint-space edges in the cell's collision world.

:func:`check_edges` samples the straight joint-space segment ``qa -> qb`` at ``n + 1`` evenly spaced
configurations. A joint step ``dq`` moves any point of arm ``a`` by at most ``sum_j R_j |dq_j|`` where
``R_j`` (:meth:`CellCollisionWorld.lever_arms`) bounds the distance from joint j's axis to any point
of the bodies it moves (sum of the DH offsets beyond it plus the farthest shape point, held part
included). With ``L = 2 * max(L_left, L_right)`` the bound on the relative motion of any two bodies
along the whole edge, ``n = ceil(L / (2 * tolerance))`` so that every intermediate configuration is
within ``tolerance`` of relative motion of a sample. A free edge therefore has clearance
``>= margin - tolerance`` everywhere; with the default ``tolerance = margin`` no swept collision is
missed at all, and in general none deeper than ``tolerance - margin``. A caller that has already
found both ends of every edge free passes ``endpoints_free=True`` and only the interior samples
are checked.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core.errors import InputError

if TYPE_CHECKING:
    from twinfit_core.collision.world import CellCollisionWorld

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def edge_segments(world: CellCollisionWorld, qa: ArrayLike, qb: ArrayLike,
                  tolerance: float | None = None) -> NDArray[np.int64]:
    """Number of segments ``n`` each edge is cut into by :func:`check_edges` (``n + 1`` samples)."""
    qa, qb = _edge_inputs(qa, qb)
    tol = _tolerance(world.margin, tolerance)
    dq = np.abs(qb - qa)
    move = np.stack([dq[:, 0:6] @ world.lever_arms("left"), dq[:, 6:12] @ world.lever_arms("right")], axis=1)
    rel = 2.0 * move.max(axis=1)
    return np.maximum(np.ceil(rel / (2.0 * tol)).astype(np.int64), 1)


def check_edges(world: CellCollisionWorld, qa: ArrayLike, qb: ArrayLike, tolerance: float | None = None,
                endpoints_free: bool = False) -> BoolArray:
    """``(N,)`` True where the straight joint-space edge ``qa[i] -> qb[i]`` is collision-free.

    Samples are checked coarse to fine (endpoints, then halving strides) and an edge stops at its
    first colliding sample. With ``endpoints_free`` the caller has already found every ``qa[i]`` and
    ``qb[i]`` free (with :meth:`CellCollisionWorld.check`), so only the interior samples are checked
    (the same answer, without re-checking the ends).
    """
    qa, qb = _edge_inputs(qa, qb)
    nseg = edge_segments(world, qa, qb, tolerance)
    free = np.ones(len(qa), dtype=bool)
    if not len(qa):
        return free
    # round 0: both endpoints; then strides top, top/2, ..., 1 (odd multiples only after the first)
    stride = 1 << int(np.ceil(np.log2(max(int(nseg.max()), 1))))
    rounds: list[int | None] = [] if endpoints_free else [None]
    while stride >= 1:
        rounds.append(stride)
        stride //= 2
    first_stride = True
    for stride in rounds:
        edges = np.flatnonzero(free)
        if not len(edges):
            break
        ne = nseg[edges]
        if stride is None:
            owner = np.repeat(edges, 2)
            idx = np.stack([np.zeros_like(ne), ne], axis=1).ravel()
        else:
            counts = (ne // stride + 1) if first_stride else (ne // stride + 1) // 2
            owner = np.repeat(edges, counts)
            starts = np.cumsum(counts) - counts
            rank = np.arange(int(counts.sum())) - np.repeat(starts, counts)
            idx = rank * stride if first_stride else (2 * rank + 1) * stride
            fresh = (idx != 0) & (idx != nseg[owner])  # the endpoints were checked in round 0
            owner, idx = owner[fresh], idx[fresh]
            first_stride = False
        if not len(idx):
            continue
        s = (idx / nseg[owner])[:, None]
        hit = world.check(qa[owner] + s * (qb[owner] - qa[owner]), early_exit=True).colliding
        free[np.unique(owner[hit])] = False
    return free


def _edge_inputs(qa: ArrayLike, qb: ArrayLike) -> tuple[FloatArray, FloatArray]:
    qa = np.atleast_2d(np.asarray(qa, dtype=float))
    qb = np.atleast_2d(np.asarray(qb, dtype=float))
    if qa.shape != qb.shape or qa.ndim != 2 or qa.shape[1] != 12:
        raise InputError(f"edges need qa and qb of the same shape (N, 12), got {qa.shape} and {qb.shape}")
    if not (np.isfinite(qa).all() and np.isfinite(qb).all()):
        raise InputError("edge configurations contain NaN or inf")
    return qa, qb


def _tolerance(margin: float, tolerance: float | None) -> float:
    tol = (margin if margin > 0 else 0.005) if tolerance is None else float(tolerance)
    if not math.isfinite(tol) or tol <= 0:
        raise InputError(f"edge tolerance must be a finite number > 0 m, got {tolerance!r}")
    return tol
