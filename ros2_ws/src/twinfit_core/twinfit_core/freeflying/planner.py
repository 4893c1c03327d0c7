"""Tight free-flying planner: a TR-RRT-style sliding RRT on the tight-fit engine.

Assembly by disassembly: a single RRT grows from the assembled relative pose ``q_start``
(moving part in the static part's frame) towards the disassembled ``q_goal``; the path
found runs ``q_start -> q_goal`` and :meth:`FreeFlyingResult.assembly_path` reverses it.

The TR-RRT anchor and what differs (all lengths default to fractions of ``engine.scale`` L):

- Targets: uniform SE(3) samples (centre of the moving part in the box around start and goal
  grown by ``sample_margin``, uniform rotation), nearest node in the weighted metric
  ``|delta centre| + rho * angle``; ``random_direction_rate`` of the extensions go in a random
  direction (here from a uniformly chosen node: the nearest-neighbour rule keeps picking the
  outermost, often wedged node). Added: a goal bias (``goal_bias``; from one of the
  ``frontier_size`` nodes nearest to the goal, either the whole twist or two phases: turn to the
  goal orientation, then translate, the way bayonets and keys come apart), frontier
  re-orientations (``frontier_rate``) and decoupled extensions (``1 - coupled_rate`` of them move
  only the translation or only the rotation towards the target). The goal bias and frontier
  rate fade (:func:`goal_fade`) once ``goal_stall_iterations`` pass without a node closer to the
  goal: in a maze such as ``puzzle/abc_light`` the nodes nearest the goal sit in a dead end
  (there: the corner nearest the goal, 0.96 / 0.0 / 0.42, while the way out is at 0.1 / 0.5 /
  -0.4), and extensions from them are spent for the rest of the search.
- Sliding: at most ``max_slide_steps`` steps, ``max_slide_steps * eta`` long in all. In contact
  (signed distance <= ``contact_factor * eta``) a step is ``eta`` long and projected off the
  contact constraints (Gram–Schmidt, :func:`~twinfit_core.freeflying.sliding.project_twist`);
  out of contact it is as long as the signed distance certifies (up to 0.05 L). After a step
  the pose is *retracted* to ``contact_factor * eta / 2``. ``contact_model`` chooses the
  constraints: "sampled" (``engine.contacts`` clustered by k-means with k by silhouette, every
  step: the anchor), "gradient" (default: the deepest sample's gradient of each step,
  remembered over the extension: one engine call a step) or "hybrid" (gradient steps seeded by
  the sampled contacts at the start of each extension). Poses deeper than
  ``penetration_tolerance`` (default 0.001 L, the anchor's -0.002 at size 2) end a slide.
- Channel following (``follow_rate``; by default on when the parts start in contact, like a
  ring threaded on a bent wire, ``general/06397``): from one of the nodes farthest from the
  start (half the time), nearest the goal or a random one, the slide continues the node's own
  motion (the twist from its parent) for up to ``follow_steps`` steps, and after every step the
  direction bends towards the step actually made (``follow_inertia``), so the moving part
  follows the channel round its bends. In contact, each such step first tries ``follow_feelers``
  candidate steps (the direction and growing perturbations of it) in ONE batched engine query
  and takes the one most aligned with the direction that stays within half the tolerance;
  only when all sink deeper does it fall back to the projected slide step.
- ``algorithm``: "sliding" (this RRT), "connect" (a bidirectional RRT-Connect with exact
  collision checks, :mod:`twinfit_core.freeflying.connect`), "threading" (a ring slid off a
  wire along the wire's centre line, :mod:`twinfit_core.freeflying.threading`), "linked" (the
  coupled ride of linked wire loops, :mod:`twinfit_core.freeflying.linked`) or "auto" (the
  default): the coupled ride first when the parts are linked wire loops
  (:func:`~twinfit_core.freeflying.loops.assembly_linked_loops`), then threading when either part is a wire with free ends and the assembled pose
  is less than ``threading_clearance`` L clear (up to ``THREADING_SHARE`` of the budget, at
  most ``THREADING_MAX_S``; it needs seconds where it applies and ends at once where no part is
  a wire), then connect when the assembled pose has ``connect_clearance`` L of clearance, else
  sliding.
- Goal connection: after every extension the straight ``se3.interpolate`` segment to the goal,
  certified by conservative advancement on the signed distance (few queries in free space).
- The search runs on a copy of the engine with ``search_samples`` surface samples per part
  (cheaper queries); post-processing (:mod:`twinfit_core.freeflying.postprocess`) and its exact
  checks use the engine given. Its one-pose gradient queries go through the engine's
  :class:`~twinfit_core.freeflying.engine.NearbyLookup` where it has one (same results, cheaper).

Deterministic for a given seed (one ``numpy`` generator drives every random choice; only the
time budget or ``should_stop`` can cut a run short).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core import se3
from twinfit_core.errors import InputError
from twinfit_core.freeflying.budget import Deadline, stop_reason
from twinfit_core.freeflying.sliding import (
    TwistFrame,
    apply_scaled_twist,
    apply_twist,
    cluster_constraints,
    contact_screws,
    pose_distance,
    project_twist,
    separating_twist,
    twist_between,
)
from twinfit_core.freeflying.tree import PoseTree
from twinfit_core.progress import ProgressCallback

FloatArray = NDArray[np.float64]

CONTACT_MODELS = ("gradient", "hybrid", "sampled")
ALGORITHMS = ("auto", "connect", "linked", "sliding", "threading")
AUTO_FOLLOW_RATE = 0.5
GOAL_PROGRESS = 0.001  # L: a node at least this much closer to the goal is progress (goal_fade)
THREADING_SHARE = 0.5  # of the budget for threading under "auto" (it ends early when it applies)
THREADING_MAX_S = 30.0  # and at most this: where threading works it takes 3-21 s (16505, 06397);
# a longer budget goes to the search that follows (abc_light: 150 s of a 300 s budget were threading)


@dataclass(frozen=True)
class PlannerConfig:
    """Planner settings; ``None`` lengths are derived from ``engine.scale`` (``L``)."""

    seed: int = 0
    # the whole run of plan_free_flying: search, post-processing and the exact check (post-processing
    # gets what the search leaves and stops improving at the end; the path as it then is is checked)
    time_budget_s: float = 60.0
    max_iterations: int | None = None
    step: float | None = None  # eta, scaled-twist length of one slide step (default 0.005 L)
    max_slide_steps: int = 50
    contact_factor: float = 0.25  # contacts: signed distance <= contact_factor * eta
    goal_bias: float = 0.1
    random_direction_rate: float = 0.1
    frontier_rate: float = 0.1  # rotations of nodes nearest to the goal (see plan_free_flying)
    frontier_size: int = 20
    # the goal bias and frontier rate fade when they stop paying: after this many iterations
    # without a node closer to the goal they are scaled by goal_stall_iterations / stalled
    # iterations, down to stalled_goal_scale (0 iterations: never)
    goal_stall_iterations: int = 500
    stalled_goal_scale: float = 0.2
    # "sliding" (the TR-RRT-style RRT), "connect" (bidirectional RRT-Connect with exact checks,
    # :mod:`twinfit_core.freeflying.connect`), "threading" (:mod:`twinfit_core.freeflying.threading`),
    # "linked" (:mod:`twinfit_core.freeflying.linked`) or "auto" (linked where the parts are linked
    # wire loops, then threading where a part is a wire and the assembled pose is less than
    # ``threading_clearance`` L clear, then connect when it has at least ``connect_clearance`` L
    # of clearance, sliding otherwise)
    algorithm: str = "auto"
    # 0.02: only loose assemblies (az, 0.055 L) go to RRT-Connect; abc_light (0.01 L) is solved by
    # the sliding search (3 of 6 seeds in 80-144 s), not by RRT-Connect (seed 0, 150 s)
    connect_clearance: float = 0.02
    # "auto" threads first only when the assembled pose is less clear than this (L): the bead
    # model holds a tight ring (16505: 0.0015 L, 06397 touching: both threaded in 3-21 s); a
    # looser ring has room the fixed offset does not use, and threading found nothing for any
    # (abc_light 0.011 L: 23 s spent before the sliding search that solves it; alpha 0.007 L,
    # az 0.055 L)
    threading_clearance: float = 0.005
    follow_rate: float | None = None  # channel-following extensions (None: AUTO_FOLLOW_RATE when
    # the parts start in contact, else 0; see plan_free_flying)
    follow_steps: int = 150  # longest channel-following extension, in slide steps
    follow_inertia: float = 0.5  # weight of the previous direction against the step just made
    follow_feelers: int = 16  # candidate steps per channel-following step, one batched query (0: slide only)
    coupled_rate: float = 0.5  # extensions moving rotation and translation together; the rest
    # move only the translation or only the rotation towards the target (half each)
    penetration_tolerance: float | None = None  # accepted depth during search (default 0.001 L)
    rotation_length: float | None = None  # rho, length per radian (default: radius of the moving part)
    sample_margin: float | None = None  # growth of the sampling box (default 0.5 L)
    retract_iterations: int = 6
    # "sampled": engine.contacts() + k-means at every step (the TR-RRT anchor); "gradient": the
    # deepest sample's gradient per step, remembered over the extension (one engine call a step);
    # "hybrid": gradient steps seeded by the sampled contacts at the start of each extension
    contact_model: str = "gradient"
    max_cluster_k: int = 6
    progress_hz: float = 2.0
    search_samples: int | None = 2048  # surface samples per part of the search engine (None: as given)
    # post-processing
    postprocess: bool = True
    max_step_translation: float | None = None  # final path step bound (default 0.005 L)
    max_step_rotation: float | None = None  # rad (default: max_step_translation / rho)
    exact_tolerance: float | None = None  # exact depth allowed beyond the start's (default 0.00025 L)
    greedy_shortcut: bool = True  # post-processing's greedy pass of farthest certified jumps
    shortcut_attempts: int = 40
    smooth_iterations: int = 2
    # searches with different seeds at once, one process each: of the paths that pass the exact check, the one
    # found in the fewest iterations wins (:mod:`twinfit_core.freeflying.parallel`); 1: this process only
    workers: int = 1


@dataclass
class FreeFlyingResult:
    """Outcome of :func:`plan_free_flying`; ``path`` runs from the assembled pose to the goal."""

    success: bool
    message: str
    path: FloatArray  # (N, 4, 4) relative poses; the partial best when not found
    iterations: int
    tree_size: int
    planning_s: float
    best_distance_to_goal: float
    stats: dict[str, Any] = field(default_factory=dict)
    raw_path: FloatArray | None = None  # planner path before post-processing

    def assembly_path(self) -> FloatArray:
        """The assembly direction: goal (disassembled) -> assembled pose."""
        return self.path[::-1].copy()


def moving_twist_frame(engine: Any, rotation_length: float | None = None) -> TwistFrame:
    """Pivot (centroid of the moving part's vertices) and rho (its radius) from the engine."""
    vertices = None
    for name in ("moving", "moving_part"):
        part = getattr(engine, name, None)
        if part is not None and getattr(part, "vertices", None) is not None:
            vertices = np.asarray(part.vertices, dtype=float)
            break
    if vertices is None:
        assembly = getattr(engine, "assembly", None)
        if assembly is not None and getattr(assembly, "moving", None) is not None:
            vertices = np.asarray(assembly.moving.vertices, dtype=float)
    if vertices is not None and vertices.size:
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        center = 0.5 * (lo + hi)
        radius = float(np.max(np.linalg.norm(vertices - center, axis=1)))
    else:
        center, radius = np.zeros(3), 0.5 * float(engine.scale)
    rho = float(rotation_length) if rotation_length is not None else max(radius, 1e-9)
    return TwistFrame(center=center, rho=rho)


def segment_poses(q0: ArrayLike, q1: ArrayLike, max_translation: float, max_rotation: float,
                  include_start: bool = True) -> FloatArray:
    """``se3.interpolate`` poses from ``q0`` to ``q1`` no further apart than the two bounds."""
    dt, dr = se3.distance(q0, q1)
    n = max(1, int(math.ceil(max(float(dt) / max_translation, float(dr) / max_rotation) - 1e-9)))
    s = np.linspace(0.0, 1.0, n + 1)
    if not include_start:
        s = s[1:]
    return se3.interpolate(q0, q1, s)  # one pair of end poses: their quaternions once


class SlidingContext:
    """The engine calls of one search (contacts, retract, slide), with shared settings."""

    def __init__(self, engine: Any, frame: TwistFrame, eta: float, contact_factor: float,
                 tolerance: float, rng: np.random.Generator, retract_iterations: int = 6,
                 max_cluster_k: int = 6, contact_model: str = "gradient") -> None:
        if contact_model not in CONTACT_MODELS:
            raise InputError(f"contact_model must be one of {', '.join(CONTACT_MODELS)}, got {contact_model!r}")
        self.engine = engine
        self.frame = frame
        self.eta = eta
        self.threshold = contact_factor * eta
        self.target = 0.5 * self.threshold
        self.tolerance = tolerance
        self.rng = rng
        self.retract_iterations = retract_iterations
        self.max_cluster_k = max_cluster_k
        self.engine_calls = 0
        # one-pose queries of a slide are steps apart: reuse the samples near the last anchor
        make_nearby = getattr(engine, "nearby_lookup", None)
        self.nearby = make_nearby() if callable(make_nearby) else None
        self.contact_model = contact_model
        self.memory_size = 8
        self.memory = []
        self.lipschitz = 1.25
        scale = float(engine.scale)
        self.distance_cap = 0.05 * scale
        self.max_free_step = 0.05 * scale
        moving = getattr(engine, "moving", None)
        verts = getattr(moving, "vertices", None)
        self.origin_radius = (float(np.max(np.linalg.norm(np.asarray(verts, dtype=float), axis=1)))
                              if verts is not None else frame.rho + float(np.linalg.norm(frame.center)))

    def signed_distance(self, q: ArrayLike) -> FloatArray:
        self.engine_calls += 1
        return np.asarray(self.engine.signed_distance(np.asarray(q, dtype=float).reshape(-1, 4, 4)),
                          dtype=float)

    def constraints(self, q: FloatArray, threshold: float | None = None) -> tuple[FloatArray, FloatArray]:
        """Clustered contact rows (scaled twists) and their least distances near ``q``."""
        self.engine_calls += 1
        pts, nrm, dist = self.engine.contacts(q, self.threshold if threshold is None else threshold)
        pts = np.asarray(pts, dtype=float).reshape(-1, 3)
        if pts.shape[0] == 0:
            return np.zeros((0, 6)), np.zeros(0)
        rows = contact_screws(pts, nrm, q, self.frame)
        return cluster_constraints(rows, np.asarray(dist, dtype=float), self.rng, self.max_cluster_k)

    def retract(self, q: FloatArray, sd: float | None = None, target: float | None = None,
                max_move: float | None = None) -> tuple[FloatArray, float]:
        """Pushes ``q`` out until its signed distance reaches ``target``; returns the best pose found."""
        target = self.target if target is None else target
        threshold = max(self.threshold, 2.0 * target)
        max_move = self.eta if max_move is None else max_move
        if sd is None:
            sd = float(self.signed_distance(q)[0])
        best_q, best_sd = q, sd
        for _ in range(self.retract_iterations):
            if best_sd >= target:
                break
            rows, dist = self.constraints(best_q, threshold)
            if rows.shape[0] == 0:
                break
            # Penetrating clusters must reach the target; the others may come at most halfway
            # closer (requiring every near contact to reach the target is infeasible in a fit
            # tighter than twice the target).
            need = np.where(dist < 0.0, target - dist, -0.5 * dist)
            xs = separating_twist(rows, need)
            n = float(np.linalg.norm(xs))
            if n > max_move:
                xs *= max_move / n
            cands = [xs, 0.5 * xs, 0.25 * xs]
            # the deepest sample's Newton step competes with the cluster twist
            sd_g, row = self.sd_grad(best_q)
            g2 = float(row @ row)
            if g2 > 1e-18:
                xg = row * ((target - sd_g) / g2)
                ng = float(np.linalg.norm(xg))
                if ng > max_move:
                    xg *= max_move / ng
                cands += [xg, 0.5 * xg]
            cands = [c for c in cands if float(np.linalg.norm(c)) > 1e-15]
            if not cands:
                break
            poses = apply_twist(np.broadcast_to(best_q, (len(cands), 4, 4)),
                                self.frame.unscale(np.array(cands)), self.frame)
            vals = self.signed_distance(poses)
            i = int(np.argmax(vals))
            if vals[i] <= best_sd:
                break
            best_q, best_sd = poses[i], float(vals[i])
        return best_q, best_sd

    # ------------------------------------------------------------ gradient contact model
    def sd_grad(self, q: FloatArray) -> tuple[float, FloatArray]:
        """Signed distance and its gradient as a constraint row on SCALED planner twists.

        The engine's gradient is for a body twist ``(v_b, w_b)`` about the moving mesh origin
        (``q @ exp(xi_b)``); with ``R`` the pose's rotation and ``c`` the pivot,
        ``g_v = R g_bv`` and ``g_w = R g_bw - (R c) x g_v`` (the same first-order change of
        distance for the planner twist ``(v, w)``), then ``w`` is scaled by ``1 / rho``.
        """
        self.engine_calls += 1
        q = np.asarray(q, dtype=float)
        if self.nearby is not None:
            sd, g = self.nearby.signed_distance_grad(q)
        else:
            sd_n, g_n = self.engine.signed_distance_grad(q.reshape(1, 4, 4))
            sd, g = float(sd_n[0]), g_n[0]
        R = q[:3, :3]
        gv = R @ g[:3]
        gw = R @ g[3:] - se3.cross3(R @ self.frame.center, gv)
        return float(sd), np.concatenate([gv, gw / self.frame.rho])

    def begin_extension(self, q: FloatArray, sd: float) -> None:
        """Resets the remembered contacts; seeds them from the sampled contacts when in contact."""
        self.memory: list[FloatArray] = []
        if self.contact_model == "hybrid" and sd <= self.threshold:
            rows, _ = self.constraints(q)
            self.memory.extend(rows)

    def _remember(self, row: FloatArray) -> None:
        if float(np.linalg.norm(row)) > 1e-9:
            self.memory.append(row)
            if len(self.memory) > self.memory_size:
                self.memory.pop(0)

    def retract_grad(self, q: FloatArray, sd: float, row: FloatArray) -> tuple[FloatArray, float]:
        """Gradient retract: least-norm twist raising the current contact to ``target`` without
        sinking into the remembered ones; a few Newton-like iterations."""
        best_q, best_sd, best_row = q, sd, row
        for _ in range(self.retract_iterations):
            if best_sd >= self.target:
                break
            rows = np.array([best_row] + self.memory)
            need = np.zeros(rows.shape[0])
            need[0] = self.target - best_sd
            xs = separating_twist(rows, need, iterations=30)
            n = float(np.linalg.norm(xs))
            if n < 1e-15:
                break
            if n > self.eta:
                xs *= self.eta / n
            cand = apply_scaled_twist(best_q, xs, self.frame)
            cand_sd, cand_row = self.sd_grad(cand)
            self._remember(best_row)
            if cand_sd <= best_sd:
                break
            best_q, best_sd, best_row = cand, cand_sd, cand_row
        return best_q, best_sd

    def free_length(self, sd: float) -> float:
        """Scaled-twist length that certainly stays out of contact from a pose at distance ``sd``.

        A scaled twist of norm ``s`` moves no point of the moving part by more than
        ``sqrt(2) s`` (``|v| + rho |w|`` with ``rho`` its radius about the pivot); the field is
        assumed ``lipschitz``-Lipschitz and trusted only up to ``distance_cap``.
        """
        usable = min(sd, self.distance_cap) - self.target
        return max(0.0, usable / (math.sqrt(2.0) * self.lipschitz))

    def slide_step(self, q: FloatArray, sd: float, direction: FloatArray,
                   remaining: float) -> tuple[FloatArray, float, float] | None:
        """One step along the unit scaled twist ``direction`` (at most ``remaining`` long).

        Out of contact the step is as long as :meth:`free_length` allows (at least ``eta``,
        at most ``max_free_step``); within ``threshold`` of contact it is ``eta`` long and
        projected off the clustered contacts. Every step ends with a retract. Returns the new
        pose, its signed distance and its :func:`pose_distance` from ``q`` (what the step
        made), or None when blocked (no progress or too deep).
        """
        length = min(remaining, max(self.eta, min(self.free_length(sd), self.max_free_step)))
        step = direction * length
        if self.contact_model != "sampled":
            return self._slide_step_gradient(q, sd, step, length)
        if sd <= self.threshold:
            rows, _ = self.constraints(q)
            if rows.shape[0]:
                step = project_twist(step, rows)
        if float(np.linalg.norm(step)) < 0.1 * min(self.eta, length):
            return None
        cand = apply_scaled_twist(q, step, self.frame)
        cand_sd = float(self.signed_distance(cand)[0])
        if cand_sd < self.target:
            cand, cand_sd = self.retract(cand, cand_sd)
        if cand_sd < -self.tolerance:
            return None
        made = float(pose_distance(q, cand, self.frame))
        if made < 0.05 * min(self.eta, length):
            return None  # the retract undid the step: stuck
        return cand, cand_sd, made

    def feel_step(self, q: FloatArray, direction: FloatArray, length: float,
                  feelers: int) -> tuple[FloatArray, float] | None:
        """Channel-following step: ``feelers`` candidate steps of ``length`` (the unit scaled
        twist ``direction`` and perturbations of it, growing in size), evaluated in ONE batched
        engine query; returns the candidate most aligned with ``direction`` among those no deeper
        than half the tolerance (the start of a bend shows as a turned candidate that stays out),
        or None when every candidate sinks deeper."""
        noise = self.rng.normal(size=(feelers, 6))
        noise /= np.linalg.norm(noise, axis=1, keepdims=True)
        sigma = np.linspace(0.0, 1.2, feelers)[:, None]
        dirs = direction + sigma * noise
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        poses = apply_twist(np.broadcast_to(q, (feelers, 4, 4)), self.frame.unscale(dirs * length), self.frame)
        vals = self.signed_distance(poses)
        ok = vals >= -0.5 * self.tolerance
        if not np.any(ok):
            return None
        score = np.where(ok, dirs @ direction, -np.inf)
        i = int(np.argmax(score))
        return poses[i], float(vals[i])

    def _slide_step_gradient(self, q: FloatArray, sd: float, step: FloatArray,
                             length: float) -> tuple[FloatArray, float, float] | None:
        if sd <= self.threshold and self.memory:
            step = project_twist(step, np.array(self.memory))
        if float(np.linalg.norm(step)) < 0.1 * min(self.eta, length):
            return None
        cand = apply_scaled_twist(q, step, self.frame)
        cand_sd, row = self.sd_grad(cand)
        if cand_sd < self.target:
            cand, cand_sd = self.retract_grad(cand, cand_sd, row)
        elif cand_sd <= self.threshold:
            self._remember(row)
        if cand_sd < -self.tolerance:
            return None
        made = float(pose_distance(q, cand, self.frame))
        if made < 0.05 * min(self.eta, length):
            return None
        return cand, cand_sd, made

    def certify_segment(self, q0: FloatArray, q1: FloatArray, floor: float, max_t: float, max_r: float,
                        sd0: float | None = None, sd1: float | None = None,
                        ) -> tuple[bool, FloatArray, FloatArray]:
        """Checks the straight ``se3.interpolate`` segment ``q0 -> q1`` against ``floor``.

        Conservative advancement: between two evaluated parameters the signed distance cannot
        drop faster than the largest point speed (``|dt| + angle * r_origin``) times the
        field's Lipschitz bound, so an interval is certified when its end values leave room
        for it; other intervals are halved (one batched engine call per level) until they are
        no longer than the resolution (``max_t``, ``max_r``), where both ends above ``floor``
        suffice. Returns ``(ok, s, sd)``: the evaluated parameters (sorted) and values.
        """
        dt, dr = (float(v) for v in se3.distance(q0, q1))
        rate = (dt + dr * self.origin_radius) * self.lipschitz
        resolution = 1.0 / max(1.0, dt / max_t, dr / max_r)
        s_known = [0.0, 1.0]
        vals = list(self.signed_distance(np.stack([q0, q1]))) if sd0 is None or sd1 is None else [sd0, sd1]
        s_arr, v_arr = np.array(s_known), np.array(vals, dtype=float)
        if np.min(v_arr) < floor:
            return False, s_arr, v_arr
        while True:
            capped = np.minimum(v_arr, self.distance_cap) - floor
            width = np.diff(s_arr)
            need = (capped[:-1] + capped[1:] < rate * width) & (width > resolution * (1 + 1e-9))
            if not np.any(need):
                return True, s_arr, v_arr
            mids = 0.5 * (s_arr[:-1][need] + s_arr[1:][need])
            poses = se3.interpolate(q0, q1, mids)
            new = self.signed_distance(poses)
            s_arr = np.concatenate([s_arr, mids])
            v_arr = np.concatenate([v_arr, new])
            order = np.argsort(s_arr, kind="stable")
            s_arr, v_arr = s_arr[order], v_arr[order]
            if float(np.min(new)) < floor:
                return False, s_arr, v_arr

    def segment_valid(self, q0: FloatArray, q1: FloatArray, max_t: float, max_r: float, floor: float,
                      sd0: float | None = None, sd1: float | None = None) -> tuple[bool, FloatArray, float]:
        """:meth:`certify_segment` returning ``(ok, evaluated poses, least value)``; the poses only
        when ``ok`` (else none, shape ``(0, 4, 4)``: the search tries a segment to the goal after
        every extension and drops it when blocked)."""
        if sd0 is None or sd1 is None:
            sd0, sd1 = (float(v) for v in self.signed_distance(np.stack([q0, q1])))
        ok, s_arr, v_arr = self.certify_segment(q0, q1, floor, max_t, max_r, sd0=sd0, sd1=sd1)
        poses = se3.interpolate(q0, q1, s_arr) if ok else np.zeros((0, 4, 4))
        return ok, poses, float(np.min(v_arr))


def _pick_near_goal(tree: PoseTree, q_goal: FloatArray, frame: TwistFrame, k: int, rng: np.random.Generator,
                    translation_only: bool) -> int:
    """A random one of the ``k`` nodes nearest to the goal (full metric or centre distance)."""
    if translation_only:
        d = se3.norm3(tree.centers[: tree.size] - frame.world_center(q_goal))
    else:
        d = tree.distances(q_goal)
    k = min(k, tree.size)
    candidates = np.arange(tree.size) if k == tree.size else np.argpartition(d, k - 1)[:k]
    candidates = candidates[np.argsort(d[candidates], kind="stable")]
    # favour the nearest: geometric over the sorted candidates
    i = min(int(rng.geometric(0.3)) - 1, k - 1)
    return int(candidates[i])


def _pick_far_from(tree: PoseTree, q_ref: FloatArray, frame: TwistFrame, k: int, rng: np.random.Generator) -> int:
    """A random one of the ``k`` nodes whose centres are farthest from that of ``q_ref``."""
    d = se3.norm3(tree.centers[: tree.size] - frame.world_center(q_ref))
    k = min(k, tree.size)
    candidates = np.arange(tree.size) if k == tree.size else np.argpartition(-d, k - 1)[:k]
    candidates = candidates[np.argsort(-d[candidates], kind="stable")]
    i = min(int(rng.geometric(0.3)) - 1, k - 1)
    return int(candidates[i])


def follow_direction(q0: FloatArray, q1: FloatArray, previous: FloatArray, frame: TwistFrame,
                     inertia: float) -> FloatArray:
    """Unit scaled twist for the next channel-following step: ``inertia`` of the previous
    direction plus the rest of the step actually made from ``q0`` to ``q1`` (after projection
    and retract, it shows where the channel goes)."""
    made = frame.scale(twist_between(q0, q1, frame))
    n = float(np.linalg.norm(made))
    if n < 1e-15:
        return previous
    mix = inertia * previous + (1.0 - inertia) * made / n
    m = float(np.linalg.norm(mix))
    return mix / m if m > 1e-12 else previous


def _momentum(tree: PoseTree, i: int, frame: TwistFrame, rng: np.random.Generator) -> FloatArray:
    """Unit scaled twist of the move that reached node ``i`` (random for the root), slightly
    perturbed so repeated follows from one node differ."""
    parent = int(tree.parents[i])
    noise = rng.normal(size=6)
    noise /= np.linalg.norm(noise)
    if parent < 0:
        return noise
    made = frame.scale(twist_between(tree.poses[parent], tree.poses[i], frame))
    n = float(np.linalg.norm(made))
    if n < 1e-15:
        return noise
    mix = made / n + 0.3 * noise
    return mix / np.linalg.norm(mix)


def _random_rotation(rng: np.random.Generator) -> FloatArray:
    q = rng.normal(size=4)
    return se3.quat_to_matrix(q / np.linalg.norm(q))


def search_engine(engine: Any, samples: int | None) -> Any:
    """A copy of a :class:`TightFitEngine` with fewer surface samples for the search.

    The search's signed distances are approximate anyway (post-processing and the exact
    checks use the full engine); fewer samples make each query several times cheaper. The
    fields come from the same disk cache (same resolution). Other engines are used as given.
    """
    if samples is None:
        return engine
    from twinfit_core.freeflying.engine import TightFitEngine

    if not isinstance(engine, TightFitEngine):
        return engine
    if min(len(engine.samples_static), len(engine.samples_moving)) <= samples:
        return engine
    resolution = getattr(engine, "resolution", {})
    h = max(resolution.values()) if resolution and len(set(resolution.values())) == 1 else None
    coarse = TightFitEngine(engine.static, engine.moving, resolution=h, cache_dir=engine.cache_dir,
                            surface_samples=samples)
    return coarse


def resolve_algorithm(config: PlannerConfig, start_signed_distance: float, scale: float) -> str:
    """The search ``config.algorithm`` names ("auto": connect when the assembled pose is at least
    ``connect_clearance * scale`` clear, else sliding)."""
    if config.algorithm not in ALGORITHMS:
        raise InputError(f"algorithm must be one of {', '.join(ALGORITHMS)}, got {config.algorithm!r}")
    if config.algorithm != "auto":
        return config.algorithm
    return "connect" if start_signed_distance >= config.connect_clearance * scale else "sliding"


def threads_first(config: PlannerConfig, start_signed_distance: float, scale: float) -> bool:
    """Whether the plan tries threading before the search :func:`resolve_algorithm` names:
    always for "threading", for "auto" when the assembled pose is less than
    ``threading_clearance * scale`` clear."""
    return config.algorithm == "threading" or (config.algorithm == "auto"
                                               and start_signed_distance < config.threading_clearance * scale)


def _connect_config(config: PlannerConfig, t0: float, max_iterations: int | None) -> Any:
    """The RRT-Connect settings of this plan for what is left of its budget."""
    from twinfit_core.freeflying.connect import ConnectConfig

    return ConnectConfig(seed=config.seed, time_budget_s=max(0.0, config.time_budget_s - (time.perf_counter() - t0)),
                         max_iterations=max_iterations, progress_hz=config.progress_hz,
                         sample_margin=config.sample_margin)


def _thread_then_connect(exact_engine: Any, engine: Any, ctx: SlidingContext, q_start: FloatArray,
                         q_goal: FloatArray, sd_goal: float, frame: TwistFrame, config: PlannerConfig,
                         t0: float, tol: float, progress: ProgressCallback | None,
                         should_stop: Callable[[], bool] | None,
                         stats: dict[str, Any]) -> tuple[FloatArray, str] | None:
    """Threading (:mod:`twinfit_core.freeflying.threading`) off the wire, then a straight move
    or RRT-Connect (free space) to the goal; the path and a message, or None."""
    from twinfit_core.freeflying.connect import plan_connect
    from twinfit_core.freeflying.threading import ThreadingConfig, plan_threading

    budget = config.time_budget_s - (time.perf_counter() - t0)
    share = budget if config.algorithm == "threading" else min(THREADING_SHARE * budget, THREADING_MAX_S)
    threaded = plan_threading(engine, q_start, ThreadingConfig(time_budget_s=max(0.0, share)),
                              tolerance=ctx.tolerance, should_stop=should_stop, context=ctx, progress=progress,
                              q_goal=q_goal, progress_hz=config.progress_hz)
    stats.update({f"threading_{k}": v for k, v in threaded.stats.items() if k != "routes"})
    stats["threading_routes"] = len(threaded.stats.get("routes", []))
    stats["threading_message"] = threaded.message
    if not threaded.success:
        return None
    end = threaded.path[-1]
    max_t, max_r = ctx.eta, ctx.eta / frame.rho
    sd_end = float(ctx.signed_distance(end[None])[0])
    ok, seg, _ = ctx.segment_valid(end, q_goal, max_t, max_r, -ctx.tolerance, sd0=sd_end, sd1=sd_goal)
    if ok:
        return np.concatenate([threaded.path, seg[1:]]), f"{threaded.message}, then straight to the goal"
    found = plan_connect(exact_engine, end, q_goal, frame, _connect_config(config, t0, max_iterations=None),
                         search=engine, tolerance=tol, progress=progress, should_stop=should_stop)
    stats["threading_connect_s"] = found.seconds
    if not found.success:
        stats["threading_message"] = f"{threaded.message}, but no way from there to the goal: {found.message}"
        return None
    return (np.concatenate([threaded.path, found.path[1:]]),
            f"{threaded.message}, then RRT-Connect to the goal ({found.seconds:.1f} s)")


def _linked_plan(exact_engine: Any, engine: Any, loops: Any, q_start: FloatArray, q_goal: FloatArray,
                 frame: TwistFrame, config: PlannerConfig, t0: float, tol: float,
                 should_stop: Callable[[], bool] | None, progress: ProgressCallback | None,
                 stats: dict[str, Any]) -> tuple[FloatArray, str] | None:
    """The coupled ride of :mod:`twinfit_core.freeflying.linked` on the linked wire loops
    ``loops``: the path and a message, or None."""
    from twinfit_core.freeflying.linked import LinkedConfig, plan_linked

    budget = max(0.0, config.time_budget_s - (time.perf_counter() - t0))
    found = plan_linked(exact_engine, q_start, q_goal, frame, LinkedConfig(seed=config.seed, time_budget_s=budget),
                        search=engine, tolerance=tol, linked=loops, should_stop=should_stop, progress=progress)
    stats.update({f"linked_{k}": v for k, v in found.stats.items() if k != "algorithm"})
    stats["linked_message"] = found.message
    return (found.path, found.message) if found.success else None


def goal_fade(stalled: int, stall_iterations: int, floor: float) -> float:
    """Scale of the goal bias and frontier rate after ``stalled`` iterations without a node closer
    to the goal: 1 up to ``stall_iterations``, then ``stall_iterations / stalled``, at least
    ``floor`` (``stall_iterations`` 0: always 1)."""
    if stall_iterations <= 0 or stalled <= stall_iterations:
        return 1.0
    return max(float(floor), stall_iterations / stalled)


def postprocess_config(config: PlannerConfig, L: float, frame: TwistFrame, clearance_floor: float) -> Any:
    """The :class:`~twinfit_core.freeflying.postprocess.PostprocessConfig` the planner uses for a
    path of parts of size ``L`` (``None`` step bounds and tolerance derive from ``L``)."""
    from twinfit_core.freeflying.postprocess import PostprocessConfig

    max_t = config.max_step_translation if config.max_step_translation is not None else 0.005 * L
    max_r = config.max_step_rotation if config.max_step_rotation is not None else max_t / frame.rho
    exact_tol = config.exact_tolerance if config.exact_tolerance is not None else 0.00025 * L
    return PostprocessConfig(max_step_translation=max_t, max_step_rotation=max_r, exact_tolerance=exact_tol,
                             clearance_floor=clearance_floor, greedy_shortcut=config.greedy_shortcut,
                             shortcut_attempts=config.shortcut_attempts,
                             smooth_iterations=config.smooth_iterations, seed=config.seed)


def mesh_warnings(engine: Any) -> list[str]:
    """The warnings the parts' loading left (:class:`~twinfit_core.freeflying.meshes.MeshReport`)."""
    out: list[str] = []
    for part in (getattr(engine, "static", None), getattr(engine, "moving", None)):
        report = getattr(part, "report", None)
        out += [str(w) for w in getattr(report, "warnings", ())]
    return out


def _check_pose(name: str, q: ArrayLike) -> FloatArray:
    q = np.asarray(q, dtype=float)
    if q.shape != (4, 4) or not bool(se3.is_rigid(q, tol=1e-6)):
        raise InputError(f"{name} must be a 4x4 rigid transform")
    return q


def plan_free_flying(engine: Any, q_start: ArrayLike, q_goal: ArrayLike, config: PlannerConfig | None = None,
                     progress: ProgressCallback | None = None,
                     should_stop: Callable[[], bool] | None = None,
                     on_found: Callable[[int], bool] | None = None,
                     iteration_limit: Callable[[], int | None] | None = None,
                     on_checked: Callable[[int, bool], None] | None = None) -> FreeFlyingResult:
    """Plans a relative path from the assembled pose ``q_start`` to the disassembled ``q_goal``.

    ``engine`` is a :class:`~twinfit_core.freeflying.engine.TightFitEngine` (or anything with
    ``scale``, ``signed_distance``, ``contacts`` and, for post-processing, the exact checks).
    Returns a :class:`FreeFlyingResult`; when no path is found within the time budget (or
    ``should_stop()`` turns true) ``success`` is False and ``path`` leads to the node closest
    to the goal. ``config.workers > 1``: :func:`~twinfit_core.freeflying.parallel.plan_in_parallel`.
    ``on_found(iterations)`` is asked when the search has found a path (after ``iterations``
    iterations), before post-processing: False drops it (another worker's path is taken);
    ``on_checked(iterations, ok)`` is told after post-processing whether the path passed the
    exact check; ``iteration_limit()`` can end the search early
    (:func:`~twinfit_core.freeflying.budget.stop_reason`). All three are for
    :mod:`~twinfit_core.freeflying.parallel`.
    """
    config = config or PlannerConfig()
    if not (math.isfinite(config.time_budget_s) and config.time_budget_s >= 0):
        raise InputError(f"time_budget_s must be a finite number of seconds >= 0, got {config.time_budget_s!r}")
    if not (isinstance(config.workers, int) and config.workers >= 1):
        raise InputError(f"workers must be a positive integer, got {config.workers!r}")
    if config.goal_stall_iterations < 0 or not 0.0 <= config.stalled_goal_scale <= 1.0:
        raise InputError(f"goal_stall_iterations must be >= 0 and stalled_goal_scale in [0, 1], got "
                         f"{config.goal_stall_iterations!r} and {config.stalled_goal_scale!r}")
    if config.workers > 1:
        from twinfit_core.freeflying.parallel import plan_in_parallel

        return plan_in_parallel(engine, q_start, q_goal, config, progress=progress, should_stop=should_stop)
    q_start = _check_pose("q_start", q_start)
    q_goal = _check_pose("q_goal", q_goal)
    t0 = time.perf_counter()
    deadline = Deadline(t0 + config.time_budget_s)
    L = float(engine.scale)
    frame = moving_twist_frame(engine, config.rotation_length)
    exact_engine = engine
    engine = search_engine(engine, config.search_samples)
    eta = float(config.step) if config.step is not None else 0.005 * L
    tol = float(config.penetration_tolerance) if config.penetration_tolerance is not None else 0.001 * L
    margin = float(config.sample_margin) if config.sample_margin is not None else 0.5 * L
    rng = np.random.default_rng(config.seed)
    ctx = SlidingContext(engine, frame, eta, config.contact_factor, tol, rng, config.retract_iterations,
                         config.max_cluster_k, config.contact_model)
    max_t_check, max_r_check = eta, eta / frame.rho

    sd_start, sd_goal = (float(v) for v in ctx.signed_distance(np.stack([q_start, q_goal])))
    # An assembly that already touches may start slightly deeper than the tolerance.
    ctx.tolerance = max(tol, -sd_start + 0.5 * tol)
    stats: dict[str, Any] = {"step": eta, "penetration_tolerance": ctx.tolerance, "rho": frame.rho,
                             "start_signed_distance": sd_start, "goal_signed_distance": sd_goal}

    tree = PoseTree(q_start, frame, capacity=4096, sd=sd_start)
    best_i, best_d = 0, float(pose_distance(q_start, q_goal, frame))

    @functools.cache
    def start_loops() -> Any:
        """The parts' linked wire loops at the assembled pose, or None (found once: the coupled
        ride's dispatch and a failure's diagnosis share it; centre lines from the cache)."""
        from twinfit_core.freeflying.loops import assembly_linked_loops

        return assembly_linked_loops(exact_engine, q_start)

    def finish(success: bool, message: str, path: FloatArray, iterations: int,
               nodes: int | None = None) -> FreeFlyingResult:
        result = _finish(success, message, path, iterations, nodes)
        result.stats["time_budget_s"] = config.time_budget_s
        result.stats["run_s"] = time.perf_counter() - t0  # search, post-processing and the exact check
        warnings = mesh_warnings(exact_engine)
        if warnings:  # the parts' own caveats (an open mesh): the user sees them with the outcome
            result.stats["warnings"] = warnings
            result.message = f"{result.message}; warning: {'; '.join(warnings)}"
        return result

    def _finish(success: bool, message: str, path: FloatArray, iterations: int,
                nodes: int | None = None) -> FreeFlyingResult:
        stats["engine_calls"] = ctx.engine_calls
        stats["found"] = success  # the search found a path (before the exact check of post-processing)
        if not success:
            try:
                loops = start_loops()
            except Exception:  # noqa: BLE001 - a diagnosis must not turn "not found" into an error
                loops = None
            if loops is not None:
                linked = loops.describe()
                stats["linked_loops"] = linked
                if "linked_message" in stats:
                    why = f"the coupled ride, the search for linked loops, found no way ({stats['linked_message']})"
                else:
                    why = "only the coupled ride (algorithm auto or linked) takes linked loops apart"
                message = f"{message}. {linked[0].upper()}{linked[1:]}: {why}"
        result = FreeFlyingResult(success, message, path, iterations, tree.size if nodes is None else nodes,
                                  time.perf_counter() - t0, best_d if not success else 0.0, stats,
                                  raw_path=path.copy())
        if success and on_found is not None and not on_found(iterations):
            result.success = stats["found"] = False  # this path is dropped: another worker's is taken
            result.message = "another worker's path, found in fewer iterations, passed the exact check"
            return result
        if success and config.postprocess:
            from twinfit_core.freeflying.postprocess import postprocess_path

            post_cfg = postprocess_config(config, L, frame, ctx.threshold)
            post_ctx = ctx
            if exact_engine is not engine:  # post-processing works on the full-resolution engine
                post_ctx = SlidingContext(exact_engine, frame, eta, config.contact_factor, ctx.tolerance, rng,
                                          config.retract_iterations, config.max_cluster_k, "sampled")
            if getattr(exact_engine, "exact_depth", "field") == "points":
                # the fields' rounds first (cheap), then exact point depths where still too deep
                from twinfit_core.freeflying.postprocess import polish_by_points

                by_field = postprocess_path(exact_engine, path, post_cfg, frame=frame, context=post_ctx, depth="field",
                                            clearance=False, deadline=deadline, progress=progress)
                post = polish_by_points(exact_engine, by_field.path, post_cfg, frame=frame, context=post_ctx,
                                        deadline=deadline, progress=progress)
                post.stats["budget_cut"] = list(dict.fromkeys(by_field.stats["budget_cut"] + post.stats["budget_cut"]))
                stats.update({f"{k}_field": v for k, v in by_field.stats.items()
                              if k in ("max_penetration", "allowed_penetration", "postprocess_s")})
                post.stats["postprocess_s"] += by_field.stats["postprocess_s"]
                post.stats["exact_check_s"] += by_field.stats["exact_check_s"]
                post.stats["max_penetration_before"] = by_field.stats["max_penetration_before"]
            else:
                post = postprocess_path(exact_engine, path, post_cfg, frame=frame, context=post_ctx, deadline=deadline,
                                        progress=progress)
            result.path = post.path
            stats.update(post.stats)
            if not post.ok:
                result.success = False
                result.message = f"{message}, but {post.message}"
            elif post.stats["budget_cut"]:
                result.message = f"{message}; {post.message}"
        if success and on_checked is not None:
            on_checked(iterations, result.success)
        return result

    if sd_goal < -tol:
        return finish(False, f"the goal pose penetrates the static part by {-sd_goal:.3g} "
                             f"(tolerance {tol:.3g}): no path can end there", tree.path_to(0), 0)

    # Direct try first: many disassemblies are a straight pull.
    ok, seg, _ = ctx.segment_valid(q_start, q_goal, max_t_check, max_r_check, -ctx.tolerance, sd0=sd_start,
                                   sd1=sd_goal)
    if ok:
        return finish(True, "straight segment from the assembled pose to the goal", seg, 0)

    algorithm = resolve_algorithm(config, sd_start, L)
    if config.algorithm in ("auto", "linked"):
        # linked wire loops (az) come apart only by the coupled ride: try it first
        loops = start_loops()
        linked = None if loops is None else _linked_plan(exact_engine, engine, loops, q_start, q_goal, frame, config,
                                                         t0, tol, should_stop, progress, stats)
        if linked is not None:
            stats["algorithm"] = "linked"
            return finish(True, linked[1], linked[0], 0)
        if config.algorithm == "linked":
            why = "the parts are not linked wire loops" if loops is None else stats["linked_message"]
            return finish(False, f"no path found: {why}", tree.path_to(0), 0)
    if threads_first(config, sd_start, L):
        # a ring tight on a wire comes off like a bead: try that first (a few seconds when it applies)
        threaded = _thread_then_connect(exact_engine, engine, ctx, q_start, q_goal, sd_goal, frame, config, t0,
                                        tol, progress, should_stop, stats)
        if threaded is not None:
            stats["algorithm"] = "threading"
            return finish(True, threaded[1], threaded[0], 0)
        if config.algorithm == "threading":
            return finish(False, f"no path found: {stats['threading_message']}", tree.path_to(0), 0)
    stats["algorithm"] = algorithm
    follow_rate = config.follow_rate
    if follow_rate is None:  # channel following where the parts start in contact
        follow_rate = AUTO_FOLLOW_RATE if sd_start <= ctx.threshold else 0.0
    stats["follow_rate"] = follow_rate
    if algorithm == "connect":
        from twinfit_core.freeflying.connect import plan_connect

        found = plan_connect(exact_engine, q_start, q_goal, frame,
                             _connect_config(config, t0, max_iterations=config.max_iterations), search=engine,
                             tolerance=tol, progress=progress, should_stop=should_stop,
                             iteration_limit=iteration_limit)
        stats.update({f"connect_{k}": v for k, v in found.stats.items()})
        best_d = found.best_distance_to_goal
        return finish(found.success, found.message, found.path, found.iterations, sum(found.tree_sizes))

    c_start, c_goal = frame.world_center(q_start), frame.world_center(q_goal)
    lo = np.minimum(c_start, c_goal) - margin
    hi = np.maximum(c_start, c_goal) + margin
    period = 1.0 / config.progress_hz if config.progress_hz > 0 else math.inf
    last_report = -math.inf
    iterations = 0

    def report(force: bool = False) -> None:
        nonlocal last_report
        now = time.perf_counter()
        if progress is not None and (force or now - last_report >= period):
            last_report = now
            progress({"iterations": iterations, "tree_size": tree.size,
                      "best_distance_to_goal": best_d, "elapsed_s": now - t0})

    def extend(near: int, target: FloatArray | None, keep: slice,
               direction: FloatArray | None, follow: bool = False) -> tuple[int, FloatArray, float]:
        """Slides from node ``near`` towards ``target`` (components ``keep`` of the twist) or
        along ``direction``; adds every step as a node; returns the last node. ``follow``: the
        direction bends after every step towards the step just made (channel following)."""
        nonlocal best_i, best_d
        q = tree.poses[near]
        sd_q = float(tree.sd[near])
        parent = near
        ctx.begin_extension(q, sd_q)
        steps = config.follow_steps if follow else config.max_slide_steps
        budget_left = steps * eta  # length of one extension
        for _ in range(steps):
            if direction is not None:
                unit, remaining = direction, budget_left
            else:
                xs = np.zeros(6)
                xs[keep] = frame.scale(twist_between(q, target, frame))[keep]
                n = float(np.linalg.norm(xs))
                if n < 0.5 * eta:
                    break
                unit, remaining = xs / n, min(n, budget_left)
            moved = None
            if follow and config.follow_feelers > 0 and sd_q <= ctx.threshold:  # in contact
                felt = ctx.feel_step(q, unit, min(eta, remaining), config.follow_feelers)
                if felt is not None:
                    moved = (*felt, float(pose_distance(q, felt[0], frame)))
            if moved is None:
                moved = ctx.slide_step(q, sd_q, unit, remaining)
            if moved is None:
                break
            budget_left -= moved[2]
            if follow and direction is not None:
                direction = follow_direction(q, moved[0], direction, frame, config.follow_inertia)
            q, sd_q, _ = moved
            parent = tree.add(q, parent, sd=sd_q)
            d = float(pose_distance(q, q_goal, frame))
            if d < best_d:
                best_i, best_d = parent, d
            if budget_left <= 0.5 * eta or time.perf_counter() - t0 >= config.time_budget_s:
                break
        return parent, q, sd_q

    full, translation, rotation = slice(0, 6), slice(0, 3), slice(3, 6)
    closest_d, closer_at = best_d, 0  # progress towards the goal, for goal_fade
    while True:
        stopped = stop_reason(t0, config.time_budget_s, iterations, config.max_iterations, should_stop,
                              iteration_limit)
        if stopped is not None:
            break
        iterations += 1
        if best_d < closest_d - GOAL_PROGRESS * L:
            closest_d, closer_at = best_d, iterations
        # in a maze the nodes nearest the goal sit in a dead end: stop feeding it
        fade = goal_fade(iterations - closer_at, config.goal_stall_iterations, config.stalled_goal_scale)
        goal_bias, frontier_rate = config.goal_bias * fade, config.frontier_rate * fade
        stats["goal_fade"], stats["goal_stalled_iterations"] = fade, iterations - closer_at
        r = rng.random()
        # Decoupled variants: narrow passages often need a rotation held while translating.
        v = rng.random()
        keep = full if v < config.coupled_rate else (translation if v < 0.5 * (1.0 + config.coupled_rate)
                                                     else rotation)
        if r < goal_bias:
            # Goal: slide towards it with the whole twist, or in two phases (first turn to the
            # goal's orientation, then translate), the way bayonets and keys come apart.
            near = _pick_near_goal(tree, q_goal, frame, config.frontier_size, rng, translation_only=False)
            if keep == full:
                last, q, sd_q = extend(near, q_goal, full, None)
            else:
                last, q, sd_q = extend(near, q_goal, rotation, None)
                last, q, sd_q = extend(last, q_goal, translation, None)
        elif r < goal_bias + frontier_rate:
            # Frontier: re-orient one of the nodes nearest the goal (in translation) towards a
            # random rotation, so that held alignments can later be pulled through a passage.
            near = _pick_near_goal(tree, q_goal, frame, config.frontier_size, rng, translation_only=True)
            target = se3.make(_random_rotation(rng), np.zeros(3))
            target[:3, 3] = frame.world_center(tree.poses[near]) - target[:3, :3] @ frame.center
            last, q, sd_q = extend(near, target, rotation, None)
        elif r < goal_bias + frontier_rate + follow_rate:
            # Channel following: continue a node's own motion (the twist from its parent) and
            # let the contacts bend it, for long parts threaded on a curved channel or wire.
            u = rng.random()
            if u < 0.5:  # the channel's far ends: nodes farthest from the start
                near = _pick_far_from(tree, q_start, frame, config.frontier_size, rng)
            elif u < 0.75:
                near = _pick_near_goal(tree, q_goal, frame, config.frontier_size, rng, translation_only=True)
            else:
                near = int(rng.integers(tree.size))
            direction = _momentum(tree, near, frame, rng)
            last, q, sd_q = extend(near, None, full, direction, follow=True)
        elif r < goal_bias + frontier_rate + follow_rate + config.random_direction_rate:
            # random direction from a uniformly chosen node: nearest-neighbour (Voronoi) bias
            # keeps extending the outermost, often wedged, node of a tight passage
            near = int(rng.integers(tree.size))
            direction = rng.normal(size=6)
            last, q, sd_q = extend(near, None, full, direction / np.linalg.norm(direction))
        else:
            target = se3.make(_random_rotation(rng), np.zeros(3))
            target[:3, 3] = rng.uniform(lo, hi) - target[:3, :3] @ frame.center
            near = tree.nearest(target)
            last, q, sd_q = extend(near, target, keep, None)
        if last != near:
            ok, seg, _ = ctx.segment_valid(q, q_goal, max_t_check, max_r_check, -ctx.tolerance, sd0=sd_q,
                                           sd1=sd_goal)
            if ok:
                path = np.concatenate([tree.path_to(last), seg[1:]])
                best_d = 0.0
                report(force=True)
                return finish(True, f"path found after {iterations} iterations", path, iterations)
        report()
    report(force=True)
    budget = f"{config.time_budget_s:g} s" if stopped == "time budget" else stopped
    return finish(False, f"no path found ({budget}, {iterations} iterations, {tree.size} nodes); "
                         f"partial path ends {best_d:.3g} from the goal", tree.path_to(best_i), iterations)
