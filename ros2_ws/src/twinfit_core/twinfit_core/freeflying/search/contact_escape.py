"""Escape along the contact geometry: follow the motions the contacts leave free, out of the part.

At a pose in contact every sampled contact gives a screw row ``a`` (:func:`.sliding.contact_screws`);
a twist slides along it when ``a . xi = 0`` and leaves it when ``a . xi > 0``. The near null space
(SVD) of the rows a twist does not leave holds what the fit allows: a pull along a bore, a turn
about it, the coupled turn and rise of a thread. Candidates (the null-space directions and the
pull toward the goal, projected on it, either sign) are followed with re-linearisation: at every
step the previous twist is projected on the current null space (so a screw keeps turning), a
step of ``eta`` is taken and the pose pushed back out when it sinks below a target. A candidate
ends "free" (clear by ``free_distance``), "stuck" (the projected twist collapses, the pushes undo
the steps, or it circles without getting anywhere) or out of time. Lengths are in units of the
step ``eta``, the part's size and the clearance measured at the start. Where no candidate gets
free the result's path is the furthest one got toward the goal (the candidate up to its pose
nearest the goal), for a search to continue from.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twinfit_core.freeflying.geometry.twists import apply_scaled_twist, pose_distance
from twinfit_core.freeflying.search.context import SlidingContext
from twinfit_core.freeflying.search.result import SearchOutcome
from twinfit_core.freeflying.search.sliding import contact_screws, separating_twist
from twinfit_core.progress import ProgressCallback

FloatArray = NDArray[np.float64]

FREE_RATE = 0.1  # a twist is free of the contacts when they close at most this fast (RMS, per unit twist)
COLLAPSE = 0.3  # stuck when the projection keeps less than this of the previous twist
CONTACT_BAND = 2.0  # contacts within this many clearances (or the context's threshold) of the nearest
TARGET_FRACTION = 0.5  # push out to this fraction of the start's clearance
MIN_CLEARANCE = 0.1  # clearance floor, in search tolerances (a start in contact)
PULL_KEPT = 0.9  # the pull toward the goal takes over when the contacts keep this much of it
SHRINK_STEPS = 3  # halvings of a step the pushes cannot save before the candidate is stuck
MAX_CANDIDATES = 4  # candidates followed, best first
SAME_DIRECTION = 0.95  # candidates closer than this (cosine) are one
MAX_ROWS = 4096  # nearest contacts kept per linearisation


@dataclass(frozen=True)
class EscapeConfig:
    """Settings of :func:`contact_escape`: when a pose is free, the time it may take, how many candidates."""

    free_distance: float  # a pose this clear (m) is free: the caller joins it to the goal
    time_budget_s: float = 10.0
    max_candidates: int = MAX_CANDIDATES
    progress_hz: float = 2.0  # how often should_stop is asked and progress told


EscapeResult = SearchOutcome  # stats["status"]: "free", "stuck", "time budget" or "cancelled"


@dataclass(frozen=True)
class _Contacts:
    """One linearisation: contact rows (scaled twists), their distances and weights."""

    rows: FloatArray  # (K, 6)
    dist: FloatArray  # (K,)
    weights: FloatArray  # (K,)


def _linearize(ctx: SlidingContext, q: FloatArray, sd: float, clearance: float) -> _Contacts:
    """The contacts within ``CONTACT_BAND`` clearances of the nearest, nearer ones weighing more."""
    band = max(CONTACT_BAND * clearance, ctx.threshold)
    ctx.engine_calls += 1
    pts, nrm, dist = ctx.engine.contacts(q, max(sd, 0.0) + band)
    pts = np.asarray(pts, dtype=float).reshape(-1, 3)
    dist = np.asarray(dist, dtype=float).reshape(-1)
    nrm = np.asarray(nrm, dtype=float).reshape(-1, 3)
    if pts.shape[0] > MAX_ROWS:
        keep = np.argsort(dist)[:MAX_ROWS]
        pts, nrm, dist = pts[keep], nrm[keep], dist[keep]
    rows = contact_screws(pts, nrm, q, ctx.frame)
    lo = float(dist.min()) if dist.size else 0.0
    weights = 1.0 / (1.0 + np.maximum(dist - lo, 0.0) / clearance)
    return _Contacts(rows, dist, weights)


def _spectrum(a: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Singular values ``(6,)`` and right singular vectors ``(6, 6)`` of rows ``a (K, 6)`` (zeros
    for the directions fewer than six rows leave unconstrained)."""
    if a.shape[0] >= 6:
        _, s, vt = np.linalg.svd(a, full_matrices=False)
        return s, vt
    _, s, vt = np.linalg.svd(a, full_matrices=True)
    return np.concatenate([s, np.zeros(6 - s.shape[0])]), vt


def free_twist(rows: FloatArray, weights: FloatArray, direction: FloatArray,
               rate: float = FREE_RATE) -> FloatArray:
    """``direction`` (unit scaled twist) shortened the more the contact rows it does not leave resist.

    Rows ``(K, 6)`` it leaves faster than ``rate`` (per unit row) do not constrain it; along each
    right singular vector of the others (rows scaled by the square roots of ``weights``) it keeps
    ``1 / (1 + (s / rate)^2)`` of its component (``s`` the weighted RMS row speed along it).
    Exactly free motions stay whole, constrained ones fade, so repeated steps converge on the
    freest motion near the one followed (a thread's screw).
    """
    if rows.shape[0] == 0:
        return direction.copy()
    norms = np.maximum(np.linalg.norm(rows, axis=1), 1e-12)
    binding = rows @ direction <= rate * norms
    if not np.any(binding):
        return direction.copy()
    w = weights[binding]
    s, vt = _spectrum(rows[binding] * np.sqrt(w)[:, None])
    speed = s / math.sqrt(float(np.sum(w)))
    return vt.T @ ((vt @ direction) / (1.0 + (speed / rate) ** 2))


def _push_out(ctx: SlidingContext, q: FloatArray, sd: float, target: float, clearance: float,
              max_move: float) -> tuple[FloatArray, float]:
    """Pushes ``q`` out towards ``target``: the least-norm twist lifting the contacts below it there
    while the others come at most halfway closer, then the deepest contact's row alone."""
    best_q, best_sd = q, sd
    for _ in range(ctx.retract_iterations):
        if best_sd >= target:
            break
        c = _linearize(ctx, best_q, best_sd, clearance)
        if c.rows.shape[0] == 0:
            break
        need = np.where(c.dist < target, target - c.dist, -0.5 * c.dist)
        deepest = c.rows[int(np.argmin(c.dist))]
        tries = [separating_twist(c.rows, need),
                 deepest * ((target - float(c.dist.min())) / max(float(deepest @ deepest), 1e-12))]
        improved = False
        for xs in tries:
            n = float(np.linalg.norm(xs))
            if n < 1e-15:
                continue
            if n > max_move:
                xs = xs * (max_move / n)
            cand = apply_scaled_twist(best_q, xs, ctx.frame)
            cand_sd = float(ctx.signed_distance(cand)[0])
            if cand_sd > best_sd:
                best_q, best_sd, improved = cand, cand_sd, True
                break
        if not improved:
            break
    return best_q, best_sd


def escape_candidates(ctx: SlidingContext, q: FloatArray, q_goal: FloatArray, sd: float,
                      clearance: float) -> list[FloatArray]:
    """Unit scaled twists to follow from ``q``, best first: the right singular vectors of the
    contacts (either sign) and the pull toward the goal, each filtered by :func:`free_twist` and
    kept when it keeps ``COLLAPSE`` of its length (the near null space); ranked by the translation
    they make toward the goal, those rising less than a step per turn toward it left out."""
    contacts = _linearize(ctx, q, sd, clearance)
    toward = ctx.frame.world_center(q_goal) - ctx.frame.world_center(q)
    toward = toward / max(float(np.linalg.norm(toward)), 1e-12)
    seeds: list[FloatArray] = [np.concatenate([toward, np.zeros(3)])]
    if contacts.rows.shape[0]:  # every principal motion: the filter keeps the free ones
        _, vt = _spectrum(contacts.rows * np.sqrt(contacts.weights)[:, None])
        for v in vt:
            seeds += [v, -v]
    found: list[FloatArray] = []
    for seed in seeds:
        d = free_twist(contacts.rows, contacts.weights, seed / np.linalg.norm(seed))
        n = float(np.linalg.norm(d))
        if n < COLLAPSE:
            continue
        d = d / n
        if all(float(d @ f) < SAME_DIRECTION for f in found):
            found.append(d)
    # a screw rising less than a step per turn toward the goal circles in place (or leads away)
    least = ctx.eta / (2.0 * math.pi * ctx.frame.rho)
    found = [d for d in found if float(d[:3] @ toward) >= least]
    found.sort(key=lambda d: -float(d[:3] @ toward))
    return found


def _follow(ctx: SlidingContext, q: FloatArray, q_goal: FloatArray, sd: float, direction: FloatArray,
            clearance: float, free_distance: float,
            over: Callable[[], str | None]) -> tuple[str, list[FloatArray]]:
    """Follows ``direction`` with re-linearisation at every step (module doc); the way it ended
    ("free", "stuck", "circling" or the reason ``over()`` gave) and the poses from ``q``."""
    eta = ctx.eta
    target = TARGET_FRACTION * clearance
    floor = -ctx.tolerance
    origin = ctx.frame.world_center(q)
    # a full turn of the part in steps: circling that long without getting farther is no escape
    turn_steps = max(1, math.ceil(2.0 * math.pi * ctx.frame.rho / eta))
    farthest, since = 0.0, 0
    path = [q]
    d = direction
    while True:
        if sd >= free_distance:
            return "free", path
        why = over()
        if why is not None:
            return why, path
        contacts = _linearize(ctx, q, sd, clearance)
        d_new = free_twist(contacts.rows, contacts.weights, d)
        kept = float(np.linalg.norm(d_new))
        toward = ctx.frame.world_center(q_goal) - ctx.frame.world_center(q)
        toward = np.concatenate([toward / max(float(np.linalg.norm(toward)), 1e-12), np.zeros(3)])
        pull = free_twist(contacts.rows, contacts.weights, toward)
        if float(np.linalg.norm(pull)) >= PULL_KEPT:  # the contacts no longer hold the pull to the goal
            d_new, kept = pull, float(np.linalg.norm(pull))
        if kept < COLLAPSE:
            return "stuck", path
        d = d_new / kept
        length = eta
        for _ in range(SHRINK_STEPS + 1):
            cand = apply_scaled_twist(q, d * length, ctx.frame)
            cand_sd = float(ctx.signed_distance(cand)[0])
            if cand_sd < target:
                cand, cand_sd = _push_out(ctx, cand, cand_sd, target, clearance, length)
            if cand_sd >= floor and float(pose_distance(q, cand, ctx.frame)) >= 0.25 * length:
                break
            length *= 0.5
        else:
            return "stuck", path
        q, sd = cand, cand_sd
        path.append(q)
        reach = float(np.linalg.norm(ctx.frame.world_center(q) - origin))
        if reach >= farthest + eta:
            farthest, since = reach, 0
        else:
            since += 1
            if since > turn_steps:
                return "circling", path


def contact_escape(ctx: SlidingContext, q_start: FloatArray, q_goal: FloatArray, config: EscapeConfig,
                   sd_start: float | None = None, should_stop: Callable[[], bool] | None = None,
                   progress: ProgressCallback | None = None) -> EscapeResult:
    """Follows the contacts' free motions from ``q_start`` until one leaves the part (module doc).

    The clearance is the start's signed distance (at least ``MIN_CLEARANCE`` search tolerances);
    candidates are followed best first within ``config.time_budget_s``. ``should_stop()`` is
    asked, and ``progress`` told, ``config.progress_hz`` times a second (the first after one
    period): a stage that ends sooner leaves both to the search that follows.
    """
    t0 = time.perf_counter()
    sd = float(ctx.signed_distance(q_start)[0]) if sd_start is None else float(sd_start)
    clearance = max(sd, MIN_CLEARANCE * ctx.tolerance)
    stats: dict[str, Any] = {"clearance": clearance, "tried": []}
    period = 1.0 / config.progress_hz if config.progress_hz > 0 else math.inf
    polled = [t0]
    start_d = float(pose_distance(q_start, q_goal, ctx.frame))

    def over() -> str | None:
        now = time.perf_counter()
        if now - t0 >= config.time_budget_s:
            return "time budget"
        if now - polled[0] >= period:
            polled[0] = now
            if progress is not None:
                progress({"iterations": 0, "tree_size": 1, "best_distance_to_goal": start_d,
                          "elapsed_s": now - t0, "phase": "contact escape"})
            if should_stop is not None and should_stop():
                return "cancelled"
        return None

    start_path = np.asarray(q_start, dtype=float)[None].copy()
    if sd >= config.free_distance:
        stats["status"] = "free"
        return EscapeResult(True, "the start is already free", start_path, stats)
    candidates = escape_candidates(ctx, q_start, q_goal, sd, clearance)
    stats["candidates"] = len(candidates)
    stats["status"] = "stuck"  # unless a candidate ends otherwise
    best, best_gap = start_path, _goal_gap(ctx, start_path, q_goal)[1]
    for d in candidates[:config.max_candidates]:
        status, path = _follow(ctx, q_start, q_goal, sd, d, clearance, config.free_distance, over)
        stats["tried"].append({"status": status, "steps": len(path) - 1})
        if status == "free":
            stats["status"], stats["seconds"] = status, time.perf_counter() - t0
            return EscapeResult(True, f"escaped along the contacts in {len(path) - 1} steps",
                                np.asarray(path), stats)
        nearest, gap = _goal_gap(ctx, np.asarray(path), q_goal)
        if gap < best_gap:  # the candidate up to its pose nearest the goal: what follows it undoes
            best, best_gap = np.asarray(path[:nearest + 1]), gap
        if status in ("time budget", "cancelled"):
            stats["status"] = status
            break
    stats["seconds"] = time.perf_counter() - t0
    if not candidates:
        return EscapeResult(False, "no free motion toward the goal at the start", start_path, stats)
    ends = ", ".join(f"{t['status']} after {t['steps']} steps" for t in stats["tried"])
    stats["kept_steps"] = len(best) - 1  # the poses a search after it can grow on from
    return EscapeResult(False, f"no escape along the contacts ({ends})", best, stats)


def _goal_gap(ctx: SlidingContext, path: FloatArray, q_goal: FloatArray) -> tuple[int, float]:
    """The index of the pose of ``path`` whose centre is nearest the goal's, and that distance."""
    gaps = np.linalg.norm(ctx.frame.world_center(path) - ctx.frame.world_center(q_goal), axis=1)
    i = int(np.argmin(gaps))
    return i, float(gaps[i])
