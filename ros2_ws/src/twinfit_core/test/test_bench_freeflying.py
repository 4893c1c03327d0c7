"""``twinfit bench freeflying`` on the built-in assembly: one real seed, the row's depths by the
field and by exact point distances, and the goal columns computed from them."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from twinfit_core.bench import freeflying
from twinfit_core.freeflying.builtin_assembly import builtin_assembly


def test_bench_row_measures_depth_by_points_on_every_colliding_pose(monkeypatch) -> None:
    monkeypatch.setenv("TWINFIT_BENCH_BUDGET", "30")
    out = freeflying.run(SimpleNamespace(assemblies=["builtin"], seeds=1, quick=False, depth="field"))
    (row,) = out["rows"]
    assert set(freeflying.COLUMNS) <= set(row)
    assert row["workers"] == 1 and row["worker_seed"] == 0 and out["summary"]["depth"] == "field"
    assert row["found"] and row["success"], row["message"]
    # the built-in is free when assembled: both measures say 0 at the start
    assert row["start_penetration"] == 0.0 and row["start_penetration_points"] == 0.0
    # the field and the exact point distances agree to about the field's resolution (0.25 mm here)
    assert 0.0 <= row["max_penetration_points"] < 2.5e-4
    assert abs(row["max_penetration_points"] - row["max_penetration"]) < 2.5e-4
    assert row["points_check_s"] > 0.0
    a = builtin_assembly()
    tol = 0.00025 * float(max(np.max(a.static.extent), np.max(a.moving.extent)))  # the bench's, in metres
    assert row["goal_met_points"] == (row["seconds"] <= 60.0 and row["max_penetration_points"] <= tol + 1e-12)
    assert row["goal_met_total"] == (row["goal_met"] and row["total_s"] <= 60.0)
    assert out["summary"]["goal_met_points_rate"] == pytest.approx(float(row["goal_met_points"]))


def test_bench_plans_with_depth_by_points_on_every_assembly(monkeypatch) -> None:
    # two assemblies: the second one's engine is built after the first one's rows
    monkeypatch.setenv("TWINFIT_BENCH_BUDGET", "30")
    out = freeflying.run(SimpleNamespace(assemblies=["builtin", "builtin"], seeds=1, quick=False))
    assert out["summary"]["depth"] == "points" and len(out["rows"]) == 2  # the default
    for row in out["rows"]:
        assert row["success"], row["message"]
        # the plan's own exact check measured by points (plus coal's depth where only a sliver
        # between the samples overlaps): at least the bench's re-measure at the samples
        assert row["max_penetration_points"] <= row["max_penetration"] + 1e-12
        assert row["goal_met"] and row["goal_met_points"]  # the built-in is within 0.00025 L by points


def test_bench_iteration_budget_reaches_every_plan(monkeypatch) -> None:
    from twinfit_core.errors import InputError

    monkeypatch.setenv("TWINFIT_BENCH_BUDGET", "30")
    out = freeflying.run(SimpleNamespace(assemblies=["builtin"], seeds=1, quick=False, max_iterations=2))
    (row,) = out["rows"]
    assert out["summary"]["max_iterations"] == 2
    assert not row["found"] and row["iterations"] == 2 and "iteration limit" in row["message"]
    assert not row["goal_met"] and not row["goal_met_total"]
    with pytest.raises(InputError):
        freeflying.run(SimpleNamespace(assemblies=["builtin"], seeds=1, quick=False, max_iterations=0))


def test_a_scaled_row_is_the_planner_nodes_registry_assembly() -> None:
    # ``abc_light@0.1`` must plan what the planner node plans for the registry's ``abc``: the same
    # meshes and relative poses, made by two code paths (so compared to rounding)
    from pathlib import Path

    from twinfit_core.errors import InputError
    from twinfit_core.pipeline import relative_poses
    from twinfit_core.registry import build_assembly, load_registry

    for bad in ("builtin@2", "abc_light@x", "abc_light@-1", "abc_light@0"):
        with pytest.raises(InputError, match="@|scale"):
            freeflying._load(bad)
    scaled = freeflying._load("abc_light@0.1")
    if scaled is None:
        pytest.skip("dataset ../shared/datasets/tight-assemblies not found")
    registry = load_registry(Path(__file__).resolve().parents[4] / "config" / "assemblies.yaml")
    entry = registry.get("abc")
    assert entry.scale == 0.1
    node = build_assembly(entry)
    # to 1e-12 m, far below any clearance
    for a, b in ((scaled.static, node.static), (scaled.moving, node.moving)):
        assert np.allclose(a.vertices, b.vertices, rtol=0, atol=1e-12) and np.array_equal(a.faces, b.faces)
    q_start, q_goal = relative_poses(node)
    assert np.allclose(scaled.q_start, q_start, rtol=0, atol=1e-12)
    assert np.allclose(scaled.q_goal, q_goal, rtol=0, atol=1e-12)
    # and it is the dataset-unit assembly scaled, not the same numbers
    plain = freeflying._load("abc_light")
    assert np.allclose(scaled.moving.vertices, 0.1 * plain.moving.vertices, rtol=0, atol=1e-12)
    assert not np.array_equal(scaled.q_start, plain.q_start)
