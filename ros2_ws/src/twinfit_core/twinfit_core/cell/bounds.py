"""The robotic-cell size guarantee of the method for one assembly.

With the two parts' diameters d1, d2 (``D = d1 + d2``), the arms' base distance ``B`` and the arm
length ``L`` (reach), the cell bounds are::

    C     = B/2 + D/2 + L          (cell half-extent needed along the base line)
    C_min = D + L                  (C at the smallest admissible B = D)
    SSD   = D/4 - B/4 + L/2        (single-side deviation)

valid for ``B >= D`` (the two parts must fit between the bases); ``B < D`` is rejected.

``arm_length`` for a UR5e: UR's published reach of 0.85 m (:data:`UR5E_ARM_LENGTH`). From the DH
parameters, upper arm plus forearm give ``|a2| + |a3| = 0.8172`` m (shoulder axis to wrist-1 axis);
UR's figure adds part of the wrist; we use the published value because it is what the method's cell
bound refers to. Pass another ``arm_length`` (e.g. ``0.8172``, or the reach plus the TCP offset) to
:func:`cell_bounds` for a different convention.

A part's diameter (:func:`part_diameter`) is the largest distance between two of its vertices (= the
diameter of its convex hull). The smallest enclosing sphere has a diameter between this value and
``2/sqrt(3)`` times it; we use the vertex diameter because it is exact, cheap and what "diameter of
a point set" means.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from twinfit_core.errors import InputError

UR5E_ARM_LENGTH = 0.85  # m, published UR5e reach


@dataclass(frozen=True)
class CellBounds:
    base_distance: float  # B (m)
    d1: float  # diameter of part 1 (m)
    d2: float  # diameter of part 2 (m)
    arm_length: float  # L (m)
    D: float  # d1 + d2
    C: float  # B/2 + D/2 + L
    C_min: float  # D + L (at B = D)
    SSD: float  # D/4 - B/4 + L/2


def cell_bounds(base_distance_B: float, d1: float, d2: float,
                arm_length: float = UR5E_ARM_LENGTH) -> CellBounds:
    """Cell bounds for base distance ``B`` and part diameters ``d1``, ``d2``; raises for ``B < D``."""
    values = {"base_distance_B": base_distance_B, "d1": d1, "d2": d2, "arm_length": arm_length}
    for name, v in values.items():
        if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer) \
                or not math.isfinite(float(v)) or float(v) <= 0:
            raise InputError(f"{name} must be a finite number > 0 (m), got {v!r}")
    b, d1f, d2f, length = (float(base_distance_B), float(d1), float(d2), float(arm_length))
    big_d = d1f + d2f
    if b < big_d:
        raise InputError(f"base distance B={b:.4g} m is smaller than D=d1+d2={big_d:.4g} m: the two parts "
                         f"do not fit between the arm bases; the cell bounds assume B >= D")
    return CellBounds(base_distance=b, d1=d1f, d2=d2f, arm_length=length, D=big_d,
                      C=b / 2 + big_d / 2 + length, C_min=big_d + length,
                      SSD=big_d / 4 - b / 4 + length / 2)


def part_diameter(vertices: ArrayLike) -> float:
    """Largest distance between two vertices of a part (m) = diameter of its convex hull."""
    v = np.asarray(vertices, dtype=float)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise InputError(f"part vertices must be an (M, 3) array with M >= 1, got shape {v.shape}")
    if not np.isfinite(v).all():
        raise InputError("part vertices contain NaN or inf")
    if len(v) > 64:
        try:
            from scipy.spatial import ConvexHull

            v = v[ConvexHull(v).vertices]
        except Exception:  # degenerate (flat) point sets: fall back to all vertices
            pass
    best = 0.0
    for start in range(0, len(v), 1024):  # bounded memory for large hulls
        chunk = v[start:start + 1024]
        d2 = ((chunk[:, None, :] - v[None, :, :]) ** 2).sum(-1)
        best = max(best, float(d2.max()))
    return math.sqrt(best)
