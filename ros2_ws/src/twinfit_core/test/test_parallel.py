"""Parallel seeds (:mod:`twinfit_core.freeflying.search.parallel`) on the built-in bayonet: the path is
the winning seed's own, the winner is the seed that needs the fewest iterations (not the first
in time), the workers are gone afterwards, and a process with other threads starts them afresh."""

from __future__ import annotations

import json
import multiprocessing as mp
import pickle
import subprocess
import sys
import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying
from twinfit_core.freeflying.search.parallel import Record, worker_seed


@pytest.fixture(scope="module")
def builtin():
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly
    from twinfit_core.freeflying.geometry.engine import TightFitEngine

    assembly = builtin_assembly()
    return assembly, TightFitEngine(assembly.static, assembly.moving)


@pytest.fixture(scope="module")
def builtin_points(builtin):
    """The same assembly with the engine the product's entry points use: depth by points."""
    from twinfit_core.freeflying.geometry.engine import TightFitEngine

    assembly, _ = builtin
    return assembly, TightFitEngine(assembly.static, assembly.moving, exact_depth="points")


def test_worker_seeds_are_the_plan_seed_then_distinct_31_bit_seeds() -> None:
    assert worker_seed(7, 0) == 7
    seeds = [worker_seed(7, k) for k in range(1, 5)]
    assert len(set(seeds)) == 4 and 7 not in seeds
    assert all(0 <= s < 2**31 for s in seeds)
    assert seeds == [worker_seed(7, k) for k in range(1, 5)]  # a function of (seed, worker) only
    assert worker_seed(8, 1) != worker_seed(7, 1)


def test_the_record_goes_to_the_fewest_iterations_of_a_passing_path_then_the_lower_worker() -> None:
    record = Record(mp.get_context("fork"), 3)
    assert record.limit(0) is None and record.holder() == -1
    # a path found is post-processed (claim), but only one that passes sets the record
    assert record.claim(2, 40) and record.holder() == -1 and record.limit(0) is None
    record.checked(2, 40, ok=True)
    assert record.holder() == 2
    # worker 1 may still find a path after 40 iterations (it would win the tie), worker 2 not
    assert record.limit(0) == 40 and record.limit(1) == 40 and record.limit(2) == 39
    assert not record.claim(0, 41) and record.holder() == 2
    alive = [SimpleNamespace(is_alive=lambda: True)] * 2
    record.ended(2)
    assert record.still_searching(alive)  # worker 1 is searching
    assert record.claim(1, 40)
    # its search ended by the claim itself, the path pending: never seen as "nothing can beat the record"
    assert record.still_searching(alive)
    record.checked(1, 40, ok=True)
    assert record.holder() == 1  # same count, lower worker
    assert not record.still_searching(alive)  # the claim ended worker 1's search: nothing left to wait for
    assert not record.claim(2, 40)
    # fewer iterations but the exact check fails: the record stays
    assert record.claim(0, 12)
    record.checked(0, 12, ok=False)
    assert record.holder() == 1 and record.limit(2) == 39
    assert record.claim(0, 13)
    record.checked(0, 13, ok=True)
    assert record.holder() == 0 and record.limit(1) == 12 and record.limit(2) == 12


def test_an_iteration_limit_ends_the_search_as_outpaced(builtin) -> None:
    assembly, engine = builtin
    limits: list[int] = []

    def limit() -> int:
        limits.append(1)
        return 3

    result = plan_free_flying(engine, assembly.q_start, assembly.q_goal,
                              PlannerConfig(seed=0, postprocess=False), iteration_limit=limit)
    assert not result.success and "outpaced" in result.message and result.iterations == 3
    assert len(limits) == 4  # asked before every iteration and once more to stop


@pytest.mark.parametrize("seed", [0, 3])
def test_the_winner_is_the_seed_needing_fewest_iterations_whatever_its_speed(builtin, seed) -> None:
    if threading.active_count() > 1:
        pytest.skip("another test left a thread running: its workers would not be forked (tested below)")
    assembly, engine = builtin
    alone = [plan_free_flying(engine, assembly.q_start, assembly.q_goal,
                              PlannerConfig(seed=worker_seed(seed, k), postprocess=False)) for k in range(3)]
    assert all(r.success for r in alone)
    counts = [(r.iterations, k) for k, r in enumerate(alone)]
    _, expected = min(counts)
    for _ in range(2):  # the same winner every time
        result = plan_free_flying(engine, assembly.q_start, assembly.q_goal,
                                  PlannerConfig(seed=seed, postprocess=False, workers=3))
        assert result.success and result.stats["worker"] == expected, (counts, result.stats["worker"])
        assert result.iterations == alone[expected].iterations
        np.testing.assert_array_equal(result.path, alone[expected].path)
        assert not mp.active_children()


def test_two_workers_give_exactly_the_path_of_the_seed_that_won(builtin_points, tmp_path) -> None:
    # the CLI in a fresh process (this one may run other threads: then its workers would not be forked)
    from twinfit_core.freeflying.paths import read_path

    out = tmp_path / "path.npz"
    run = subprocess.run([sys.executable, "-m", "twinfit_core.cli", "plan-free", "builtin", "--seed", "0",
                          "--workers", "2", "--time-budget", "90", "--json", "--out", str(out)],
                         capture_output=True, text=True, timeout=300, cwd=Path(__file__).resolve().parents[1])
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert summary["success"] and summary["workers"] == 2
    assert summary["seed"] in (0, worker_seed(0, 1))
    path, _ = read_path(out)
    # one worker with the winner's seed plans the same path, pose for pose (plan-free's default
    # exact check: depth by points)
    assembly, engine = builtin_points
    alone = plan_free_flying(engine, assembly.q_start, assembly.q_goal,
                             PlannerConfig(seed=summary["seed"], time_budget_s=90.0))
    assert alone.success and alone.iterations == summary["iterations"]
    np.testing.assert_array_equal(alone.path, path)


def test_two_workers_in_this_process_report_progress_and_leave_no_process(builtin) -> None:
    if threading.active_count() > 1:
        pytest.skip("another test left a thread running: its workers would not be forked (tested below)")
    assembly, engine = builtin
    seen: list[dict] = []
    result = plan_free_flying(engine, assembly.q_start, assembly.q_goal,
                              PlannerConfig(seed=2, time_budget_s=90.0, workers=2), progress=seen.append)
    assert result.success, result.message
    assert result.stats["workers"] == 2 and result.stats["worker_seed"] == worker_seed(2, result.stats["worker"])
    assert not mp.active_children()  # the other worker stopped and was joined
    assert seen and all(p["workers"] == 2 and p["worker"] == 0 for p in seen)


def test_cancel_stops_every_worker(builtin) -> None:
    if threading.active_count() > 1:
        pytest.skip("another test left a thread running: its workers would not be forked (tested below)")
    assembly, engine = builtin
    calls = []

    def stop() -> bool:
        calls.append(1)
        return len(calls) > 3

    result = plan_free_flying(engine, assembly.q_start, assembly.q_goal,
                              PlannerConfig(seed=1, time_budget_s=60.0, workers=2), should_stop=stop)
    assert not result.success and "cancelled" in result.message
    assert result.iterations <= 3
    assert not mp.active_children()


def test_a_process_with_other_threads_starts_its_workers_afresh_with_the_same_result(builtin) -> None:
    """Forking a process with other threads (the planner node) is unsafe: its workers start from a
    fresh interpreter and build the engine from its recipe, and the result is still exactly the
    winning seed's own (built-in seed 5: worker 1's seed needs fewer iterations than worker 0's)."""
    assembly, engine = builtin
    release = threading.Event()
    other = threading.Thread(target=release.wait, daemon=True)
    other.start()
    try:
        result = plan_free_flying(engine, assembly.q_start, assembly.q_goal,
                                  PlannerConfig(seed=5, time_budget_s=90.0, workers=2))
    finally:
        release.set()
        other.join()
    assert result.success, result.message
    assert result.stats["worker_start"] in ("forkserver", "spawn")
    assert result.stats["workers"] == 2 and result.stats["worker"] == 1, result.stats
    assert result.stats["worker_start_s"] > 0  # its own start-up and engine build, counted in planning_s
    assert not mp.active_children()
    alone = plan_free_flying(engine, assembly.q_start, assembly.q_goal,
                             PlannerConfig(seed=worker_seed(5, 1), time_budget_s=90.0))
    assert alone.iterations == result.iterations
    np.testing.assert_array_equal(alone.path, result.path)


def test_the_engine_recipe_builds_the_same_engine(builtin, tmp_path) -> None:
    from twinfit_core.freeflying.geometry.engine import TightFitEngine

    assembly, _ = builtin
    first = TightFitEngine(assembly.static, assembly.moving, cache_dir=tmp_path, exact_depth="points")
    again = pickle.loads(pickle.dumps(first.recipe)).build()  # as a spawned worker gets it
    assert not any(first.loaded_from_cache.values()) and all(again.loaded_from_cache.values())
    assert again.exact_depth == "points" and again.resolution == first.resolution
    for name in ("samples_static", "samples_moving", "dense_static", "dense_moving"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
    for field in ("sdf_static", "sdf_moving"):
        np.testing.assert_array_equal(getattr(first, field).bricks, getattr(again, field).bricks)
    rng = np.random.default_rng(0)
    poses = np.repeat(assembly.q_start[None], 50, axis=0)
    poses[:, :3, 3] += rng.normal(scale=0.002, size=(50, 3))
    np.testing.assert_array_equal(first.signed_distance(poses), again.signed_distance(poses))


def test_workers_must_be_a_positive_integer(builtin) -> None:
    from twinfit_core.errors import InputError

    assembly, engine = builtin
    with pytest.raises(InputError, match="workers"):
        plan_free_flying(engine, assembly.q_start, assembly.q_goal, PlannerConfig(workers=0))


def test_a_first_path_that_fails_the_exact_check_does_not_stop_the_other_worker(builtin, monkeypatch) -> None:
    # Seed 3: worker 1 reaches the goal after 30 iterations, worker 0 after 57. Post-processing
    # is made to fail worker 1's path (its seed; the forked workers inherit the patch): the
    # plan is worker 0's path.
    if threading.active_count() > 1:
        pytest.skip("another test left a thread running: its workers would not be forked (tested above)")
    from twinfit_core.freeflying import auto

    assembly, engine = builtin
    loser = worker_seed(3, 1)
    real = auto.postprocess_path

    def failing_for_the_loser(engine, path, config, *args, **kwargs):
        result = real(engine, path, config, *args, **kwargs)
        if config.seed == loser:
            result.ok, result.message = False, "made to fail by the test"
        return result

    monkeypatch.setattr(auto, "postprocess_path", failing_for_the_loser)
    alone = [plan_free_flying(engine, assembly.q_start, assembly.q_goal, PlannerConfig(seed=worker_seed(3, k)))
             for k in range(2)]
    assert all(r.stats["found"] for r in alone)
    assert alone[1].iterations < alone[0].iterations and not alone[1].success and alone[0].success, \
        [(r.iterations, r.success, r.message) for r in alone]
    result = plan_free_flying(engine, assembly.q_start, assembly.q_goal, PlannerConfig(seed=3, workers=2))
    assert result.success and result.stats["worker"] == 0, result.message
    assert result.iterations == alone[0].iterations
    np.testing.assert_array_equal(result.path, alone[0].path)
    assert not mp.active_children()


def test_a_winner_still_post_processing_after_the_deadline_is_waited_for(builtin, monkeypatch) -> None:
    # Seed 3 with 30 iterations at most: worker 1 reaches the goal after 30, worker 0 (57
    # needed) stops without a path and waits; with a budget just long enough for worker 1's
    # search, its post-processing reaches the deadline after the short grace given to stuck
    # workers here: it is waited for, and its path (post-processed until the deadline, the best
    # so far then, and checked exactly) is the plan.
    if threading.active_count() > 1:
        pytest.skip("another test left a thread running: its workers would not be forked (tested above)")
    from twinfit_core.freeflying.search import parallel

    assembly, engine = builtin
    alone = plan_free_flying(engine, assembly.q_start, assembly.q_goal, PlannerConfig(seed=worker_seed(3, 1)))
    assert alone.success and alone.iterations == 30
    budget = 1.6 * alone.planning_s + 0.2  # two searches at once run a little slower than one
    assert alone.stats["postprocess_s"] > budget - alone.planning_s + 0.1, alone.stats["postprocess_s"]
    monkeypatch.setattr(parallel, "JOIN_S", 0.05)
    result = plan_free_flying(engine, assembly.q_start, assembly.q_goal,
                              PlannerConfig(seed=3, workers=2, time_budget_s=budget, max_iterations=30))
    assert result.success and result.stats["worker"] == 1, result.message
    assert result.stats["max_penetration"] <= result.stats["allowed_penetration"]
    np.testing.assert_allclose(result.path[[0, -1]], alone.path[[0, -1]], atol=1e-12)
    same = result.path.shape == alone.path.shape and np.allclose(result.path, alone.path, atol=1e-12)
    assert same or result.stats.get("budget_cut"), result.stats.get("budget_cut")
    assert not mp.active_children()


def test_an_assemblys_free_flying_path_with_two_searches_is_cached_apart(builtin_points, tmp_path,
                                                                         monkeypatch) -> None:
    """plan_assembly's free-flying stage with two searches: the winning seed's own path (built-in seed
    5: worker 1's), cached under its own key (the depth by points, the default, enters the key; a
    path checked by the field keeps the plain key)."""
    from twinfit_core import pipeline

    monkeypatch.setenv("TWINFIT_CACHE", str(tmp_path))
    monkeypatch.setattr(pipeline, "_PATH_CACHE", {})
    assembly, engine = builtin_points
    path = pipeline.free_flying_path(assembly, seed=5, time_budget_s=90.0, workers=2)
    alone = plan_free_flying(engine, assembly.q_start, assembly.q_goal,
                             PlannerConfig(seed=worker_seed(5, 1), time_budget_s=90.0))
    np.testing.assert_array_equal(path, alone.assembly_path())
    one, two = (pipeline._assembly_key(assembly, 5, 90.0, w) for w in (1, 2))
    assert one == pipeline._assembly_key(assembly, 5, 90.0) and one != two
    # the default checks depth by points; a path checked by the field is cached apart
    assert pipeline._assembly_key(assembly, 5, 90.0, 1, "points") == one
    assert pipeline._assembly_key(assembly, 5, 90.0, 1, "field") not in (one, two)
    assert [p.stem for p in (tmp_path / "freeflying").iterdir()] == [two]
    pipeline._PATH_CACHE.clear()  # read back from the file
    np.testing.assert_array_equal(pipeline.free_flying_path(assembly, seed=5, time_budget_s=90.0, workers=2), path)


def test_a_found_path_that_fails_the_exact_check_is_not_blamed_on_the_budget(builtin, tmp_path, monkeypatch) -> None:
    """A path that is found but fails the exact check at its bends whatever the budget (as a sleeve
    over a bent rod can): the error says so (here the built-in's path judged with an allowance
    below zero and no repair rounds, so it fails at once)."""
    from dataclasses import replace

    from twinfit_core import pipeline
    from twinfit_core.errors import InputError
    from twinfit_core.freeflying import auto

    monkeypatch.setenv("TWINFIT_CACHE", str(tmp_path))
    monkeypatch.setattr(pipeline, "_PATH_CACHE", {})
    config_of = auto.postprocess_config
    monkeypatch.setattr(auto, "postprocess_config",
                        lambda *a, **k: replace(config_of(*a, **k), exact_tolerance=-1e-3, retract_rounds=0))
    assembly, _ = builtin
    with pytest.raises(InputError, match="was found but fails the exact check .*give a relative path file") as err:
        pipeline.free_flying_path(assembly, seed=1, time_budget_s=60.0)
    assert "budget" not in str(err.value)
    assert not (tmp_path / "freeflying").exists() or not any((tmp_path / "freeflying").iterdir())
