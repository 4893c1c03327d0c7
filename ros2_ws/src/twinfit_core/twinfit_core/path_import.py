"""Imported relative paths: their steps checked against what the path-wise IK can take, repaired on
request, and their exact part-part contact reported.

The path-wise IK connects consecutive poses by joint steps of at most delta (the effective
:func:`~twinfit_core.pathwise.evaluators.step_limit`, lowered to epsilon / D with a deviation
tolerance). One joint step of delta turns the part by at most delta about that joint's axis and
moves a point at distance D from the arm's base by at most D delta, D being the deviation radius
of the paper (largest distance of a point of B2 from the moving arm's base). So a step of the
relative path is admissible when its rotation is at most delta and its translation at most
D delta, with D taken where the placement search puts the parts: the distance from the moving
arm's base to the centre of the cell's placement region plus the radius of B2 (largest distance
of a vertex from its centroid). A larger step is an :class:`~twinfit_core.errors.InputError`
that gives the numbers and suggests ``--densify``.

:func:`densify` re-interpolates each step in SE(3) (:func:`twinfit_core.se3.interpolate`: linear
translation, geodesic rotation) into equal pieces of at most :data:`DENSIFY_FRACTION` of both
bounds, so that the joint steps keep a margin below delta. The exact check of the result is the
engine's (:meth:`TightFitEngine.penetration_exact`: coal's decision, then the depth of the deepest
surface sample), reported as the maximum depth and the pose where it occurs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.errors import InputError
from twinfit_core.exact_depth import DEFAULT_EXACT_DEPTH, EXACT_TOLERANCE_FRACTION

DENSIFY_FRACTION = 0.5
"""A densified step is at most this fraction of each admissible bound (margin for the joint steps)."""


@dataclass(frozen=True)
class StepBounds:
    """Admissible step of a relative path: ``translation_m = D * delta``, ``rotation_rad = delta``."""

    translation_m: float
    rotation_rad: float
    delta_rad: float
    deviation_radius_m: float


@dataclass(frozen=True)
class PathCheck:
    """The checks of an imported path (after densifying when asked)."""

    poses: int
    poses_added: int
    max_translation_step_m: float
    max_translation_step_index: int
    max_rotation_step_rad: float
    max_rotation_step_index: int
    bounds: StepBounds
    densified: bool
    colliding_poses: int
    max_penetration_m: float
    max_penetration_index: int
    exact_tolerance_m: float

    def to_dict(self) -> dict[str, Any]:
        return {"poses": self.poses, "densified": self.densified, "poses_added": self.poses_added,
                "max_translation_step_m": self.max_translation_step_m,
                "max_translation_step_index": self.max_translation_step_index,
                "max_rotation_step_rad": self.max_rotation_step_rad,
                "max_rotation_step_index": self.max_rotation_step_index,
                "step_bound_translation_m": self.bounds.translation_m,
                "step_bound_rotation_rad": self.bounds.rotation_rad,
                "delta_rad": self.bounds.delta_rad, "deviation_radius_m": self.bounds.deviation_radius_m,
                "colliding_poses": self.colliding_poses, "max_penetration_m": self.max_penetration_m,
                "max_penetration_index": self.max_penetration_index, "exact_tolerance_m": self.exact_tolerance_m}

    def summary(self) -> str:
        """One line of :func:`summary_line`."""
        return summary_line(self.to_dict())


def summary_line(check: Mapping[str, Any]) -> str:
    """One line of a :meth:`PathCheck.to_dict`: poses (and added), the largest steps and where,
    the exact check (depth and pose)."""
    added = f" ({check['poses_added']} added by --densify)" if check["densified"] else ""
    tol = float(check["exact_tolerance_m"])
    deep = f" (beyond the exact tolerance {1e3 * tol:.3f} mm)" if check["max_penetration_m"] > tol else ""
    contact = ("no part-part contact" if check["colliding_poses"] == 0 else
               f"{check['colliding_poses']} poses in contact, deepest {1e3 * check['max_penetration_m']:.3f} mm "
               f"at pose {check['max_penetration_index']}{deep}")
    return (f"path: {check['poses']} poses{added}; largest step {1e3 * check['max_translation_step_m']:.2f} mm "
            f"at pose {check['max_translation_step_index']} and {check['max_rotation_step_rad']:.4f} rad at pose "
            f"{check['max_rotation_step_index']} (bounds {1e3 * check['step_bound_translation_m']:.1f} mm, "
            f"{check['step_bound_rotation_rad']:.4f} rad); {contact}")


def _moving_radius(assembly: Any) -> float:
    V = np.asarray(assembly.moving.vertices, dtype=float)
    return float(np.linalg.norm(V - V.mean(axis=0), axis=1).max()) if len(V) else 0.0


def step_bounds(assembly: Any, cell: Any = None, pathwise: Any = None) -> StepBounds:
    """The admissible step of a relative path of ``assembly`` in ``cell`` (default: the default cell)
    with the path-wise settings ``pathwise`` (a ``PathwiseConfig``; default its defaults)."""
    from twinfit_core.pathwise.evaluators import step_limit
    from twinfit_core.pathwise.problem import PathwiseConfig
    from twinfit_core.pathwise.region import region_from_cell

    if cell is None:
        from twinfit_core.cell.config import default_cell_config

        cell = default_cell_config()
    config = pathwise if pathwise is not None else PathwiseConfig()
    centre = np.asarray(region_from_cell(cell).center, dtype=float)
    base = np.asarray(cell.arm("right").base_pose, dtype=float)[:3, 3]
    D = float(np.linalg.norm(centre - base)) + _moving_radius(assembly)
    delta = step_limit(config, D)
    return StepBounds(translation_m=D * delta, rotation_rad=delta, delta_rad=delta, deviation_radius_m=D)


def steps(path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation (m) and rotation (rad) of each step ``i -> i + 1`` of ``path (N, 4, 4)``."""
    P = np.asarray(path, dtype=float)
    if len(P) < 2:
        return np.zeros(0), np.zeros(0)
    return se3.distance(P[:-1], P[1:])


def densify(path: np.ndarray, max_translation: float, max_rotation: float) -> tuple[np.ndarray, int]:
    """``path`` with each step cut into equal SE(3) pieces of at most ``max_translation`` (m) and
    ``max_rotation`` (rad); returns ``(new path, poses added)``. The original poses are kept."""
    P = np.asarray(path, dtype=float)
    if not (max_translation > 0 and max_rotation > 0):
        raise InputError(f"densify needs positive step bounds, got {max_translation} m and {max_rotation} rad")
    dt, dr = steps(P)
    if len(dt) == 0:
        return P.copy(), 0
    pieces = np.maximum(1, np.ceil(np.maximum(dt / max_translation, dr / max_rotation) * (1 - 1e-12))).astype(int)
    out = [P[:1]]
    for i, n in enumerate(pieces):
        if n > 1:
            s = np.arange(1, n) / n
            out.append(se3.interpolate(np.broadcast_to(P[i], (n - 1, 4, 4)), np.broadcast_to(P[i + 1], (n - 1, 4, 4)), s))
        out.append(P[i + 1:i + 2])
    return np.concatenate(out), int(pieces.sum() - len(pieces))


def check_steps(path: np.ndarray, bounds: StepBounds, where: str, hint: str = "--densify") -> None:
    """InputError naming the first step of ``path`` beyond ``bounds`` (the largest is reported too)."""
    dt, dr = steps(path)
    over = (dt > bounds.translation_m * (1 + 1e-9)) | (dr > bounds.rotation_rad * (1 + 1e-9))
    if not np.any(over):
        return
    i = int(np.argmax(over))
    it, ir = int(np.argmax(dt)), int(np.argmax(dr))
    raise InputError(
        f"{where}: {int(over.sum())} steps are beyond what the path-wise IK can take (delta "
        f"{bounds.delta_rad:.4f} rad: at most {bounds.rotation_rad:.4f} rad and D*delta = "
        f"{1e3 * bounds.translation_m:.1f} mm with the deviation radius D {bounds.deviation_radius_m:.3f} m); "
        f"first: pose {i} -> {i + 1}, {1e3 * dt[i]:.1f} mm and {dr[i]:.4f} rad; largest {1e3 * dt[it]:.1f} mm at "
        f"pose {it}, {dr[ir]:.4f} rad at pose {ir}; re-interpolate it with {hint}")


def check_imported_path(path: np.ndarray, assembly: Any, *, cell: Any = None, pathwise: Any = None,
                        densify_path: bool = False, where: str = "path", hint: str = "--densify",
                        engine: Any = None, depth: str = DEFAULT_EXACT_DEPTH) -> tuple[np.ndarray, PathCheck]:
    """Check (and with ``densify_path`` first repair) an imported relative path of ``assembly``.

    Returns the path to plan with and its :class:`PathCheck`; a step beyond :func:`step_bounds` is
    an InputError (``where`` names the input, ``hint`` the repair). ``engine``: a
    :class:`TightFitEngine` of the assembly (built with ``depth`` if not given)."""
    P = np.asarray(path, dtype=float)
    if P.ndim != 3 or P.shape[1:] != (4, 4) or len(P) < 2:
        raise InputError(f"{where}: a relative path is an (N+1, 4, 4) array of poses with N >= 1, got {P.shape}")
    bad = np.flatnonzero(~se3.is_rigid(P))
    if bad.size:
        raise InputError(f"{where}: pose {int(bad[0])} is not a finite rigid transform")
    bounds = step_bounds(assembly, cell, pathwise)
    added = 0
    if densify_path:
        P, added = densify(P, DENSIFY_FRACTION * bounds.translation_m, DENSIFY_FRACTION * bounds.rotation_rad)
    check_steps(P, bounds, where, hint)
    if engine is None:
        from twinfit_core.freeflying.geometry.engine import TightFitEngine

        engine = TightFitEngine(assembly.static, assembly.moving, exact_depth=depth)
    hit = np.asarray(engine.collide_exact(P), dtype=bool)
    pen = np.zeros(len(P))
    if np.any(hit):
        pen[hit] = np.asarray(engine.penetration_exact(P[hit]), dtype=float)
    dt, dr = steps(P)
    scale = float(getattr(engine, "scale", math.nan))
    check = PathCheck(
        poses=len(P), poses_added=added, densified=densify_path,
        max_translation_step_m=float(dt.max()), max_translation_step_index=int(np.argmax(dt)),
        max_rotation_step_rad=float(dr.max()), max_rotation_step_index=int(np.argmax(dr)), bounds=bounds,
        colliding_poses=int(hit.sum()), max_penetration_m=float(pen.max()), max_penetration_index=int(np.argmax(pen)),
        exact_tolerance_m=EXACT_TOLERANCE_FRACTION * scale)
    return P, check
