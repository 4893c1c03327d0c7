"""The end of an operation, after the assembly motion: R2's release and retreat, R1's put-down.

R2 opens to its release opening (the part's width plus a clearance, :func:`twinfit_core.grasps.release_opening`)
and retreats along the first free direction of its fingers whose straight TCP line is collision-free
(:data:`twinfit_core.grasps.RETREAT_DIRECTIONS`, each as far as its fingers need to clear the
assembled pair, :func:`twinfit_core.grasps.retreat_distance`, at least the operation's
``retreat_distance_m``: :func:`retreat_motion`). R1 then carries the pair to a put-down pose chosen
for the pair's size (:func:`put_down_candidates`): the pair's lowest point ``clearance`` above the
table, its footprint over the table on R1's side, reachable by IK, free in the collision world with
R2 at home; R1's home is the first candidate where the pair hangs clear of the table there. R2
returns home (:func:`put_down_and_return`). **R1 ends at the put-down pose, still holding the
pair**: an operator, or the cell's next step, takes it from there.

:class:`OperationEnd` carries what the operation needs of the parts for this, computed once per
problem (``twinfit_core.pipeline.operation_end``): a placement changes only how R1 gets to a pose,
so the candidates are ranked per plan by joint distance (:meth:`OperationEnd.put_down_order`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.cell.config import arm_params, tcp_poses
from twinfit_core.errors import TwinfitError
from twinfit_core.execution.path_timing import PathTiming, TimingConfig, parameterize_path
from twinfit_core.execution.routes import EdgeChecker, require_collision_free
from twinfit_core.execution.timing import Limits
from twinfit_core.kinematics.ur5e import JointLimits, closest_representation, fk, ik, within_limits

PUT_DOWN_CLEARANCE_M = 0.05
"""Default: the assembled pair's lowest point this far (m) above the table at the put-down pose."""
#: footprint centres of the pair tried at the put-down (m): along the line from R1's base towards
#: R2's, and to either side of it
PUT_DOWN_REACH_M = (0.3, 0.45)
PUT_DOWN_SIDE_M = (0.0, 0.25, -0.25)
#: R1's tool axis at the put-down (world frame): down, horizontal, and down at 45 degrees ...
PUT_DOWN_AXES = ((0.0, 0.0, -1.0), (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0),
                 (1.0, 0.0, -1.0), (-1.0, 0.0, -1.0), (0.0, 1.0, -1.0), (0.0, -1.0, -1.0))
#: ... each turned about itself by these angles (rad)
PUT_DOWN_SPINS = (0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi)
PUT_DOWN_SCREEN = 24
PUT_DOWN_TRIES = 3
"""Per plan, the :data:`PUT_DOWN_SCREEN` nearest put-down poses are checked with R2 at the end of its
retreat, and the ways to at most :data:`PUT_DOWN_TRIES` of the free ones (nearest first) are tried
before the operation is refused."""


@dataclass(frozen=True)
class RetreatMove:
    """One straight retreat of R2's TCP: ``direction`` (unit, its TCP frame) over ``distance_m``."""

    label: str
    direction: tuple[float, float, float]
    distance_m: float


@dataclass(frozen=True)
class OperationEnd:
    """What the operation's end needs of the parts (see the module doc).

    ``collision_free``: checks the world after the release (R1 holding the assembled pair, R2 open
    at ``release_opening_m`` and empty). ``release_position``: R2's knuckle angle (rad) for that
    opening, sent instead of the plan's "open" (None: the plan's own). ``retreats``: R2's retreat
    moves in the order tried (empty: ``retreat_distance_m`` back along its tool z). ``put_down``:
    R1's put-down configurations (K, 6), each free with R2 at home; ``home_first``: the first is R1's
    home (tried first), the others are ranked per plan by joint distance. ``no_put_down``: why there
    is none ('' when there are); ``clearance_m``: the pair's least height above the table there.
    ``world``: the world behind ``collision_free``, where known."""

    collision_free: EdgeChecker
    release_opening_m: float | None = None
    release_position: float | None = None
    retreats: tuple[RetreatMove, ...] = ()
    put_down: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    home_first: bool = False
    no_put_down: str = ""
    clearance_m: float = PUT_DOWN_CLEARANCE_M
    world: Any = None  # the collision world behind ``collision_free`` (a CellCollisionWorld), if known

    def put_down_order(self, q_left: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
        """The put-down configurations (K, 6) in the order tried from R1 at ``q_left`` (6,): R1's home
        first when it is one, then by the largest joint move (the one that times a synchronized
        point-to-point move), each in the representation nearest ``q_left`` within ``lower``/``upper``."""
        if not len(self.put_down):
            return self.put_down
        limits = JointLimits(lower=np.asarray(lower, dtype=float), upper=np.asarray(upper, dtype=float),
                             velocity=np.ones(6), acceleration=np.ones(6))
        q = closest_representation(self.put_down, np.asarray(q_left, dtype=float)[None, :], limits)
        cost = np.max(np.abs(q - q_left), axis=1) + 1e-3 * np.linalg.norm(q - q_left, axis=1)
        order = np.argsort(cost, kind="stable")
        if self.home_first:
            order = np.concatenate([[0], order[order != 0]])
        return q[order]


def pair_bottom(cell: Any, q_left: np.ndarray, pair_tcp: np.ndarray) -> np.ndarray:
    """World z (m) of the assembled pair's lowest point (``pair_tcp``: its vertices in R1's TCP frame)
    with R1 at ``q_left`` (K, 6) -> (K,)."""
    T = tcp_poses(cell, "left", q_left)
    return np.min(np.einsum("kj,pj->kp", T[:, 2, :3], pair_tcp) + T[:, 2, 3:4], axis=1)


def _rotations() -> np.ndarray:
    """R1's TCP orientations tried at the put-down (world frame), (R, 3, 3)."""
    out = []
    for axis in PUT_DOWN_AXES:
        z = np.asarray(axis, dtype=float)
        z /= np.linalg.norm(z)
        helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        for spin in PUT_DOWN_SPINS:
            c, s = np.cos(spin), np.sin(spin)
            out.append(np.column_stack([c * x + s * y, -s * x + c * y, z]))
    return np.array(out)


def put_down_candidates(cell: Any, check: Callable[[np.ndarray], np.ndarray], pair_tcp: np.ndarray, home: np.ndarray,
                        clearance_m: float = PUT_DOWN_CLEARANCE_M) -> tuple[np.ndarray, bool, str]:
    """R1's put-down configurations for the assembled pair: ``(q (K, 6), home_first, why_none)``.

    ``pair_tcp``: the pair's vertices (M, 3) in R1's TCP frame; ``check(q (N, 12)) -> (N,) bool``
    (True = colliding): the world after the release; ``home``: the operation's 12-joint home (R2
    stands there; R1's is the first candidate when the pair's lowest point is ``clearance_m`` above
    the table there and it is free). The others: R1's TCP turned as :data:`PUT_DOWN_AXES` x
    :data:`PUT_DOWN_SPINS`, lifted until the pair's lowest point is ``clearance_m`` above the table,
    the pair's footprint centred at :data:`PUT_DOWN_REACH_M` x :data:`PUT_DOWN_SIDE_M` from R1's
    base and wholly over the table; every IK solution within the joint limits (nearest home's
    representation) that is free with R2 at home."""
    pair = np.asarray(pair_tcp, dtype=float)
    home = np.asarray(home, dtype=float).reshape(12)
    limits = cell.limits.to_joint_limits()
    table_top = 0.0  # the table's top surface is world z = 0 (TableConfig)
    half = np.array([cell.table.size_x, cell.table.size_y]) / 2
    base = cell.left.base_pose
    toward = np.asarray(cell.right.base_xyz[:2], dtype=float) - base[:2, 3]
    toward = toward / np.linalg.norm(toward) if np.linalg.norm(toward) > 1e-9 else np.array([1.0, 0.0])
    side = np.array([-toward[1], toward[0]])
    poses = []
    for R in _rotations():
        pts = pair @ R.T  # the pair relative to the TCP, world axes
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        z = table_top + clearance_m - lo[2]
        for reach in PUT_DOWN_REACH_M:
            for off in PUT_DOWN_SIDE_M:
                centre = base[:2, 3] + reach * toward + off * side
                xy = centre - (lo[:2] + hi[:2]) / 2
                if np.any(xy + lo[:2] < -half) or np.any(xy + hi[:2] > half):
                    continue  # the pair would stick out beyond the table
                poses.append(se3.make(R, [xy[0], xy[1], z]))
    found = [home[:6][None]] if float(pair_bottom(cell, home[:6], pair)[0]) >= table_top + clearance_m - 1e-9 \
        else []
    home_candidate = bool(found)
    if poses:
        sols, valid = ik(se3.inverse(base) @ np.array(poses), arm_params(cell), tool=cell.tool.tool0_tcp)
        q = closest_representation(sols[valid], home[None, :6], limits)
        found.append(q[within_limits(q, limits)])
    q = np.vstack(found) if found else np.zeros((0, 6))
    if not len(q):
        return q, False, (f"no put-down pose for the assembled pair: R1 reaches none of {len(poses)} poses "
                          f"that keep it {clearance_m:.3f} m above the table over the table")
    free = ~np.asarray(check(np.hstack([q, np.repeat(home[None, 6:], len(q), axis=0)])), dtype=bool)
    home_first = home_candidate and bool(free[0])
    q = q[free]
    if not len(q):
        return q, False, (f"no put-down pose for the assembled pair: all {len(free)} configurations of R1 that "
                          f"keep it {clearance_m:.3f} m above the table collide (R2 at home)")
    return q, home_first, ""


def retreat_motion(path: np.ndarray, cell: Any, min_distance_m: float, steps_per_m: float, limits: Limits,
                   timing: TimingConfig | None, checker: EdgeChecker | None, moves: Sequence[RetreatMove],
                   notes: list[str]) -> tuple[np.ndarray, PathTiming]:
    """R2's retreat from the end of the assembly joint ``path`` (N, 12): the first of ``moves``
    (straight TCP lines, :func:`tcp_line`, at least ``min_distance_m``) whose timed trajectory is
    collision-free, else R2 back along its own assembly joint path (the way its gripper came in;
    without a cell, always that). Returns (joint path, timing)."""
    q_end = path[-1]
    if cell is None:
        retreat_path = _reverse_right(path, min_distance_m)
        notes.append("retreat: R2 back along its own assembly joint path (no cell config for IK)")
        rt = parameterize_path(retreat_path, limits, timing)
        require_collision_free("retreat", rt.trajectory, checker, notes)
        return retreat_path, rt
    refused = []
    for move in moves:
        distance = max(float(move.distance_m), min_distance_m)
        try:
            retreat_path = tcp_line(q_end, cell, np.asarray(move.direction), distance, steps_per_m,
                                    arms=("right",), label=move.label)
            rt = parameterize_path(retreat_path, limits, timing)
            require_collision_free("retreat", rt.trajectory, checker, notes)
        except TwinfitError as exc:
            refused.append(f"{move.label}: {exc}")
            continue
        if refused or len(moves) > 1:
            notes.append(f"retreat: R2 {distance:.3f} m {move.label}" + (f" ({'; '.join(refused)})" if refused else ""))
        return retreat_path, rt
    retreat_path = _reverse_right_tcp(path, cell, min_distance_m)
    rt = parameterize_path(retreat_path, limits, timing)
    require_collision_free("retreat", rt.trajectory, checker, notes)
    notes.append(f"retreat: R2 back along its own assembly joint path ({'; '.join(refused)})")
    return retreat_path, rt


def put_down_and_return(q_retreat: np.ndarray, home: np.ndarray, end: OperationEnd | None,
                        limits: tuple[np.ndarray, np.ndarray], checker: EdgeChecker | None, transfer,
                        notes: list[str]) -> list:
    """R1 carries the pair from the end of the retreat to its put-down pose (``put_down``, R2 waits)
    and R2 returns home (``return``, R1 stays): in that order, else R2 first, else both in one
    ``return``. The put-down poses (:meth:`OperationEnd.put_down_order`, screened and tried as
    :data:`PUT_DOWN_TRIES` says) are all tried these ways without a route search before the last
    way's seeded route search (:func:`transfer_route`) is tried pose by pose. Without the pair's put-down poses:
    R1's home. ``transfer(name, qa, qb, checker, notes, search_iterations)`` makes one phase
    (:func:`~twinfit_core.execution.routes.transfer_route`; ``search_iterations`` None = its default)."""
    if end is not None and end.no_put_down:
        raise TwinfitError(f"the put_down motion collides: {end.no_put_down}")
    if end is None or not len(end.put_down):
        targets, at_home = home[None, :6], np.ones(1, dtype=bool)
        if end is None:
            notes.append("put-down: R1's home (the pair's size is not known here)")
    else:
        # the nearest poses, those free with R2 where its retreat ended (screened at once)
        targets = end.put_down_order(q_retreat[:6], limits[0][:6], limits[1][:6])[:PUT_DOWN_SCREEN]
        at_home = (np.arange(len(targets)) == 0) & end.home_first
        q = np.hstack([targets, np.repeat(q_retreat[None, 6:], len(targets), axis=0)])
        free = np.asarray(checker(q, q), dtype=bool) if checker is not None else np.ones(len(targets), dtype=bool)
        targets, at_home = targets[free], at_home[free]
        if not len(targets):
            raise TwinfitError(f"the put_down motion collides: none of the {PUT_DOWN_SCREEN} nearest put-down poses "
                               f"of R1 is free with R2 at the end of its retreat")
    refused = []
    # every put-down pose by the ways without a route search first, then the searched way pose by pose
    attempts = [(k, way, False) for k in range(min(len(targets), PUT_DOWN_TRIES)) for way in range(3)]
    attempts += [(k, 2, True) for k in range(min(len(targets), PUT_DOWN_TRIES))]
    for k, way, search in attempts:
        target = targets[k]
        goal = np.concatenate([target, home[6:]])
        first, middle, second = (("put_down", np.concatenate([target, q_retreat[6:]]), "return"),
                                 ("return", np.concatenate([q_retreat[:6], home[6:]]), "put_down"),
                                 ("return", goal, None))[way]
        tried: list[str] = []
        try:  # the route search only for the last way, both arms at once
            phases = [transfer(first, q_retreat, middle, checker, tried, None if search else 0)]
            if second:
                phases.append(transfer(second, middle, goal, checker, tried, 0))
        except TwinfitError as exc:
            refused.append(str(exc))
            continue
        if end is not None and len(end.put_down):
            notes.append("put-down: R1 " + ("at its home" if at_home[k] else f"at its put-down pose {k + 1} of "
                                            f"{len(targets)} (joints {np.round(target, 3).tolist()})")
                         + f", the pair at least {end.clearance_m:.3f} m above the table"
                         + ("" if second == "return" else "; R2 returned home first" if second else
                            "; R2 returned home at the same time"))
        notes.extend(tried)
        return phases
    n = min(len(targets), PUT_DOWN_TRIES)
    poses = "R1's put-down pose" if n == 1 else f"any of the {n} nearest put-down poses of R1"
    raise TwinfitError(f"the put_down motion collides: no way to {poses} and R2's home is collision-free "
                       f"(first: {refused[0]})")


def tcp_line(q: np.ndarray, cell: Any, direction: np.ndarray, distance: float, steps_per_m: float,
             arms: tuple[str, ...], label: str = "") -> np.ndarray:
    """Joint path (K, 12) moving the TCPs of ``arms`` straight by ``distance`` (m) along ``direction``
    (a unit vector in each TCP's own frame at ``q``; the orientation stays) from ``q``; the other arm
    stands still. IK branch and representation follow ``q``. ``label`` names the direction in errors."""
    u = np.asarray(direction, dtype=float)
    u = u / np.linalg.norm(u)
    what = label or ("along its tool z" if np.allclose(u, [0.0, 0.0, 1.0]) else f"along {np.round(u, 3).tolist()}")
    n = max(int(np.ceil(abs(distance) * steps_per_m)), 2)
    tcp, params = cell.tool.tool0_tcp, arm_params(cell)
    out = np.repeat(q[None, :], n + 1, axis=0)
    for arm in arms:
        cols = slice(0, 6) if arm == "left" else slice(6, 12)
        q_arm = q[cols]
        T0 = fk(q_arm[None], params, tool=tcp)[0]
        offs = np.linspace(0.0, distance, n + 1)
        T = np.repeat(T0[None], n + 1, axis=0)
        T[:, :3, 3] = T0[:3, 3] + offs[:, None] * (T0[:3, :3] @ u)
        sols, valid = ik(T, params, tool=tcp)
        prev = q_arm
        for k in range(n + 1):
            cand = sols[k][valid[k]]
            if cand.shape[0] == 0:
                raise TwinfitError(f"the {arm} TCP cannot move {abs(distance):.3f} m {what} "
                                   f"(no IK at step {k})")
            cand = closest_representation(cand, prev[None, :])
            best = cand[int(np.argmin(np.max(np.abs(cand - prev), axis=1)))]
            if np.max(np.abs(best - prev)) > 0.2:
                raise TwinfitError(f"the {arm} TCP line {what} passes a singularity (joint jump at step {k})")
            out[k, cols] = best
            prev = best
    return out


def _reverse_right(path: np.ndarray, distance_rad: float) -> np.ndarray:
    """R2 back along its assembly joint path until it moved ``distance`` (rad, largest joint)."""
    q_end = path[-1]
    right = path[::-1, 6:]
    moved = np.max(np.abs(right - right[0]), axis=1)
    k = int(np.searchsorted(moved, distance_rad)) + 1
    k = min(max(k, 2), right.shape[0])
    out = np.repeat(q_end[None], k, axis=0)
    out[:, 6:] = right[:k]
    return out


def _reverse_right_tcp(path: np.ndarray, cell: Any, distance_m: float) -> np.ndarray:
    """R2 back along its assembly joint path (R1 still at the end) until its TCP is ``distance_m``
    from where it ended (or the whole path back)."""
    right = path[::-1, 6:]
    tcp = fk(right, arm_params(cell), tool=cell.tool.tool0_tcp)[:, :3, 3]
    moved = np.linalg.norm(tcp - tcp[0], axis=1)
    k = int(np.argmax(moved >= distance_m)) + 1 if np.any(moved >= distance_m) else right.shape[0]
    k = min(max(k, 2), right.shape[0])
    out = np.repeat(path[-1][None], k, axis=0)
    out[:, 6:] = right[:k]
    return out
