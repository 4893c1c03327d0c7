"""Capsule-vs-part-mesh verdicts certified with a slack at reference poses and reused nearby
(:class:`MeshVerdicts`): the same answer as the direct mesh check, proven by a motion bound."""

from __future__ import annotations

import math

import coal
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

NEAR_CACHE_SLACK_M = 0.002
"""Slack of the certified capsule-vs-mesh verdicts that :class:`MeshVerdicts` reuses (m)."""
NEAR_CACHE_MAX_ENTRIES = 200_000
"""At most this many reference poses are kept per world (then misses are no longer stored)."""


class MeshVerdicts:
    """Capsule-vs-part-mesh verdicts certified with a slack at reference poses, reused nearby.

    The mesh check of a gripper capsule against a part (``collide`` with the margin as security
    margin) depends only on the capsule's pose ``Y`` in the part's frame. At a reference pose the
    capsule is checked with the security margins ``margin + slack`` (no hit: *free*, its mesh distance
    is at least ``margin + slack``) and ``margin - slack`` (hit: *hit*, the distance is below
    ``margin - slack``); otherwise the reference is *band* (no verdict). A capsule point moves by at
    most ``b = |t - t_ref| + ||R - R_ref||_2 rho`` between two poses (``rho``: its farthest point from
    the capsule's centre; ``||R - R_ref||_2 = sqrt(3 - trace(R_ref^T R))``), and a distance changes
    by at most the largest point move, so for ``b < slack`` a free (hit) reference proves the query
    free (hit) at the margin: exactly what the direct check answers. Band references and poses with
    no reference within the slack are checked directly. In a path-wise search every placement visits
    the same relative poses of the grippers and the parts, so most checks become look-ups.
    References are found through a grid of cell ``slack`` on the translation.
    """

    FREE, HIT, BAND = 0, 1, 2

    def __init__(self, slack: float, max_entries: int = NEAR_CACHE_MAX_ENTRIES) -> None:
        self.slack = float(slack)
        self.max_entries = int(max_entries)
        self._cells: dict[tuple[object, ...], list[tuple[FloatArray, int]]] = {}
        self.entries = 0
        self.reused = 0
        self.checked = 0

    def clear(self) -> None:
        self._cells.clear()
        self.entries = 0

    def lookup(self, owner: tuple[str, int], Y: FloatArray, rho: float) -> tuple[tuple[object, ...], int | None]:
        """``(cell key, verdict or None)`` for the capsule pose ``Y (4, 4)`` in the part frame."""
        t = Y[:3, 3]
        key = (owner, math.floor(t[0] / self.slack), math.floor(t[1] / self.slack), math.floor(t[2] / self.slack))
        for ref, verdict in self._cells.get(key, ()):
            tr = float(np.dot(ref[:9], Y[:3, :3].ravel()))
            b = float(np.linalg.norm(t - ref[9:])) + math.sqrt(max(3.0 - tr, 0.0)) * rho + 1e-9
            if b < self.slack:
                if verdict != self.BAND:
                    self.reused += 1
                return key, verdict
        return key, None

    def add(self, key: tuple[object, ...], Y: FloatArray, verdict: int) -> None:
        if self.entries >= self.max_entries:
            return
        ref = np.concatenate([Y[:3, :3].ravel(), Y[:3, 3]])
        self._cells.setdefault(key, []).append((ref, verdict))
        self.entries += 1

    def certify(self, capsule: coal.Capsule, cap_tf: coal.Transform3s, mesh: coal.BVHModelOBBRSS,
                part_tf: coal.Transform3s, margin: float) -> int:
        """Verdict of a capsule against a part's mesh at ``margin`` with this slack (FREE, HIT or BAND)."""
        self.checked += 1
        req, res = coal.CollisionRequest(), coal.CollisionResult()
        req.security_margin = margin + self.slack
        if not coal.collide(capsule, cap_tf, mesh, part_tf, req, res):
            return self.FREE
        if margin - self.slack <= 0:
            return self.BAND
        req, res = coal.CollisionRequest(), coal.CollisionResult()
        req.security_margin = margin - self.slack
        if coal.collide(capsule, cap_tf, mesh, part_tf, req, res):
            return self.HIT
        return self.BAND
