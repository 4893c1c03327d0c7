"""Placement search: sampling, determinism across worker counts, stop rules, progress, cancel.

The search machinery is tested with small deterministic trial functions (module level so the
pool workers can unpickle them) and then with the real path-wise IK algorithms on a short
piece of the built-in assembly's relative path.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.pathwise.placement import PlacementSearch, SearchConfig
from twinfit_core.pathwise.problem import PathwiseConfig, PathwiseProblem, PathwiseResult
from twinfit_core.pathwise.region import PlacementRegion, part_centroid, sample_placement

REGION = PlacementRegion(center=(0.0, 0.0, 0.4), half_extent=(0.2, 0.1, 0.05))


def _result(success: bool, makespan: float, error: float) -> PathwiseResult:
    return PathwiseResult(success=success, reason="" if success else "unreachable layer 0",
                          failed_layer=None if success else 0, joint_path=np.zeros((3, 12)) if success else None,
                          static_poses=None, moving_poses=None,
                          metrics={"makespan_deg": makespan, "path_error_m": error} if success else {})


def fake_trial(algorithm, problem, placement, config, world):
    """Valid when the placement is in the +x half; metrics from the pose. ~5 ms of work."""
    time.sleep(0.005)
    x, y = placement.static_pose[0, 3], placement.static_pose[1, 3]
    return _result(bool(x > 0.0), 100.0 + 100.0 * y, 0.001 * (1.0 + x))


def slow_never_valid(algorithm, problem, placement, config, world):
    time.sleep(0.05)
    return _result(False, 0.0, 0.0)


def no_world(problem):
    return None


@pytest.fixture(scope="module")
def tiny_problem() -> PathwiseProblem:
    from twinfit_core.cell.config import default_cell_config

    path = np.stack([se3.make(np.eye(3), [0.0, 0.0, 0.01 * i]) for i in range(3)])
    return PathwiseProblem(relative_path=path, cell=default_cell_config(), left_grasp=np.eye(4),
                           right_grasp=np.eye(4), static_part=None, moving_part=None)


def _search(problem, trial=fake_trial, **kw) -> PlacementSearch:
    args = dict(algorithm="dual_cpw", pathwise=PathwiseConfig(), valid_target=5, time_budget_s=30.0, seed=3,
                workers=1, region=REGION)
    args.update(kw)
    return PlacementSearch(problem, SearchConfig(**args), trial_fn=trial, world_factory=no_world)


def test_region_samples_centroid_inside_box_and_tilt_limit():
    region = PlacementRegion(center=(0.1, -0.2, 0.5), half_extent=(0.05, 0.02, 0.0), max_tilt_rad=0.3,
                             yaw_range_rad=(0.0, 0.0))
    centroid = np.array([0.03, -0.01, 0.2])
    tilts = []
    for i in range(200):
        T = region.sample_pose(np.random.default_rng([1, i]), centroid)
        assert se3.is_rigid(T)
        c = se3.transform_points(T, centroid[None])[0]
        assert np.all(np.abs(c - region.center) <= np.array(region.half_extent) + 1e-12)
        tilts.append(math.acos(np.clip(T[2, 2], -1, 1)))
    assert max(tilts) <= 0.3 + 1e-9
    assert max(tilts) > 0.2  # the cap is actually used


def test_single_arm_samples_the_moving_part_start(tiny_problem):
    p_single = sample_placement(tiny_problem, "single_cpw", REGION, seed=5, index=7)
    p_dual = sample_placement(tiny_problem, "dual_cpw", REGION, seed=5, index=7)
    q0 = tiny_problem.relative_path[0]
    # the same draw: for single arm it is B2's start pose, so static @ q0 == the dual-arm sample
    np.testing.assert_allclose(p_single.static_pose @ q0, p_dual.static_pose, atol=1e-12)
    again = sample_placement(tiny_problem, "dual_cpw", REGION, seed=5, index=7)
    np.testing.assert_array_equal(again.static_pose, p_dual.static_pose)
    assert not np.allclose(sample_placement(tiny_problem, "dual_cpw", REGION, 5, 8).static_pose,
                           p_dual.static_pose)


def _signature(result):
    return [(v.trial, v.result.metrics["makespan_deg"], v.result.metrics["path_error_m"])
            for v in result.placements]


def test_determinism_across_worker_counts_and_stop_at_target(tiny_problem):
    one = _search(tiny_problem, workers=1).run()
    two = _search(tiny_problem, workers=2).run()
    assert one.stopped_reason == two.stopped_reason == "target"
    assert one.valid == two.valid == 5
    assert one.trials == two.trials
    assert _signature(one) == _signature(two)
    # exactly the first 5 valid trial indices; the last trial counted is the 5th valid one
    assert max(v.trial for v in one.placements) == one.trials - 1
    assert one.success_rate == pytest.approx(5 / one.trials)
    # best first by the objective (minmax -> path error), and a makespan ranking differs
    errors = [v.result.metrics["path_error_m"] for v in one.placements]
    assert errors == sorted(errors)
    mk = _search(tiny_problem, objective="makespan").run()
    spans = [v.result.metrics["makespan_deg"] for v in mk.placements]
    assert spans == sorted(spans)
    assert sorted(v.trial for v in mk.placements) == sorted(v.trial for v in one.placements)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_search_continued_from_its_next_trial_is_the_longer_search(tiny_problem, workers):
    """3 valid, then 4 more from the next trial on, joined: the same trials, valid placements and
    ranking as one search for 7 (what the planner does when no valid placement is executable)."""
    whole = _search(tiny_problem, valid_target=7, workers=workers).run()
    first = _search(tiny_problem, valid_target=3, workers=workers).run()
    later = _search(tiny_problem, valid_target=4, first_trial=first.trials, workers=workers).run()
    assert min(v.trial for v in later.placements) >= first.trials  # it did not run trial 0.. again
    joined = first.followed_by(later, "minmax")
    assert joined.trials == whole.trials and joined.valid == whole.valid == 7
    assert _signature(joined) == _signature(whole)
    assert joined.failures == whole.failures and joined.success_rate == pytest.approx(whole.success_rate)
    assert joined.stopped_reason == "target"
    with pytest.raises(InputError, match="first_trial"):
        SearchConfig(algorithm="dual_cpw", pathwise=PathwiseConfig(), first_trial=-1)
    with pytest.raises(InputError, match="must exceed first_trial"):
        SearchConfig(algorithm="dual_cpw", pathwise=PathwiseConfig(), first_trial=20, max_trials=20)


def test_max_trials_and_another_seed(tiny_problem):
    r = _search(tiny_problem, valid_target=1000, max_trials=20).run()
    assert r.stopped_reason == "max_trials" and r.trials == 20
    assert 0 < r.valid < 20
    r2 = _search(tiny_problem, valid_target=1000, max_trials=20, seed=4, workers=2).run()
    assert r2.trials == 20 and [v.trial for v in r2.placements] != [v.trial for v in r.placements]


def test_time_budget_gives_partial_results(tiny_problem):
    for workers, budget in ((1, 0.6), (2, 3.0)):  # the pool's budget includes its start-up
        t0 = time.monotonic()
        r = _search(tiny_problem, trial=slow_never_valid, time_budget_s=budget, workers=workers).run()
        wall = time.monotonic() - t0
        assert r.stopped_reason == "budget"
        assert r.valid == 0 and r.trials >= 1 and r.success_rate == 0.0
        assert r.failures == {"unreachable": r.trials}
        # the budget plus at most one trial (0.05 s) and some slack; the pool is not waited for
        assert wall < budget + 0.5


def test_cancel_and_progress(tiny_problem):
    calls = []
    stops = iter(range(10**6))

    def should_stop():
        return next(stops) >= 30

    r = _search(tiny_problem, trial=slow_never_valid, valid_target=1).run(progress=calls.append,
                                                                          should_stop=should_stop)
    assert r.stopped_reason == "cancelled"
    assert 1 <= r.trials <= 31
    assert len(calls) >= 2
    trials = [c["trials"] for c in calls]
    assert trials == sorted(trials) and trials[-1] == r.trials
    assert all({"trials", "valid", "best_makespan_deg", "elapsed_s"} <= set(c) for c in calls)
    elapsed = [c["elapsed_s"] for c in calls]
    assert elapsed == sorted(elapsed)


def test_progress_in_pool_reports_best_makespan(tiny_problem):
    calls = []
    r = _search(tiny_problem, workers=2, valid_target=8).run(progress=calls.append)
    assert r.valid == 8
    assert calls[-1]["valid"] >= 8
    # the reported set is a subset of what completed, so the live best can only be better
    assert calls[-1]["best_makespan_deg"] <= min(v.result.metrics["makespan_deg"] for v in r.placements)
    assert [c["trials"] for c in calls] == sorted(c["trials"] for c in calls)


def test_part_centroid():
    V = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 2]])
    np.testing.assert_allclose(part_centroid((V, np.zeros((1, 3), int))), [0.5, 0.5, 0.5])
    assert part_centroid(None) is None


# --------------------------------------------------------------------------- the real algorithms


@pytest.fixture(scope="module")
def box_problem() -> PathwiseProblem:
    """Two 4 cm cubes, B2 turned over B1 and lowered 7 cm while turning 0.5 rad (12 poses)."""
    import trimesh
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.grasps import default_grasp

    box = trimesh.creation.box((0.04, 0.04, 0.04))
    V, F = np.asarray(box.vertices), np.asarray(box.faces, dtype=np.int64)
    n = 12
    path = np.stack([se3.make(se3.rot_x(np.pi) @ se3.rot_z(0.5 * i / (n - 1)), [0.0, 0.0, 0.12 - 0.07 * i / (n - 1)])
                     for i in range(n)])
    grasp = default_grasp(V)
    return PathwiseProblem(relative_path=path, cell=default_cell_config(), left_grasp=grasp, right_grasp=grasp,
                           static_part=(V, F), moving_part=(V, F))


def _realized_relative_path(problem: PathwiseProblem, joint_path: np.ndarray) -> np.ndarray:
    from twinfit_core.kinematics import fk

    cell = problem.cell
    tool = cell.tool.tool0_tcp
    p1 = cell.left.base_pose @ fk(joint_path[:, :6], tool=tool) @ problem.left_grasp
    p2 = cell.right.base_pose @ fk(joint_path[:, 6:], tool=tool) @ problem.right_grasp
    return se3.inverse(p1) @ p2


@pytest.mark.parametrize("algorithm", ["single_cpw", "dual_cpw", "gpw"])
def test_real_algorithms_are_deterministic_across_workers(box_problem, algorithm):
    from twinfit_core.kinematics import fk

    def run(workers):
        cfg = SearchConfig(algorithm=algorithm, pathwise=PathwiseConfig(), valid_target=3, time_budget_s=60.0,
                           seed=11, workers=workers)
        return PlacementSearch(box_problem, cfg).run()

    one, two = run(1), run(2)
    assert one.stopped_reason == two.stopped_reason == "target"
    assert [v.trial for v in one.placements] == [v.trial for v in two.placements]
    assert one.trials == two.trials and one.failures == two.failures
    for a, b in zip(one.placements, two.placements, strict=True):
        assert a.result.metrics["makespan_deg"] == b.result.metrics["makespan_deg"]
        assert a.result.metrics["path_error_m"] == b.result.metrics["path_error_m"]
        np.testing.assert_array_equal(a.result.joint_path, b.result.joint_path)
    for v in one.placements:
        # the joint path really realizes the relative path at this placement (FK, independent of the solver)
        q = _realized_relative_path(box_problem, v.result.joint_path)
        np.testing.assert_allclose(q, box_problem.relative_path, atol=1e-6)
        p1_0 = box_problem.cell.left.base_pose @ fk(v.result.joint_path[0, :6], tool=box_problem.cell.tool.tool0_tcp)
        np.testing.assert_allclose(p1_0 @ box_problem.left_grasp, v.placement.static_pose, atol=1e-6)
    # every failed trial is counted under one kind of reason
    assert sum(one.failures.values()) == one.trials - one.valid


def broken_world(problem):
    raise RuntimeError("no world here")


def test_cancel_in_pool_and_a_failing_worker(tiny_problem):
    t0 = time.monotonic()
    r = _search(tiny_problem, trial=slow_never_valid, workers=2, valid_target=1).run(
        should_stop=lambda: time.monotonic() - t0 > 1.5)
    assert r.stopped_reason == "cancelled" and r.valid == 0
    assert time.monotonic() - t0 < 2.5
    search = PlacementSearch(tiny_problem, SearchConfig(algorithm="gpw", pathwise=PathwiseConfig(), workers=2,
                                                        region=REGION), trial_fn=fake_trial,
                             world_factory=broken_world)
    with pytest.raises(TwinfitError, match="worker"):
        search.run()


def test_a_cap_about_another_axis_turns_the_chosen_part_axis():
    axis, world = np.array([1.0, 2.0, -0.5]), np.array([1.0, 0.0, 0.0])
    region = PlacementRegion(center=(0.0, 0.0, 0.4), half_extent=(0.1, 0.1, 0.1), max_tilt_rad=0.5,
                             part_axis=tuple(axis), world_axis=tuple(world))
    unit = axis / np.linalg.norm(axis)
    angles = []
    for i in range(300):
        T = region.sample_pose(np.random.default_rng([2, i]))
        assert se3.is_rigid(T)
        angles.append(math.acos(np.clip((T[:3, :3] @ unit) @ world, -1.0, 1.0)))
    assert max(angles) <= 0.5 + 1e-9 and max(angles) > 0.4
    # the default axes give exactly the original sampler (same numbers for the same draw)
    plain = PlacementRegion(center=(0.0, 0.0, 0.4), half_extent=(0.1, 0.1, 0.1), max_tilt_rad=0.5)
    same = PlacementRegion(center=(0.0, 0.0, 0.4), half_extent=(0.1, 0.1, 0.1), max_tilt_rad=0.5,
                           part_axis=(0.0, 0.0, 2.0), world_axis=(0.0, 0.0, 1.0))
    np.testing.assert_array_equal(plain.sample_pose(np.random.default_rng(4)), same.sample_pose(np.random.default_rng(4)))
    euler = PlacementRegion(center=(0.0, 0.0, 0.4), half_extent=(0.1, 0.1, 0.1), rotations="euler")
    T = euler.sample_pose(np.random.default_rng(5))
    assert se3.is_rigid(T)
    np.testing.assert_array_equal(T, euler.sample_pose(np.random.default_rng(5)))
    from twinfit_core.errors import InputError

    for bad in (dict(part_axis=(0.0, 0.0, 0.0)), dict(world_axis=(1.0, float("nan"), 0.0)), dict(rotations="quat")):
        with pytest.raises(InputError):
            PlacementRegion(center=(0.0, 0.0, 0.4), half_extent=(0.1, 0.1, 0.1), **bad)


@pytest.mark.parametrize("algorithm", ["dual_cpw", "single_cpw"])
def test_the_toward_moving_arm_region_points_b2s_approach_at_the_right_arm(tiny_problem, algorithm):
    from twinfit_core.pathwise.region import default_region, toward_moving_arm_region

    region = toward_moving_arm_region(tiny_problem, algorithm, math.radians(40.0))
    assert region.center == default_region(tiny_problem).center
    path = tiny_problem.relative_path
    d = path[0, :3, 3] - path[-1, :3, 3]  # B2 arrives from -z of B1 (the path runs towards z = 0)
    d /= np.linalg.norm(d)
    right = tiny_problem.cell.right.base_pose[:3, 3] - tiny_problem.cell.left.base_pose[:3, 3]
    right /= np.linalg.norm(right)
    for i in range(100):
        p1 = sample_placement(tiny_problem, algorithm, region, 0, i).static_pose  # B1's world pose
        assert math.acos(np.clip((p1[:3, :3] @ d) @ right, -1.0, 1.0)) <= math.radians(40.0) + 1e-9


@pytest.mark.parametrize("algorithm", ["single_cpw", "dual_cpw", "gpw"])
def test_collision_failures_name_the_bodies(box_problem, algorithm):
    # parts sampled through the table top: the trials that fail by collision say which bodies touched
    low = PlacementRegion(center=(0.0, 0.0, 0.03), half_extent=(0.1, 0.15, 0.03))
    cfg = SearchConfig(algorithm=algorithm, pathwise=PathwiseConfig(), valid_target=50, time_budget_s=60.0,
                       seed=3, max_trials=12, region=low)
    r = PlacementSearch(box_problem, cfg).run()
    assert r.failures.get("collision", 0) > 0
    assert 0 < sum(r.collision_pairs.values()) <= r.failures["collision"]
    for pair in r.collision_pairs:
        a, b = pair.split("|")
        assert a and b and a <= b
    assert any("table" in pair for pair in r.collision_pairs)
