"""The free-flying planner's one time budget: every stage respects one deadline, the stages'
seconds add up, progress reaches stderr (and ``--quiet`` silences it).

The timing assertions bound how far a run may go past its deadline, never how fast it is:
after the deadline only the step under way finishes (module doc of
:mod:`twinfit_core.freeflying.budget` and ``RUNS_TO_ITS_END`` of ``plan-free``). ``SLACK_S``
is what those steps may add: one exact-check call (sized to about ``EXACT_CHUNK_S`` = 0.5 s from
the seconds per pose measured so far, so up to about twice that when poses get costlier), one
clearance-LP iteration or one search iteration (tenths of a second on these parts), then the
report, the write and the interpreter's exit (0.5 to 1 s, after the report, so only in the wall
time). 3 s leaves room for a loaded machine; the runs this bounds overran their budget by 3 to
10 s before the deadline covered post-processing and the exact check.
"""

from __future__ import annotations

import io
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.freeflying.budget import Deadline, OutOfTime, RunClock
from twinfit_core.freeflying.postprocess import PostprocessConfig, postprocess_path, reinterpolate
from twinfit_core.progress import StageProgress

CORE = Path(__file__).resolve().parents[1]
SLACK_S = 3.0
PROGRESS_LINE = re.compile(r"^\[plan-free\s+[0-9.]+s of [0-9.]+s\] (?P<stage>[a-z-]+(?: [a-z-]+)*)(?: \(|:)")


# --------------------------------------------------------------------------- the clock
def test_the_clock_books_contiguous_stages_that_add_up_and_the_time_past_the_deadline():
    seen = []
    clock = RunClock(0.15, started_ago=0.05, on_stage=lambda name, c: seen.append(name))
    clock.enter("a")
    time.sleep(0.05)
    with clock.stage("b"):
        time.sleep(0.03)
        with clock.stage("c"):
            time.sleep(0.03)
    assert clock.stage_name == "a"  # each block gives the stage back
    time.sleep(0.08)  # past the deadline (0.05 + 0.05 + 0.06 + 0.08 > 0.15)
    clock.enter("b")  # entered again: one line per stage, the seconds summed
    rep = clock.report()
    assert list(rep["stages"]) == ["start-up", "a", "b", "c"] and seen == ["a", "b", "c"]
    assert sum(rep["stages"].values()) == pytest.approx(rep["total_s"], abs=1e-3)
    assert rep["stages"]["start-up"] == pytest.approx(0.05, abs=0.01)
    assert rep["over_s"] == pytest.approx(rep["total_s"] - 0.15, abs=1e-6)
    assert "a" in rep["outside_budget"] and "start-up" not in rep["outside_budget"]
    assert sum(rep["outside_budget"].values()) == pytest.approx(rep["over_s"], abs=2e-3)


def test_stage_progress_prints_a_new_stage_at_once_and_then_every_period():
    out = io.StringIO()
    stage = ["search"]
    progress = StageProgress("plan-free", lambda: 1.5, 20.0, stage=lambda: stage[0], period_s=0.2, stream=out)
    progress({"iterations": 1})
    progress({"iterations": 2})  # within the period: dropped
    progress({"stage": "post-processing", "step": "shortcuts", "waypoints": 9})  # a new stage: at once
    time.sleep(0.25)
    progress({"stage": "post-processing", "step": "smoothing", "waypoints": 5})
    lines = out.getvalue().splitlines()
    assert lines == ["[plan-free    1.5s of 20s] search: iterations=1",
                     "[plan-free    1.5s of 20s] post-processing (shortcuts): waypoints=9",
                     "[plan-free    1.5s of 20s] post-processing (smoothing): waypoints=5"]


# --------------------------------------------------------------------------- post-processing
@pytest.fixture(scope="module")
def builtin():
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly
    from twinfit_core.freeflying.geometry.engine import TightFitEngine
    from twinfit_core.freeflying.search.context import sliding_context

    assembly = builtin_assembly()
    engine = TightFitEngine(assembly.static, assembly.moving)
    return assembly, engine, sliding_context(engine, np.random.default_rng(0))


def _raw_path(assembly) -> np.ndarray:
    """A search-like path of the built-in: the shaft turned back 90 degrees in place, lifted out,
    in steps of the search's size (the turn 0.1 mm too high, so the field rounds have work)."""
    q0 = assembly.q_start
    turned = q0 @ se3.make(se3.rot_z(-np.pi / 2), np.zeros(3))
    lifted = turned.copy()
    lifted[2, 3] += 0.015
    waypoints = np.stack([q0, se3.interpolate(q0, turned, 0.5), turned, lifted, assembly.q_goal])
    return reinterpolate(waypoints, 0.001, 0.05)


def _config(engine, ctx) -> PostprocessConfig:
    L = engine.scale
    return PostprocessConfig(max_step_translation=0.005 * L, max_step_rotation=0.02, exact_tolerance=0.00025 * L,
                             clearance_floor=ctx.threshold, shortcut_attempts=20, smooth_iterations=2)


class _PassesAfter(Deadline):
    """A deadline that passes at the engine's ``n``-th exact call (not on the wall clock), so
    the test decides which stage it cuts."""

    def __init__(self, n: int) -> None:
        super().__init__(0.0)
        self.calls, self.n = 0, n

    def left(self) -> float:
        return -1.0 if self.calls >= self.n else 1e9

    def passed(self) -> bool:
        return self.left() <= 0


class _CountingEngine:
    """The engine with its exact checks counted on a :class:`_PassesAfter`."""

    def __init__(self, engine, deadline: _PassesAfter) -> None:
        self._engine, self._deadline = engine, deadline

    def __getattr__(self, name):
        return getattr(self._engine, name)

    def penetration_exact(self, q, depth=None):
        self._deadline.calls += 1
        return self._engine.penetration_exact(q, depth)


def test_post_processing_given_an_expired_deadline_returns_the_input_path_unchanged_and_unchecked(builtin):
    assembly, engine, ctx = builtin
    raw = _raw_path(assembly)
    t = time.perf_counter()
    post = postprocess_path(engine, raw, _config(engine, ctx), frame=ctx.frame, context=ctx,
                            deadline=Deadline(time.perf_counter() - 1.0))
    assert time.perf_counter() - t < 1.0  # no exact check, no improving stage
    assert np.array_equal(post.path, raw)
    assert not post.checked and not post.ok and post.stats["exact_check"] == "unchecked"
    assert "unchecked" in post.message and "exact check" in post.stats["budget_cut"]


def test_an_ample_deadline_changes_nothing(builtin):
    from twinfit_core.freeflying.search.context import sliding_context

    assembly, engine, ctx = builtin
    raw, cfg = _raw_path(assembly), _config(engine, ctx)

    def fresh():  # the retracts draw from the context's generator
        return sliding_context(engine, np.random.default_rng(0), frame=ctx.frame)
    free = postprocess_path(engine, raw, cfg, frame=ctx.frame, context=fresh())
    ample = postprocess_path(engine, raw, cfg, frame=ctx.frame, context=fresh(), deadline=Deadline.after(600.0))
    assert np.array_equal(free.path, ample.path) and free.ok == ample.ok and ample.checked
    assert ample.stats["budget_cut"] == [] and ample.stats["exact_check"] in ("passed", "failed")


def test_a_deadline_during_post_processing_keeps_the_last_path_checked_in_full(builtin):
    """Whatever exact call the deadline comes at (from the first to the last of a full run), the
    result is a path whose every pose was checked, its verdict the check's, or the input
    unchanged and marked unchecked."""
    from twinfit_core.freeflying.search.context import sliding_context

    assembly, engine, ctx = builtin
    raw, cfg = _raw_path(assembly), _config(engine, ctx)
    never = _PassesAfter(10**9)
    postprocess_path(_CountingEngine(engine, never), raw, cfg, frame=ctx.frame,
                     context=sliding_context(engine, np.random.default_rng(0), frame=ctx.frame), deadline=never)
    calls = never.calls  # the exact calls of a full run
    assert calls >= 3
    outcomes = set()
    for n in sorted({1, 2, calls // 3, (2 * calls) // 3, calls - 1}):
        deadline = _PassesAfter(n)
        post = postprocess_path(_CountingEngine(engine, deadline), raw, cfg, frame=ctx.frame,
                                context=sliding_context(engine, np.random.default_rng(0), frame=ctx.frame),
                                deadline=deadline)
        assert post.stats["budget_cut"], n
        outcomes.add(post.checked)
        if not post.checked:
            assert np.array_equal(post.path, raw) and not post.ok
            continue
        assert post.stats["checked_poses"] == len(post.path)
        pen = engine.penetration_exact(post.path)
        if post.ok:  # only when every pose passes
            assert np.all(pen[1:] <= post.stats["allowed_penetration"])
        assert post.stats["max_penetration"] == pytest.approx(max(float(np.max(pen[1:])), float(pen[0])))
    assert outcomes == {False, True}  # an early deadline leaves it unchecked, a later one a checked path


def test_post_processing_reports_its_progress_when_it_lasts_longer_than_the_period(builtin):
    assembly, engine, ctx = builtin
    out = io.StringIO()
    t0 = time.perf_counter()
    progress = StageProgress("plan-free", lambda: time.perf_counter() - t0, 60.0, period_s=0.05, stream=out)
    postprocess_path(engine, _raw_path(assembly), _config(engine, ctx), frame=ctx.frame, context=ctx,
                     deadline=Deadline.after(60.0), progress=progress)
    lines = out.getvalue().splitlines()
    assert time.perf_counter() - t0 > 0.05 and len(lines) >= 2
    assert all(line.startswith("[plan-free") and "post-processing (" in line for line in lines)
    assert any("budget_left_s=" in line for line in lines)


# --------------------------------------------------------------------------- the other stages
def test_a_distance_field_build_stops_at_the_deadline(builtin, tmp_path):
    from twinfit_core.freeflying.geometry.engine import TightFitEngine

    assembly = builtin[0]
    t = time.perf_counter()
    with pytest.raises(OutOfTime, match="not finished within the budget"):
        TightFitEngine(assembly.static, assembly.moving, cache_dir=tmp_path, should_stop=lambda: True)
    assert time.perf_counter() - t < SLACK_S  # at its first step: the kd-tree of the surface samples
    assert not list(tmp_path.glob("sdf-*.npz"))  # nothing half-built is cached


def test_a_centre_line_stops_at_the_deadline_and_is_the_same_when_not_stopped(builtin, tmp_path):
    from twinfit_core.freeflying.geometry.centerline import cached_centerline, centerline

    part = builtin[0].moving
    with pytest.raises(OutOfTime):
        cached_centerline(part.vertices, part.faces, tmp_path, should_stop=lambda: True)
    assert not list(tmp_path.glob("centerline-*"))
    a, b = centerline(part.vertices, part.faces), centerline(part.vertices, part.faces, should_stop=lambda: False)
    assert (a is None) == (b is None)
    if a is not None:
        assert np.array_equal(a.points, b.points)


def test_the_planner_returns_within_its_budget_and_books_its_stages(builtin):
    from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying

    assembly, engine, _ = builtin
    budget = 3.0
    clock = RunClock(budget)
    result = plan_free_flying(engine, assembly.q_start, assembly.q_goal, PlannerConfig(seed=0, time_budget_s=budget),
                              clock=clock)
    rep = clock.report()
    assert rep["total_s"] <= budget + SLACK_S, rep
    assert sum(rep["outside_budget"].values()) <= SLACK_S
    assert result.stats["search_budget_s"] == pytest.approx(0.75 * budget, abs=0.1)  # a quarter left for the rest
    assert result.planning_s <= result.stats["search_budget_s"] + SLACK_S
    assert "search" in rep["stages"]
    if result.stats.get("found"):
        assert result.stats["exact_check"] in ("passed", "failed", "unchecked")
        assert result.success == (result.stats["exact_check"] == "passed")


# --------------------------------------------------------------------------- the command line
def _plan_free(*args: str, timeout: float = 300) -> tuple[subprocess.CompletedProcess, float]:
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "twinfit_core.cli", "plan-free", *args], capture_output=True,
                         text=True, cwd=CORE, timeout=timeout)
    return out, time.perf_counter() - t


def _assert_budget_kept(out: subprocess.CompletedProcess, wall: float, budget: float) -> dict:
    assert out.returncode in (0, 1), out.stderr[-3000:]
    got = json.loads(out.stdout)
    b = got["budget"]
    assert b["counted_from"] == "process start"  # the interpreter's start-up is in the budget
    assert sum(b["stages"].values()) == pytest.approx(b["total_s"], abs=0.01)
    assert b["over_s"] <= SLACK_S and sum(b["outside_budget"].values()) <= SLACK_S, b
    assert wall <= budget + SLACK_S, (wall, b)
    assert set(b["ran_outside"]) == set(b["outside_budget"])
    if got["success"]:
        assert got["exact_check"] == "passed"
    return got


def test_plan_free_keeps_its_budget_with_progress_on_stderr_and_quiet_silences_it():
    budget = 12.0
    out, wall = _plan_free("builtin", "--seed", "0", "--time-budget", str(budget), "--json")
    got = _assert_budget_kept(out, wall, budget)
    stages = {m["stage"] for m in map(PROGRESS_LINE.match, out.stderr.splitlines()) if m}
    assert {"loading meshes", "distance fields", "search"} <= stages, out.stderr[-3000:]
    if got["budget"]["stages"].get("post-processing", 0.0) > 2.0:  # longer than the progress period
        assert "post-processing" in stages
    quiet, wall = _plan_free("builtin", "--seed", "0", "--time-budget", str(budget), "--json", "--quiet")
    _assert_budget_kept(quiet, wall, budget)
    assert not [line for line in quiet.stderr.splitlines() if line.startswith("[plan-free")], quiet.stderr


def test_plan_free_run_inside_another_program_counts_its_budget_from_the_call(capsys):
    """``cli.main([...])`` in a process that started long before (this test run): the budget is
    the command's own, not what is left of the process's age."""
    from twinfit_core.cli import main

    time.sleep(0.1)
    code = main(["plan-free", "builtin", "--seed", "0", "--time-budget", "30", "--max-iterations", "3", "--json",
                 "--quiet"])
    got = json.loads(capsys.readouterr().out)
    assert code == 1 and got["iterations"] == 3  # stopped by the iteration limit, not the budget
    b = got["budget"]
    assert b["counted_from"] == "command start" and "start-up" not in b["stages"]
    assert sum(b["stages"].values()) == pytest.approx(b["total_s"], abs=0.01)


@pytest.mark.dataset
@pytest.mark.slow
def test_plan_free_keeps_a_small_budget_on_a_touching_dataset_assembly():
    """general/09301 touches in about 2,000 places: its exact checks are the costliest of the
    dataset (they ran 13 s past a 20 s budget when the deadline did not cover them)."""
    from twinfit_core.freeflying import datasets_root

    root = datasets_root()
    if root is None or not (root / "general" / "09301").is_dir():
        pytest.skip("dataset ../shared/datasets/tight-assemblies not found")
    budget = 15.0
    out, wall = _plan_free(str(root / "general" / "09301"), "--seed", "0", "--time-budget", str(budget), "--json")
    got = _assert_budget_kept(out, wall, budget)
    assert got["exact_check"] in ("passed", "failed", "unchecked", None)
    if got["exact_check"] == "unchecked":
        assert not got["success"] and "unchecked" in got["message"]
