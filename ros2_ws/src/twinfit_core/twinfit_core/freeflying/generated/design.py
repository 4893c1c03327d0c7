"""What a generated family returns, and the known paths' motions.

A family builds its two meshes in the static part's frame with the moving part at its assembled
pose, from a random generator (its dimensions), a clearance ``c`` (in part sizes; negative:
the parts overlap by ``-c``) and a grid spacing; and a known path of relative poses from the
assembled pose to the goal, sampled finely enough (steps of at most ``|c|`` at any point of the
moving part) that an exact collision check of its poses is a check of the motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twinfit_core import se3

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

SIZE = 1.0
"""Largest extent of every generated assembly (its static part's): clearances are fractions of it."""
EXIT_MARGIN = 0.05
"""How far past the last contact the known paths end (part sizes)."""


@dataclass(frozen=True)
class Design:
    """Meshes of both parts (static frame, moving part assembled) and the known path."""

    static: tuple[FloatArray, IntArray]
    moving: tuple[FloatArray, IntArray]
    path: FloatArray  # (N, 4, 4) relative poses, path[0] assembled, path[-1] the goal
    description: str


def steps(length: float, clearance: float) -> int:
    """Samples of a motion whose points move ``length`` at most, in steps of at most ``|c|``."""
    return max(2, int(np.ceil(abs(length) / max(abs(clearance), 1e-4))) + 1)


def translate(q: FloatArray, delta: FloatArray, clearance: float) -> FloatArray:
    """Poses from ``q`` translated by ``delta`` (static frame), ``q`` included."""
    d = np.asarray(delta, dtype=float)
    s = np.linspace(0.0, 1.0, steps(float(np.linalg.norm(d)), clearance))
    out = np.repeat(q[None], len(s), axis=0)
    out[:, :3, 3] += s[:, None] * d
    return out


def screw_z(q: FloatArray, angle: float, rise: float, reach: float, clearance: float) -> FloatArray:
    """Poses from ``q`` turned by ``angle`` about the static z axis while rising ``rise``;
    ``reach`` is the moving part's largest distance from that axis."""
    length = abs(angle) * reach + abs(rise)
    s = np.linspace(0.0, 1.0, steps(length, clearance))
    return np.stack([se3.make(se3.rot_z(angle * t), [0.0, 0.0, rise * t]) @ q for t in s])


def chain(*pieces: FloatArray) -> FloatArray:
    """Consecutive motions as one path (each piece starts where the previous ended)."""
    return np.concatenate([pieces[0], *[p[1:] for p in pieces[1:]]])
