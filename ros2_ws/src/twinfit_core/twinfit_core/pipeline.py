"""The whole planning pipeline: free-flying path -> placement search -> an :class:`AssemblyPlan`.

:func:`plan_assembly` is what the ROS planner node, ``twinfit plan`` and ``make demo`` call:

1. the relative path ``q_0 .. q_N`` of B2 in B1's frame, disassembled -> assembled: the caller's
   ``relative_path``, else the free-flying planner (``freeflying.planner.plan_free_flying`` on the
   ``TightFitEngine``), cached in memory and on disk (``$TWINFIT_CACHE`` or
   ``~/.cache/twinfit/freeflying``; key = hash of the meshes, poses and planner seed/budget);
2. the placement search (:class:`~twinfit_core.pathwise.placement.PlacementSearch`) with the chosen
   algorithm until ``valid_target`` valid placements or ``time_budget_s`` (search only);
3. the best valid placement (by the objective) that the trajectory streamer will execute
   (:func:`execution_problem`: the operation from home -- transfers with the grippers open, the
   release, the retreat and return with R1 holding the assembled pair -- built and collision-checked
   exactly as the streamer does) as an
   :class:`AssemblyPlan` with the search's metrics and the cell bounds of the assembly. The
   path-wise search checks the assembly motion with the grippers fitted to the parts; the operation
   arrives at its start with the grippers open, where open fingers may hit the other arm: such
   placements are skipped (``metrics["skipped_not_executable"]``, ``search.failures["not
   executable"]``) so that the planner never returns a plan the streamer refuses; when none of the
   ``valid_target`` placements is executable, the search continues from its next trial for as many
   again (at most ``MAX_SEARCH_EXTENSIONS`` times, deterministic: the trials are those of one longer
   search), all within the one ``time_budget_s``. What no placement can change is checked before
   the search (:func:`home_problem`: the home configuration, free with open empty grippers and
   with R1 holding the assembled pair): when it fails, :class:`NotExecutableError` says why at
   once instead of a search whose every placement would be refused. The search's own statistics
   (valid, success rate) stay those of path-wise IK.

Grasps (``left_grasp`` = B1 in the left TCP frame, ``right_grasp`` = B2 in the right TCP frame):
given by the caller, else the assembly's own (``metadata["grasps"]`` as the built-in bayonet has,
see :func:`assembly_grasps`) unless those make the grippers collide along the path (capsule model,
:func:`grasps_clearance`), else :func:`default_grasps`: each part held at one end,
``GRASP_DEPTH_M`` of it between the fingers, from the direction whose gripper stays clearest of
both parts along the relative path (a capsule model of gripper + wrist; the placement search then
checks the full collision model), B2's among those whose opened fingers clear both parts at the
release (the cell's default opening and safety margin, :func:`release_needs`) where there are any.

Objectives: ``minmax`` (smallest largest joint step = smallest path-error bound; ranking by path
error) or ``makespan``; ``None``/"" picks ``minmax`` for the CPW-IK algorithms and ``makespan``
for GPW-IK (as ``PlanAssembly.srv`` documents).
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.exact_depth import DEFAULT_EXACT_DEPTH
from twinfit_core.pathwise.placement import (
    ALGORITHM_NAMES,
    OBJECTIVES,
    PlacementRegion,
    PlacementSearch,
    SearchConfig,
    SearchResult,
    default_workers,
)
from twinfit_core.pathwise.problem import PathwiseConfig, PathwiseProblem
from twinfit_core.plan import AssemblyPlan
from twinfit_core.plan_store import PLAN_ID_PATTERN
from twinfit_core.progress import ProgressCallback

GRASP_DEPTH_M = 0.02
"""Default grasps: how far (m) a part may reach behind the TCP, towards the gripper."""
FREEFLYING_BUDGET_S = 120.0
"""Default time budget of the free-flying planner (not part of the search budget)."""
MAX_SEARCH_EXTENSIONS = 2
"""When none of the valid placements is executable, search on for as many again (at most this often)."""
MIN_EXTENSION_S = 1.0
"""A search extension needs at least this much of the budget left to start."""


class NotExecutableError(TwinfitError):
    """No placement of this assembly can be executed in this cell with this operation: something
    every plan passes through (the home configuration) collides. The message says what."""

_PATH_CACHE: dict[str, np.ndarray] = {}


def default_objective(algorithm: str) -> str:
    return "makespan" if algorithm == "gpw" else "minmax"


def end_grasp(vertices: np.ndarray, approach: np.ndarray, depth_m: float = GRASP_DEPTH_M,
              spin: float = 0.0) -> np.ndarray:
    """Grasp (pose of the part in the TCP frame) of a part held at one end.

    The gripper comes along ``approach`` (a direction in the part's frame, from the gripper into the
    part) = the TCP's z axis; the TCP lies on the line through the part's vertex centroid along that
    axis, ``depth_m`` inside the part's first extreme in that direction (so ``depth_m`` of the part is
    between the fingers and the rest sticks out beyond the fingertips). ``spin`` turns the TCP's x/y
    (the fingers close along y) about z from a fixed orthonormal choice.
    """
    v = np.asarray(vertices, dtype=float)
    a = np.asarray(approach, dtype=float)
    a = a / np.linalg.norm(a)
    c = v.mean(axis=0)
    s_min = float((v @ a).min())
    tcp_origin = c - (c @ a) * a + (s_min + depth_m) * a
    helper = np.eye(3)[int(np.argmin(np.abs(a)))]
    x = np.cross(helper, a)
    x /= np.linalg.norm(x)
    y = np.cross(a, x)
    x, y = np.cos(spin) * x + np.sin(spin) * y, -np.sin(spin) * x + np.cos(spin) * y
    R = np.column_stack([x, y, a])  # TCP axes in the part frame
    return se3.inverse(se3.make(R, tcp_origin))


def grip_opening(vertices: np.ndarray, grasp: np.ndarray, stroke: float = 0.085, margin_m: float = 0.002) -> float:
    """Gripper opening (m) for a grasp: twice the part's largest |y| (TCP frame) between the finger
    pads (TCP z in [-0.035, 0.005]) plus ``margin_m`` each side, at most ``stroke``."""
    pts = se3.transform_points(np.asarray(grasp, dtype=float), np.asarray(vertices, dtype=float))
    region = pts[(pts[:, 2] >= -0.035) & (pts[:, 2] <= 0.005)]
    if len(region) == 0:
        return float(stroke)
    return float(min(stroke, 2.0 * np.abs(region[:, 1]).max() + 2.0 * margin_m))


def default_grasp(vertices: np.ndarray, depth_m: float = GRASP_DEPTH_M) -> np.ndarray:
    """:func:`end_grasp` approaching along the part's +z axis."""
    return end_grasp(vertices, np.array([0.0, 0.0, 1.0]), depth_m)


def exit_direction(moving_vertices: np.ndarray, relative_path: np.ndarray) -> np.ndarray:
    """Unit direction (B1's frame) in which B2's centroid leaves: from the assembled pose (last) to the
    first pose of the assembly-direction path; +z when the centroid does not move."""
    c = np.asarray(moving_vertices, dtype=float).mean(axis=0)
    path = np.asarray(relative_path, dtype=float)
    d = se3.transform_points(path[0], c[None])[0] - se3.transform_points(path[-1], c[None])[0]
    n = float(np.linalg.norm(d))
    return d / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])


WRIST_CAPSULE = ((0.0, 0.0, -0.16), (0.0, 0.0, -0.26), 0.045)
"""Default grasps: wrist 3 and the flange behind the gripper (TCP frame, m), added to the 2F-85 capsules."""
SPINS = (0.0, 0.25 * np.pi, 0.5 * np.pi, 0.75 * np.pi)


def _directions() -> np.ndarray:
    """The 26 unit directions of a cube's faces, edges and corners."""
    g = np.array([[x, y, z] for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)],
                 dtype=float)
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def _subsample(points: np.ndarray, count: int) -> np.ndarray:
    if len(points) <= count:
        return points
    return points[np.random.default_rng(0).choice(len(points), count, replace=False)]


def _segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of ``points (P, 3)`` to the segments ``a[k] -> b[k]`` (``(K, 3)`` each) -> ``(P, K)``."""
    ab = b - a  # (K, 3)
    rel = points[:, None, :] - a[None]  # (P, K, 3)
    t = np.clip(np.einsum("pkj,kj->pk", rel, ab) / np.maximum(np.einsum("kj,kj->k", ab, ab), 1e-18), 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * ab[None], axis=-1)


@functools.lru_cache(maxsize=256)
def _capsule_arrays(opening: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The 2F-85 of the cell geometry (at ``opening``) plus the wrist, in the TCP frame:
    ``(p0 (K, 3), p1 (K, 3), radius (K,), is_finger (K,))``."""
    from twinfit_core.cell.config import ToolConfig
    from twinfit_core.cell.geometry import gripper_capsules

    tool0_tcp = ToolConfig().tool0_tcp  # the capsules come in the flange frame: bring them to the TCP's
    to_tcp = se3.inverse(tool0_tcp)
    caps = gripper_capsules(tool0_tcp, opening)
    p0 = np.array([c.p0 for c in caps] + [WRIST_CAPSULE[0]], dtype=float)
    p1 = np.array([c.p1 for c in caps] + [WRIST_CAPSULE[1]], dtype=float)
    radius = np.array([c.radius for c in caps] + [WRIST_CAPSULE[2]], dtype=float)
    finger = np.array([c.kind.startswith("finger") for c in caps] + [False])
    return se3.transform_points(to_tcp, p0), se3.transform_points(to_tcp, p1), radius, finger


def gripper_points(grasp: np.ndarray, opening: float, per_capsule: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Points along the axes of the gripper (+ wrist) capsules in the held PART's frame, and their radii."""
    p0, p1, radius, _ = _capsule_arrays(round(float(opening), 6))
    s = np.linspace(0.0, 1.0, per_capsule)[None, :, None]
    pts = (p0[:, None, :] + s * (p1 - p0)[:, None, :]).reshape(-1, 3)
    return se3.transform_points(se3.inverse(np.asarray(grasp, dtype=float)), pts), np.repeat(radius, per_capsule)


def _grasp_clearance(own: np.ndarray, other: np.ndarray, grasp: np.ndarray, opening: float,
                     other_gripper: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """Smallest clearance (m) of the gripper at ``grasp`` to the held part ``own (M, 3)`` (fingers
    excluded: they hold it), to the other part at every path pose ``other (N, M, 3)`` (own frame) and,
    if given, to the other gripper's capsule points ``(N, K, 3)`` with radii ``(K,)``."""
    p0, p1, radius, finger = _capsule_arrays(round(float(opening), 6))
    best = _gripper_clearance(other.reshape(-1, 3), grasp, opening)
    body = ~finger
    own_d = _segment_distances(se3.transform_points(grasp, own), p0[body], p1[body]) - radius[body]
    best = min(best, float(own_d.min()))
    if other_gripper is not None:
        pts, r = other_gripper
        g_r = np.broadcast_to(r, pts.shape[:-1]).reshape(-1)
        d = _segment_distances(se3.transform_points(grasp, pts.reshape(-1, 3)), p0, p1) - radius - g_r[:, None]
        best = min(best, float(d.min()))
    return best


def _path_sample(relative_path: np.ndarray, count: int) -> np.ndarray:
    path = np.asarray(relative_path, dtype=float)
    return path[np.unique(np.linspace(0, len(path) - 1, min(len(path), count)).round().astype(int))]


def grasps_clearance(static_vertices: np.ndarray, moving_vertices: np.ndarray, relative_path: np.ndarray,
                     left_grasp: np.ndarray, right_grasp: np.ndarray, path_samples: int = 40,
                     points: int = 120) -> float:
    """Smallest clearance (m, capsule model) of the two grippers to the parts and to each other along
    the relative path (negative: they collide wherever the placement is)."""
    V1 = _subsample(np.asarray(static_vertices, dtype=float), points)
    V2 = _subsample(np.asarray(moving_vertices, dtype=float), points)
    q = _path_sample(relative_path, path_samples)
    w1, w2 = grip_opening(V1, left_grasp), grip_opening(V2, right_grasp)
    c1 = _grasp_clearance(V1, se3.transform_points(q, V2), left_grasp, w1)
    g1_pts, g1_r = gripper_points(left_grasp, w1)
    c2 = _grasp_clearance(V2, se3.transform_points(se3.inverse(q), V1), right_grasp, w2,
                          (se3.transform_points(se3.inverse(q), g1_pts), g1_r))
    return min(c1, c2)


def release_clearance(static_vertices: np.ndarray, moving_vertices: np.ndarray, assembled: np.ndarray,
                      right_grasp: np.ndarray, opening: float, points: int = 120) -> float:
    """Smallest clearance (m, capsule model, fingers included) of R2's gripper at ``right_grasp``
    opened to ``opening`` from both parts at the ``assembled`` relative pose: the release, where the
    cell's collision world counts R2's opened fingers against B2 too (within its safety margin)."""
    V1 = _subsample(np.asarray(static_vertices, dtype=float), points)
    V2 = _subsample(np.asarray(moving_vertices, dtype=float), points)
    return _gripper_clearance(_release_points(V1, V2, assembled), right_grasp, opening)


def _release_points(V1: np.ndarray, V2: np.ndarray, assembled: np.ndarray) -> np.ndarray:
    """Both parts' points at the ``assembled`` relative pose in B2's frame: what R2's opened
    fingers must clear at the release."""
    return np.vstack([V2, se3.transform_points(se3.inverse(np.asarray(assembled, dtype=float)), V1)])


RELEASE_SLACK_M = 0.002
"""Added to the cell's safety margin for the release clearance of :func:`default_grasps` (its
vertices are subsampled; the collision world checks the whole meshes)."""


def release_needs(cell: Any) -> tuple[float, float] | None:
    """``(opening, clearance)`` of a cell's release for :func:`default_grasps`: the gripper's default
    opening and the safety margin plus :data:`RELEASE_SLACK_M` (None for a cell without them)."""
    gripper = getattr(cell, "gripper", None)
    opening, margin = getattr(gripper, "default_opening", None), getattr(cell, "safety_margin", None)
    if opening is None or margin is None:
        return None
    return float(opening), float(margin) + RELEASE_SLACK_M


def _gripper_clearance(points: np.ndarray, grasp: np.ndarray, opening: float) -> float:
    """Smallest clearance of all the gripper's capsules (fingers included) at ``opening`` from
    ``points`` in the held part's frame."""
    p0, p1, radius, _ = _capsule_arrays(round(float(opening), 6))
    return float((_segment_distances(se3.transform_points(grasp, points), p0, p1) - radius).min())


def default_grasps(static_vertices: np.ndarray, moving_vertices: np.ndarray, relative_path: np.ndarray,
                   depth_m: float = GRASP_DEPTH_M, path_samples: int = 40, points: int = 120,
                   left_grasp: np.ndarray | None = None,
                   release: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) grasps for an assembly without its own: each part held at one end (:func:`end_grasp`).

    First B1's grasp (unless ``left_grasp`` is given), then B2's: among 26 approach directions (cube
    faces, edges, corners; part frame) x 4 finger orientations x 3 depths (``depth_m``, its half and
    quarter), the grasp whose gripper (the cell's 2F-85 capsules at :func:`grip_opening`, plus the
    wrist) keeps the largest clearance from the held part, from the other part and (for B2) from B1's
    gripper over the relative path (``path_samples`` poses, ``points`` vertices); among those within
    1 mm of the best, the deepest, then the one closest to the natural choice: B2 held from the side
    it leaves towards (:func:`exit_direction`), B1 from the opposite side. With ``release``
    (``(opening, clearance)``: the cell's default gripper opening and the clearance its collision
    world needs, its safety margin and a little for the subsampled vertices), B2's grasps whose
    :func:`release_clearance` reaches that clearance come first (ranked as above), the others
    after them by the least of both clearances: opened at the assembled pose, R2's fingers must
    clear both parts (alpha's and 06397's first choices came within 7 mm of B2 and 6 mm into B1
    there, so no placement could release them).
    """
    V1 = _subsample(np.asarray(static_vertices, dtype=float), points)
    V2 = _subsample(np.asarray(moving_vertices, dtype=float), points)
    path = np.asarray(relative_path, dtype=float)
    q = _path_sample(path, path_samples)
    d = exit_direction(moving_vertices, path)
    R_asm = path[-1, :3, :3]
    dirs = _directions()

    def ranked(own: np.ndarray, other: np.ndarray, natural: np.ndarray,
               other_gripper: tuple[np.ndarray, np.ndarray] | None,
               release_points: np.ndarray | None = None) -> list[tuple[float, bool, np.ndarray]]:
        """Candidates best first: (score, releases, grasp of the subsampled part) -- releases (with
        ``release_points``: the release clear), score, depth, naturalness."""
        depths = [dp for dp in (depth_m, depth_m / 2, depth_m / 4) if dp > 0]
        cands = [(natural, 0.0, dp) for dp in depths] + [(a, sp, dp) for dp in depths for a in dirs for sp in SPINS]
        out = []
        for i, (a, sp, dp) in enumerate(cands):
            g = end_grasp(own, a, dp, sp)
            score = _grasp_clearance(own, other, g, grip_opening(own, g), other_gripper)
            releases = True
            if release_points is not None and release is not None:
                opened = _gripper_clearance(release_points, g, release[0])
                releases = opened >= release[1]
                score = score if releases else min(score, opened)
            out.append((releases, round(score, 3), dp, float(a @ natural), -i, a, sp))
        out.sort(key=lambda t: t[:5], reverse=True)
        return [(t[1], t[0], (t[5], t[6], t[2])) for t in out]

    inv_q = se3.inverse(q)
    release_points = _release_points(V1, V2, path[-1]) if release is not None else None
    if left_grasp is not None:
        left_options = [left_grasp]
    else:  # the three best distinct approach directions for B1; B2's choice decides between them
        left_options, seen = [], []
        for _, _, (a, sp, dp) in ranked(V1, se3.transform_points(q, V2), d, None):
            if any(float(a @ b) > 0.99 for b in seen):
                continue
            seen.append(a)
            left_options.append(end_grasp(static_vertices, a, dp, sp))
            if len(left_options) == 3:
                break
    best: tuple[bool, float, np.ndarray, np.ndarray] | None = None
    for left in left_options:
        g1_pts, g1_r = gripper_points(left, grip_opening(V1, left))
        score, releases, (a, sp, dp) = ranked(V2, se3.transform_points(inv_q, V1), -(R_asm.T @ d),
                                              (se3.transform_points(inv_q, g1_pts), g1_r), release_points)[0]
        right = end_grasp(moving_vertices, a, dp, sp)
        total = min(score, grasps_clearance(V1, V2, path, left, right, path_samples, points))
        if best is None or (releases and not best[0]) or (releases == best[0] and total > best[1] + 1e-3):
            best = (releases, total, left, right)
    assert best is not None
    return best[2], best[3]


def fitted_world(problem: PathwiseProblem) -> Any:
    """The cell's collision world with both parts attached and each gripper closed to its part
    (:func:`twinfit_core.pathwise.make_world`, "fitted"). A pool-picklable world factory."""
    from twinfit_core.pathwise import make_world

    return make_world(problem, "fitted")


def held_pair_mesh(static_part: tuple[np.ndarray, np.ndarray], moving_part: tuple[np.ndarray, np.ndarray],
                   assembled_relative: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One mesh ``(V, F)`` in B1's frame of the assembled pair: B1 plus B2 at ``assembled_relative``
    (B2's pose in B1's frame, the last pose of the plan's relative path)."""
    V1, F1 = np.asarray(static_part[0], dtype=float), np.asarray(static_part[1], dtype=np.int64)
    V2 = se3.transform_points(np.asarray(assembled_relative, dtype=float), np.asarray(moving_part[0], dtype=float))
    F2 = np.asarray(moving_part[1], dtype=np.int64) + len(V1)
    return np.vstack([V1, V2]), np.vstack([F1, F2])


def after_release_world(cell: Any, static_part: tuple[np.ndarray, np.ndarray],
                        moving_part: tuple[np.ndarray, np.ndarray], left_grasp: np.ndarray,
                        assembled_relative: np.ndarray) -> Any:
    """The cell's collision world of the operation after R2 released B2 (its ``retreat`` and
    ``return``): R1 (left) holds the assembled pair (:func:`held_pair_mesh`, part ``"B1+B2"``) at
    ``left_grasp`` with its gripper closed on B1 as in the plan (:func:`grip_opening`); the pair may
    touch only R1's fingers. R2's gripper is open (the cell's default opening) and empty, so its
    fingers count against B2 like any other body (within the world's margin)."""
    from twinfit_core.collision.world import CellCollisionWorld

    world = CellCollisionWorld(cell)
    V, F = held_pair_mesh(static_part, moving_part, assembled_relative)
    grasp = np.asarray(left_grasp, dtype=float)
    world.set_part("left", V, F, grasp, name="B1+B2",
                   opening=grip_opening(np.asarray(static_part[0], dtype=float), grasp, float(cell.gripper.stroke)))
    return world


def plan_after_release_world(plan: AssemblyPlan, assembly: Any, cell: Any) -> Any:
    """:func:`after_release_world` of a plan: its ``left_grasp`` and the last pose of its relative
    path, with the meshes of ``assembly`` (the plan's, e.g. from :func:`plan_assembly_parts`)."""
    return after_release_world(cell, _part(assembly.static), _part(assembly.moving), plan.left_grasp,
                               plan.relative_path[-1])


def plan_assembly_parts(plan: AssemblyPlan, registry: Any = None) -> Any:
    """The assembly (meshes) a plan was made for: the registry's (``twinfit_core.registry``; default:
    the built-in assembly only) entry named ``plan.assembly``, or the built-in assembly under its own
    name (a plan of :func:`plan_assembly` called with ``builtin_assembly()``). InputError with one
    line when it cannot be loaded."""
    from twinfit_core.registry import build_assembly, builtin_registry

    reg = registry if registry is not None else builtin_registry()
    name = str(plan.assembly)
    if name not in reg.entries:
        from twinfit_core.freeflying.builtin_assembly import builtin_assembly

        if name == builtin_assembly().name:  # planned from the core directly ("bayonet"): the built-in one
            return builtin_assembly()
        known = ", ".join(sorted(reg.names(available_only=True))) or "none"
        raise InputError(f"the plan's assembly {name!r} is not in the assembly registry (known: {known}): "
                         f"its parts cannot be checked after the release")
    try:
        return build_assembly(reg.get(name))
    except InputError as exc:
        raise InputError(f"the plan's assembly {name!r} cannot be loaded ({exc}): its parts cannot be "
                         f"checked after the release") from None


def assembly_grasps(assembly: Any) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The grasps an Assembly suggests: ``metadata["grasps"]`` (``{"static": Grasp, "moving": Grasp}``
    with ``part_in_tcp``, as the built-in assembly has) or attributes ``left_grasp``/``right_grasp``."""
    left = getattr(assembly, "left_grasp", None)
    right = getattr(assembly, "right_grasp", None)
    grasps = (getattr(assembly, "metadata", None) or {}).get("grasps")
    if isinstance(grasps, dict):
        for key, side in (("static", "left"), ("moving", "right")):
            g = grasps.get(key, grasps.get(side))
            g = getattr(g, "part_in_tcp", g)
            if g is not None:
                if side == "left":
                    left = g
                else:
                    right = g
    return (None if left is None else np.asarray(left, dtype=float),
            None if right is None else np.asarray(right, dtype=float))


def relative_poses(assembly: Any) -> tuple[np.ndarray, np.ndarray]:
    """(assembled, disassembled goal) relative poses ``q = p1^-1 p2`` of an Assembly."""
    p1 = np.asarray(assembly.static_pose, dtype=float)
    inv = se3.inverse(p1)
    return inv @ np.asarray(assembly.assembled_pose, dtype=float), inv @ np.asarray(assembly.goal_pose, dtype=float)


def _part(part: Any) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(part.vertices, dtype=float), np.asarray(part.faces, dtype=np.int64)


def _assembly_key(assembly: Any, seed: int, budget_s: float, workers: int = 1,
                  depth: str = DEFAULT_EXACT_DEPTH) -> str:
    h = hashlib.sha256()
    for part in (assembly.static, assembly.moving):
        V, F = _part(part)
        h.update(np.ascontiguousarray(V).tobytes())
        h.update(np.ascontiguousarray(F).tobytes())
    for pose in (assembly.static_pose, assembly.assembled_pose, assembly.goal_pose):
        h.update(np.ascontiguousarray(pose, dtype=float).tobytes())
    # one search keeps the keys of the paths cached before searches could run in parallel
    h.update((f"{seed}:{budget_s}" if workers == 1 else f"{seed}:{budget_s}:{workers} searches").encode())
    if depth != "field":  # paths checked by the field keep the keys they were cached under
        h.update(f":depth {depth}".encode())
    # the file is named by the hash of the content; the name is only a label, kept when it is a
    # plain id (never a path: a request's name for its own meshes may be anything)
    label = str(assembly.name) if PLAN_ID_PATTERN.fullmatch(str(assembly.name)) else "assembly"
    return f"{label}-{h.hexdigest()[:16]}"


def cache_dir() -> Path:
    env = os.environ.get("TWINFIT_CACHE")
    base = Path(env).expanduser() if env else Path.home() / ".cache" / "twinfit"
    return base / "freeflying"


def free_flying_path(assembly: Any, *, seed: int = 0, time_budget_s: float = FREEFLYING_BUDGET_S,
                     use_cache: bool = True, progress: ProgressCallback | None = None,
                     should_stop: Callable[[], bool] | None = None, workers: int = 1,
                     depth: str = DEFAULT_EXACT_DEPTH) -> np.ndarray:
    """The assembly-direction relative path (disassembled -> assembled), planned or cached
    (``workers``: searches at once, :mod:`twinfit_core.freeflying.parallel`; ``depth``: how the
    exact check measures a colliding pose's depth, :attr:`TightFitEngine.exact_depth`)."""
    key = _assembly_key(assembly, seed, time_budget_s, workers, depth)
    if use_cache and key in _PATH_CACHE:
        return _PATH_CACHE[key]
    from twinfit_core.freeflying import path_io

    cached = cache_dir() / f"{key}.npz"
    if use_cache and cached.is_file():
        try:
            path = np.asarray(_read_path(path_io, cached), dtype=float)
            _PATH_CACHE[key] = path
            return path
        except InputError:
            pass  # a damaged cache entry: plan again and overwrite it
    from twinfit_core.freeflying.engine import TightFitEngine
    from twinfit_core.freeflying.planner import PlannerConfig, plan_free_flying

    engine = TightFitEngine(assembly.static, assembly.moving, exact_depth=depth)
    q_start, q_goal = relative_poses(assembly)
    result = plan_free_flying(engine, q_start, q_goal,
                              PlannerConfig(seed=seed, time_budget_s=time_budget_s, workers=workers),
                              progress=progress, should_stop=should_stop)
    if not result.success and result.stats.get("found"):
        # a budget cannot help a path that was found: post-processing could not bring it within
        # the tolerance (16505 at its bends)
        raise InputError(f"the free-flying path of assembly {assembly.name!r} was found but fails the exact "
                         f"check ({result.message}); give a relative path file instead")
    if not result.success:
        raise InputError(f"no free-flying path for assembly {assembly.name!r} within {time_budget_s:g} s "
                         f"({result.message}); give a path file or a larger free-flying budget")
    path = np.asarray(result.assembly_path(), dtype=float)
    _PATH_CACHE[key] = path
    if use_cache:
        try:
            cached.parent.mkdir(parents=True, exist_ok=True)
            path_io.write_path(cached, path)
        except OSError:
            pass  # a read-only home: the in-memory cache still works
    return path


def _read_path(path_io: Any, file: Path) -> np.ndarray:
    data = path_io.read_path(file)
    return data[0] if isinstance(data, tuple) else getattr(data, "path", data)


def plan_assembly(assembly: Any, algorithm: str, *, objective: str | None = None, valid_target: int = 1,
                  time_budget_s: float = 60.0, seed: int = 0, workers: int | None = None, cell: Any = None,
                  relative_path: np.ndarray | None = None, progress: ProgressCallback | None = None,
                  should_stop: Callable[[], bool] | None = None, pathwise: PathwiseConfig | None = None,
                  region: PlacementRegion | None = None, left_grasp: np.ndarray | None = None,
                  right_grasp: np.ndarray | None = None, max_trials: int | None = None,
                  freeflying_budget_s: float = FREEFLYING_BUDGET_S, check_execution: bool | None = None,
                  operation: Any = None, freeflying_workers: int = 1,
                  freeflying_depth: str = DEFAULT_EXACT_DEPTH) -> tuple[AssemblyPlan | None, SearchResult]:
    """Plan ``assembly`` with ``algorithm``; the plan of the best valid placement (None if none).
    Without ``relative_path``, the free-flying planner gives it first (``freeflying_budget_s``,
    ``freeflying_workers`` searches at once, its exact check measuring depth by
    ``freeflying_depth``: "field" or "points").

    ``check_execution`` (default: when the search checks collisions): skip valid placements the
    trajectory streamer would refuse (:func:`execution_problem` with ``operation``, an
    ``OperationConfig``; default home and pick step; the retreat and return with R1 holding the
    assembled pair, :func:`after_release_world`)."""
    t0 = time.monotonic()
    if algorithm not in ALGORITHM_NAMES:
        raise InputError(f"unknown algorithm {algorithm!r}; expected one of {', '.join(ALGORITHM_NAMES)}")
    objective = objective or default_objective(algorithm)
    if objective not in OBJECTIVES:
        raise InputError(f"unknown objective {objective!r}; expected one of {', '.join(OBJECTIVES)}")
    if cell is None:
        from twinfit_core.cell.config import default_cell_config

        cell = default_cell_config()
    if relative_path is None:
        def ff_progress(info: Any) -> None:
            if progress is not None:
                progress({"stage": "free_flying", **dict(info)})

        relative_path = free_flying_path(assembly, seed=seed, time_budget_s=freeflying_budget_s,
                                         progress=ff_progress, should_stop=should_stop, workers=freeflying_workers,
                                         depth=freeflying_depth)
    problem = build_problem(assembly, relative_path, cell, left_grasp, right_grasp)
    pathwise = replace(pathwise or PathwiseConfig(), objective=objective)
    config = SearchConfig(algorithm=algorithm, pathwise=pathwise, valid_target=int(valid_target),
                          time_budget_s=float(time_budget_s), seed=int(seed),
                          workers=int(workers or default_workers()), max_trials=max_trials, region=region,
                          objective=objective)
    world_factory = fitted_world if pathwise.check_collisions else None
    check = check_execution if check_execution is not None else pathwise.check_collisions
    after_release = None
    if check and problem.static_part is not None and problem.moving_part is not None:
        after_release = after_release_world(cell, problem.static_part, problem.moving_part, problem.left_grasp,
                                            problem.relative_path[-1])
    if check:
        why = home_problem(cell, operation, after_release)
        if why:
            raise NotExecutableError(f"no plan of {getattr(assembly, 'name', 'this assembly')!r} can be executed: "
                                     f"{why}, and every operation passes through home (another home or "
                                     f"another grasp of the parts is needed)")
    search_t0 = time.monotonic()
    search = PlacementSearch(problem, config, world_factory=world_factory).run(progress=progress,
                                                                              should_stop=should_stop)
    checked: dict[int, str] = {}  # trial -> why the streamer would refuse it ('' = executable)
    chosen = 0
    for extension in range(MAX_SEARCH_EXTENSIONS + 1):
        if not search.placements or not check:
            break
        chosen = -1
        for i, vp in enumerate(search.placements):
            if vp.trial not in checked:
                checked[vp.trial] = execution_problem(vp.result.joint_path, cell, operation=operation,
                                                      after_release=after_release)
            if not checked[vp.trial]:
                chosen = i
                break
        stopped_early = search.stopped_reason != "target" or (should_stop is not None and should_stop())
        left_s = float(time_budget_s) - (time.monotonic() - search_t0)
        if chosen >= 0 or stopped_early or extension == MAX_SEARCH_EXTENSIONS:
            break
        if left_s < MIN_EXTENSION_S:  # the budget bounds the searches and checks together
            search.stopped_reason = "budget"
            break
        # none of the valid placements is executable: as many again, from the next trial on
        config = replace(config, valid_target=search.valid, first_trial=search.trials,
                         time_budget_s=left_s)
        if progress is not None:
            progress({"stage": "execution_check", "extending_to": 2 * search.valid,
                      "reason": next(iter(checked.values()))})
        later = PlacementSearch(problem, config, world_factory=world_factory).run(
            progress=progress, should_stop=should_stop, continuing=search)
        search = search.followed_by(later, config.ranking)
    if not search.placements:
        return None, search
    refused = [why for why in checked.values() if why]
    if refused:
        search.failures["not executable"] = search.failures.get("not executable", 0) + len(refused)
    if chosen < 0:
        search.stopped_reason = (f"{search.stopped_reason}; none of the {len(search.placements)} valid placements "
                                 f"is executable (first: {refused[0]})")
        return None, search
    plan = plan_from_search(assembly, problem, config, search, planning_s=time.monotonic() - t0, index=chosen)
    if check:
        plan.metrics["skipped_not_executable"] = float(chosen)
    return plan, search


def home_problem(cell: Any, operation: Any = None, after_release: Any = None) -> str:
    """Why no operation can pass through home ('' if one can): every operation starts at home with
    open, empty grippers and returns there with R1 holding the assembled pair (``after_release``,
    :func:`after_release_world`; not checked without it). ``operation``: an ``OperationConfig``
    (default: its default home)."""
    from twinfit_core.collision.world import CellCollisionWorld
    from twinfit_core.execution.operation import OperationConfig

    home = np.asarray((operation or OperationConfig()).home, dtype=float)
    for world, when in ((CellCollisionWorld(cell), "with open, empty grippers"),
                        (after_release, "with R1 holding the assembled pair")):
        if world is None:
            continue
        result = world.check(home, report_pairs=True)
        if bool(result.colliding[0]):
            pair = result.pairs[0] if result.pairs else None
            what = f" ({pair[0]} with {pair[1]})" if pair else ""
            return f"the home configuration {when} is in collision{what}"
    return ""


def execution_problem(joint_path: np.ndarray, cell: Any, limits: Any = None, operation: Any = None,
                      after_release: Any = None) -> str:
    """Why the trajectory streamer would refuse to execute ``joint_path`` (N, 12) from home ('' if
    it would not): the operation (:func:`twinfit_core.execution.operation.build_operation`, config
    ``operation``) with the transfers and the approach checked against the cell's collision world
    with open grippers and no parts, and the release pose, retreat and return against
    ``after_release`` (a collision world, :func:`after_release_world` / :func:`plan_after_release_world`:
    R1 holding the assembled pair, R2 open and empty) -- the streamer's own check. Without
    ``after_release`` those are checked without the parts. ``limits``: default the cell's joint limits."""
    from twinfit_core.collision.world import CellCollisionWorld
    from twinfit_core.errors import TwinfitError
    from twinfit_core.execution.operation import build_operation
    from twinfit_core.execution.timing import ur5e_limits

    if limits is None:
        lim = cell.limits
        limits = ur5e_limits(velocity=float(lim.velocity[0]), acceleration=float(lim.acceleration[0]),
                             jerk=float(lim.jerk[0]))
    try:
        build_operation(np.asarray(joint_path, dtype=float), limits, config=operation, cell=cell,
                        collision_free=CellCollisionWorld(cell).check_edges,
                        collision_free_after_release=None if after_release is None else after_release.check_edges)
    except TwinfitError as exc:  # InputError included
        return str(exc)
    return ""


_GRASP_CACHE: dict[str, tuple[np.ndarray, np.ndarray]] = {}


def _cached_default_grasps(V1: np.ndarray, V2: np.ndarray, path: np.ndarray,
                           left: np.ndarray | None, release: tuple[float, float] | None) -> tuple[np.ndarray, np.ndarray]:
    h = hashlib.sha256()
    for arr in (V1, V2, path) + ((left,) if left is not None else ()):
        h.update(np.ascontiguousarray(arr, dtype=float).tobytes())
    h.update(repr(release).encode())
    key = h.hexdigest()
    if key not in _GRASP_CACHE:
        _GRASP_CACHE[key] = default_grasps(V1, V2, path, left_grasp=left, release=release)
    return _GRASP_CACHE[key]


def build_problem(assembly: Any, relative_path: np.ndarray, cell: Any, left_grasp: np.ndarray | None = None,
                  right_grasp: np.ndarray | None = None) -> PathwiseProblem:
    """The path-wise problem of an assembly: grasps from the caller, the assembly or the default."""
    static, moving = _part(assembly.static), _part(assembly.moving)
    path = np.asarray(relative_path, dtype=float)
    own_left, own_right = assembly_grasps(assembly)
    lg = left_grasp if left_grasp is not None else own_left
    rg = right_grasp if right_grasp is not None else own_right
    if lg is None or rg is None or (
            (left_grasp is None or right_grasp is None)
            and grasps_clearance(static[0], moving[0], path, lg, rg) < 0.0):
        # no grasps, or the assembly's own make the grippers collide along this path: choose B2's
        # (and B1's if it has none) so that the grippers stay clear of each other and the parts
        keep_left = left_grasp if left_grasp is not None else lg if rg is not None or right_grasp is None else None
        lg, rg_auto = _cached_default_grasps(static[0], moving[0], path, keep_left, release_needs(cell))
        rg = right_grasp if right_grasp is not None else rg_auto
    return PathwiseProblem(relative_path=np.asarray(relative_path, dtype=float), cell=cell, left_grasp=lg,
                           right_grasp=rg, static_part=static, moving_part=moving)


def assembly_cell_bounds(assembly: Any, cell: Any) -> dict[str, float]:
    """The cell bounds (m) of :func:`twinfit_core.cell.bounds.cell_bounds`; NaN values when B < D (parts do not fit)."""
    from twinfit_core.cell.bounds import cell_bounds, part_diameter

    d1 = part_diameter(np.asarray(assembly.static.vertices, dtype=float))
    d2 = part_diameter(np.asarray(assembly.moving.vertices, dtype=float))
    base_distance = float(cell.base_distance)
    try:
        b = cell_bounds(base_distance, d1, d2)
    except InputError:
        return {"base_distance": base_distance, "parts_diameter": d1 + d2, "cell_size": math.nan,
                "cell_size_min": math.nan, "single_side_deviation": math.nan}
    return {"base_distance": b.base_distance, "parts_diameter": b.D, "cell_size": b.C,
            "cell_size_min": b.C_min, "single_side_deviation": b.SSD}


def plan_from_search(assembly: Any, problem: PathwiseProblem, config: SearchConfig, search: SearchResult,
                     planning_s: float, index: int = 0) -> AssemblyPlan:
    """The plan of ``search.placements[index]`` (0 = the best by the objective)."""
    best = search.placements[index]
    res = best.result
    q0 = problem.relative_path[0]
    static_pose = res.static_poses[0] if res.static_poses is not None else best.placement.static_pose
    moving_pose = res.moving_poses[0] if res.moving_poses is not None else static_pose @ q0
    metrics = {k: float(res.metrics.get(k, math.nan)) for k in
               ("makespan_deg", "makespan_s", "path_error_m", "path_error_bound_m")}
    metrics.update(trials=search.trials, valid=search.valid, success_rate=search.success_rate,
                   planning_s=planning_s, waypoints=problem.waypoints, trial=best.trial)
    return AssemblyPlan(plan_id="", assembly=str(assembly.name), algorithm=config.algorithm,
                        objective=config.ranking, joint_path=res.joint_path, relative_path=problem.relative_path,
                        static_pose=static_pose, moving_pose=moving_pose, left_grasp=problem.left_grasp,
                        right_grasp=problem.right_grasp, metrics=metrics,
                        cell_bounds=assembly_cell_bounds(assembly, problem.cell), seed=config.seed)
