"""Evaluators (descartes_light's "evaluator" role): edge costs, the joint-step bound, collisions.

- Edge cost between two IK nodes = their joint distance on the circle in the configured norm
  ("max": largest joint difference; "l1": sum); an edge exists only when that distance is at most
  delta (``joint_step_limit_rad``, lowered to ``epsilon / D`` when a deviation tolerance is set).
  For a pair of arms (``solvers.LayerEdges.product``) the distance is the norm of the 12-vector
  difference and each arm must be within delta by itself.
- The makespan weight of an edge is always its largest joint rotation (max norm, both arms).
- Collisions are evaluated lazily by :class:`CollisionEvaluator` on the states and joint-linear
  edges of candidate paths (``world.check`` / ``world.check_edges``, batched), with counters.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from twinfit_core.pathwise.problem import PathwiseConfig


def joint_distance(diff: np.ndarray, norm: str) -> np.ndarray:
    """Norm over the last axis of joint differences: "max" (largest |d|) or "l1" (sum of |d|)."""
    a = np.abs(np.asarray(diff, dtype=float))
    if norm == "max":
        return a.max(axis=-1)
    if norm == "l1":
        return a.sum(axis=-1)
    raise ValueError(f"joint norm must be 'max' or 'l1', got {norm!r}")


def step_limit(config: PathwiseConfig, deviation_radius_m: float | None = None) -> float:
    """Effective delta: ``joint_step_limit_rad``, or ``min(it, epsilon / D)`` with a tolerance."""
    delta = float(config.joint_step_limit_rad)
    eps = config.deviation_tolerance_m
    if eps is not None and deviation_radius_m is not None and deviation_radius_m > 0:
        delta = min(delta, float(eps) / float(deviation_radius_m))
    return delta


@dataclass(frozen=True)
class BranchEdges:
    """Edges between the 8 IK branches of consecutive layers of one arm: ``(N, 8, 8)`` each."""

    cost: np.ndarray  # configured norm, inf where no edge (invalid node or > delta)
    max_move: np.ndarray  # largest joint rotation, inf where no edge


def branch_edges(sol: np.ndarray, valid: np.ndarray, delta: float, norm: str) -> BranchEdges:
    """Edges of one arm's layered graph from its IK layers ``sol (L, 8, 6)``, ``valid (L, 8)``."""
    # |wrapped difference| = min(|d|, 2 pi - |d|) for angles in [-pi, pi] (IK output), one joint at a
    # time on contiguous (L-1, 8, 8) planes: the same numbers as reducing an (L-1, 8, 8, 6) array
    # over its last axis, without numpy's slow reductions over a short inner axis
    cols = np.ascontiguousarray(np.moveaxis(np.asarray(sol, dtype=float), -1, 0))  # (6, L, 8)
    mx = np.zeros((sol.shape[0] - 1, sol.shape[1], sol.shape[1]))
    total = np.zeros_like(mx) if norm == "l1" else None
    a = np.empty_like(mx)
    other = np.empty_like(mx)
    for c in cols:
        np.subtract(c[1:, None, :], c[:-1, :, None], out=a)
        np.abs(a, out=a)
        np.subtract(2.0 * np.pi, a, out=other)
        np.minimum(a, other, out=a)
        np.maximum(mx, a, out=mx)
        if total is not None:
            total += a
    if norm not in ("max", "l1"):
        raise ValueError(f"joint norm must be 'max' or 'l1', got {norm!r}")
    cost = mx if total is None else total
    ok = valid[:-1, :, None] & valid[1:, None, :] & (cost <= delta)
    return BranchEdges(np.where(ok, cost, np.inf), np.where(ok, mx, np.inf))


class CollisionEvaluator:
    """Batched state / edge collision queries on a ``CellCollisionWorld`` with counters.

    ``world=None`` (or ``enabled=False``) makes everything free (kinematics only).
    """

    def __init__(self, world: Any | None, enabled: bool = True) -> None:
        self.world = world if enabled else None
        self.states_checked = 0
        self.edges_checked = 0
        self.last_pair = ""
        """The bodies of the latest colliding configuration seen (``"a|b"``, names sorted), or ''."""

    @property
    def active(self) -> bool:
        return self.world is not None

    def states_free(self, q: np.ndarray) -> np.ndarray:
        """``q (M, 12)`` -> ``(M,)`` True where collision-free."""
        q = np.asarray(q, dtype=float).reshape(-1, 12)
        if self.world is None or q.shape[0] == 0:
            return np.ones(q.shape[0], dtype=bool)
        self.states_checked += q.shape[0]
        res = self.world.check(q, report_pairs=True)
        colliding = np.asarray(res.colliding, dtype=bool)
        if colliding.any() and res.pairs is not None:
            named = [p for p in res.pairs if p]
            if named:
                self.last_pair = "|".join(sorted(str(n) for n in named[-1]))
        return ~colliding

    def failure_metrics(self, reason: str) -> dict[str, str]:
        """``{"collision_pair": ...}`` for a collision failure whose pair is known, else ``{}``."""
        return {"collision_pair": self.last_pair} if "collision" in reason and self.last_pair else {}

    def edges_free(self, qa: np.ndarray, qb: np.ndarray, endpoints_free: bool = False) -> np.ndarray:
        """Joint-linear motions ``qa -> qb`` (each ``(M, 12)``) -> ``(M,)`` True where collision-free.

        With ``endpoints_free`` (the caller has checked both ends free), an edge that the world would
        cut into a single segment (``edge_segments == 1``: its samples are just its two ends) is free
        without another query, and the others are checked at their interior samples only
        (``check_edges(..., endpoints_free=True)``) -- exactly what ``check_edges`` would answer.
        """
        qa = np.asarray(qa, dtype=float).reshape(-1, 12)
        qb = np.asarray(qb, dtype=float).reshape(-1, 12)
        free = np.ones(qa.shape[0], dtype=bool)
        if self.world is None or qa.shape[0] == 0:
            return free
        todo = np.arange(qa.shape[0])
        if endpoints_free and hasattr(self.world, "edge_segments"):
            # a CellCollisionWorld: single-segment edges are free, the others need their interior only
            todo = np.flatnonzero(np.asarray(self.world.edge_segments(qa, qb)) > 1)
            if todo.size:
                self.edges_checked += int(todo.size)
                free[todo] = np.asarray(self.world.check_edges(qa[todo], qb[todo], endpoints_free=True), dtype=bool)
            return free
        if todo.size:
            self.edges_checked += int(todo.size)
            free[todo] = np.asarray(self.world.check_edges(qa[todo], qb[todo]), dtype=bool)
        return free
