"""A bolt in a nut with a smooth (sinusoidal) thread: it leaves by unscrewing.

Bolt surface ``r = R + h sin(2 pi z / p - theta)``: a screw motion (turn ``phi``, rise
``p phi / 2 pi``) maps it onto itself. The nut's bore is the same surface ``delta`` further
out, ``delta = c sqrt(1 + (2 pi h / p)^2)`` (the normal gap on the steepest flank is ``c``) plus
twice the polygons' deviation from the true surfaces (a bound from the steps in angle and
height, each kept under ``|c| / 8``): the meshes are not screw-symmetric, the clearance holds
at every turn anyway. The nut is a disc of diameter :data:`~.design.SIZE`.
"""

from __future__ import annotations

import numpy as np

from twinfit_core.freeflying.generated import grid
from twinfit_core.freeflying.generated.design import EXIT_MARGIN, SIZE, Design, screw_z
from twinfit_core.freeflying.generated.grid import BoolArray, IntArray

OUTER = 0.5 * SIZE


def screw(rng: np.random.Generator, c: float, spacing: float) -> Design:
    R = rng.uniform(0.15, 0.22)
    p = rng.uniform(0.08, 0.12)
    h = rng.uniform(0.1, 0.15) * p
    turns = rng.uniform(2.0, 3.0)
    Hn = turns * p
    above = rng.uniform(0.15, 0.25)
    k = 2.0 * np.pi / p
    budget = abs(c) / 8.0  # allowed deviation of each of the two step directions
    d_theta = min(spacing / (R + h), float(np.sqrt(8.0 * budget / (R + 2.0 * h))))
    d_z = min(spacing, float(np.sqrt(8.0 * budget / (h * k * k))))
    deviation = (R + 2.0 * h) * d_theta**2 / 8.0 + h * k * k * d_z**2 / 8.0
    delta = c * float(np.sqrt(1.0 + (h * k) ** 2)) + 2.0 * deviation

    def thread(th: np.ndarray, z: np.ndarray) -> np.ndarray:
        return R + h * np.sin(k * z[None, :] - th[:, None])

    def bolt_r(th: np.ndarray, z: np.ndarray) -> np.ndarray:
        r = thread(th, z)
        return np.stack([np.zeros_like(r), 0.5 * r, r])

    def nut_r(th: np.ndarray, z: np.ndarray) -> np.ndarray:
        r = thread(th, z) + delta
        return np.stack([r, np.full_like(r, OUTER)])

    def every(i: IntArray, j: IntArray, kk: IntArray) -> BoolArray:
        return np.ones(np.broadcast(i, j, kk).shape, dtype=bool)

    zn, _ = grid.refine(np.array([0.0, Hn]), d_z)
    zb, _ = grid.refine(np.array([0.0, Hn + above]), d_z)
    radial = np.array([max(1, int((OUTER - R) / spacing))])
    Vs, Fs, _ = grid.cylindrical(nut_r, np.array([-np.pi]), np.array([0.0, Hn]), every, d_theta * R, R,
                                 radial_counts=radial, z_fine=zn)
    Vm, Fm, _ = grid.cylindrical(bolt_r, np.array([-np.pi]), np.array([0.0, Hn + above]), every, d_theta * R, R,
                                 radial_counts=np.array([max(1, int(R / spacing)), 1]), z_fine=zb)
    rise = Hn + EXIT_MARGIN
    path = screw_z(np.eye(4), k * rise, rise, R + h, c)
    return Design((Vs, Fs), (Vm, Fm), path, "bolt in a nut: unscrew")
