"""The clearance LP: a pose (or a window of path poses) moved over all 6 DOF to its locally largest clearance.

Each iteration linearizes the dense-sample contacts near the pose (``engine.dense_contacts``) and
solves a small LP (``scipy.optimize.linprog``, HiGHS) for the twist within a box trust region that
maximizes the least linearized distance; the step is kept where the measured clearance really
improves. Post-processing frees poses too deep with it; the coupled ride of linked loops pushes
every step out with it, with rows held fixed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linprog

from twinfit_core.freeflying.geometry.protocol import Engine
from twinfit_core.freeflying.geometry.twists import TwistFrame, apply_twist
from twinfit_core.freeflying.search.sliding import contact_screws

FloatArray = NDArray[np.float64]

MOVE_COST = 1e-3  # LP cost of a unit of scaled twist (|xi|_1) against a unit of clearance


@dataclass(frozen=True)
class ClearanceOptimum:
    """Outcome of :func:`maximize_clearance`: the pose, its dense signed distance, iterations
    and ``converged`` (the linearized problem found no better pose within the trust region)."""

    pose: FloatArray
    signed_distance: float
    iterations: int
    converged: bool


def maximize_clearance(engine: Engine, q: ArrayLike, frame: TwistFrame, *, fixed: ArrayLike | None = None,
                       target: float = np.inf, iterations: int = 40, radius: float | None = None,
                       max_radius: float | None = None, exact: bool = False,
                       stop: Callable[[], bool] | None = None) -> ClearanceOptimum:
    """Locally maximizes the least signed distance of pose ``q`` over all 6 DOF (sequential LP).

    Each iteration linearizes every dense-sample contact near ``q`` (``engine.dense_contacts``:
    ``d_i + a_i . xi >= s`` with ``a_i`` its screw in the planner's scaled twist, see
    :mod:`~twinfit_core.freeflying.search.sliding`) and solves ``max s`` over the twist ``xi`` within a
    box trust region (``scipy.optimize.linprog``, HiGHS; less ``MOVE_COST`` per unit of ``|xi|_1``,
    so that directions that do not help stay still); the step (or half, a quarter of it) is
    kept when the dense signed distance (``engine.signed_distance_dense``) really improves, and
    the region grows after a full step, shrinks otherwise. ``fixed`` (``(K, 6)`` scaled-twist
    rows) are held at zero: e.g. the path tangent, so that a pose improves without sliding
    along the path. Stops at ``target``, after ``iterations``, or when converged (the LP finds
    no improvement larger than 1e-7 even in a small region): then the pose is a local optimum
    of the max-min problem (for the sample set and the fields' accuracy). ``exact``: values are
    exact point-mesh distances at the samples (``engine.dense_contacts(..., exact=True)`` and
    ``engine.sample_distance_exact``), free of the fields' interpolation error (slower).
    ``stop()`` true ends it between iterations (the best pose so far).
    """
    rows = None if fixed is None else [np.asarray(fixed, dtype=float).reshape(-1, 6)]
    poses, sd, done, converged = _maximize_least_clearance(
        engine, np.array(q, dtype=float)[None], frame, rows, None, target, iterations, radius, max_radius, exact,
        stop)
    return ClearanceOptimum(poses[0], sd, done, converged)


def maximize_window_clearance(engine: Engine, poses: ArrayLike, frame: TwistFrame, *, tangents: ArrayLike | None = None,
                              continuity: float, target: float = np.inf, iterations: int = 40,
                              radius: float | None = None, max_radius: float | None = None,
                              exact: bool = False, stop: Callable[[], bool] | None = None) -> ClearanceOptimum:
    """:func:`maximize_clearance` for consecutive path poses at once: maximizes the least signed
    distance over the window, one twist per pose, with every component of neighbouring poses'
    total moves (and of the end poses' against the fixed poses outside the window) at most
    ``continuity`` apart (to first order), so the window bends as a whole. One pose at a time can find an
    isolated pocket its neighbours cannot follow (the worst pose of a bend freed alone, its
    neighbours deeper); the window finds where they all fit. ``tangents`` (``(N, 6)``, one
    row per pose) are held at zero. ``ClearanceOptimum.pose`` holds the ``(N, 4, 4)`` poses."""
    poses = np.array(poses, dtype=float).reshape(-1, 4, 4)
    rows = None if tangents is None else [r.reshape(1, 6) for r in np.asarray(tangents, dtype=float)]
    out, sd, done, converged = _maximize_least_clearance(
        engine, poses, frame, rows, float(continuity), target, iterations, radius, max_radius, exact, stop)
    return ClearanceOptimum(out, sd, done, converged)


def _maximize_least_clearance(engine: Engine, poses: FloatArray, frame: TwistFrame, fixed: list[FloatArray] | None,
                              continuity: float | None, target: float, iterations: int, radius: float | None,
                              max_radius: float | None, exact: bool,
                              stop: Callable[[], bool] | None = None) -> tuple[FloatArray, float, int, bool]:
    """The sequential LP of :func:`maximize_clearance` over ``N`` poses; variables: one scaled
    twist per pose, then ``s`` (the least linearized distance)."""
    L = float(engine.scale)
    r = float(radius) if radius is not None else 0.001 * L
    r_max = float(max_radius) if max_radius is not None else 0.005 * L
    r_min = 1e-6 * L
    measure = engine.sample_distance_exact if exact else engine.signed_distance_dense
    n = len(poses)
    nv = 6 * n + 1
    best = poses.copy()
    best_sd = float(np.min(measure(best)))
    A_eq = b_eq = None
    if fixed is not None:
        eq = []
        for a, rows in enumerate(fixed):
            block = np.zeros((len(rows), nv))
            block[:, 6 * a:6 * a + 6] = rows
            eq.append(block)
        A_eq = np.vstack(eq)
        b_eq = np.zeros(len(A_eq))
    # |X_a - X_(a-1)| <= continuity per component for the poses' total moves X (the sum of the
    # steps so far plus this one; X_(-1) = X_n = 0: the fixed poses outside)
    rows_diff = 6 * (n + 1) if continuity is not None else 0
    diff = np.zeros((rows_diff, nv))
    diff[:, :-1] = np.eye(rows_diff, 6 * n) - np.eye(rows_diff, 6 * n, k=-6)
    total = np.zeros(nv)
    cost = np.zeros(nv)
    cost[-1] = -1.0

    # The LP is solved on x = x+ - x- (both in [0, r]) with a small cost on |x|: the max-min
    # optimum is degenerate along free directions (a ring's roll about its wire), where the
    # solver would otherwise step to a corner of the region, and neighbouring poses would turn
    # apart (adding rotation the path does not need).
    def split(A: FloatArray) -> FloatArray:
        return np.concatenate([A[..., :6 * n], -A[..., :6 * n], A[..., 6 * n:]], axis=-1)

    split_cost = np.concatenate([np.full(12 * n, MOVE_COST), [0.0]])
    converged = False
    done = 0
    for _ in range(iterations):
        if stop is not None and stop():
            break
        done += 1
        if best_sd >= target:
            break
        # every sample that a step within the region can bring down to the current minimum
        threshold = best_sd + 4.0 * r + 2.0 * float(getattr(engine, "slack", 0.0))
        blocks, dists = [], []
        for a in range(n):
            pts, nrm, dist = engine.dense_contacts(best[a], threshold, exact=exact)
            block = np.zeros((len(dist), nv))
            block[:, 6 * a:6 * a + 6] = -contact_screws(pts, nrm, best[a], frame)
            block[:, -1] = 1.0
            blocks.append(block)
            dists.append(dist)
        if sum(len(d) for d in dists) == 0:
            break
        moved = diff @ total
        res = _solve_by_row_generation(
            split(cost) + split_cost, split(np.vstack(blocks)), np.concatenate(dists), split(np.vstack([diff, -diff])),
            np.concatenate([(continuity or 0.0) - moved, (continuity or 0.0) + moved]),
            None if A_eq is None else split(A_eq), b_eq, [(0.0, r)] * (12 * n) + [(None, None)])
        if res.status != 0 or res.x is None:
            r *= 0.5
            if r < r_min:
                break
            continue
        x = (np.asarray(res.x[:6 * n]) - np.asarray(res.x[6 * n:12 * n])).reshape(n, 6)
        if float(res.x[-1]) <= best_sd + 1e-7:
            if r <= 4.0 * r_min:
                converged = True
                break
            r *= 0.25  # no better optimum of the linearization: confirm in a smaller region
            continue
        steps = np.concatenate([f * x for f in (1.0, 0.5, 0.25)])
        cands = apply_twist(np.concatenate([best] * 3), frame.unscale(steps), frame)
        vals = np.asarray(measure(cands), dtype=float).reshape(3, n).min(axis=1)
        i = int(np.argmax(vals))
        if vals[i] > best_sd + 1e-9:
            best, best_sd = cands[i * n:(i + 1) * n], float(vals[i])
            total[:-1] += steps[i * n:(i + 1) * n].reshape(-1)
            r = min(1.5 * r, r_max) if i == 0 else max(0.5 * r, r_min)
        else:
            r *= 0.4
            if r < r_min:
                converged = True
                break
    return best, best_sd, done, converged


def _solve_by_row_generation(cost: FloatArray, A_rows: FloatArray, b_rows: FloatArray, A_fixed: FloatArray,
                             b_fixed: FloatArray, A_eq: FloatArray | None, b_eq: FloatArray | None,
                             bounds: list[tuple[float | None, float | None]], batch: int = 48) -> Any:
    """``linprog(cost, A_ub=[A_rows; A_fixed], ...)`` (HiGHS) solved on a growing subset of the
    contact rows: first the ``batch`` nearest contacts (smallest ``b_rows``), then, while the
    solution violates any row left out, the ``batch`` most violated ones (a small LP with
    thousands of contact rows is solved on a few of them): the optimum of the subset that
    satisfies every row is the optimum of the whole problem."""
    order = np.argsort(b_rows, kind="stable")
    active = order[:batch]
    left = np.ones(len(b_rows), dtype=bool)
    left[active] = False
    while True:
        res = linprog(cost, A_ub=np.vstack([A_rows[active], A_fixed]), b_ub=np.concatenate([b_rows[active], b_fixed]),
                      A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs")
        if res.status != 0 or res.x is None or not np.any(left):
            return res
        violation = np.where(left, A_rows @ res.x - b_rows, 0.0)
        worst = np.argsort(violation, kind="stable")[::-1][:batch]
        worst = worst[violation[worst] > 1e-12]
        if worst.size == 0:
            return res
        active = np.concatenate([active, worst])
        left[worst] = False
