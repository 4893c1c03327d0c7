"""The engine calls of one sliding search (contacts, retract, slide, certified segments) and its one factory.

A :class:`SlidingContext` holds what every sliding move shares: the (search) engine, the twist
frame of the moving part, the step ``eta``, the contact threshold and the accepted depth. The
sliding RRT, threading, the planner's chaining and post-processing all build theirs with
:func:`sliding_context`, whose defaults are fractions of the parts' size ``L`` (``engine.scale``).
Contact models: "sampled" (the engine's sampled contacts clustered by k-means at every step),
"gradient" (the deepest sample's gradient of each step, remembered over an extension: one engine
call a step) or "hybrid" (gradient steps seeded by the sampled contacts at an extension's start).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core import se3
from twinfit_core.errors import InputError
from twinfit_core.freeflying.geometry.protocol import SearchEngine
from twinfit_core.freeflying.geometry.samples import FIELD_LIPSCHITZ
from twinfit_core.freeflying.geometry.twists import TwistFrame, apply_scaled_twist, apply_twist, pose_distance
from twinfit_core.freeflying.search.sliding import (
    cluster_constraints,
    contact_screws,
    project_twist,
    separating_twist,
)

FloatArray = NDArray[np.float64]

CONTACT_MODELS = ("gradient", "hybrid", "sampled")
STEP = 0.005  # eta, the scaled-twist length of one slide step, in L
CONTACT_FACTOR = 0.25  # in contact: signed distance <= CONTACT_FACTOR * eta
TOLERANCE = 0.001  # depth a search accepts, in L
RETRACT_ITERATIONS = 6  # pushes out of contact per retract
MAX_CLUSTER_K = 6  # most clusters of sampled contacts (k-means, k by silhouette)
MEMORY_SIZE = 8  # gradient rows the gradient contact model remembers over an extension
DISTANCE_CAP = 0.05  # signed distances are trusted up to this, in L (free_length)
MAX_FREE_STEP = 0.05  # longest slide step out of contact, in L


def moving_twist_frame(engine: SearchEngine, rotation_length: float | None = None) -> TwistFrame:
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


class SlidingContext:
    """The engine calls of one search (contacts, retract, slide), with shared settings."""

    def __init__(self, engine: SearchEngine, frame: TwistFrame, eta: float, contact_factor: float,
                 tolerance: float, rng: np.random.Generator, retract_iterations: int = RETRACT_ITERATIONS,
                 max_cluster_k: int = MAX_CLUSTER_K, contact_model: str = "gradient") -> None:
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
        self.memory_size = MEMORY_SIZE
        self.memory: list[FloatArray] = []
        self.lipschitz = FIELD_LIPSCHITZ
        scale = float(engine.scale)
        self.distance_cap = DISTANCE_CAP * scale
        self.max_free_step = MAX_FREE_STEP * scale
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
        self.memory = []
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


def sliding_context(engine: SearchEngine, rng: np.random.Generator, *, frame: TwistFrame | None = None,
                    step: float | None = None, contact_factor: float = CONTACT_FACTOR,
                    tolerance: float | None = None, retract_iterations: int = RETRACT_ITERATIONS,
                    max_cluster_k: int = MAX_CLUSTER_K, contact_model: str = "gradient") -> SlidingContext:
    """The :class:`SlidingContext` of a search on ``engine``; ``None``: the moving part's own twist
    frame (:func:`moving_twist_frame`), a step of ``STEP * L`` and a tolerance of ``TOLERANCE * L``."""
    scale = float(engine.scale)
    frame = frame if frame is not None else moving_twist_frame(engine)
    eta = float(step) if step is not None else STEP * scale
    tol = float(tolerance) if tolerance is not None else TOLERANCE * scale
    return SlidingContext(engine, frame, eta, contact_factor, tol, rng, retract_iterations, max_cluster_k,
                          contact_model)
