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
are checked. :func:`first_colliding_edge` checks a polyline (a sampled trajectory) the same way and
says where it first collides; :class:`EdgeCache` remembers verdicts of edges already checked.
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


#: each refinement round of :func:`check_edges` divides the sample stride by this (a power of 2):
#: fewer, larger batches than halving (one world check costs about as much as a few dozen samples)
#: for a little more work on a colliding edge; the samples checked, hence the verdicts, are the same
REFINE = 4


def check_edges(world: CellCollisionWorld, qa: ArrayLike, qb: ArrayLike, tolerance: float | None = None,
                endpoints_free: bool = False) -> BoolArray:
    """``(N,)`` True where the straight joint-space edge ``qa[i] -> qb[i]`` is collision-free.

    Samples are checked coarse to fine (endpoints, then strides divided by :data:`REFINE` per
    round) and an edge stops at its first colliding sample. With ``endpoints_free`` the caller has
    already found every ``qa[i]`` and ``qb[i]`` free (with :meth:`CellCollisionWorld.check`), so only
    the interior samples are checked (the same answer, without re-checking the ends).
    """
    qa, qb = _edge_inputs(qa, qb)
    nseg = edge_segments(world, qa, qb, tolerance)
    free = np.ones(len(qa), dtype=bool)
    if len(qa):
        _refine(world, qa, qb, nseg, free, not endpoints_free, first_only=False)
    return free


def first_colliding_edge(world: CellCollisionWorld, q: ArrayLike, tolerance: float | None = None) -> int:
    """Index of the first colliding edge ``q[k] -> q[k+1]`` of the joint-space polyline ``q`` (M, 12),
    -1 if every edge is free: ``argmin(check_edges(q[:-1], q[1:]))`` with the same samples, but every
    point checked once (not as the end of two edges), all edges in the same few batches, and no
    refinement of the edges after a collision already found."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    if q.shape[0] < 2:
        return -1
    qa, qb = _edge_inputs(q[:-1], q[1:])
    hit = world.check(q, early_exit=True).colliding
    # a colliding point k ends edge k - 1 (and starts edge k): the edges before it have free ends
    first = int(np.argmax(hit)) - 1 if hit.any() else len(qa)
    first = max(first, 0)
    if first == 0:
        return 0 if hit.any() else -1
    nseg = edge_segments(world, qa[:first], qb[:first], tolerance)
    free = np.ones(first, dtype=bool)
    _refine(world, qa[:first], qb[:first], nseg, free, False, first_only=True)
    if not free.all():
        return int(np.argmin(free))
    return first if hit.any() else -1


def _refine(world: CellCollisionWorld, qa: FloatArray, qb: FloatArray, nseg: NDArray[np.int64], free: BoolArray,
            endpoints: bool, first_only: bool) -> None:
    """Check the samples ``qa + (i / nseg) (qb - qa)`` of every edge still ``free`` coarse to fine,
    clearing ``free`` for each edge with a colliding sample (``endpoints``: i = 0 and nseg too). With
    ``first_only``, edges after the first one found colliding are no longer refined (their entries are
    then meaningless: only the first colliding edge is asked for)."""
    stride = 1 << int(np.ceil(np.log2(max(int(nseg.max()), 1))))
    rounds: list[int | None] = [None] if endpoints else []
    while stride >= 1:
        rounds.append(stride)
        if stride == 1:
            break
        stride = max(stride // REFINE, 1)
    coarser: int | None = None  # the previous round's stride: its multiples are checked already
    for stride in rounds:
        edges = np.flatnonzero(free)
        if first_only and len(edges) < len(free):
            edges = edges[edges < int(np.argmin(free))]
        if not len(edges):
            break
        ne = nseg[edges]
        if stride is None:
            owner = np.repeat(edges, 2)
            idx = np.stack([np.zeros_like(ne), ne], axis=1).ravel()
        else:
            counts = ne // stride + 1
            owner = np.repeat(edges, counts)
            starts = np.cumsum(counts) - counts
            idx = (np.arange(int(counts.sum())) - np.repeat(starts, counts)) * stride
            fresh = (idx != 0) & (idx != nseg[owner])  # the endpoints: round 0 or the caller
            if coarser is not None:
                fresh &= idx % coarser != 0
            owner, idx = owner[fresh], idx[fresh]
            coarser = stride
        if not len(idx):
            continue
        s = (idx / nseg[owner])[:, None]
        hit = world.check(qa[owner] + s * (qb[owner] - qa[owner]), early_exit=True).colliding
        free[np.unique(owner[hit])] = False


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


class EdgeCache:
    """The verdicts of straight edges in one world, remembered: an edge checker
    (``cache(qa (N, 12), qb (N, 12)) -> (N,) bool``, as :meth:`CellCollisionWorld.check_edges` with
    the default tolerance) that checks each edge once and answers again from memory.

    A process that checks many placements in the same world (the world after the release is the same
    for every placement of a problem) passes one cache to all its checks: the route legs shared
    between candidate routes, the put-down poses and the configurations of home are checked once.
    Exact joint values are the key, so an answer is the one a fresh check gives. The cache empties
    itself when the world's bodies change (:attr:`CellCollisionWorld.revision`) or its margin does,
    and when it holds ``max_entries`` edges.
    """

    def __init__(self, world: CellCollisionWorld, max_entries: int = 200_000) -> None:
        self.world = world
        self.max_entries = int(max_entries)
        self._known: dict[bytes, bool] = {}
        self._state = (world.revision, world.margin)
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._known)

    def clear(self) -> None:
        self._known.clear()

    def __call__(self, qa: ArrayLike, qb: ArrayLike) -> BoolArray:
        qa, qb = _edge_inputs(qa, qb)
        state = (self.world.revision, self.world.margin)
        if state != self._state:
            self._known.clear()
            self._state = state
        rows = np.ascontiguousarray(np.hstack([qa, qb]))
        keys = [r.tobytes() for r in rows]
        out = np.empty(len(keys), dtype=bool)
        todo: dict[bytes, list[int]] = {}
        for i, k in enumerate(keys):
            v = self._known.get(k)
            if v is None:
                todo.setdefault(k, []).append(i)
            else:
                out[i] = v
        self.hits += len(keys) - sum(len(v) for v in todo.values())
        if todo:
            first = [rows_of[0] for rows_of in todo.values()]
            self.misses += len(first)
            verdicts = check_edges(self.world, qa[first], qb[first])
            if len(self._known) + len(first) > self.max_entries:
                self._known.clear()
            for (k, rows_of), v in zip(todo.items(), verdicts, strict=True):
                self._known[k] = bool(v)
                out[rows_of] = v
        return out

    def first_colliding_edge(self, q: ArrayLike) -> int:
        """:func:`first_colliding_edge` of the polyline ``q`` in the cache's world (not remembered:
        the edges of a sampled trajectory are rarely asked for twice)."""
        return first_colliding_edge(self.world, q)
