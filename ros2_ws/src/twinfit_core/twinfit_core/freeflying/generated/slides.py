"""Prismatic slides on box grids: dovetail and T-slot. The static rail is :data:`~.design.SIZE`
long along x; the slider leaves along +x. Its top plate rests ``c`` above the rail's top."""

from __future__ import annotations

import numpy as np

from twinfit_core.freeflying.generated import grid
from twinfit_core.freeflying.generated.design import EXIT_MARGIN, SIZE, Design, translate
from twinfit_core.freeflying.generated.grid import BoolArray, IntArray

HALF_WIDTH = 0.3 * SIZE
PLATE = 0.1 * SIZE


def _slider_x(rng: np.random.Generator) -> tuple[float, float]:
    x0 = rng.uniform(0.15, 0.25) * SIZE
    return x0, x0 + rng.uniform(0.5, 0.6) * SIZE


def dovetail(rng: np.random.Generator, c: float, spacing: float) -> Design:
    """Dovetail tongue in a dovetail groove (walls inclined by ``beta``)."""
    H = rng.uniform(0.25, 0.35)
    zb = rng.uniform(0.06, 0.1)
    a = rng.uniform(0.08, 0.12)
    beta = np.radians(rng.uniform(10.0, 20.0))
    slope = float(np.tan(beta))

    def groove(z: np.ndarray) -> np.ndarray:
        return a + slope * (H - np.maximum(z, zb))

    def rail_y(z: np.ndarray) -> np.ndarray:
        g = groove(z)
        return np.stack([np.full_like(z, -HALF_WIDTH), -g, g, np.full_like(z, HALF_WIDTH)])

    def rail_occ(i: IntArray, j: IntArray, k: IntArray) -> BoolArray:
        return (k == 0) | (j != 1) | (i < 0)

    Vs, Fs = grid.cartesian(np.array([0.0, SIZE]), np.zeros(4) + np.array([-1, -0.5, 0.5, 1]) * HALF_WIDTH,
                            np.array([0.0, zb, H]), rail_occ, spacing, y_of_z=rail_y)
    offset = c / float(np.cos(beta))
    top = 0.8 * HALF_WIDTH

    def tongue_y(z: np.ndarray) -> np.ndarray:
        t = a + slope * (H - z) - offset
        return np.stack([np.full_like(z, -top), -t, t, np.full_like(z, top)])

    def tongue_occ(i: IntArray, j: IntArray, k: IntArray) -> BoolArray:
        return (k == 1) | (j == 1) | (i < 0)

    x0, x1 = _slider_x(rng)
    Vm, Fm = grid.cartesian(np.array([x0, x1]), np.array([-1, -0.5, 0.5, 1]) * top,
                            np.array([zb + c, H + c, H + c + PLATE]), tongue_occ, spacing, y_of_z=tongue_y)
    path = translate(np.eye(4), np.array([SIZE - x0 + EXIT_MARGIN, 0.0, 0.0]), c)
    return Design((Vs, Fs), (Vm, Fm), path, "dovetail slide: along the groove")


def tslot(rng: np.random.Generator, c: float, spacing: float) -> Design:
    """T-nut in a T-slot: a wide foot under a narrow neck."""
    H = rng.uniform(0.25, 0.35)
    z0 = rng.uniform(0.05, 0.08)
    z1 = z0 + rng.uniform(0.06, 0.1)
    a = rng.uniform(0.05, 0.08)
    b = a + rng.uniform(0.05, 0.1)

    def rail_occ(i: IntArray, j: IntArray, k: IntArray) -> BoolArray:
        return (k == 0) | ((k == 1) & ((j == 0) | (j == 4))) | ((k == 2) & (j != 2)) | (i < 0)

    Vs, Fs = grid.cartesian(np.array([0.0, SIZE]), np.array([-HALF_WIDTH, -b, -a, a, b, HALF_WIDTH]),
                            np.array([0.0, z0, z1, H]), rail_occ, spacing)
    top = 0.8 * HALF_WIDTH

    def nut_occ(i: IntArray, j: IntArray, k: IntArray) -> BoolArray:
        return ((k == 0) & (j >= 1) & (j <= 3)) | ((k == 1) & (j == 2)) | (k == 2) | (i < 0)

    x0, x1 = _slider_x(rng)
    Vm, Fm = grid.cartesian(np.array([x0, x1]), np.array([-top, -(b - c), -(a - c), a - c, b - c, top]),
                            np.array([z0 + c, z1 - c, H + c, H + c + PLATE]), nut_occ, spacing)
    path = translate(np.eye(4), np.array([SIZE - x0 + EXIT_MARGIN, 0.0, 0.0]), c)
    return Design((Vs, Fs), (Vm, Fm), path, "T-slot slide: along the slot")
