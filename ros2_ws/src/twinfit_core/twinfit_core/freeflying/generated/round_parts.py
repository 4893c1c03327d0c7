"""Families on cylindrical grids with straight or twisted exits: pegs in blind holes (with and
without chamfers), keyed shafts, bayonets and nested rings. The static part is a disc of
diameter :data:`~.design.SIZE` (its largest extent), axis z.

Round holes that a round part turns in are enlarged so that their polygon's edges (not its
vertices) lie on the nominal circle: the inscribed part's polygon, whatever its angle, then keeps
the clearance. Angular steps are small enough (sagitta at most ``|c| / 4``) that the measured
clearance stays within 1.5 ``c``.
"""

from __future__ import annotations

import numpy as np

from twinfit_core import se3
from twinfit_core.freeflying.generated import grid
from twinfit_core.freeflying.generated.design import EXIT_MARGIN, SIZE, Design, chain, screw_z, translate
from twinfit_core.freeflying.generated.grid import BoolArray, IntArray

OUTER = 0.5 * SIZE


def angular_spacing(spacing: float, clearance: float, radius: float, reference: float) -> float:
    """Arc at ``reference`` of the angular step: ``spacing`` there, or less so that a polygon
    of ``radius`` deviates at most ``|c| / 4`` from its circle."""
    return min(spacing, reference * float(np.sqrt(2.0 * abs(clearance) / radius)))


def _full(shape: tuple[int, ...], value: float | np.ndarray) -> np.ndarray:
    return np.broadcast_to(value, shape).astype(float)


def _wall(theta: np.ndarray, radius: float) -> float:
    """Polygon vertex radius whose edges lie on the circle ``radius`` (largest angular step)."""
    gaps = np.diff(np.r_[theta, theta[0] + 2 * np.pi])
    return radius / float(np.cos(0.5 * np.max(gaps)))


def peg(rng: np.random.Generator, c: float, spacing: float, chamfer: bool = False) -> Design:
    """Round peg in a blind hole; leaves straight up."""
    T = rng.uniform(0.3, 0.45)
    R = rng.uniform(0.12, 0.2)
    bottom = rng.uniform(0.06, 0.1)
    ch = rng.uniform(0.2, 0.35) * R if chamfer else 0.0
    above = rng.uniform(0.25, 0.4)
    a_s = angular_spacing(spacing, c, R, OUTER)

    def r_static(th: np.ndarray, z: np.ndarray) -> np.ndarray:
        shape = (len(th), len(z))
        mouth = np.maximum(0.0, z - (T - ch)) if chamfer else np.zeros_like(z)
        return np.stack([_full(shape, 0.0), _full(shape, R + mouth), _full(shape, OUTER)])

    zs = [0.0, bottom, T - ch, T] if chamfer else [0.0, bottom, T]
    Vs, Fs, _ = grid.cylindrical(r_static, np.array([-np.pi]), np.array(zs),
                                 lambda i, j, k: (i == 1) | (k == 0), a_s, OUTER,
                                 radial_counts=np.array([max(1, int(R / spacing)), max(1, int((OUTER - R) / spacing))]))
    z0 = bottom + c

    def r_peg(th: np.ndarray, z: np.ndarray) -> np.ndarray:
        shape = (len(th), len(z))
        tip = np.maximum(0.0, z0 + ch - z) if chamfer else np.zeros_like(z)
        r = _full(shape, R - c - tip)
        return np.stack([_full(shape, 0.0), r])

    zp = [z0, z0 + ch, T + above] if chamfer else [z0, T + above]
    Vm, Fm, _ = grid.cylindrical(r_peg, np.array([-np.pi]), np.array(zp), lambda i, j, k: np.ones(np.broadcast(i, j, k).shape, bool),
                                 a_s * R / OUTER, R, radial_counts=np.array([max(1, int(R / spacing))]))
    path = translate(np.eye(4), np.array([0.0, 0.0, T - z0 + EXIT_MARGIN]), c)
    kind = "chamfered peg in a chamfered blind hole" if chamfer else "peg in a blind hole"
    return Design((Vs, Fs), (Vm, Fm), path, f"{kind}: lift")


def peg_chamfer(rng: np.random.Generator, c: float, spacing: float) -> Design:
    return peg(rng, c, spacing, chamfer=True)


def _keyed_static(R: float, R_k: float, half: float, T: float, bottom: float | None, spacing: float,
                  a_s: float) -> tuple[np.ndarray, np.ndarray]:
    """A disc with a round hole of radius ``R`` and a key slot (angles ``[-half, half]``) out to
    ``R_k``: blind with a floor ``bottom`` thick, or through (``bottom`` None)."""
    def r_of(th: np.ndarray, z: np.ndarray) -> np.ndarray:
        shape = (len(th), len(z))
        walls = [_full(shape, _wall(th, R)), _full(shape, _wall(th, R_k)), _full(shape, OUTER)]
        return np.stack(([_full(shape, 0.0)] if bottom is not None else []) + walls)

    if bottom is not None:
        zs = np.array([0.0, bottom, T])

        def occ(i: IntArray, j: IntArray, k: IntArray) -> BoolArray:
            return (k == 0) | (i == 3 - 1) | ((i == 1) & (j != 0))
    else:
        zs = np.array([0.0, T])

        def occ(i: IntArray, j: IntArray, k: IntArray) -> BoolArray:
            return (i == 1) | ((i == 0) & (j != 0))

    counts = [max(1, int((R_k - R) / spacing)), max(1, int((OUTER - R_k) / spacing))]
    if bottom is not None:
        counts = [max(1, int(R / spacing)), *counts]
    V, F, _ = grid.cylindrical(r_of, np.array([-half, half]), zs, occ, a_s, OUTER, radial_counts=np.array(counts))
    return V, F


def _keyed_shaft(R: float, R_k: float, half: float, z: list[float], key_cells: int, spacing: float,
                 a_s: float) -> tuple[np.ndarray, np.ndarray]:
    """A shaft of radius ``R`` with a key (angles ``[-half, half]``) out to ``R_k`` along its
    first ``key_cells`` height intervals ``z``."""
    def r_of(th: np.ndarray, zz: np.ndarray) -> np.ndarray:
        shape = (len(th), len(zz))
        return np.stack([_full(shape, 0.0), _full(shape, R), _full(shape, R_k)])

    def occ(i: IntArray, j: IntArray, k: IntArray) -> BoolArray:
        return (i == 0) | ((j == 0) & (k < key_cells))

    V, F, _ = grid.cylindrical(r_of, np.array([-half, half]), np.array(z), occ, a_s, R_k,
                               radial_counts=np.array([max(1, int(R / spacing)), max(1, int((R_k - R) / spacing))]))
    return V, F


def keyed(rng: np.random.Generator, c: float, spacing: float) -> Design:
    """Keyed shaft in a keyed blind hole; leaves straight up (the key stops any turn)."""
    T = rng.uniform(0.3, 0.45)
    R = rng.uniform(0.12, 0.18)
    R_k = R + rng.uniform(0.04, 0.07)
    half = rng.uniform(0.2, 0.35)
    bottom = rng.uniform(0.06, 0.1)
    above = rng.uniform(0.25, 0.4)
    a_s = angular_spacing(spacing, c, R, OUTER)
    static = _keyed_static(R, R_k, half, T, bottom, spacing, a_s)
    key_half = half - float(np.arcsin(np.clip(c / R, -1.0, 1.0)))
    z0 = bottom + c
    moving = _keyed_shaft(R - c, R_k - c, key_half, [z0, T + above], 1, spacing, a_s * R / OUTER)
    path = translate(np.eye(4), np.array([0.0, 0.0, T - z0 + EXIT_MARGIN]), c)
    return Design(static, moving, path, "keyed shaft in a keyed blind hole: lift")


def bayonet(rng: np.random.Generator, c: float, spacing: float) -> Design:
    """Shaft with a lug under a keyhole plate, assembled turned: turn back, then lift."""
    T = rng.uniform(0.12, 0.25)
    R = rng.uniform(0.1, 0.16)
    R_k = R + rng.uniform(0.05, 0.08)
    half = rng.uniform(0.2, 0.35)
    lug = rng.uniform(0.06, 0.12)
    above = rng.uniform(0.3, 0.45)
    twist = rng.uniform(0.4, 0.6) * np.pi
    a_s = angular_spacing(spacing, c, R, OUTER)
    static = _keyed_static(R, R_k, half, T, None, spacing, a_s)
    key_half = half - float(np.arcsin(np.clip(c / R, -1.0, 1.0)))
    moving = _keyed_shaft(R - c, R_k - c, key_half, [-lug - c, -c, T + above], 1, spacing, a_s * R / OUTER)
    start = se3.make(se3.rot_z(twist), np.zeros(3))
    turn = screw_z(start, -twist, 0.0, R_k, c)
    path = chain(turn, translate(turn[-1], np.array([0.0, 0.0, T + lug + c + EXIT_MARGIN]), c))
    return Design(static, moving, path, "bayonet: turn the lug under the slot, then lift")


def rings(rng: np.random.Generator, c: float, spacing: float) -> Design:
    """A ring nested in another with a tight radial fit; leaves along the common axis."""
    H = rng.uniform(0.15, 0.3)
    R2 = rng.uniform(0.3, 0.4)
    R1 = R2 - rng.uniform(0.06, 0.1)
    a_s = angular_spacing(spacing, c, R2, OUTER)

    def outer(th: np.ndarray, z: np.ndarray) -> np.ndarray:
        shape = (len(th), len(z))
        return np.stack([_full(shape, R2), _full(shape, OUTER)])

    def inner(th: np.ndarray, z: np.ndarray) -> np.ndarray:
        shape = (len(th), len(z))
        return np.stack([_full(shape, R1), _full(shape, R2 - c)])

    def every(i: IntArray, j: IntArray, k: IntArray) -> BoolArray:
        return np.ones(np.broadcast(i, j, k).shape, bool)

    Vs, Fs, _ = grid.cylindrical(outer, np.array([-np.pi]), np.array([0.0, H]), every, a_s, OUTER)
    Vm, Fm, _ = grid.cylindrical(inner, np.array([-np.pi]), np.array([0.0, H]), every, a_s * R2 / OUTER, R2)
    path = translate(np.eye(4), np.array([0.0, 0.0, H + EXIT_MARGIN]), c)
    return Design((Vs, Fs), (Vm, Fm), path, "nested rings: slide the inner one out along the axis")
