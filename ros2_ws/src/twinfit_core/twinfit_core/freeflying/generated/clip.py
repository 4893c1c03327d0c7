"""A C-shaped clip on a rod with two flats, between two collars: snap-free, it leaves sideways
once its opening faces the flats.

Rod along z, :data:`~.design.SIZE` long, radius ``R`` with flats at ``|y| = a`` between the
collars. The clip (inner radius ``R + c``, pushed out so that its polygon's edges lie on that
circle, as for any bore a part turns in) has an opening along its +x of half-width ``a + c`` at
the inner radius; assembled it is turned so that the opening faces +y. Known path: turn the
opening to +x, slide along -x off the flats.
"""

from __future__ import annotations

import numpy as np

from twinfit_core import se3
from twinfit_core.freeflying.generated import grid
from twinfit_core.freeflying.generated.design import EXIT_MARGIN, SIZE, Design, chain, screw_z, translate
from twinfit_core.freeflying.generated.grid import BoolArray, IntArray
from twinfit_core.freeflying.generated.round_parts import _wall, angular_spacing


def clip(rng: np.random.Generator, c: float, spacing: float) -> Design:
    R = rng.uniform(0.08, 0.12)
    a = rng.uniform(0.5, 0.7) * R
    collar = R + rng.uniform(0.06, 0.1)
    length = rng.uniform(0.08, 0.14)
    z1 = 0.5 * (SIZE - length)
    z2 = z1 + length
    outer = R + rng.uniform(0.06, 0.1)
    twist = rng.uniform(0.4, 0.6) * np.pi
    corner = float(np.arcsin(a / R))
    a_s = angular_spacing(spacing, c, R, R)

    def rod_r(th: np.ndarray, z: np.ndarray) -> np.ndarray:
        shape = (len(th), len(z))
        with np.errstate(divide="ignore"):
            flat = np.minimum(R, a / np.abs(np.sin(th)))
        f = np.broadcast_to(flat[:, None], shape)
        return np.stack([np.zeros(shape), f, np.full(shape, R), np.full(shape, collar)])

    def rod_occ(i: IntArray, j: IntArray, k: IntArray) -> BoolArray:
        return (i == 0) | (k != 1) | (j < 0)

    Vs, Fs, _ = grid.cylindrical(rod_r, np.array([-np.pi + corner, -corner, corner, np.pi - corner]),
                                 np.array([0.0, z1, z2, SIZE]), rod_occ, a_s, R,
                                 radial_counts=np.array([max(2, int(R / spacing)), 1, 1]))
    psi = float(np.arcsin(np.clip((a + c) / (R + c), -1.0, 1.0)))

    def clip_r(th: np.ndarray, z: np.ndarray) -> np.ndarray:
        shape = (len(th), len(z))
        return np.stack([np.full(shape, _wall(th, R + c)), np.full(shape, outer)])

    def clip_occ(i: IntArray, j: IntArray, k: IntArray) -> BoolArray:
        return (j != 0) | (i < 0) | (k < 0)

    Vm, Fm, _ = grid.cylindrical(clip_r, np.array([-psi, psi]), np.array([z1 + c, z2 - c]), clip_occ,
                                 a_s, R, radial_counts=np.array([max(1, int((outer - R) / spacing))]))
    start = se3.make(se3.rot_z(twist), np.zeros(3))
    turn = screw_z(start, -twist, 0.0, outer, c)
    path = chain(turn, translate(turn[-1], np.array([-(outer + R + EXIT_MARGIN), 0.0, 0.0]), c))
    return Design((Vs, Fs), (Vm, Fm), path, "C-clip on a rod with flats: turn the opening to the flats, slide off")
