"""Collision world of the dual-arm cell: both arms + grippers, the two parts, the table, obstacles.

One module because the staged check (:meth:`CellCollisionWorld._check_chunk`) reads the pair tables
that the set-up methods build and rebuild; the mesh verdicts and the edge checks are their own modules.

Bodies and pairs
----------------
- Arm and gripper shapes are the capsules of :mod:`twinfit_core.cell.geometry` (one source of truth
  with the URDF). Pairs checked: self-collision of each arm except capsules in the same or in
  adjacent DH frames (``|frame_i - frame_j| <= 1``; the gripper is fixed in frame 6), every
  left-right capsule pair, every capsule against the table (except the base and shoulder capsules,
  which stand on it) and against every obstacle box.
- Parts: a triangle mesh ``(V, F)`` in metres, either held by an arm (``set_part``: pose
  ``T_tcp_part`` in that arm's TCP frame; the left arm holds B1, the right arm B2) or fixed in the
  world (``set_fixed_part``). A held part may touch the fingers of its own gripper (those pairs are
  excluded); its distance to the rest of its own gripper (coupling, body/palm) and wrist 3 is
  constant and computed once on ``set_part`` (a grasp inside the palm makes every configuration
  collide, see :attr:`CellCollisionWorld.static_collisions`). A fixed part is by default allowed to
  touch the table (it rests on it). Part-part contact is NOT checked (the tight-fit engine owns it).

Distances and the margin
------------------------
A configuration collides when some checked pair is at distance ``<= margin`` (``margin`` defaults to
``config.safety_margin``). ``min_distance`` is the smallest pair distance, clipped at 0 (no
penetration depth); it is exact whenever it is below ``distance_horizon`` (default: the margin),
otherwise it is a lower bound that is itself >= the horizon (two further lower bounds: a part
against the other gripper found within the margin reports its hull distance unless a horizon above
the margin asks for the exact mesh distance; constant pairs beyond the margin are not included).
With ``early_exit`` (default) the work for a configuration stops after the first stage that finds a
collision; its ``min_distance`` is then the smallest distance found so far (<= margin).

Cheap first
-----------
Stages per batch of configurations (all numpy-vectorized over configurations and pairs, except the
coal narrow phase): (1) constant pairs computed at set-up; (2) capsule-box pairs: bounding-sphere
bound, then the exact segment-box distance; (3) capsule-capsule pairs: bounding-sphere bound, then
the exact segment-segment distance (closed form, verified against coal in the tests); (4) part-box
pairs: bounding sphere, then coal (convex hull of the part vs box); (5) part-capsule pairs: bounding
sphere, then the exact distance to the part's oriented bounding box, then coal GJK against the
part's convex hull; for the capsules of the *other* arm's gripper (where a hull, which bulges over
a part's concavities, is too coarse) a hull hit is re-checked against the real mesh (coal BVH,
``collide`` with the margin as security margin, or the exact mesh distance when a horizon above the
margin asks for it), answered where possible by the certified verdicts of
:mod:`twinfit_core.collision.verdicts` (the same answer as the direct check).
Hull distances are lower bounds of mesh distances, so no stage misses a
collision; the only approximation is conservative (hull vs far links).

The mesh check is surface-based (a capsule entirely inside a part's solid does not touch its
triangles). This cannot hide a collision here: the gripper capsules and ``wrist_3`` overlap pairwise
along the chain fingers -> body -> coupling -> flange, so if a gripper capsule is inside the solid
either some capsule of that chain crosses the surface (found by the mesh check) or the whole chain,
``wrist_3`` included, is inside, and ``wrist_3`` is checked against the hull.

Cell model
----------
The arms move by the cell's kinematics (``config.kinematics``: DH lengths for ``fk_frames`` and the
capsules' placement). ``config.collision_model == "arms_only"`` (the published simulation's model)
keeps only the arm links: no gripper capsules, no table or obstacle boxes, and parts are accepted
(``set_part``, ``set_fixed_part``) but have no checked pair, so only self- and arm-arm contacts count.
A tool without a gripper (``tool.gripper: none``) has no gripper capsules in either model.

Straight joint-space edges are checked by :meth:`CellCollisionWorld.check_edges`
(:mod:`twinfit_core.collision.edges`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import coal
import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core import se3
from twinfit_core.cell.config import ARMS, CellConfig
from twinfit_core.cell.geometry import Capsule, cell_arm_capsules, gripper_capsules
from twinfit_core.collision import edges
from twinfit_core.collision.bvh import bvh_mesh
from twinfit_core.collision.primitives import (
    point_box_distance,
    segment_box_distance,
    segment_segment_distance,
)
from twinfit_core.collision.verdicts import NEAR_CACHE_SLACK_M, MeshVerdicts
from twinfit_core.errors import InputError
from twinfit_core.kinematics.ur5e import fk_frames

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_CHUNK = 2048

@dataclass(frozen=True)
class CollisionResult:
    colliding: BoolArray  # (N,)
    min_distance: FloatArray  # (N,) m, clipped at 0; exact below the distance horizon
    #: with ``report_pairs``: per configuration the pair that set its ``min_distance`` if it collides
    #: (the closest pair, or with early exit the closest pair of the stage that found the collision),
    #: else None. Names: ``<arm>/<capsule>``, ``table``, ``obstacle/<name>``, part names.
    pairs: list[tuple[str, str] | None] | None = None


@dataclass
class _Box:
    name: str
    pose: FloatArray
    inv: FloatArray
    half: FloatArray
    geom: coal.Box
    tf: coal.Transform3s


@dataclass
class _Part:
    name: str
    arm: str | None  # holder, or None for a world-fixed part
    pose: FloatArray  # T_tcp_part (held) or T_world_part (fixed)
    vertices: FloatArray
    hull: coal.Convex
    mesh: coal.BVHModelOBBRSS
    center: FloatArray  # bounding-sphere centre in the part frame
    radius: float
    obb: FloatArray  # T_part_obb
    obb_half: FloatArray
    allowed: frozenset[str]
    caps: NDArray[np.intp]  # capsule indices checked per configuration
    near: BoolArray  # per entry of caps: re-check hull hits against the mesh
    boxes: NDArray[np.intp]  # box indices checked per configuration
    static: list[tuple[str, float]]  # constant pair distances <= margin (collisions at every q)


def _mesh_models(vertices: ArrayLike, faces: ArrayLike) -> tuple[FloatArray, coal.BVHModelOBBRSS, coal.Convex]:
    V = np.ascontiguousarray(vertices, dtype=np.float64)
    F = np.ascontiguousarray(faces, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) < 4:
        raise InputError(f"part vertices must be an (M, 3) array with M >= 4, got shape {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or len(F) < 4:
        raise InputError(f"part faces must be a (T, 3) integer array with T >= 4, got shape {F.shape}")
    if not np.isfinite(V).all():
        raise InputError("part vertices contain NaN or inf")
    if F.min() < 0 or F.max() >= len(V):
        raise InputError(f"part faces index vertices outside 0..{len(V) - 1}")
    mesh = bvh_mesh(V, F)
    try:
        mesh.buildConvexHull(True, "Qt")
    except Exception as exc:  # flat or degenerate meshes
        raise InputError(f"cannot build the convex hull of the part (flat or degenerate mesh?): {exc}") from None
    return V, mesh, mesh.convex


def _obb(V: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Oriented bounding box (PCA axes) of points: ``(T_part_obb, half extents)``."""
    c = V.mean(axis=0)
    _, _, vt = np.linalg.svd(V - c, full_matrices=False)
    R = vt.T
    if np.linalg.det(R) < 0:
        R[:, 2] *= -1
    local = (V - c) @ R
    lo, hi = local.min(axis=0), local.max(axis=0)
    centre = c + R @ ((lo + hi) / 2)
    return se3.make(R, centre), (hi - lo) / 2 + 1e-9


def _z_to(direction: FloatArray) -> FloatArray:
    """Rotation taking z to the unit ``direction`` (3,)."""
    z = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


class CellCollisionWorld:
    """Batched collision checks of the cell (see the module docstring for what is checked)."""

    def __init__(self, config: CellConfig, margin: float | None = None) -> None:
        self.config = config
        self.params = config.kinematics.params
        self.collision_model = config.collision_model
        m = config.safety_margin if margin is None else float(margin)
        if not math.isfinite(m) or m < 0:
            raise InputError(f"collision margin must be a finite number >= 0 m, got {margin!r}")
        self.margin = m
        self._base = {arm: config.arm(arm).base_pose for arm in ARMS}
        self._tool = config.tool.tool0_tcp
        self._openings = {arm: config.gripper.default_opening for arm in ARMS}
        self._parts: dict[str, _Part] = {}
        self._boxes: list[_Box] = []
        self._revision = 0
        self._levers: dict[str, FloatArray] = {}
        self._verdicts = MeshVerdicts(min(NEAR_CACHE_SLACK_M, m)) if m > 0 else None
        if self.checks_environment:
            t = config.table
            self._add_box("table", se3.make(np.eye(3), [0.0, 0.0, -t.height / 2]), (t.size_x, t.size_y, t.height))
            for ob in config.obstacles:
                self._add_box(f"obstacle/{ob.name}", ob.pose, ob.size)
        self._build_capsules()

    @property
    def checks_environment(self) -> bool:
        """Whether grippers, parts, the table and obstacles count (``full``), or the arm links only."""
        return self.collision_model == "full"

    # ------------------------------------------------------------------ set-up
    def _add_box(self, name: str, pose: FloatArray, size: Iterable[float]) -> None:
        size = np.asarray(tuple(size), dtype=float)
        self._boxes.append(_Box(name, pose, se3.inverse(pose), size / 2, coal.Box(*size),
                                coal.Transform3s(pose[:3, :3].copy(), pose[:3, 3].copy())))

    def _build_capsules(self) -> None:
        caps: list[Capsule] = []
        arm_of: list[int] = []
        for a, arm in enumerate(ARMS):
            cs = cell_arm_capsules(self.config, self._openings[arm])
            caps += cs
            arm_of += [a] * len(cs)
        self.capsules: tuple[Capsule, ...] = tuple(caps)
        self.capsule_names = tuple(f"{ARMS[a]}/{c.name}" for a, c in zip(arm_of, caps, strict=True))
        self._k = len(caps) // 2
        self._arm_of = np.array(arm_of, dtype=np.intp)
        self._frame = np.array([c.frame for c in caps], dtype=np.intp)
        self._p0 = np.array([c.p0 for c in caps], dtype=float)
        self._p1 = np.array([c.p1 for c in caps], dtype=float)
        self._r = np.array([c.radius for c in caps], dtype=float)
        self._half_len = np.linalg.norm(self._p1 - self._p0, axis=1) / 2
        self._bound_r = self._half_len + self._r
        # capsule pose in its DH frame (z along the segment) for coal
        self._T_frame_cap = np.array([se3.make(_z_to(c1 - c0) if np.linalg.norm(c1 - c0) > 1e-12 else np.eye(3),
                                               (c0 + c1) / 2) for c0, c1 in zip(self._p0, self._p1, strict=True)])
        self._coal_caps = [coal.Capsule(float(r), float(2 * h)) for r, h in zip(self._r, self._half_len, strict=True)]
        n = len(caps)
        ii, jj = np.triu_indices(n, 1)
        same_arm = self._arm_of[ii] == self._arm_of[jj]
        keep = ~same_arm | (np.abs(self._frame[ii] - self._frame[jj]) > 1)
        self._cc_i, self._cc_j = ii[keep], jj[keep]
        cb_c, cb_b = np.meshgrid(np.arange(n), np.arange(len(self._boxes)), indexing="ij")
        cb_c, cb_b = cb_c.ravel(), cb_b.ravel()
        keep = ~((cb_b == 0) & (self._frame[cb_c] <= 1))  # base and shoulder stand on the table
        self._cb_c, self._cb_b = cb_c[keep], cb_b[keep]
        self._cc_bound = self._bound_r[self._cc_i] + self._bound_r[self._cc_j] + 1e-6
        self._cc_names = [(self.capsule_names[a], self.capsule_names[b]) for a, b in zip(self._cc_i, self._cc_j,
                                                                                         strict=True)]
        self._cb_names = [(self.capsule_names[c], self._boxes[b].name) for c, b in zip(self._cb_c, self._cb_b,
                                                                                       strict=True)]
        self._box_inv = np.array([b.inv for b in self._boxes]).reshape(-1, 4, 4)[self._cb_b]  # (P, 4, 4)
        self._box_half = np.array([b.half for b in self._boxes]).reshape(-1, 3)[self._cb_b]
        self._half_extent_cap = self._half_len + self._r  # farthest capsule point from its centre
        if getattr(self, "_verdicts", None) is not None:
            self._verdicts.clear()  # capsules changed: cached mesh verdicts are void
        for name in list(self._parts):  # capsules changed: re-derive the part pairs
            self._index_part(self._parts[name])
        self._changed()

    def _changed(self) -> None:
        """The bodies changed: drop what was derived from them (lever arms) and bump :attr:`revision`."""
        self._revision += 1
        self._levers.clear()

    @property
    def revision(self) -> int:
        """A counter that changes whenever the bodies (capsules, parts) change, so that answers
        remembered for this world (:class:`~twinfit_core.collision.edges.EdgeCache`) can tell they are void."""
        return self._revision

    def set_gripper_opening(self, arm: str, opening: float) -> None:
        """Opening of an arm's gripper (m, 0..stroke); moves its finger capsules."""
        self.config.arm(arm)
        gripper_capsules(self._tool, opening, self.config.gripper.stroke)  # validates (InputError)
        self._openings[arm] = float(opening)
        self._build_capsules()

    def set_part(self, arm: str, vertices: ArrayLike, faces: ArrayLike, grasp_tcp_part: ArrayLike,
                 name: str | None = None, opening: float | None = None) -> str:
        """Attach a part mesh to ``arm``'s gripper at pose ``T_tcp_part``; returns the part's name.

        ``name`` defaults to ``B1`` for the left arm and ``B2`` for the right arm; ``opening`` (m)
        sets the gripper opening too (the fingers then hold the part). Replaces the arm's previous part.
        """
        self.config.arm(arm)
        name = name or ("B1" if arm == "left" else "B2")
        grasp = self._pose(grasp_tcp_part, "grasp_tcp_part")
        models = _mesh_models(vertices, faces)  # validate everything before changing the world
        if opening is not None:
            gripper_capsules(self._tool, opening, self.config.gripper.stroke)
        for old in [p.name for p in self._parts.values() if p.arm == arm or p.name == name]:
            del self._parts[old]
        if opening is not None:
            self.set_gripper_opening(arm, opening)
        allowed = frozenset(n for n, c, a in zip(self.capsule_names, self.capsules, self._arm_of, strict=True)
                            if ARMS[a] == arm and c.kind.startswith("finger"))
        self._parts[name] = self._make_part(name, arm, grasp, models, allowed)
        if self._verdicts is not None:
            self._verdicts.clear()
        self._changed()
        return name

    def set_fixed_part(self, name: str, vertices: ArrayLike, faces: ArrayLike, world_pose: ArrayLike,
                       allowed: Iterable[str] = ("table",)) -> str:
        """A part fixed in the world at ``T_world_part``; it may touch the bodies named in ``allowed``."""
        if not name or name in ARMS:
            raise InputError(f"part name must be a non-empty string other than 'left'/'right', got {name!r}")
        pose = self._pose(world_pose, "world_pose")
        models = _mesh_models(vertices, faces)
        self._parts.pop(name, None)
        self._parts[name] = self._make_part(name, None, pose, models, frozenset(allowed))
        if self._verdicts is not None:
            self._verdicts.clear()
        self._changed()
        return name

    def remove_part(self, name: str) -> None:
        self._parts.pop(name, None)
        if self._verdicts is not None:
            self._verdicts.clear()
        self._changed()

    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(self._parts)

    @property
    def static_collisions(self) -> list[tuple[str, str, float]]:
        """Constant pairs (part vs rigidly attached or fixed bodies) within the margin: ``(a, b, d)``."""
        return [(p.name, other, d) for p in self._parts.values() for other, d in p.static]

    @staticmethod
    def _pose(T: ArrayLike, what: str) -> FloatArray:
        T = np.asarray(T, dtype=float)
        if T.shape != (4, 4) or not np.isfinite(T).all() or not bool(se3.is_rigid(T)):
            raise InputError(f"{what} must be a finite rigid 4x4 transform")
        return T

    def _make_part(self, name: str, arm: str | None, pose: FloatArray,
                   models: tuple[FloatArray, coal.BVHModelOBBRSS, coal.Convex], allowed: frozenset[str]) -> _Part:
        V, mesh, hull = models
        lo, hi = V.min(axis=0), V.max(axis=0)
        center = (lo + hi) / 2
        radius = float(np.linalg.norm(V - center, axis=1).max())
        obb, obb_half = _obb(V)
        part = _Part(name, arm, pose, V, hull, mesh, center, radius, obb, obb_half, allowed,
                     np.zeros(0, np.intp), np.zeros(0, bool), np.zeros(0, np.intp), [])
        self._index_part(part)
        return part

    def _index_part(self, part: _Part) -> None:
        """Split the part's pairs into constant ones (computed now) and per-configuration ones
        (none with the ``arms_only`` model)."""
        caps, near, static = [], [], []
        if not self.checks_environment:
            part.caps, part.near, part.boxes, part.static = (np.zeros(0, np.intp), np.zeros(0, bool),
                                                             np.zeros(0, np.intp), [])
            return
        req, res = coal.DistanceRequest(), coal.DistanceResult()
        holder = None if part.arm is None else ARMS.index(part.arm)
        for k, cname in enumerate(self.capsule_names):
            if cname in part.allowed:
                continue
            if holder is not None and self._arm_of[k] == holder and self._frame[k] == 6:
                # rigid with the part: constant distance, from the real mesh
                T_cap = self._T_frame_cap[k]
                T_part = self._tool @ part.pose
                res.clear()
                d = coal.distance(self._coal_caps[k], coal.Transform3s(T_cap[:3, :3].copy(), T_cap[:3, 3].copy()),
                                  part.mesh, coal.Transform3s(T_part[:3, :3].copy(), T_part[:3, 3].copy()), req, res)
                if d <= self.margin:
                    static.append((cname, max(float(d), 0.0)))
                continue
            caps.append(k)
            near.append(self.capsules[k].kind != "arm" and (holder is None or self._arm_of[k] != holder))
        boxes = []
        for b, box in enumerate(self._boxes):
            if box.name in part.allowed:
                continue
            if part.arm is None:
                res.clear()
                d = coal.distance(box.geom, box.tf, part.hull,
                                  coal.Transform3s(part.pose[:3, :3].copy(), part.pose[:3, 3].copy()), req, res)
                if d <= self.margin:
                    static.append((box.name, max(float(d), 0.0)))
                continue
            boxes.append(b)
        part.caps = np.array(caps, dtype=np.intp)
        part.near = np.array(near, dtype=bool)
        part.boxes = np.array(boxes, dtype=np.intp)
        part.static = static

    # ------------------------------------------------------------------ queries
    def check(self, q: ArrayLike, early_exit: bool = True, distance_horizon: float | None = None,
              report_pairs: bool = False) -> CollisionResult:
        """Check ``(N, 12)`` configurations ``[left 6 | right 6]`` (or one ``(12,)``)."""
        q = np.asarray(q, dtype=float)
        single = q.ndim == 1
        q = np.atleast_2d(q)
        if q.ndim != 2 or q.shape[1] != 12:
            raise InputError(f"configurations must have shape (N, 12) [left 6 | right 6], got {q.shape}")
        if not np.isfinite(q).all():
            raise InputError("configurations contain NaN or inf")
        horizon = self.margin if distance_horizon is None else max(float(distance_horizon), self.margin)
        n = len(q)
        dmin = np.full(n, np.inf)
        which: list[tuple[str, str] | None] = [None] * n if report_pairs else []
        for s in range(0, n, _CHUNK):
            d, names = self._check_chunk(q[s:s + _CHUNK], early_exit, horizon, report_pairs)
            dmin[s:s + _CHUNK] = d
            if report_pairs:
                which[s:s + _CHUNK] = names
        colliding = dmin <= self.margin
        dmin = np.maximum(dmin, 0.0)
        pairs = [w if c else None for w, c in zip(which, colliding, strict=True)] if report_pairs else None
        if single:
            return CollisionResult(colliding[:1], dmin[:1], pairs)
        return CollisionResult(colliding, dmin, pairs)

    def closest_pairs(self, q: ArrayLike, horizon: float) -> tuple[FloatArray, list[tuple[str, str] | None]]:
        """Clearance (m, clipped at 0) and the closest pair of bodies of each configuration ``(N, 12)``,
        exact up to ``horizon`` (``None`` beyond it); :meth:`check` names pairs in collision only."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if q.ndim != 2 or q.shape[1] != 12 or not np.isfinite(q).all():
            raise InputError(f"configurations must be finite with shape (N, 12), got {q.shape}")
        horizon = max(float(horizon), self.margin)
        dmin = np.full(len(q), np.inf)
        names: list[tuple[str, str] | None] = [None] * len(q)
        for s in range(0, len(q), _CHUNK):
            dmin[s:s + _CHUNK], names[s:s + _CHUNK] = self._check_chunk(q[s:s + _CHUNK], False, horizon, True)
        return np.maximum(dmin, 0.0), names

    def check_arm(self, q_arm: ArrayLike, arm: str, other_fixed: ArrayLike, **kwargs: object) -> CollisionResult:
        """One arm moving (``(N, 6)``), the other held at ``other_fixed (6,)``."""
        self.config.arm(arm)
        qa = np.atleast_2d(np.asarray(q_arm, dtype=float))
        other = np.asarray(other_fixed, dtype=float).reshape(-1)
        if qa.shape[-1] != 6 or other.shape != (6,):
            raise InputError(f"check_arm needs q_arm (N, 6) and other_fixed (6,), got {qa.shape}, {other.shape}")
        full = np.empty((len(qa), 12))
        mine, theirs = (slice(0, 6), slice(6, 12)) if arm == "left" else (slice(6, 12), slice(0, 6))
        full[:, mine] = qa
        full[:, theirs] = other
        return self.check(full, **kwargs)  # type: ignore[arg-type]

    def lever_arms(self, arm: str) -> FloatArray:
        """``R_j`` (6,): bound on the distance from joint j's axis to any point that joint j moves
        (computed once per arm until the bodies change: every edge check asks for it)."""
        cached = self._levers.get(arm)
        if cached is not None:
            return cached.copy()
        self.config.arm(arm)  # validates the name
        a = ARMS.index(arm)
        p = self.params
        seg = np.array([math.hypot(p.d1, 0.0), abs(p.a2), abs(p.a3), p.d4, p.d5, p.d6])  # |o_k - o_{k-1}|
        reach_in_frame = np.zeros(7)  # farthest shape point from each frame's origin
        sel = self._arm_of == a
        for f in range(7):
            m = sel & (self._frame == f)
            if m.any():
                ext = np.maximum(np.linalg.norm(self._p0[m], axis=1), np.linalg.norm(self._p1[m], axis=1)) + self._r[m]
                reach_in_frame[f] = ext.max()
        for part in self._parts.values():
            if part.arm == arm and self.checks_environment:
                c6 = (self._tool @ part.pose)[:3, :3] @ part.center + (self._tool @ part.pose)[:3, 3]
                reach_in_frame[6] = max(reach_in_frame[6], float(np.linalg.norm(c6)) + part.radius)
        out = np.zeros(6)
        for j in range(1, 7):  # joint j rotates frames j..6 about the axis through o_{j-1}
            out[j - 1] = max(float(seg[j - 1:f].sum()) + reach_in_frame[f] for f in range(j, 7))
        self._levers[arm] = out
        return out.copy()

    def edge_segments(self, qa: ArrayLike, qb: ArrayLike, tolerance: float | None = None) -> NDArray[np.int64]:
        """Number of segments ``n`` each edge is cut into by :meth:`check_edges` (``n + 1`` samples)."""
        return edges.edge_segments(self, qa, qb, tolerance)

    def check_edges(self, qa: ArrayLike, qb: ArrayLike, tolerance: float | None = None,
                    endpoints_free: bool = False) -> BoolArray:
        """``(N,)`` True where the straight joint-space edge ``qa[i] -> qb[i]`` is collision-free
        (:func:`twinfit_core.collision.edges.check_edges`, which states the guarantee)."""
        return edges.check_edges(self, qa, qb, tolerance, endpoints_free)

    # ------------------------------------------------------------------ the stages
    def _frames(self, q: FloatArray) -> FloatArray:
        """World DH frames ``(N, 2, 7, 4, 4)`` of both arms."""
        out = np.empty((len(q), 2, 7, 4, 4))
        for a, arm in enumerate(ARMS):
            out[:, a] = self._base[arm] @ fk_frames(q[:, 6 * a:6 * a + 6], self.params)
        return out

    def _check_chunk(self, q: FloatArray, early_exit: bool, horizon: float,
                     report: bool) -> tuple[FloatArray, list[tuple[str, str] | None]]:
        n = len(q)
        frames = self._frames(q)
        Fk = frames[:, self._arm_of, self._frame]  # (n, K, 4, 4)
        R, t = Fk[..., :3, :3], Fk[..., :3, 3]
        # capsule ends in the world, R p + t by columns (tiny batched matmuls are slower)
        w0, w1 = ((R[..., 0] * p[:, 0, None] + R[..., 1] * p[:, 1, None] + R[..., 2] * p[:, 2, None]) + t
                  for p in (self._p0, self._p1))
        wc = 0.5 * (w0 + w1)
        dmin = np.full(n, np.inf)
        arg: list[tuple[str, str] | None] = [None] * n

        def update(d: FloatArray, names: list[tuple[str, str]] | None, pair_idx: NDArray[np.intp] | None) -> None:
            better = d < dmin
            dmin[better] = d[better]
            if report and names is not None and pair_idx is not None:
                for i in np.flatnonzero(better):
                    arg[i] = names[pair_idx[i]]

        def update_min(d: FloatArray, names: list[tuple[str, str]]) -> None:
            if report:
                best = np.argmin(d, axis=1)
                update(d[np.arange(n), best], names, best)
            else:
                update(d.min(axis=1), None, None)

        # (1) constant pairs
        static = [(p.name, other, d) for p in self._parts.values() for other, d in p.static]
        if static:
            a, b, d = min(static, key=lambda s: s[2])
            update(np.full(n, d), [(a, b)], np.zeros(n, np.intp))

        # (2) capsule-box, (3) capsule-capsule: numpy, lower bounds then exact for candidates
        if len(self._cb_c):
            box_inv, half = self._box_inv, self._box_half
            wb = wc[:, self._cb_c]  # (n, P, 3)
            Rb = box_inv[:, :3, :3]
            c_loc = (wb[..., 0, None] * Rb[:, :, 0] + wb[..., 1, None] * Rb[:, :, 1] + wb[..., 2, None] * Rb[:, :, 2]
                     + box_inv[:, :3, 3])
            lb = point_box_distance(c_loc, half) - self._bound_r[self._cb_c]
            nn, pp = np.nonzero(lb <= horizon)
            if len(nn):
                kk = self._cb_c[pp]
                Ri, ti = box_inv[pp, :3, :3], box_inv[pp, :3, 3]
                a0 = np.einsum("pij,pj->pi", Ri, w0[nn, kk]) + ti
                a1 = np.einsum("pij,pj->pi", Ri, w1[nn, kk]) + ti
                lb[nn, pp] = segment_box_distance(a0, a1, half[pp]) - self._r[kk]
            update_min(lb, self._cb_names)
        ci, cj = self._cc_i, self._cc_j
        # centre distances of all capsule pairs, one coordinate at a time on (K, n) rows (row gathers
        # are contiguous); the 1e-6 m slack of the bound covers rounding, so it stays a lower bound
        xt = np.ascontiguousarray(wc.transpose(2, 1, 0))  # (3, K, n)
        d2 = np.zeros((len(ci), n))
        for c in range(3):
            dc = xt[c][ci] - xt[c][cj]
            dc *= dc
            d2 += dc
        lb = (np.sqrt(d2) - self._cc_bound[:, None]).T  # (n, P)
        nn, pp = np.nonzero(lb <= horizon)
        if len(nn):
            i, j = ci[pp], cj[pp]
            lb[nn, pp] = segment_segment_distance(w0[nn, i], w1[nn, i], w0[nn, j], w1[nn, j]) - self._r[i] - self._r[j]
        update_min(lb, self._cc_names)

        # (4), (5) parts: bounds in numpy, then coal for the survivors
        if self._parts:
            alive = np.flatnonzero(dmin > self.margin) if early_exit else np.arange(n)
            if len(alive):
                self._check_parts(frames, Fk, w0, w1, wc, alive, dmin, arg, horizon, early_exit, report)
        return dmin, arg

    def _check_parts(self, frames: FloatArray, Fk: FloatArray, w0: FloatArray, w1: FloatArray, wc: FloatArray,
                     alive: NDArray[np.intp], dmin: FloatArray, arg: list[tuple[str, str] | None],
                     horizon: float, early_exit: bool, report: bool) -> None:
        dreq, dres = coal.DistanceRequest(), coal.DistanceResult()
        creq, cres = coal.CollisionRequest(), coal.CollisionResult()
        creq.security_margin = self.margin
        part_tf, cap_tf = coal.Transform3s(), coal.Transform3s()
        for part in self._parts.values():
            if early_exit:
                alive = alive[dmin[alive] > self.margin]
                if not len(alive):
                    return
            if part.arm is None:
                Tp = np.broadcast_to(part.pose, (len(alive), 4, 4))
            else:
                Tp = frames[alive, ARMS.index(part.arm), 6] @ (self._tool @ part.pose)
            pc = np.einsum("nij,j->ni", Tp[:, :3, :3], part.center) + Tp[:, :3, 3]
            # (4) part vs boxes: sphere bound, then coal (hull)
            for b in part.boxes:
                box = self._boxes[b]
                loc = pc @ box.inv[:3, :3].T + box.inv[:3, 3]
                lbb = point_box_distance(loc, box.half) - part.radius
                for i in np.flatnonzero(lbb <= horizon):
                    n = alive[i]
                    part_tf.setRotation(Tp[i, :3, :3].copy())
                    part_tf.setTranslation(Tp[i, :3, 3].copy())
                    dres.clear()
                    d = coal.distance(box.geom, box.tf, part.hull, part_tf, dreq, dres)
                    if d < dmin[n]:
                        dmin[n] = d
                        if report:
                            arg[n] = (part.name, box.name)
            if not len(part.caps):
                continue
            # (5) part vs capsules: bounding sphere, then oriented bounding box, then coal
            ks = part.caps
            diff = wc[alive][:, ks] - pc[:, None, :]
            lb = np.sqrt(np.einsum("npi,npi->np", diff, diff)) - self._bound_r[ks] - part.radius
            ii, cc = np.nonzero(lb <= horizon)
            if not len(ii):
                continue
            T_obb = se3.inverse(Tp[ii] @ part.obb)
            n_idx = alive[ii]
            k_idx = ks[cc]
            a0 = np.einsum("pij,pj->pi", T_obb[:, :3, :3], w0[n_idx, k_idx]) + T_obb[:, :3, 3]
            a1 = np.einsum("pij,pj->pi", T_obb[:, :3, :3], w1[n_idx, k_idx]) + T_obb[:, :3, 3]
            lb2 = segment_box_distance(a0, a1, part.obb_half) - self._r[k_idx]
            keep = lb2 <= horizon
            T_cap = Fk[n_idx[keep], k_idx[keep]] @ self._T_frame_cap[k_idx[keep]]
            verdicts = self._verdicts if horizon <= self.margin else None
            if verdicts is not None:  # capsule poses in the part frame, for the mesh verdicts
                Y_cap = se3.inverse(Tp[ii[keep]]) @ T_cap
            for t, (i, n, k, cj) in enumerate(zip(ii[keep], n_idx[keep], k_idx[keep], cc[keep], strict=True)):
                if early_exit and dmin[n] <= self.margin:
                    continue
                part_tf.setRotation(Tp[i, :3, :3].copy())
                part_tf.setTranslation(Tp[i, :3, 3].copy())
                cap_tf.setRotation(T_cap[t, :3, :3].copy())
                cap_tf.setTranslation(T_cap[t, :3, 3].copy())
                dres.clear()
                d = coal.distance(self._coal_caps[k], cap_tf, part.hull, part_tf, dreq, dres)
                if d <= horizon and part.near[cj]:
                    if horizon > self.margin:
                        dres.clear()
                        d = coal.distance(self._coal_caps[k], cap_tf, part.mesh, part_tf, dreq, dres)
                    else:
                        verdict = None
                        if verdicts is not None:
                            key, verdict = verdicts.lookup((part.name, int(k)), Y_cap[t], self._half_extent_cap[k])
                            if verdict is None and verdicts.entries < verdicts.max_entries:
                                # a new reference pose: certify it with the slack
                                verdict = verdicts.certify(self._coal_caps[k], cap_tf, part.mesh, part_tf,
                                                           self.margin)
                                verdicts.add(key, Y_cap[t], verdict)
                        if verdict is None or verdict == MeshVerdicts.BAND:
                            cres.clear()
                            hit = coal.collide(self._coal_caps[k], cap_tf, part.mesh, part_tf, creq, cres)
                        else:
                            hit = verdict == MeshVerdicts.HIT
                        d = min(d, self.margin) if hit else max(d, np.nextafter(self.margin, np.inf))
                if d < dmin[n]:
                    dmin[n] = d
                    if report:
                        arg[n] = (part.name, self.capsule_names[k])
