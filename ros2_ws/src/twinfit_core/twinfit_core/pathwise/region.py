"""Placement regions: where the placement search samples the pose of one part at step 0.

What is sampled:

- dual-arm algorithms (``dual_cpw``, ``gpw``): the pose of the static part B1 (R1 holds it);
- ``single_cpw``: the pose of the moving part B2 at its start, p2_0, converted to the placement
  ``static_pose = p2_0 @ inv(q_0)`` (B1 then stays there for the whole path).

A :class:`PlacementRegion` bounds the sampled part's *centroid* (mean of its mesh vertices in its
frame, the frame origin without a mesh); its rotation is ``R = R_tilt @ Rz(spin)``: the part's z
axis uniform on the spherical cap of half-angle ``max_tilt_rad`` around world +z, then a spin about
that axis uniform in ``yaw_range_rad``. ``max_tilt_rad = pi`` with a full spin range is the uniform
distribution on SO(3). The cap may be about another world axis for another part axis
(``world_axis``, ``part_axis``), and ``rotations="euler"`` draws three uniform Euler angles instead
(the published reference code's sampler). :func:`region_from_cell` is the default box;
:func:`toward_moving_arm_region` turns the parts so that B2 comes from the moving arm's side (not
the default, so that recorded plans stay reproducible -- see ``config/planner.yaml``).

Trial ``i`` draws its sample from ``np.random.default_rng([seed, i])`` (:func:`sample_placement`),
so its placement depends only on ``(seed, i)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.cell.config import PLACEMENT_ROTATIONS
from twinfit_core.errors import InputError
from twinfit_core.pathwise.problem import PathwiseProblem, Placement

ROTATION_SAMPLERS = PLACEMENT_ROTATIONS


@dataclass(frozen=True)
class PlacementRegion:
    """Where the sampled part's centroid may be (a world-axis box) and how it may be turned."""

    center: tuple[float, float, float]
    half_extent: tuple[float, float, float]
    max_tilt_rad: float = math.pi
    yaw_range_rad: tuple[float, float] = (-math.pi, math.pi)
    rotations: str = "tilt_spin"
    """``tilt_spin`` (the cap + spin above; uniform on SO(3) by default) or ``euler`` (three Euler
    angles ``euler_zyx(a, b, c)`` each uniform in ``[-pi, pi]``, as the published reference code
    samples them: not uniform on SO(3); the tilt and yaw settings are ignored)."""
    part_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """``tilt_spin``: the axis of the part (its frame) that is tilted by at most ``max_tilt_rad``
    from ``world_axis``; the spin turns about it (default: the part's z axis and world +z)."""
    world_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        c = np.asarray(self.center, dtype=float)
        h = np.asarray(self.half_extent, dtype=float)
        if c.shape != (3,) or h.shape != (3,) or not (np.all(np.isfinite(c)) and np.all(np.isfinite(h))):
            raise InputError("placement region: center and half_extent must be 3 finite numbers each")
        if np.any(h < 0):
            raise InputError("placement region: half_extent must be >= 0")
        if not 0.0 <= float(self.max_tilt_rad) <= math.pi:
            raise InputError("placement region: max_tilt_rad must be in [0, pi]")
        lo, hi = (float(v) for v in self.yaw_range_rad)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise InputError("placement region: yaw_range_rad must be (low, high) with low <= high")
        for name in ("part_axis", "world_axis"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) < 1e-9:
                raise InputError(f"placement region: {name} must be 3 finite numbers, not all zero")
            object.__setattr__(self, name, tuple(float(x) for x in v / np.linalg.norm(v)))
        if self.rotations not in ROTATION_SAMPLERS:
            raise InputError(f"placement region: rotations must be one of {', '.join(ROTATION_SAMPLERS)}, "
                             f"got {self.rotations!r}")
        object.__setattr__(self, "center", tuple(float(v) for v in c))
        object.__setattr__(self, "half_extent", tuple(float(v) for v in h))
        object.__setattr__(self, "yaw_range_rad", (lo, hi))

    def sample_pose(self, rng: np.random.Generator, centroid_local: np.ndarray | None = None) -> np.ndarray:
        """A (4, 4) world pose whose ``centroid_local`` point (part frame) lies in the box."""
        c = np.asarray(self.center)
        h = np.asarray(self.half_extent)
        position = c + rng.uniform(-1.0, 1.0, 3) * h
        local = np.zeros(3) if centroid_local is None else np.asarray(centroid_local, dtype=float)
        if self.rotations == "euler":
            a, b, g = rng.uniform(-math.pi, math.pi, 3)
            R = se3.euler_zyx(a, b, g)
            return se3.make(R, position - R @ local)
        cos_tilt = 1.0 - rng.uniform() * (1.0 - math.cos(self.max_tilt_rad))
        tilt = math.acos(min(1.0, max(-1.0, cos_tilt)))
        azimuth = rng.uniform(-math.pi, math.pi)
        spin = rng.uniform(*self.yaw_range_rad)
        axis = np.array([-math.sin(azimuth), math.cos(azimuth), 0.0])  # tilts z toward azimuth
        R = se3.exp_so3(axis * tilt) @ se3.rot_z(spin)
        if self.part_axis != (0.0, 0.0, 1.0) or self.world_axis != (0.0, 0.0, 1.0):
            # the same cap about world_axis for part_axis: R = (z -> world_axis) R (part_axis -> z)
            R = _z_to(np.asarray(self.world_axis)) @ R @ _z_to(np.asarray(self.part_axis)).T
        return se3.make(R, position - R @ local)


def _z_to(v: np.ndarray) -> np.ndarray:
    """The rotation taking +z to the unit vector ``v`` along the great circle (a turn of pi about x
    for ``v = -z``)."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.clip(z @ v, -1.0, 1.0))
    axis = np.cross(z, v)
    n = float(np.linalg.norm(axis))
    if n < 1e-12:
        return np.eye(3) if c > 0 else se3.rot_x(math.pi)
    return se3.exp_so3(axis / n * math.atan2(n, c))



def part_centroid(part: Any) -> np.ndarray | None:
    """Mean vertex of a ``(V, F)`` part (its frame), or None without a mesh."""
    if part is None:
        return None
    vertices = np.asarray(part[0], dtype=float)
    return vertices.mean(axis=0) if vertices.size else None


def sample_placement(problem: PathwiseProblem, algorithm: str, region: PlacementRegion, seed: int,
                     index: int) -> Placement:
    """Trial ``index``'s placement (see the module doc); depends only on ``(seed, index)``."""
    rng = np.random.default_rng([int(seed), int(index)])
    if algorithm == "single_cpw":
        p2_0 = region.sample_pose(rng, part_centroid(problem.moving_part))
        return Placement(static_pose=p2_0 @ se3.inverse(np.asarray(problem.relative_path)[0]))
    return Placement(static_pose=region.sample_pose(rng, part_centroid(problem.static_part)))



def default_region(problem: PathwiseProblem) -> PlacementRegion:
    """The region between the two arms derived from the cell (see :func:`region_from_cell`)."""
    return region_from_cell(problem.cell)


def region_from_cell(cell: Any, reach_m: float = 0.85, height_m: float = 0.35) -> PlacementRegion:
    """A box centred between the two arm bases, at a comfortable height for both, any rotation.

    Centre: the midpoint of the two base origins raised by ``height_m`` (about the UR5e's
    best-dexterity height above its base), at least 0.15 m above the table top (world z = 0).
    Half extents (world axes): along the base line a quarter of the reach left beyond the midpoint,
    ``(reach_m - B/2) / 4`` (at least 0.05 m); across it and vertically 0.15 m.
    For the default cell (B = 0.9 m): centre (0, 0, 0.35), half extents (0.1, 0.15, 0.15). The
    rotations are the cell's ``placement_rotations`` (uniform on SO(3) unless it says ``euler``).
    """
    left = np.asarray(cell.left.base_pose, dtype=float)[:3, 3]
    right = np.asarray(cell.right.base_pose, dtype=float)[:3, 3]
    half_b = 0.5 * float(np.linalg.norm(right - left))
    center = 0.5 * (left + right) + np.array([0.0, 0.0, height_m])
    center[2] = max(center[2], 0.15)
    half = np.full(3, 0.15)
    if half_b > 0:  # the box is world-axis aligned: the base line's dominant axis gets the along-extent
        half[int(np.argmax(np.abs(right - left)))] = max(0.05, 0.25 * (reach_m - half_b))
    return PlacementRegion(center=(float(center[0]), float(center[1]), float(center[2])),
                           half_extent=(float(half[0]), float(half[1]), float(half[2])),
                           rotations=str(getattr(cell, "placement_rotations", "tilt_spin")))


def toward_moving_arm_region(problem: PathwiseProblem, algorithm: str, max_tilt_rad: float = math.radians(60.0),
                             base: PlacementRegion | None = None) -> PlacementRegion:
    """The default box, with the parts turned so that B2 comes from the moving arm's side.

    The direction ``d`` from which B2 arrives (in B1's frame: ``t(q_0) - t(q_N)``) points from the
    left (static) arm's base toward the right (moving) arm's base within ``max_tilt_rad``, any spin
    about it. For ``single_cpw`` the sampled part is B2 at its start, so its axis is ``d`` in B2's
    frame at ``q_0``. A path that does not move (``d = 0``) keeps the base region's rotations.
    """
    base = base or default_region(problem)
    path = np.asarray(problem.relative_path, dtype=float)
    d = path[0, :3, 3] - path[-1, :3, 3]
    left = np.asarray(problem.cell.left.base_pose, dtype=float)[:3, 3]
    right = np.asarray(problem.cell.right.base_pose, dtype=float)[:3, 3]
    toward = right - left
    if np.linalg.norm(d) < 1e-9 or np.linalg.norm(toward) < 1e-9:
        return base
    if algorithm == "single_cpw":
        d = path[0, :3, :3].T @ d
    return PlacementRegion(center=base.center, half_extent=base.half_extent, max_tilt_rad=float(max_tilt_rad),
                           part_axis=tuple(float(x) for x in d), world_axis=tuple(float(x) for x in toward))
