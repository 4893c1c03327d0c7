"""The executability check of the experiments: the limit check evaluated only where a limit can be
reached (the same numbers as the dense reference, on real plans), the checks in the search
processes under the one budget, and the record's executable count and rate."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from twinfit_core.execution import path_timing
from twinfit_core.execution.interpolation import controller_spline, dense_times
from twinfit_core.execution.limits import JointBounds, check_motion
from twinfit_core.execution.path_timing import TimingConfig, parameterize_path
from twinfit_core.execution.timing import (
    DenseCheck,
    TimedTrajectory,
    check_limits,
    check_limits_dense,
    ur5e_limits,
)
from twinfit_core.pathwise.placement import (
    PlacementSearch,
    SearchConfig,
    SearchResult,
    ValidPlacement,
    _TrialRunner,
)
from twinfit_core.pathwise.problem import PathwiseConfig, PathwiseProblem, PathwiseResult, Placement
from twinfit_core.pathwise.region import PlacementRegion

DATA = Path(__file__).resolve().parent / "data"
LIMITS = ur5e_limits()
MARGIN = TimingConfig().margin ** (1 / 3)


@pytest.fixture(scope="module")
def abc_plan() -> np.ndarray:
    """A real plan: dual CPW-IK's joint path (1,012 poses) of a valid placement of the published
    'abc' assembly along a planned relative path (the default cell)."""
    return np.load(DATA / "abc_dual_cpw_joint_path.npz")["joint_path"]


def _reference_exceeding(traj: TimedTrajectory, level: float) -> tuple[np.ndarray, np.ndarray]:
    """What the timing's speed lowering used before: every dense sample's need."""
    spline = traj.spline()
    tc = dense_times(spline, 500.0)
    _, vv, aa, jj = spline.evaluate(tc)
    need = np.maximum.reduce([np.max(np.abs(vv) / LIMITS.velocity, 1),
                              np.sqrt(np.max(np.abs(aa) / LIMITS.acceleration, 1)),
                              np.cbrt(np.max(np.abs(jj) / LIMITS.jerk, 1))]) / level
    bad = need > 1.0
    return tc[bad], need[bad]


class _DenseReference(DenseCheck):
    """The dense check with every sample evaluated (the code before the bounds)."""

    def __init__(self, trajectory, limits, rate_hz=500.0):  # noqa: D107
        self.trajectory = trajectory
        self.report = check_limits_dense(trajectory, limits, rate_hz)

    def exceeding(self, level):
        if self.trajectory.positions.shape[0] < 2:
            return np.zeros(0), np.zeros(0)
        return _reference_exceeding(self.trajectory, level)


def _loop_interval_min(n, lo, hi, f):
    factor = np.ones(n)
    for i0, i1, v in zip(lo, hi, f, strict=True):
        factor[i0:i1] = np.minimum(factor[i0:i1], v)
    return factor


def _trajectories(plan: np.ndarray) -> list[TimedTrajectory]:
    """Timed pieces of a real plan, and the same sped up so that limits are exceeded."""
    out = []
    for a, b in ((0, 60), (200, 420), (600, 1011)):
        tr = parameterize_path(plan[a:b + 1], LIMITS).trajectory
        out += [tr, tr.time_scaled(0.8), tr.time_scaled(0.5)]
    return out


def _assert_same_report(got, want):
    for name in ("velocity_ratio", "acceleration_ratio", "jerk_ratio", "worst_time_s"):
        assert getattr(got, name) == pytest.approx(getattr(want, name), abs=1e-12, rel=0), name
    assert got.samples == want.samples


def test_the_bounded_check_gives_the_dense_reports_on_a_real_plan(abc_plan):
    for tr in _trajectories(abc_plan):
        check = DenseCheck(tr, LIMITS)
        _assert_same_report(check.report, check_limits_dense(tr, LIMITS))
        _assert_same_report(check_limits(tr, LIMITS), check_limits_dense(tr, LIMITS))
        assert check.evaluated < check.times.shape[0]  # it did skip segments
        for level in (MARGIN, 1.0, 0.5):
            t_new, need_new = check.exceeding(level)
            t_old, need_old = _reference_exceeding(tr, level)
            np.testing.assert_allclose(t_new, t_old, atol=1e-12, rtol=0)
            np.testing.assert_allclose(need_new, need_old, atol=1e-12, rtol=0)


def test_segment_bounds_hold_every_sample_of_a_real_plan(abc_plan):
    for tr in _trajectories(abc_plan)[::3]:
        spline = tr.spline()
        bounds = spline.derivative_bounds()
        lo, hi = spline.position_bounds()
        t = np.linspace(spline.times[0], spline.times[-1], 40001)[:-1]  # every segment, many times
        k, tau = spline.segments_of(t)
        for got, bound in zip(spline.derivatives_at(k, tau), bounds, strict=True):
            assert np.all(np.abs(got) <= bound[k])
        q = spline.evaluate(t)[0]
        assert np.all(q <= hi[k]) and np.all(q >= lo[k])


def test_timing_of_a_real_plan_is_the_dense_references(abc_plan, monkeypatch):
    """parameterize_path with the bounded check and the vectorized speed lowering gives the
    trajectory it gave with every sample evaluated and one interval at a time."""
    path = abc_plan[:400]
    new = parameterize_path(path, LIMITS)
    monkeypatch.setattr(path_timing, "DenseCheck", _DenseReference)
    monkeypatch.setattr(path_timing, "_interval_min", _loop_interval_min)
    old = parameterize_path(path, LIMITS)
    for name in ("time", "positions", "velocities", "accelerations"):
        np.testing.assert_allclose(getattr(new.trajectory, name), getattr(old.trajectory, name), atol=1e-12, rtol=0)
    assert new.iterations == old.iterations and new.notes == old.notes
    _assert_same_report(new.report, old.report)


def test_interval_minimum_matches_the_loop():
    rng = np.random.default_rng(4)
    for _ in range(50):
        n, m = int(rng.integers(1, 300)), int(rng.integers(0, 80))
        lo = np.sort(rng.integers(0, n + 1, m))
        hi = np.sort(np.minimum(lo + rng.integers(0, 40, m), n)) if m else lo
        f = rng.uniform(0.2, 1.5, m)
        np.testing.assert_array_equal(path_timing._interval_min(n, lo, hi, f), _loop_interval_min(n, lo, hi, f))
    # unsorted ends fall back to the loop
    lo, hi, f = np.array([5, 2]), np.array([9, 4]), np.array([0.5, 0.7])
    np.testing.assert_array_equal(path_timing._interval_min(10, lo, hi, f), _loop_interval_min(10, lo, hi, f))


def test_non_finite_points_are_checked_like_the_reference():
    tr = TimedTrajectory(np.array([0.0, 0.1, 0.2]), np.zeros((3, 12)), np.zeros((3, 12)), np.zeros((3, 12)))
    tr.velocities[1, 3] = np.nan
    assert not check_limits(tr, LIMITS).ok and not check_limits_dense(tr, LIMITS).ok


def test_position_range_check_uses_the_bounds_only_to_skip():
    times = np.array([0.0, 0.5, 1.0])
    pos = np.zeros((3, 12))
    pos[1, 0] = 0.99
    vel = np.zeros((3, 12))
    vel[1, 0] = 2.0  # the quintic overshoots the range between the points
    tr = TimedTrajectory(times, pos, vel, np.zeros((3, 12)))
    bounds = JointBounds(np.full(12, -1.0), np.full(12, 1.0), LIMITS)
    check = check_motion(tr, bounds)
    assert check.position_excess_rad > 0 and check.position_joint == 0
    inside = TimedTrajectory(times, pos * 0.5, vel * 0.0, np.zeros((3, 12)))
    assert check_motion(inside, bounds).position_excess_rad == 0.0
    assert controller_spline(times, pos, vel).position_bounds()[1].shape == (2, 12)


# ------------------------------------------------------------------------ checks beside the search


def _valid(algorithm, problem, placement, config, world):
    return PathwiseResult(success=True, reason="", failed_layer=None, joint_path=np.full((3, 12), placement.static_pose[0, 3]),
                          static_poses=None, moving_poses=None, metrics={"makespan_deg": 1.0, "path_error_m": 1e-4})


def _slow_valid(algorithm, problem, placement, config, world):
    time.sleep(0.3)
    return _valid(algorithm, problem, placement, config, world)


def _refuse_west(problem):
    """A check that refuses placements in the -x half (joint paths of _valid carry x)."""
    def check(joint_path):
        x = float(joint_path[0, 0])
        return "" if x > 0 else f"the transfer motion collides (at t = {abs(x):.2f} s)"
    return check


_CALLS: list[int] = []


def _no_world(problem):
    return None


def _counting_check(problem):
    def check(joint_path):
        _CALLS.append(1)
        return ""
    return check


@pytest.fixture(scope="module")
def tiny_problem() -> PathwiseProblem:
    from twinfit_core import se3
    from twinfit_core.cell.config import default_cell_config

    path = np.stack([se3.make(np.eye(3), [0.0, 0.0, 0.01 * i]) for i in range(3)])
    return PathwiseProblem(relative_path=path, cell=default_cell_config(), left_grasp=np.eye(4),
                           right_grasp=np.eye(4), static_part=None, moving_part=None)


REGION = PlacementRegion(center=(0.0, 0.0, 0.4), half_extent=(0.2, 0.1, 0.05))


def _search(problem, trial, check, **kw):
    args = dict(algorithm="dual_cpw", pathwise=PathwiseConfig(), valid_target=6, time_budget_s=30.0, seed=3,
                workers=1, region=REGION)
    args.update(kw)
    return PlacementSearch(problem, SearchConfig(**args), trial_fn=trial, world_factory=_no_world,
                           check_factory=check)


@pytest.mark.parametrize("workers", [1, 2])
def test_each_valid_placement_carries_its_verdict(tiny_problem, workers):
    r = _search(tiny_problem, _valid, _refuse_west, workers=workers).run()
    assert r.valid == 6 and r.checked == 6 and r.not_checked == 0
    for v in r.placements:
        assert v.executable == (v.placement.static_pose[0, 3] > 0)
        assert (v.verdict == "") == v.executable and v.check_seconds >= 0
    assert r.executable == sum(v.executable for v in r.placements)


def test_an_expired_deadline_starts_no_check(tiny_problem):
    _CALLS.clear()
    runner = _TrialRunner(tiny_problem, "dual_cpw", PathwiseConfig(), REGION, 0, _valid, _no_world,
                          _counting_check)
    o = runner.run_checked(0, deadline_unix=time.time() - 1.0)
    assert o.result.success and o.verdict is None and not _CALLS
    assert runner.run_chunk([0, 1, 2], deadline_unix=time.time() - 1.0)[0].verdict is None
    assert len(runner.run_chunk([0, 1, 2], deadline_unix=time.time() - 1.0)) == 1  # no trial after the deadline
    o = runner.run_checked(1, deadline_unix=time.time() + 60.0)
    assert o.verdict == "" and len(_CALLS) == 1


def _endless_check(problem):
    def check(joint_path):
        t_end = time.monotonic() + 30.0
        while time.monotonic() < t_end:
            time.sleep(0.01)
        return ""
    return check


def test_a_check_under_way_is_abandoned_at_the_deadline(tiny_problem):
    runner = _TrialRunner(tiny_problem, "dual_cpw", PathwiseConfig(), REGION, 0, _valid, _no_world, _endless_check)
    t0 = time.monotonic()
    o = runner.run_checked(0, deadline_unix=time.time() + 0.3)
    assert o.result.success and o.verdict is None
    assert time.monotonic() - t0 < 5.0 and o.check_seconds < 5.0


def test_a_stopped_search_starts_no_check(tiny_problem):
    import multiprocessing

    _CALLS.clear()
    stop = multiprocessing.Event()
    stop.set()
    runner = _TrialRunner(tiny_problem, "dual_cpw", PathwiseConfig(), REGION, 0, _valid, _no_world,
                          _counting_check, stop)
    assert runner.run_checked(0, deadline_unix=time.time() + 60.0).verdict is None and not _CALLS


def test_a_placement_found_after_the_deadline_is_reported_unchecked(tiny_problem):
    """The trial under way when the budget runs out completes, its check does not start, and the
    record says so."""
    from twinfit_core.experiment import execution_summary

    r = _search(tiny_problem, _slow_valid, _counting_check, time_budget_s=0.1).run()
    assert r.stopped_reason == "budget" and r.valid == 1
    assert r.checked == 0 and r.not_checked == 1
    summary = execution_summary(r, checked=True)
    assert summary["not_checked"] == 1 and summary["checked"] == 0 and summary["executable_rate"] is None


# ---------------------------------------------------------------------------------------- the record


def _placement(trial: int, verdict: str | None, check_s: float = 0.5) -> ValidPlacement:
    result = PathwiseResult(success=True, reason="", failed_layer=None, joint_path=np.zeros((2, 12)),
                            static_poses=None, moving_poses=None,
                            metrics={"makespan_deg": 100.0 + trial, "path_error_m": 1e-4 * trial})
    return ValidPlacement(trial, Placement(static_pose=np.eye(4)), result, 0.1, verdict, check_s)


def test_record_counts_and_rates_follow_the_verdicts():
    from twinfit_core.experiment import make_record, wilson_interval

    verdicts = ["", "the retreat motion collides (at t = 0.53 s)", "", None,
                "the retreat motion collides (at t = 1.20 s)", "the release collides: x"]
    search = SearchResult(trials=40, valid=6, success_rate=6 / 40, seconds=3.0,
                          placements=[_placement(i, v) for i, v in enumerate(verdicts)])
    rec = make_record("abc", "dual_cpw", search, waypoints=10, seed=0, objective="minmax", checked=True)
    assert rec["executable"] == 2 and rec["checked"] == 5 and rec["not_checked"] == 1
    assert rec["executable_rate"] == pytest.approx(2 / 5)
    lo, hi = rec["executable_rate_ci95"]
    assert lo < 2 / 5 < hi and [lo, hi] == wilson_interval(2, 5)
    assert rec["refusals"] == {"the retreat motion collides (at t = # s)": 2, "the release collides: x": 1}
    assert rec["refusal_examples"]["the retreat motion collides (at t = # s)"].endswith("0.53 s)")
    assert [v["executable"] for v in rec["verdicts"]] == [True, False, True, None, False, False]
    assert sum(rec["refusals"].values()) == rec["checked"] - rec["executable"]
    assert rec["success_rate_ci95"] == wilson_interval(6, 40)
    assert rec["check_s"]["n"] == 5 and rec["check_s"]["total"] == pytest.approx(2.5)


def test_wilson_interval_edges():
    from twinfit_core.experiment import wilson_interval

    assert wilson_interval(0, 0) is None
    lo, hi = wilson_interval(0, 20)
    assert lo == 0.0 and 0.1 < hi < 0.2  # none of 20: at most ~16 %
    assert wilson_interval(20, 20)[1] == 1.0


def test_table_shows_the_executable_rate_and_why_none_is_executable(tmp_path):
    from twinfit_core.experiment import make_record
    from twinfit_core.experiment_report import update_report

    refused = SearchResult(trials=653, valid=3, success_rate=3 / 653, seconds=16.9,
                           placements=[_placement(i, f"the transfer motion collides (at t = {i}.5 s)") for i in range(3)])
    rec = make_record("abc", "dual_cpw", refused, waypoints=2401, seed=0, objective="minmax", checked=True)
    rec.update(collisions=True, budget_s=240.0, wall_s=241.5)
    runs, files = update_report(tmp_path, rec)
    md = Path(files["markdown"]).read_text()
    assert "| executable |" in md and "0/3 = 0.0% [0.0, 56.1]" in md
    assert "Why none is executable" in md and "| abc | dual CPW-IK | 3 | the transfer motion collides (at t = # s) |" in md
    assert "241.5 / 240" in md
    row = (tmp_path / "results.csv").read_text().splitlines()
    assert "executable_rate" in row[0] and ",0,3,0,0.0," in row[1]
    assert json.loads((tmp_path / "results.json").read_text())["runs"][0]["refusals"] == {
        "the transfer motion collides (at t = # s)": 3}


def test_experiment_on_real_parts_checks_each_valid_placement(tmp_path, box_dataset):
    """The boxes: every valid placement checked in the search process, the plan the best executable."""
    from twinfit_core import se3
    from twinfit_core.experiment import run_experiment

    goal = se3.make(se3.rot_x(np.pi), [0.0, 0.0, 0.12])
    assembled = se3.make(se3.rot_x(np.pi) @ se3.rot_z(0.5), [0.0, 0.0, 0.05])
    path_file = tmp_path / "path.npy"
    np.save(path_file, se3.interpolate(goal, assembled, np.linspace(0.0, 1.0, 12)))
    rec = run_experiment(str(box_dataset), "single_cpw", valid=2, time_budget_s=60.0, seed=1, workers=1,
                         path_file=path_file, scale=1.0)
    assert rec["valid"] == 2 and rec["checked"] == 2 and rec["not_checked"] == 0
    assert rec["executable"] == sum(bool(v["executable"]) for v in rec["verdicts"])
    assert rec["executable_rate"] == pytest.approx(rec["executable"] / 2)
    assert all(v["check_s"] > 0 for v in rec["verdicts"])
    assert bool(rec["best_plan_id"]) == (rec["executable"] > 0)
    assert rec["budget_s"] == 60.0 and 0 < rec["wall_s"] < 60.0 and rec["over_budget_s"] == 0.0


def test_a_budget_spent_before_the_search_searches_nothing(tmp_path, box_dataset):
    from twinfit_core.experiment import run_experiment

    started = time.monotonic() - 30.0
    path = np.stack([np.eye(4)] * 2)
    path[1, 2, 3] = 0.01
    rec = run_experiment(str(box_dataset), "single_cpw", valid=1, time_budget_s=5.0, workers=1, scale=1.0,
                         relative_path=path, started=started)
    assert rec["trials"] == 0 and rec["stopped_reason"] == "budget" and rec["search_budget_s"] == 0.0
    assert rec["wall_s"] >= 30.0 and rec["over_budget_s"] >= 25.0


@pytest.mark.parametrize("extra, message", [
    (["--time-budget", "0"], "--time-budget"),
    (["--time-budget", "nan"], "--time-budget"),
    (["--valid", "0"], "--valid"),
    (["--workers", "0"], "--workers"),
    (["--path", "/no/such/path.npy"], "does not exist"),
])
def test_bad_experiment_input_is_one_line(capsys, extra, message):
    from twinfit_core.cli import main

    args = ["experiment", "--assembly", "builtin", "--algorithm", "gpw", "--valid", "1", "--no-report", "--quiet"]
    assert main(args + extra) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
