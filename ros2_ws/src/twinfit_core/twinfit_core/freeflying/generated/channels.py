"""A cube in a closed square tunnel through a block (box grid): L-shaped (one turn) and S-shaped
(two turns). The block is :data:`~.design.SIZE` square; the cube leaves by translations along
the tunnel's legs, from its dead end to its exit."""

from __future__ import annotations

import numpy as np

from twinfit_core.freeflying.generated import grid
from twinfit_core.freeflying.generated.design import EXIT_MARGIN, SIZE, Design, chain, translate
from twinfit_core.freeflying.generated.grid import BoolArray, IntArray

THICKNESS = 0.3 * SIZE


def _cube(lo: np.ndarray, side: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    def every(i: IntArray, j: IntArray, k: IntArray) -> BoolArray:
        return np.ones(np.broadcast(i, j, k).shape, dtype=bool)

    return grid.cartesian(np.array([lo[0], lo[0] + side]), np.array([lo[1], lo[1] + side]),
                          np.array([lo[2], lo[2] + side]), every, spacing)


def channel(rng: np.random.Generator, c: float, spacing: float, turns: int) -> Design:
    w = rng.uniform(0.12, 0.18)
    zt = 0.5 * (THICKNESS - w)
    xa = rng.uniform(0.08, 0.15)
    xc = rng.uniform(0.45, 0.65)
    ya = rng.uniform(0.1, 0.2)
    yb = rng.uniform(0.55, 0.7)
    x = np.array([0.0, xa, xc, xc + w, SIZE])
    z = np.array([0.0, zt, zt + w, THICKNESS])
    if turns == 1:
        y = np.array([0.0, ya, ya + w, SIZE])

        def tunnel(i: IntArray, j: IntArray) -> BoolArray:
            return ((j == 1) & ((i == 1) | (i == 2))) | ((i == 2) & (j >= 1))
    else:
        y = np.array([0.0, ya, ya + w, yb, yb + w, SIZE])

        def tunnel(i: IntArray, j: IntArray) -> BoolArray:
            return (((j == 1) & ((i == 1) | (i == 2))) | ((i == 2) & (j >= 1) & (j <= 3))
                    | ((j == 3) & (i >= 2)))

    def occ(i: IntArray, j: IntArray, k: IntArray) -> BoolArray:
        return ~((k == 1) & tunnel(i, j))

    static = grid.cartesian(x, y, z, occ, spacing)
    side = w - 2.0 * c
    moving = _cube(np.array([xa + c, ya + c, zt + c]), side, spacing)
    q = np.eye(4)
    legs = [translate(q, np.array([xc - xa, 0.0, 0.0]), c)]
    if turns == 1:
        legs.append(translate(legs[-1][-1], np.array([0.0, SIZE - ya + EXIT_MARGIN, 0.0]), c))
    else:
        legs.append(translate(legs[-1][-1], np.array([0.0, yb - ya, 0.0]), c))
        legs.append(translate(legs[-1][-1], np.array([SIZE - xc + EXIT_MARGIN, 0.0, 0.0]), c))
    shape = "L" if turns == 1 else "S"
    return Design(static, moving, chain(*legs), f"cube in an {shape}-shaped tunnel: along its legs")


def channel_l(rng: np.random.Generator, c: float, spacing: float) -> Design:
    return channel(rng, c, spacing, 1)


def channel_s(rng: np.random.Generator, c: float, spacing: float) -> Design:
    return channel(rng, c, spacing, 2)
