"""The exact check of a generated instance's known path, without distance fields.

The same coal calls as :meth:`~twinfit_core.freeflying.geometry.engine.TightFitEngine.collide_exact`
and :meth:`~twinfit_core.freeflying.geometry.engine.TightFitEngine.distance_exact` (BVH collision
with no break distance, exact mesh distance), on the instance's meshes and relative poses.
"""

from __future__ import annotations

import coal
import numpy as np
from numpy.typing import NDArray

from twinfit_core.collision.bvh import bvh_mesh
from twinfit_core.freeflying.generated import GeneratedInstance


def _pair(instance: GeneratedInstance) -> tuple[coal.BVHModelOBBRSS, coal.BVHModelOBBRSS]:
    a = instance.assembly
    return bvh_mesh(a.static.vertices, a.static.faces), bvh_mesh(a.moving.vertices, a.moving.faces)


def _transform(q: NDArray[np.float64]) -> coal.Transform3s:
    return coal.Transform3s(np.ascontiguousarray(q[:3, :3]), np.ascontiguousarray(q[:3, 3]))


def path_collisions(instance: GeneratedInstance) -> NDArray[np.bool_]:
    """Per pose of the known path: do the meshes collide (exact)."""
    static, moving = _pair(instance)
    req = coal.CollisionRequest()
    req.break_distance = 0.0
    res = coal.CollisionResult()
    out = np.empty(len(instance.path), dtype=bool)
    for i, q in enumerate(instance.path):
        res.clear()
        coal.collide(static, coal.Transform3s(), moving, _transform(q), req, res)
        out[i] = res.isCollision()
    return out


def start_clearance(instance: GeneratedInstance) -> float:
    """Exact distance between the meshes at the assembled pose (0 when they overlap)."""
    static, moving = _pair(instance)
    res = coal.DistanceResult()
    d = coal.distance(static, coal.Transform3s(), moving, _transform(instance.path[0]), coal.DistanceRequest(), res)
    return max(float(d), 0.0)
