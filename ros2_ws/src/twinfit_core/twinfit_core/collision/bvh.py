"""A coal BVH mesh from vertices and triangles (the one place that spells out coal's builder)."""

from __future__ import annotations

import coal
import numpy as np
from numpy.typing import ArrayLike


def bvh_mesh(vertices: ArrayLike, faces: ArrayLike) -> coal.BVHModelOBBRSS:
    """``coal.BVHModelOBBRSS`` of a triangle mesh (vertices (M, 3), faces (T, 3) indices)."""
    V = np.ascontiguousarray(vertices, dtype=np.float64)
    F = np.ascontiguousarray(faces, dtype=np.int64)
    model = coal.BVHModelOBBRSS()
    model.beginModel(len(F), len(V))
    model.addVertices(V)
    model.addTriangles(F)
    model.endModel()
    return model
