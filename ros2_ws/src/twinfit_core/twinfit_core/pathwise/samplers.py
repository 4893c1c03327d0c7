"""Samplers (descartes_light's "sampler" role): the IK solutions of every waypoint, in one batch.

The nodes of a layer are the 8 closed-form IK branches of the arm (``kinematics.ik``, angles in
``[-pi, pi]``) that are valid and have an in-limit representation (:func:`has_representation`, the
cheap form of "some ``expand_representations`` entry is valid").
Joint distances between nodes are taken on the circle (``wrapped_difference``), so a layer does not
need one node per ``+-2 pi`` representation: after a path is chosen, :func:`assign_representations`
unwraps it and shifts each joint by the multiple of 2 pi that keeps the whole trajectory inside the
limits with the largest margin (exact for the chosen branch sequence; the DP itself does not reroute
around a joint that would have to wind beyond its range -- such a path fails with "joint limit").

Frames: ``part world pose = T_world_base @ fk(q) @ T_tool0_tcp @ grasp`` with ``grasp`` the pose of
the part in the TCP frame, so the IK target of a part pose ``P`` is
``inv(T_world_base) @ P @ inv(grasp)`` (a TCP pose in the arm's base frame). ``fk``/``ik`` use the
cell's kinematics (``cell.kinematics.params``: the UR5e by default).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.cell.config import CellConfig
from twinfit_core.kinematics import JointLimits, fk, ik

TWO_PI = 2.0 * math.pi
ARM_INDEX = {"left": 0, "right": 1}


def arm_limits(cell: CellConfig) -> JointLimits:
    """Joint limits of one arm of the cell (both arms share them)."""
    lim = cell.limits
    return JointLimits(lower=np.asarray(lim.lower), upper=np.asarray(lim.upper),
                       velocity=np.asarray(lim.velocity), acceleration=np.asarray(lim.acceleration))


def velocity_limits(cell: CellConfig) -> np.ndarray:
    """(12,) joint velocity limits [left | right] (rad/s)."""
    v = np.asarray(cell.limits.velocity, dtype=float)
    return np.concatenate([v, v])


def wrap_angles(a: np.ndarray) -> np.ndarray:
    """Angles to ``(-pi, pi]``."""
    return np.pi - np.remainder(np.pi - np.asarray(a, dtype=float), TWO_PI)


def wrapped_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``b - a`` per joint on the circle, in ``(-pi, pi]`` (broadcast)."""
    d = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    # fast path for angles within 3 pi of each other (IK output is in [-pi, pi]): one shift suffices
    d = np.where(d > np.pi, d - TWO_PI, d)
    d = np.where(d <= -np.pi, d + TWO_PI, d)
    if np.any(np.abs(d) > np.pi):
        return wrap_angles(d)
    return d


_LAST_FRAMES: list[tuple[CellConfig, dict[str, Any]]] = []
"""The most recent cell and its frames: an identity check is much cheaper than hashing the config
(GPW-IK asks for the frames of the same cell thousands of times per placement)."""


def _frames(cell: CellConfig) -> dict[str, Any]:
    """Base poses, their inverses, the tool and the DH parameters of a cell (memoized: ``CellConfig``
    is frozen)."""
    if _LAST_FRAMES and _LAST_FRAMES[0][0] is cell:
        return _LAST_FRAMES[0][1]
    try:
        frames = _cached_frames(cell)
    except TypeError:  # an unhashable field: compute without the cache
        return _compute_frames(cell)
    _LAST_FRAMES[:] = [(cell, frames)]
    return frames


def _compute_frames(cell: CellConfig) -> dict[str, Any]:
    out: dict[str, Any] = {"tool": cell.tool.tool0_tcp, "params": cell.kinematics.params}
    for arm in ARM_INDEX:
        base = cell.arm(arm).base_pose
        out[arm] = base
        out[arm + "_inv"] = se3.inverse(base)
    lim = arm_limits(cell)
    out["wide"] = np.array(bool(np.all(lim.upper - lim.lower >= TWO_PI)))
    return out


_cached_frames = functools.lru_cache(maxsize=32)(_compute_frames)


@functools.lru_cache(maxsize=64)
def _inverse_grasp(grasp_bytes: bytes) -> np.ndarray:
    return se3.inverse(np.frombuffer(grasp_bytes, dtype=float).reshape(4, 4))


def tcp_targets(cell: CellConfig, arm: str, part_poses: np.ndarray, grasp: np.ndarray) -> np.ndarray:
    """TCP poses in the arm's base frame that put the held part at ``part_poses (..., 4, 4)`` (world)."""
    inv_grasp = _inverse_grasp(np.ascontiguousarray(grasp, dtype=float).tobytes())
    return _frames(cell)[arm + "_inv"] @ np.asarray(part_poses, dtype=float) @ inv_grasp


def part_poses(cell: CellConfig, arm: str, q: np.ndarray, grasp: np.ndarray) -> np.ndarray:
    """World poses of the part held by ``arm`` at joint configurations ``q (..., 6)``."""
    f = _frames(cell)
    return f[arm] @ fk(np.asarray(q, dtype=float), f["params"], f["tool"]) @ np.asarray(grasp, dtype=float)


def has_representation(q: np.ndarray, limits: JointLimits) -> np.ndarray:
    """``(...)`` True where every joint of ``q (..., 6)`` has an in-limit value ``q + 2 pi k``
    (the same test as "some entry of ``expand_representations`` is valid", without the 64 copies)."""
    lo, hi = np.asarray(limits.lower), np.asarray(limits.upper)
    r0 = lo + np.remainder(np.asarray(q, dtype=float) - lo, TWO_PI)
    return np.all(r0 <= hi + 1e-12, axis=-1)


def sample_ik(cell: CellConfig, requests: Sequence[tuple[str, np.ndarray, np.ndarray]],
              singular_q6: np.ndarray | float = 0.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """IK of several pose batches in ONE vectorized call.

    ``requests``: ``(arm, part_poses (M_k, 4, 4), grasp)``; returns per request
    ``(solutions (M_k, 8, 6), valid (M_k, 8))`` where valid also requires an in-limit representation
    (always true when every joint range is at least 2 pi, as on the UR5e).
    """
    f = _frames(cell)
    targets = [tcp_targets(cell, arm, np.asarray(p, dtype=float).reshape(-1, 4, 4), g) for arm, p, g in requests]
    sizes = [t.shape[0] for t in targets]
    allt = np.concatenate(targets, axis=0) if len(targets) > 1 else targets[0]
    sol, valid = ik(allt, f["params"], f["tool"], singular_q6=singular_q6)
    if sol.shape[0] and not bool(f["wide"]):
        valid = valid & has_representation(sol, arm_limits(cell))
    out = []
    start = 0
    for n in sizes:
        out.append((sol[start:start + n], valid[start:start + n]))
        start += n
    return out


def unwrap_path(path: np.ndarray) -> np.ndarray:
    """Continuous joint trajectory through ``path (L, 6)`` taking every step on the circle."""
    path = np.asarray(path, dtype=float)
    if path.shape[0] < 2:
        return path.copy()
    steps = wrapped_difference(path[:-1], path[1:])
    return path[0] + np.concatenate([np.zeros((1, path.shape[1])), np.cumsum(steps, axis=0)], axis=0)


def assign_representations(path: np.ndarray, limits: JointLimits) -> tuple[np.ndarray | None, int | None]:
    """Unwrap ``path (L, 6)`` and shift each joint by ``2 pi k`` into the limits (largest margin).

    Returns ``(path_in_limits, None)`` or ``(None, k)`` with ``k`` the first layer such that no shift
    keeps layers ``0..k`` inside the limits.
    """
    u = unwrap_path(path)
    lo, hi = np.asarray(limits.lower), np.asarray(limits.upper)
    ks = np.arange(-3, 4)
    umin, umax = u.min(axis=0), u.max(axis=0)
    margin = np.minimum(umin[None, :] + TWO_PI * ks[:, None] - lo, hi - umax[None, :] - TWO_PI * ks[:, None])
    best = np.argmax(margin, axis=0)  # per joint
    shifted = u + TWO_PI * ks[best][None, :]
    tol = 1e-9
    if np.all(margin[best, np.arange(u.shape[1])] >= -tol):
        return shifted, None
    # first layer at which no shift keeps the path so far inside the limits (per joint prefix ranges)
    run_min = np.minimum.accumulate(u, axis=0)
    run_max = np.maximum.accumulate(u, axis=0)
    k_lo = np.ceil((lo - run_min - tol) / TWO_PI)
    k_hi = np.floor((hi - run_max + tol) / TWO_PI)
    infeasible = np.any(k_lo > k_hi, axis=1)
    return None, int(np.argmax(infeasible))
