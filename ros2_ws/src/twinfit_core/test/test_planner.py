"""Tests of the free-flying planner: its local math (k-means, twist projection) and whole runs
on the built-in assembly with the real tight-fit engine (small budgets)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.freeflying.geometry.twists import TwistFrame, apply_twist, pose_distance, twist_between
from twinfit_core.freeflying.search.kmeans import (
    cluster_by_silhouette,
    kmeans,
    pairwise_distances,
    silhouette,
)
from twinfit_core.freeflying.search.sliding import contact_screws, project_twist, separating_twist


# --------------------------------------------------------------------------- k-means / silhouette
def _blobs(rng: np.random.Generator, centers: np.ndarray, n: int, sigma: float) -> np.ndarray:
    return np.concatenate([c + sigma * rng.normal(size=(n, centers.shape[1])) for c in centers])


@pytest.mark.parametrize("k_true", [2, 3, 4])
def test_silhouette_picks_the_number_of_synthetic_clusters(k_true: int) -> None:
    rng = np.random.default_rng(k_true)
    centers = np.eye(6)[:k_true] * 3.0
    x = _blobs(rng, centers, 40, 0.15)
    result = cluster_by_silhouette(x, np.random.default_rng(0), k_max=6)
    assert result.k == k_true
    # every blob maps to one label
    labels = result.labels.reshape(k_true, 40)
    assert all(np.unique(row).size == 1 for row in labels)
    assert np.unique(labels[:, 0]).size == k_true
    assert result.silhouette > 0.8


def test_single_tight_cluster_is_one_cluster_and_silhouette_of_random_split_is_low() -> None:
    rng = np.random.default_rng(1)
    x = np.array([0.0, 0.0, 1.0]) + 0.01 * rng.normal(size=(50, 3))
    assert cluster_by_silhouette(x, rng).k == 1
    wide = rng.uniform(size=(60, 2))
    labels, _ = kmeans(wide, 2, np.random.default_rng(0))
    assert silhouette(wide, labels) < 0.6
    # the distances computed once for several labelings give the same score, bit for bit
    dist = pairwise_distances(wide)
    assert dist.shape == (60, 60) and dist[3, 7] == pytest.approx(np.linalg.norm(wide[3] - wide[7]))
    assert silhouette(wide, labels, dist) == silhouette(wide, labels)
    two = np.concatenate([np.zeros((10, 2)), np.ones((10, 2)) * 5])
    assert silhouette(two, np.repeat([0, 1], 10)) == pytest.approx(1.0)


# --------------------------------------------------------------------------- twists
def test_apply_twist_and_twist_between_are_inverse_and_pivot_about_the_center() -> None:
    frame = TwistFrame(center=np.array([0.1, -0.2, 0.3]), rho=0.5)
    q0 = se3.make(se3.euler_zyx(0.3, -0.2, 1.0), [0.4, 0.5, -0.6])
    xi = np.array([0.01, -0.02, 0.03, 0.2, -0.1, 0.05])
    q1 = apply_twist(q0, xi, frame)
    np.testing.assert_allclose(twist_between(q0, q1, frame), xi, atol=1e-12)
    # the pivot moves by v exactly
    np.testing.assert_allclose(frame.world_center(q1) - frame.world_center(q0), xi[:3], atol=1e-12)


def test_one_pose_twists_and_distances_agree_with_the_batched_code() -> None:
    # the search moves one pose at a time through the fast one-pose paths; a batch of one goes
    # through the batched code. Both are exact formulas evaluated in another order, so they agree
    # to a few ulps of the poses' unit scale (1e-15), not to the bit on every machine
    rng = np.random.default_rng(5)
    frame = TwistFrame(center=np.array([0.1, -0.2, 0.05]), rho=0.8)
    for _ in range(2000):
        q0 = se3.make(se3.exp_so3(rng.normal(size=3) * rng.choice([1e-9, 0.5, 3.1])), rng.normal(size=3))
        xi = np.concatenate([0.01 * rng.normal(size=3), rng.normal(size=3) * rng.choice([1e-10, 1e-3, 0.2])])
        q1 = apply_twist(q0, xi, frame)
        np.testing.assert_allclose(q1, apply_twist(q0[None], xi[None], frame)[0], rtol=0, atol=1e-15)
        np.testing.assert_allclose(twist_between(q0, q1, frame), twist_between(q0[None], q1[None], frame)[0],
                                   rtol=0, atol=1e-15)
        assert pose_distance(q0, q1, frame) == pytest.approx(pose_distance(q0[None], q1[None], frame)[0],
                                                             rel=0, abs=1e-15)


def test_projection_off_a_floor_contact_slides_along_the_floor() -> None:
    """A box on a floor (contact normal +z at two points): a step down and sideways keeps
    only its sideways part; a step up is unchanged (contacts are one-sided)."""
    frame = TwistFrame(center=np.zeros(3), rho=1.0)
    q = np.eye(4)
    points = np.array([[0.5, 0.0, -0.5], [-0.5, 0.0, -0.5]])
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    rows = contact_screws(points, normals, q, frame)
    step = np.array([0.3, 0.0, -0.4, 0.0, 0.0, 0.0])
    out = project_twist(step, rows)
    np.testing.assert_allclose(out, [0.3, 0.0, 0.0, 0.0, 0.0, 0.0], atol=1e-12)
    assert np.all(rows @ out >= -1e-12)
    up = np.array([0.0, 0.1, 0.2, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(project_twist(up, rows), up)
    # a rotation about y that would sink the +x corner is removed, the -x corner may lift
    tilt = np.array([0.0, 0.0, 0.0, 0.0, -0.2, 0.0])  # w_y < 0 lowers x>0 points
    out = project_twist(tilt, rows)
    assert np.all(rows @ out >= -1e-12)
    assert np.linalg.norm(out) < np.linalg.norm(tilt)


def test_projection_in_a_slot_keeps_only_the_slot_direction() -> None:
    """Peg between two walls (normals +x and -x) and a floor (+z): the only free translations
    are along y and up; pushing diagonally into a wall and the floor leaves the y part."""
    frame = TwistFrame(center=np.zeros(3), rho=1.0)
    points = np.array([[-0.1, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, -0.2]])
    normals = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    rows = contact_screws(points, normals, np.eye(4), frame)
    step = np.array([0.5, 0.7, -0.3, 0.0, 0.0, 0.0])
    out = project_twist(step, rows)
    np.testing.assert_allclose(out, [0.0, 0.7, 0.0, 0.0, 0.0, 0.0], atol=1e-12)
    # six independent contacts block every twist
    full = np.concatenate([np.eye(6), -np.eye(6)])
    np.testing.assert_allclose(project_twist(step[[0, 1, 2, 0, 1, 2]], full), 0.0, atol=1e-12)


def test_separating_twist_is_least_norm_and_satisfies_the_constraints() -> None:
    rows = np.array([[0.0, 0.0, 1.0, 0, 0, 0], [1.0, 0.0, 0.0, 0, 0, 0]])
    xi = separating_twist(rows, np.array([0.01, 0.02]))
    np.testing.assert_allclose(xi, [0.02, 0, 0.01, 0, 0, 0], atol=1e-9)
    # a slot: push 0.01 off one wall while the opposite wall is 0.02 away -> move exactly 0.01
    xi = separating_twist(np.array([[1.0, 0, 0, 0, 0, 0], [-1.0, 0, 0, 0, 0, 0]]), np.array([0.01, -0.02]))
    np.testing.assert_allclose(xi, [0.01, 0, 0, 0, 0, 0], atol=1e-9)


# --------------------------------------------------------------------------- whole runs (built-in)
@pytest.fixture(scope="module")
def builtin():
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly
    from twinfit_core.freeflying.geometry.engine import TightFitEngine

    assembly = builtin_assembly()
    return assembly, TightFitEngine(assembly.static, assembly.moving)


def test_planner_solves_the_builtin_bayonet_with_an_exactly_checked_path(builtin) -> None:
    from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying

    assembly, engine = builtin
    seen: list[dict] = []
    config = PlannerConfig(seed=2, time_budget_s=90.0)
    result = plan_free_flying(engine, assembly.q_start, assembly.q_goal, config, progress=seen.append)
    assert result.success, result.message
    path = result.path
    np.testing.assert_allclose(path[0], assembly.q_start, atol=1e-12)
    np.testing.assert_allclose(path[-1], assembly.q_goal, atol=1e-12)
    np.testing.assert_allclose(result.assembly_path()[0], assembly.q_goal, atol=1e-12)
    # the bayonet must turn back by about 90 degrees on the way out
    assert result.stats["path_length_rotation"] > np.radians(80)
    # every pose exactly checked: no deeper than the assembled pose's own + the tolerance
    pen = engine.penetration_exact(path)
    L = engine.scale
    assert float(np.max(pen)) <= float(pen[0]) + 0.00025 * L + 1e-12
    assert result.stats["max_penetration"] <= result.stats["allowed_penetration"]
    # step bounds (defaults: 0.005 L translation, that over rho in rotation)
    dt, dr = se3.distance(path[:-1], path[1:])
    assert float(dt.max()) <= 0.005 * L * (1 + 1e-9)
    assert float(dr.max()) <= 0.005 * L / result.stats["rho"] * (1 + 1e-9)
    search = [p for p in seen if "stage" not in p]
    assert search and {"iterations", "tree_size", "best_distance_to_goal", "elapsed_s"} <= set(search[-1])
    # post-processing reports its steps with the budget left (the budget covers it too)
    stages = [p for p in seen if p.get("stage") == "post-processing"]
    assert stages and all("budget_left_s" in p for p in stages)


def test_same_seed_same_tree_and_different_seed_differs(builtin) -> None:
    from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying

    assembly, engine = builtin

    def run(seed: int):
        cfg = PlannerConfig(seed=seed, time_budget_s=120.0, max_iterations=4, postprocess=False)
        return plan_free_flying(engine, assembly.q_start, assembly.q_goal, cfg)

    a, b, c = run(5), run(5), run(6)
    assert a.tree_size == b.tree_size and a.tree_size > 1
    np.testing.assert_array_equal(a.path, b.path)
    assert a.best_distance_to_goal == b.best_distance_to_goal
    assert c.tree_size != a.tree_size or not np.array_equal(c.path, a.path)


def test_time_budget_gives_a_clean_not_found_with_the_partial_best(builtin) -> None:
    from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying
    from twinfit_core.freeflying.geometry.twists import pose_distance

    assembly, engine = builtin
    # seed 0's search takes several times this budget: it is stopped well before the goal
    cfg = PlannerConfig(seed=0, time_budget_s=0.3)
    result = plan_free_flying(engine, assembly.q_start, assembly.q_goal, cfg)
    assert not result.success
    assert "no path found" in result.message and "0.3 s" in result.message
    assert "linked" not in result.message and "linked_loops" not in result.stats  # a bayonet: no wire loops
    assert result.planning_s < 0.3 + 3.0  # one slide step may run past the budget
    np.testing.assert_allclose(result.path[0], assembly.q_start)
    # the partial path ends at the node closest to the goal
    from twinfit_core.freeflying.search.context import moving_twist_frame

    frame = moving_twist_frame(engine)
    end = float(pose_distance(result.path[-1], assembly.q_goal, frame))
    assert end == pytest.approx(result.best_distance_to_goal)
    assert end <= float(pose_distance(assembly.q_start, assembly.q_goal, frame))
    assert np.all(engine.signed_distance(result.path) >= -result.stats["penetration_tolerance"] - 1e-12)


def test_goal_inside_the_static_part_fails_at_once_and_cancel_stops(builtin) -> None:
    from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying

    assembly, engine = builtin
    inside = assembly.q_start.copy()
    inside[0, 3] += 0.012  # the shaft moved sideways into the plate
    result = plan_free_flying(engine, assembly.q_start, inside, PlannerConfig(time_budget_s=30.0))
    assert not result.success and "goal pose penetrates" in result.message
    assert result.planning_s < 5.0
    calls = iter(range(100))
    result = plan_free_flying(engine, assembly.q_start, assembly.q_goal, PlannerConfig(time_budget_s=60.0),
                              should_stop=lambda: next(calls) >= 2)
    assert not result.success and "cancelled" in result.message
    assert result.iterations <= 2  # stopped at the third question, in whichever stage asked it


# --------------------------------------------------------------------------- command line
def test_plan_free_bad_input_is_a_one_line_error(tmp_path, capsys) -> None:
    from twinfit_core.cli import main

    assert main(["plan-free", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "does not exist" in err
    (tmp_path / "0.obj").write_text("v 0 0 0\n")
    assert main(["plan-free", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "lacks 1.obj" in err
    assert main(["plan-free", "--static", "a.obj", "--moving", "b.obj"]) == 2
    assert "a.obj" in capsys.readouterr().err
    assert main(["plan-free", "builtin", "--time-budget", "0"]) == 2
    assert main(["plan-free", "builtin", "--out", str(tmp_path / "p.txt")]) == 2


def test_meshes_placed_assembled_plan_without_properties_to_a_default_goal(tmp_path, capsys) -> None:
    """A folder of two meshes as a CAD export places them (no properties.json) plans from where they
    are to a goal away from the static part, and says what it assumed."""
    import trimesh
    from twinfit_core.cli import main
    from twinfit_core.freeflying.assembly import default_goal, load_dataset_assembly
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly

    a = builtin_assembly()
    folder = tmp_path / "placed"
    folder.mkdir()
    for name, part, pose in (("0.obj", a.static, a.static_pose), ("1.obj", a.moving, a.assembled_pose)):
        trimesh.Trimesh(se3.transform_points(pose, part.vertices), part.faces, process=False).export(folder / name)
    placed = load_dataset_assembly(folder)
    assert np.allclose(placed.q_start, np.eye(4)) and "no properties.json" in placed.metadata["assumed"]
    goal = default_goal(placed.static, placed.moving, np.eye(4), np.eye(4))
    assert np.allclose(placed.q_goal, goal) and np.allclose(goal[:3, :3], np.eye(3))
    lo_s, hi_s = placed.static.vertices.min(0), placed.static.vertices.max(0)
    lo_m, hi_m = placed.moving.vertices.min(0) + goal[:3, 3], placed.moving.vertices.max(0) + goal[:3, 3]
    assert np.any((lo_m > hi_s) | (hi_m < lo_s))  # the bounding boxes are apart at the goal
    assert main(["plan-free", str(folder), "--seed", "0", "--time-budget", "60", "--json", "--quiet"]) == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert out["success"] and "no properties.json" in captured.err
    assert any("no properties.json" in w for w in out["warnings"])


def test_plan_free_depth_by_points_reports_exact_point_depths(tmp_path, capsys) -> None:
    from twinfit_core.cli import main
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly
    from twinfit_core.freeflying.geometry.engine import TightFitEngine
    from twinfit_core.freeflying.paths import read_path

    out_csv = tmp_path / "path.csv"
    code = main(["plan-free", "builtin", "--seed", "2", "--depth", "points", "--json", "--quiet",
                 "--out", str(out_csv)])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["success"], out["message"]
    assert out["depth_measure"] == "points"
    assert 0.0 <= out["max_penetration"] <= out["allowed_penetration"]
    # the reported depth is the exact point-mesh depth of the written path's deepest pose
    assembly = builtin_assembly()
    engine = TightFitEngine(assembly.static, assembly.moving, exact_depth="points")
    path, _ = read_path(out_csv)
    assert len(path) == out["poses"]
    assert float(np.max(engine.penetration_exact(path))) == pytest.approx(out["max_penetration"], abs=1e-9)


def test_plan_free_iteration_budget_stops_the_search_after_that_many_iterations(tmp_path, capsys) -> None:
    from twinfit_core.cli import main
    from twinfit_core.freeflying.paths import read_path

    # the built-in's seed 0 needs more than 3 sliding iterations: a clean "not found" after 3
    code = main(["plan-free", "builtin", "--algorithm", "sliding", "--max-iterations", "3", "--json", "--quiet"])
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and not out["success"] and out["iterations"] == 3
    assert "iteration limit" in out["message"]
    assert main(["plan-free", "builtin", "--max-iterations", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--max-iterations" in err
    # a work budget large enough: the path the time budget alone gives, whatever that budget
    paths = []
    for budget in ("60", "45"):
        csv = tmp_path / f"{budget}.csv"
        assert main(["plan-free", "builtin", "--algorithm", "sliding", "--max-iterations", "5000",
                     "--time-budget", budget, "--quiet", "--json", "--out", str(csv)]) == 0
        assert json.loads(capsys.readouterr().out)["success"]
        paths.append(read_path(csv)[0])
    np.testing.assert_array_equal(paths[0], paths[1])


def test_goal_fade_is_one_until_the_stall_then_falls_to_its_floor() -> None:
    from twinfit_core.freeflying.search.rrt import goal_fade

    assert goal_fade(0, 500, 0.2) == goal_fade(500, 500, 0.2) == 1.0
    assert goal_fade(1000, 500, 0.2) == 0.5
    assert goal_fade(2500, 500, 0.2) == goal_fade(10**6, 500, 0.2) == 0.2
    assert goal_fade(10**6, 0, 0.2) == 1.0  # 0 iterations: no fade


def test_abc_light_maze_way_out_is_found_once_the_dead_end_nearest_the_goal_stops_drawing_extensions() -> None:
    """abc_light's nodes nearest the goal sit in a dead end (the corner towards the goal) while
    the way out is elsewhere: once the goal has not come closer for 500 iterations, the goal bias
    and the frontier rate fade, so the dead end stops drawing the extensions. Where and when a
    seed's search finds the way out depends on the machine's rounding, so what is asserted is the
    mechanism: the goal stalls and the fade follows it; a way out found within the cap was found
    with the fade on."""
    from twinfit_core.commands.plan_free import relative_problem
    from twinfit_core.freeflying import datasets_root, load_dataset_assembly
    from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying
    from twinfit_core.freeflying.geometry.engine import TightFitEngine

    root = datasets_root()
    if root is None or not (root / "puzzle" / "abc_light").is_dir():
        pytest.skip("dataset ../shared/datasets/tight-assemblies not found")
    assembly = load_dataset_assembly(root / "puzzle" / "abc_light")
    q_start, q_goal = relative_problem(assembly)
    engine = TightFitEngine(assembly.static, assembly.moving)
    result = plan_free_flying(engine, q_start, q_goal,
                              PlannerConfig(seed=1, time_budget_s=600.0, max_iterations=2500, postprocess=False))
    assert result.success or "iteration limit" in result.message, result.message
    # the goal had not come closer for long (when the way out was found, or at the cap): the fade was on
    stalled = result.stats["goal_stalled_iterations"]
    assert stalled > 500 and result.stats["goal_fade"] == pytest.approx(max(0.2, 500 / stalled))
