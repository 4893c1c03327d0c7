"""The exact check of post-processing measures the path it returns, every pose of it, and of the
raw path only a probe: on a long screw path (a generated screw, its thread in contact) it still
finds a deep pose put into it, and on a free one its verdict is the full check's."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from twinfit_core.exact_depth import EXACT_TOLERANCE_FRACTION
from twinfit_core.freeflying.budget import Deadline
from twinfit_core.freeflying.postprocess import PostprocessConfig, postprocess_path, reinterpolate
from twinfit_core.freeflying.postprocess.process import least_clearance, moving_radius

SCREW = "screw_c0.001_f500_s1"
WINDOW = 48  # poses of the screw's path, all along its thread


class CountingEngine:
    """The engine, counting the poses its exact depths are asked for (each pose's bytes)."""

    def __init__(self, engine: Any) -> None:
        self._engine = engine
        self.asked: list[bytes] = []
        self.distances = 0

    def penetration_exact(self, q: Any, depth: str | None = None) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1, 4, 4)
        self.asked += [p.tobytes() for p in q]
        return self._engine.penetration_exact(q, depth)

    def distance_exact(self, q: Any) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1, 4, 4)
        self.distances += len(q)
        return self._engine.distance_exact(q)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._engine, name)


@pytest.fixture(scope="module")
def screw():
    from twinfit_core.freeflying.generated import generated_assembly
    from twinfit_core.freeflying.geometry.engine import TightFitEngine
    from twinfit_core.freeflying.search.context import sliding_context

    inst = generated_assembly(SCREW)
    engine = TightFitEngine(inst.assembly.static, inst.assembly.moving)
    ctx = sliding_context(engine, np.random.default_rng(0))
    L = float(engine.scale)
    max_t = 0.005 * L
    config = PostprocessConfig(max_step_translation=max_t, max_step_rotation=max_t / ctx.frame.rho,
                               exact_tolerance=EXACT_TOLERANCE_FRACTION * L, clearance_floor=ctx.threshold,
                               greedy_shortcut=False, shortcut_attempts=0, smooth_iterations=0, retract_rounds=0)
    dense = reinterpolate(inst.path, config.max_step_translation, config.max_step_rotation)
    mid = len(dense) // 2
    window = dense[mid:mid + WINDOW]
    assert float(np.max(engine.penetration_exact(window))) <= config.exact_tolerance  # the known path is free
    assert float(np.min(ctx.signed_distance(window))) < 0.01 * L  # and in contact along the thread
    return engine, ctx, config, window


def _deep(window: np.ndarray, k: int, L: float) -> np.ndarray:
    """Pose ``k`` of the window moved sideways (across the screw's axis) by 0.01 L: into the thread."""
    axis = window[-1, :3, 3] - window[0, :3, 3]
    side = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 * np.linalg.norm(axis) else [0.0, 1.0, 0.0])
    out = window[k].copy()
    out[:3, 3] += 0.01 * L * side / np.linalg.norm(side)
    return out


def test_the_check_finds_a_deep_pose_put_into_a_long_screw_path(screw) -> None:
    engine, ctx, config, window = screw
    path = window.copy()
    k = WINDOW // 2
    path[k] = _deep(window, k, float(engine.scale))
    deep = float(engine.penetration_exact(path[k:k + 1])[0])
    assert deep > config.exact_tolerance  # deliberately too deep
    result = postprocess_path(engine, path, config, context=ctx, clearance=False, deadline=Deadline.after(600.0))
    assert result.checked and not result.ok and result.stats["exact_check"] == "failed"
    full = engine.penetration_exact(result.path)  # the full check of every pose it returned
    assert result.stats["max_penetration"] == pytest.approx(float(full[1:].max()), abs=1e-15)
    assert result.stats["max_penetration"] >= deep
    assert any(np.array_equal(q, path[k]) for q in result.path)  # the deep pose itself was judged


def test_the_check_agrees_with_the_full_check_on_a_free_screw_path(screw) -> None:
    engine, ctx, config, window = screw
    counting = CountingEngine(engine)
    result = postprocess_path(counting, window, config, context=ctx, deadline=Deadline.after(600.0))
    full = engine.penetration_exact(result.path)
    assert result.ok and result.checked, result.message
    np.testing.assert_array_equal(result.path, reinterpolate(window, config.max_step_translation,
                                                             config.max_step_rotation))
    assert float(full.max()) <= result.stats["allowed_penetration"]
    assert result.stats["max_penetration"] == pytest.approx(max(float(full[1:].max()), float(full[0])), abs=1e-15)
    assert result.stats["checked_poses"] == len(result.path)
    # every pose measured, none twice (the probe of the raw path is part of the same poses here)
    assert set(counting.asked) == {q.tobytes() for q in result.path}
    assert len(counting.asked) == len(set(counting.asked))


def test_the_raw_path_is_only_probed_when_the_shortcuts_replace_it(screw) -> None:
    """Without the raw path's check (``check_raw`` False, as where the time left does not allow
    both checks) its poses the result no longer has are measured only by the probe; the result
    is the same path, its verdict the same, as with the raw path checked in full first."""
    from dataclasses import replace

    engine, ctx, config, window = screw
    # the window as waypoints every few poses, so that the shortcuts have jumps to try
    waypoints = window[::4]
    shortcuts = replace(config, shortcut_attempts=40)
    counting = CountingEngine(engine)
    probed = postprocess_path(counting, waypoints, replace(shortcuts, check_raw=False), context=ctx,
                              clearance=False, deadline=Deadline.after(600.0))
    raw = reinterpolate(waypoints, config.max_step_translation, config.max_step_rotation)
    assert probed.checked and probed.stats["raw_poses"] == len(raw)
    result_poses = {q.tobytes() for q in probed.path}
    others = {q.tobytes() for q in raw} - result_poses
    assert len(others) > 8  # the shortcuts replaced the raw path (more of it than the probe)
    assert len(set(counting.asked) & others) <= 8  # the probe at most
    assert set(counting.asked) >= result_poses
    assert probed.stats["raw_checked_poses"] < len(raw)
    full = postprocess_path(engine, waypoints, replace(shortcuts, check_raw=True), context=ctx, clearance=False,
                            deadline=Deadline.after(600.0))
    assert full.stats["raw_checked_poses"] == full.stats["raw_poses"] == len(raw)
    assert full.stats["max_penetration_before"] == pytest.approx(float(engine.penetration_exact(raw).max()),
                                                                 abs=1e-15)
    assert np.array_equal(full.path, probed.path) and full.ok == probed.ok
    assert full.stats["max_penetration"] == probed.stats["max_penetration"]


def test_the_least_clearance_is_the_full_minimum_with_fewer_distances(screw) -> None:
    """Along the thread and then away from it (the screw's last pose, lifted a part's size and on):
    the least of the values is the least exact distance over every pose, the poses far from
    contact mostly bounded by a measured neighbour instead of measured."""
    engine, _, config, window = screw
    axis = window[-1, :3, 3] - window[0, :3, 3]
    away = np.stack([window[-1].copy() for _ in range(40)])
    L = float(engine.scale)
    away[:, :3, 3] += (L + 0.005 * L * np.arange(1, 41))[:, None] * axis / np.linalg.norm(axis)
    poses = np.concatenate([window[-8:], away])
    full = engine.distance_exact(poses)
    counting = CountingEngine(engine)
    dist = least_clearance(counting, poses, np.zeros(len(poses)), moving_radius(engine))
    assert float(np.min(dist)) == float(np.min(full))
    assert np.all(dist <= full + 1e-12)  # bounds from below where not measured
    assert counting.distances < len(poses) - 10
    # a penetrating pose sets the least signed distance: no distance is needed
    counting.distances = 0
    pen = np.zeros(len(poses))
    pen[3] = 1e-4
    assert np.all(least_clearance(counting, poses, pen, moving_radius(engine)) == 0.0) and counting.distances == 0
