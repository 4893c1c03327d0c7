"""AssemblyPlan: validation, deterministic id, atomic save/load round trips, damaged files."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.errors import InputError
from twinfit_core.plan import AssemblyPlan, make_plan_id


def _plan(n: int = 6, seed: int = 0, **kw) -> AssemblyPlan:
    rng = np.random.default_rng(seed)
    rel = np.stack([se3.make(se3.rot_z(0.1 * i), [0.0, 0.0, 0.01 * i]) for i in range(n)])
    args = dict(plan_id="", assembly="builtin", algorithm="dual_cpw", objective="minmax",
                joint_path=rng.uniform(-3, 3, (n, 12)), relative_path=rel,
                static_pose=se3.make(se3.rot_x(0.3), [0.1, 0.2, 0.3]), moving_pose=se3.make(np.eye(3), [0, 0, 0.4]),
                left_grasp=se3.make(np.eye(3), [0, 0, 0.05]), right_grasp=se3.make(se3.rot_y(0.2), [0, 0.01, 0.05]),
                metrics={"makespan_deg": 123.4, "makespan_s": 0.7, "path_error_m": 1e-4,
                         "path_error_bound_m": 2e-4, "trials": 40, "valid": 3, "success_rate": 0.075,
                         "planning_s": 1.5, "waypoints": n},
                cell_bounds={"base_distance": 0.9, "parts_diameter": 0.2, "cell_size": 1.4, "cell_size_min": 1.05,
                             "single_side_deviation": 0.25}, seed=7)
    args.update(kw)
    return AssemblyPlan(**args)


def _assert_same(a: AssemblyPlan, b: AssemblyPlan) -> None:
    assert a.plan_id == b.plan_id
    for name in ("assembly", "algorithm", "objective", "seed", "metrics", "cell_bounds", "gripper_events"):
        assert getattr(a, name) == getattr(b, name), name
    for name in ("joint_path", "relative_path", "static_pose", "moving_pose", "left_grasp", "right_grasp"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_plan_id_is_deterministic_and_tracks_the_motion():
    a, b = _plan(), _plan()
    assert a.plan_id == b.plan_id and len(a.plan_id) == 16
    jp = a.joint_path.copy()
    jp[3, 5] += 1e-9
    assert _plan(joint_path=jp).plan_id != a.plan_id
    assert _plan(seed=0, algorithm="gpw").plan_id != a.plan_id
    assert make_plan_id("builtin", "dual_cpw", "minmax", 7, a.joint_path, a.relative_path, a.static_pose) == a.plan_id
    assert _plan(plan_id="given").plan_id == "given"
    assert a.waypoints == 6 and a.left_path.shape == a.right_path.shape == (6, 6)


@pytest.mark.parametrize("suffix", [".npz", ".json"])
def test_save_load_round_trip(tmp_path, suffix):
    plan = _plan()
    out = plan.save(tmp_path / "sub" / f"plan{suffix}")
    assert out.is_file()
    assert [p.name for p in out.parent.iterdir()] == [out.name]  # no temp files left behind
    _assert_same(plan, AssemblyPlan.load(out))
    d = plan.to_dict()
    json.dumps(d)
    _assert_same(plan, AssemblyPlan.from_dict(json.loads(json.dumps(d))))


def test_nan_metric_survives_json_as_none(tmp_path):
    plan = _plan(metrics={"path_error_m": math.nan})
    back = AssemblyPlan.load(plan.save(tmp_path / "p.json"))
    assert back.metrics["path_error_m"] is None


@pytest.mark.parametrize("suffix", [".npz", ".json"])
def test_truncated_file_is_a_clear_input_error(tmp_path, suffix):
    f = _plan().save(tmp_path / f"plan{suffix}")
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="plan"):
        AssemblyPlan.load(f)
    f.write_bytes(b"")
    with pytest.raises(InputError):
        AssemblyPlan.load(f)


def test_foreign_and_missing_files(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        AssemblyPlan.load(tmp_path / "nope.npz")
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(InputError, match="not a twinfit plan"):
        AssemblyPlan.load(other)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "twinfit-plan/1", "plan_id": "x"}))
    with pytest.raises(InputError, match="missing field"):
        AssemblyPlan.load(bad)


def test_shape_validation():
    with pytest.raises(InputError, match="joint_path"):
        _plan(joint_path=np.zeros((6, 6)))
    with pytest.raises(InputError, match="relative_path"):
        _plan(relative_path=np.tile(np.eye(4), (5, 1, 1)))
    with pytest.raises(InputError, match="static_pose"):
        _plan(static_pose=np.eye(3))
    jp = np.zeros((6, 12))
    jp[2, 2] = np.nan
    with pytest.raises(InputError, match="NaN"):
        _plan(joint_path=jp)


# --------------------------------------------------------------------------- a real plan from the pipeline


def _box_assembly():
    import trimesh
    from twinfit_core.freeflying.assembly import Assembly
    from twinfit_core.freeflying.geometry.meshes import part_from_arrays

    box = trimesh.creation.box((0.04, 0.04, 0.04))
    static = part_from_arrays(box.vertices, box.faces, name="box0")
    moving = part_from_arrays(box.vertices, box.faces, name="box1")
    assembled = se3.make(se3.rot_x(np.pi) @ se3.rot_z(0.5), [0.0, 0.0, 0.05])
    return Assembly(name="boxes", static=static, moving=moving, static_pose=np.eye(4), assembled_pose=assembled,
                    goal_pose=se3.make(se3.rot_x(np.pi), [0.0, 0.0, 0.12]))


def _box_path(assembly, n: int = 12) -> np.ndarray:
    q_goal = se3.inverse(assembly.static_pose) @ assembly.goal_pose
    q_asm = se3.inverse(assembly.static_pose) @ assembly.assembled_pose
    return se3.interpolate(q_goal, q_asm, np.linspace(0.0, 1.0, n))


@pytest.mark.parametrize("algorithm", ["dual_cpw", "gpw"])
def test_plan_assembly_gives_a_coherent_plan(tmp_path, algorithm):
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.grasps import default_grasps
    from twinfit_core.kinematics import fk
    from twinfit_core.pipeline import plan_assembly

    asm = _box_assembly()
    path = _box_path(asm)
    plan, search = plan_assembly(asm, algorithm, valid_target=2, time_budget_s=30.0, seed=2, workers=1,
                                 relative_path=path)
    assert plan is not None and search.valid == 2
    assert plan.algorithm == algorithm and plan.assembly == "boxes" and plan.seed == 2
    assert plan.objective == ("makespan" if algorithm == "gpw" else "minmax")
    np.testing.assert_array_equal(plan.relative_path, path)
    auto = default_grasps(asm.static.vertices, asm.moving.vertices, path)
    np.testing.assert_allclose(plan.left_grasp, auto[0])
    np.testing.assert_allclose(plan.right_grasp, auto[1])
    cell = default_cell_config()
    tool = cell.tool.tool0_tcp
    p1 = cell.left.base_pose @ fk(plan.joint_path[:, :6], tool=tool) @ plan.left_grasp
    p2 = cell.right.base_pose @ fk(plan.joint_path[:, 6:], tool=tool) @ plan.right_grasp
    np.testing.assert_allclose(p1[0], plan.static_pose, atol=1e-6)
    np.testing.assert_allclose(p2[0], plan.moving_pose, atol=1e-6)
    np.testing.assert_allclose(se3.inverse(p1) @ p2, path, atol=1e-6)
    m = plan.metrics
    assert m["trials"] == search.trials and m["valid"] == 2 and m["waypoints"] == 12
    assert m["success_rate"] == pytest.approx(2 / search.trials)
    assert m["makespan_deg"] > 0 and m["makespan_s"] > 0 and m["planning_s"] > 0
    # the best of the two by the objective
    key = "makespan_deg" if plan.objective == "makespan" else "path_error_m"
    assert m[key] == min(v.result.metrics[key] for v in search.placements)
    cb = plan.cell_bounds
    assert cb["base_distance"] == pytest.approx(0.9)
    assert cb["parts_diameter"] == pytest.approx(2 * 0.04 * math.sqrt(3))
    assert cb["cell_size"] == pytest.approx(0.45 + cb["parts_diameter"] / 2 + 0.85)
    back = AssemblyPlan.load(plan.save(tmp_path / "plan.npz"))
    _assert_same(plan, back)
    again, _ = plan_assembly(asm, algorithm, valid_target=2, time_budget_s=30.0, seed=2, workers=1,
                             relative_path=path)
    assert again is not None and again.plan_id == plan.plan_id


def test_plan_assembly_bad_input():
    from twinfit_core.pipeline import plan_assembly

    asm = _box_assembly()
    with pytest.raises(InputError, match="algorithm"):
        plan_assembly(asm, "rrt", relative_path=_box_path(asm))
    with pytest.raises(InputError, match="objective"):
        plan_assembly(asm, "gpw", objective="fast", relative_path=_box_path(asm))


def test_cli_plan_writes_a_loadable_plan(tmp_path, box_dataset, capsys):
    from twinfit_core.cli import main

    folder = box_dataset
    path_file = tmp_path / "path.npy"
    np.save(path_file, _box_path(_box_assembly()))
    out = tmp_path / "plan.npz"
    rc = main(["plan", "--assembly", str(folder), "--scale", "1", "--path", str(path_file), "--algorithm",
               "dual_cpw", "--valid", "1", "--time-budget", "30", "--workers", "1", "--out", str(out), "--json",
               "--quiet"])
    summary = json.loads(capsys.readouterr().out)
    assert rc == 0 and summary["success"] and summary["valid"] == 1
    plan = AssemblyPlan.load(out)
    assert plan.plan_id == summary["plan_id"] and plan.assembly == "boxes" and plan.waypoints == 12
    assert summary["metrics"]["makespan_deg"] == pytest.approx(plan.metrics["makespan_deg"])
    rc = main(["plan", "--assembly", str(folder), "--scale", "1", "--path", str(path_file), "--valid", "1",
               "--time-budget", "30", "--workers", "1", "--quiet"])
    text = capsys.readouterr().out
    assert rc == 0 and "makespan" in text and "valid of" in text
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((3, 3)))
    assert main(["plan", "--assembly", str(folder), "--path", str(bad), "--quiet"]) == 2
    assert "(N+1, 4, 4)" in capsys.readouterr().err


def test_default_grasps_hold_each_part_at_its_far_end():
    from twinfit_core.grasps import GRASP_DEPTH_M, end_grasp, exit_direction

    rng = np.random.default_rng(4)
    V = rng.uniform(-0.03, 0.05, (200, 3))
    for _ in range(5):
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        g = end_grasp(V, a)
        assert se3.is_rigid(g)
        pts = se3.transform_points(g, V)  # part points in the TCP frame
        assert pts[:, 2].min() == pytest.approx(-GRASP_DEPTH_M)  # depth_m of the part between the fingers
        np.testing.assert_allclose(se3.transform_points(g, V.mean(axis=0)[None])[0, :2], 0.0, atol=1e-12)
        np.testing.assert_allclose(se3.inverse(g)[:3, 2], a, atol=1e-12)  # TCP z = approach (part frame)
    asm = _box_assembly()
    path = _box_path(asm)
    np.testing.assert_allclose(exit_direction(asm.moving.vertices, path), [0.0, 0.0, 1.0], atol=1e-12)
    from twinfit_core.grasps import default_grasps, grasps_clearance

    left, right = default_grasps(asm.static.vertices, asm.moving.vertices, path)
    chosen = grasps_clearance(asm.static.vertices, asm.moving.vertices, path, left, right)
    # B1 from below, B2 from above (the natural pair) keeps the grippers clear; the choice is no worse
    natural = (end_grasp(asm.static.vertices, [0, 0, 1.0]),
               end_grasp(asm.moving.vertices, -(path[-1, :3, :3].T @ [0, 0, 1.0])))
    assert grasps_clearance(asm.static.vertices, asm.moving.vertices, path, *natural) > 0.01
    assert chosen >= grasps_clearance(asm.static.vertices, asm.moving.vertices, path, *natural) - 1e-3
    # a grasp that puts B2's gripper between the parts is caught by the clearance model
    between = end_grasp(asm.moving.vertices, path[-1, :3, :3].T @ [0, 0, 1.0])
    assert grasps_clearance(asm.static.vertices, asm.moving.vertices, path, natural[0], between) < 0


def test_default_grasps_put_the_release_first_where_the_opened_fingers_must_clear_the_parts():
    """B2's grasp whose opened fingers (the cell's default opening) clear both parts at the
    assembled pose by the needed clearance comes first; where none can, the one that comes
    nearest."""
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.grasps import default_grasps, grasps_clearance, release_clearance, release_needs

    asm = _box_assembly()
    path = _box_path(asm)
    V1, V2 = asm.static.vertices, asm.moving.vertices
    opening, needed = release_needs(default_cell_config())
    assert (opening, needed) == (0.085, pytest.approx(0.012))  # the cell's default opening; margin 0.01 + 0.002
    free = default_grasps(V1, V2, path)
    released = release_clearance(V1, V2, path[-1], free[1], opening)
    assert released >= needed  # the boxes release anyway: the same grasps either way
    same = default_grasps(V1, V2, path, release=(opening, needed))
    np.testing.assert_array_equal(same[0], free[0])
    np.testing.assert_array_equal(same[1], free[1])
    # asked for 5 mm more than that grasp leaves: another grasp of B2, which leaves it
    more = default_grasps(V1, V2, path, release=(opening, released + 0.005))
    assert not np.allclose(more[1], free[1])
    assert release_clearance(V1, V2, path[-1], more[1], opening) >= released + 0.005
    assert grasps_clearance(V1, V2, path, *more) > 0.01  # still clear along the path
    # more than any grasp leaves: the nearest, never one that leaves less than the free choice
    most = default_grasps(V1, V2, path, release=(opening, 1.0))
    assert release_clearance(V1, V2, path[-1], most[1], opening) > released


def test_gripper_events_default_round_trip_and_bad_input(tmp_path):
    from twinfit_core.plan import KNUCKLE_CLOSED_RAD, GripperEvent

    plan = _plan(n=6)
    assert plan.gripper_events == [GripperEvent("left", KNUCKLE_CLOSED_RAD, 0),
                                   GripperEvent("right", KNUCKLE_CLOSED_RAD, 0), GripperEvent("right", 0.0, 5)]
    own = _plan(n=6, gripper_events=[{"arm": "right", "position": 0.1, "step": 5},
                                     {"arm": "left", "position": 0.5, "step": 0}])
    assert [e.step for e in own.gripper_events] == [0, 5]  # sorted by step
    for suffix in (".json", ".npz"):
        back = AssemblyPlan.load(own.save(tmp_path / f"own{suffix}"))
        assert back.gripper_events == own.gripper_events
    # a plan file without gripper events reads back with the default events
    d = plan.to_dict()
    del d["gripper_events"]
    assert AssemblyPlan.from_dict(d).gripper_events == plan.gripper_events
    for bad, match in (([{"arm": "middle", "position": 0.0, "step": 0}], "left' or 'right"),
                       ([{"arm": "left", "position": 2.0, "step": 0}], "knuckle angle"),
                       ([{"arm": "left", "position": 0.0, "step": 6}], "outside the joint path"),
                       ([{"arm": "left"}], "arm, position, step")):
        with pytest.raises(InputError, match=match):
            _plan(n=6, gripper_events=bad)


def test_the_planner_returns_the_best_placement_the_streamer_will_execute():
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.pipeline import execution_problem, plan_assembly, plan_operation_end

    asm = _box_assembly()
    cell = default_cell_config()
    plan, search = plan_assembly(asm, "gpw", valid_target=3, time_budget_s=30.0, seed=2, workers=1,
                                 relative_path=_box_path(asm), cell=cell)
    assert plan is not None
    # the streamer's own check, placement by placement (best first), with R1 holding the assembled
    # pair after the release: the plan is the first that passes
    held = plan_operation_end(plan, asm, cell)
    problems = [execution_problem(vp.result.joint_path, cell, after_release=held) for vp in search.placements]
    first = next(i for i, p in enumerate(problems) if not p)
    assert plan.metrics["trial"] == search.placements[first].trial
    assert plan.metrics["skipped_not_executable"] == first
    assert execution_problem(plan.joint_path, cell, after_release=held) == ""


def test_no_search_when_home_itself_is_in_collision():
    """A home inside the table: no operation can start there, whatever the placement; the planner
    says so at once (one line, the pair that collides) instead of searching placements it would
    all refuse."""
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.execution.operation import OperationConfig
    from twinfit_core.pipeline import NotExecutableError, execution_problem, home_problem, plan_assembly

    asm = _box_assembly()
    cell = default_cell_config()
    in_table = OperationConfig(home=(0.3, -1.2, 1.5, -1.9, -1.57, 0.2, -0.3, -1.3, 1.6, -1.8, -1.57, -0.1))
    assert "with open, empty grippers is in collision" in home_problem(cell, in_table)
    assert home_problem(cell) == ""  # the default home is free
    t0 = time.monotonic()
    with pytest.raises(NotExecutableError, match=r"no plan of 'boxes' can be executed: the home configuration "
                                                 r"with open, empty grippers is in collision \(.+ with .+\)"):
        plan_assembly(asm, "gpw", valid_target=2, time_budget_s=30.0, seed=2, workers=1,
                      relative_path=_box_path(asm), cell=cell, operation=in_table)
    assert time.monotonic() - t0 < 25.0  # refused before the search, not after its budget
    # without the check (or without collision checks) the search's best placement is the plan,
    # and the streamer's own check refuses it for the same reason
    plan, _ = plan_assembly(asm, "gpw", valid_target=2, time_budget_s=30.0, seed=2, workers=1,
                            relative_path=_box_path(asm), cell=cell, operation=in_table, check_execution=False)
    assert plan is not None and "skipped_not_executable" not in plan.metrics
    assert "collides" in execution_problem(plan.joint_path, cell, operation=in_table)


def test_a_home_where_the_held_pair_would_touch_the_table_is_not_where_r1_puts_it_down():
    """R1's home 4 cm above the table (TCP, tool down): free for the open, empty gripper, but the
    assembled pair sticks out further. R1 does not carry it home: the planner's plan (checked as the
    streamer checks it) puts the pair down above the table elsewhere; only the world after the
    release, without the pair's put-down poses, refuses it at R1's home."""
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.execution.operation import DEFAULT_HOME, OperationConfig
    from twinfit_core.pipeline import (
        execution_problem,
        home_problem,
        plan_after_release_world,
        plan_assembly,
        plan_operation_end,
    )

    asm = _box_assembly()
    cell = default_cell_config()
    low = OperationConfig(home=(0.0, -2.07, 2.72, -2.21, -1.5708, 0.0) + DEFAULT_HOME)
    assert home_problem(cell, low) == ""
    plan, _ = plan_assembly(asm, "gpw", valid_target=1, time_budget_s=30.0, seed=2, workers=1,
                            relative_path=_box_path(asm), cell=cell, operation=low)
    assert plan is not None
    end = plan_operation_end(plan, asm, cell, low)
    assert not end.home_first and len(end.put_down) and home_problem(cell, low, end) == ""
    assert execution_problem(plan.joint_path, cell, operation=low, after_release=end) == ""
    assert execution_problem(plan.joint_path, cell, operation=low) == ""  # without the parts
    held = plan_after_release_world(plan, asm, cell)
    assert "the put_down motion collides" in execution_problem(plan.joint_path, cell, operation=low,
                                                               after_release=held)


def test_no_search_when_no_put_down_pose_keeps_the_pair_above_the_table():
    """A put-down clearance no arm reaches (2 m above the table): no operation can end, whatever the
    placement; the planner says so at once, before searching."""
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.execution.operation import OperationConfig
    from twinfit_core.pipeline import NotExecutableError, plan_assembly

    asm = _box_assembly()
    high = OperationConfig(put_down_clearance_m=2.0)
    t0 = time.monotonic()
    with pytest.raises(NotExecutableError, match=r"no plan of 'boxes' can be executed: no put-down pose for the "
                                                 r"assembled pair: .* 2\.000 m above the table"):
        plan_assembly(asm, "gpw", valid_target=1, time_budget_s=30.0, seed=2, workers=1,
                      relative_path=_box_path(asm), cell=default_cell_config(), operation=high)
    assert time.monotonic() - t0 < 25.0  # refused before the search, not after its budget


def _refusing(monkeypatch, refuse: int | None) -> list[int]:
    """``pipeline.execution_problem`` refusing its first ``refuse`` calls (all when None), then
    the real check; the list grows by one per call."""
    from twinfit_core import pipeline

    real = pipeline.execution_problem
    asked: list[int] = []

    def refuse_first(joint_path, *args, **kwargs):
        asked.append(len(asked))
        if refuse is None or len(asked) <= refuse:
            return "refused for the test"
        return real(joint_path, *args, **kwargs)

    monkeypatch.setattr(pipeline, "execution_problem", refuse_first)
    return asked


def test_when_no_valid_placement_is_executable_the_search_continues_from_its_next_trial(monkeypatch):
    """The first three valid placements refused: the planner searches on from the next trial (for
    1 more valid placement, then 2 more) and ends with the trials and valid placements of one
    search for four (none run twice); its plan is the best of the last round."""
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.pipeline import plan_assembly

    asm = _box_assembly()
    cell = default_cell_config()
    args = dict(time_budget_s=60.0, seed=2, workers=1, relative_path=_box_path(asm), cell=cell)
    _, whole = plan_assembly(asm, "gpw", valid_target=4, check_execution=False, **args)
    by_trial = sorted(whole.placements, key=lambda v: v.trial)
    asked = _refusing(monkeypatch, 3)
    reports: list[dict] = []
    plan, search = plan_assembly(asm, "gpw", valid_target=1, progress=reports.append, **args)
    assert len(asked) == 4
    # progress counts over the whole search, not from 0 again in each round
    counts = [(r["trials"], r["valid"]) for r in reports if "trials" in r]
    assert counts == sorted(counts) and counts[-1] == (search.trials, search.valid)
    assert [r["extending_to"] for r in reports if r.get("stage") == "execution_check"] == [2, 4]
    assert reports[-1]["best_makespan_deg"] == min(v.result.metrics["makespan_deg"] for v in search.placements)
    assert search.trials == whole.trials and search.valid == 4
    assert sorted(v.trial for v in search.placements) == [v.trial for v in by_trial]
    assert search.failures["not executable"] == 3
    # rounds of 1, 1 and 2 valid placements, each checked best first (by makespan): the last
    # round's better one is the third refused, so the plan is the other; "skipped" counts the
    # refused placements ranked above the plan
    last_two = sorted(by_trial[2:], key=lambda v: v.result.metrics["makespan_deg"])
    assert plan is not None and plan.metrics["trial"] == last_two[1].trial
    skipped = int(plan.metrics["skipped_not_executable"])
    assert search.placements[skipped].trial == last_two[1].trial


def test_searching_on_for_an_executable_placement_stays_within_the_budget(monkeypatch):
    """Every valid placement refused and no limit on the extensions: the searches and checks
    together stop at the one time budget (plus at most a trial and a check)."""
    from twinfit_core import pipeline
    from twinfit_core.cell.config import default_cell_config

    asm = _box_assembly()
    _refusing(monkeypatch, None)
    monkeypatch.setattr(pipeline, "MAX_SEARCH_EXTENSIONS", 1000)
    t0 = time.monotonic()
    plan, search = pipeline.plan_assembly(asm, "gpw", valid_target=1, time_budget_s=6.0, seed=2, workers=1,
                                          relative_path=_box_path(asm), cell=default_cell_config())
    wall = time.monotonic() - t0
    assert plan is None and search.valid >= 2  # it did search on
    assert search.failures["not executable"] == search.valid
    assert search.stopped_reason.startswith("budget; none of the")
    assert search.seconds <= 6.0 + 2.0 and wall < 6.0 + 10.0


def test_the_registrys_alpha_plans_with_a_grasp_that_releases():
    """The registry's alpha (the dataset's linked wire loops, in metres): the free-flying planner
    (the coupled ride), default grasps and the placement search give an executable GPW-IK plan
    whose grasp of B2 leaves R2's opened fingers the release clearance at the assembled pose."""
    from pathlib import Path

    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.grasps import release_clearance, release_needs
    from twinfit_core.pipeline import plan_assembly
    from twinfit_core.registry import build_assembly, load_registry

    repo = Path(__file__).resolve().parents[4]
    if not (repo.parent / "shared" / "datasets" / "tight-assemblies" / "puzzle" / "alpha").is_dir():
        pytest.skip("the dataset is not beside the repository (../shared/datasets/tight-assemblies)")
    asm = build_assembly(load_registry(repo / "config" / "assemblies.yaml").get("alpha"))
    # the search stops at its second valid placement: the budget only bounds a slow or loaded machine
    plan, search = plan_assembly(asm, "gpw", valid_target=2, time_budget_s=300.0, seed=0, workers=1)
    assert plan is not None, search.summary()
    opening, needed = release_needs(default_cell_config())
    assert release_clearance(asm.static.vertices, asm.moving.vertices, plan.relative_path[-1], plan.right_grasp,
                             opening) >= needed
    assert plan.metrics["makespan_deg"] > 0.0


# --------------------------------------------------------------------------- the cell a plan was planned in
def _paper_cell(collision_model=None):
    from twinfit_core.cell.choice import cell_for_assembly, load_cell_choice

    class Named:
        name = "az"

    cell, _ = load_cell_choice("paper", collision_model)
    return cell_for_assembly(cell, Named())


@pytest.mark.parametrize("suffix", [".npz", ".json"])
def test_a_plan_records_its_cell_and_is_refused_in_another(tmp_path, suffix):
    from twinfit_core.cell.choice import cell_record, load_cell_choice
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.plan_store import PlanStore

    paper = _paper_cell()
    plan = _plan(cell=cell_record(paper))
    path = plan.save(tmp_path / f"{plan.plan_id}{suffix}")
    back = AssemblyPlan.load(path)
    assert back.cell["name"] == "paper" and back.cell["collision_model"] == "arms_only"
    assert back.cell["model"] == "ur5_cb" and back.cell["gripper"] == "none"
    _assert_same(plan, back)
    assert AssemblyPlan.load(path, cell=paper).plan_id == plan.plan_id  # its own cell: accepted
    with pytest.raises(InputError) as err:
        AssemblyPlan.load(path, cell=default_cell_config())
    msg = str(err.value)
    assert "\n" not in msg and f"plan {plan.plan_id} was planned in the paper cell" in msg
    assert "not in the cell in use (default: ur5e, collision model full" in msg and "--cell paper" in msg
    with pytest.raises(InputError, match="planned in the paper cell"):
        PlanStore(tmp_path).load(plan.plan_id, cell=load_cell_choice("default")[0])
    # the paper cell with the full collision model is another cell for this plan
    with pytest.raises(InputError, match="collision model arms_only vs full"):
        PlanStore(tmp_path).load(plan.plan_id, cell=_paper_cell("full"))
    assert PlanStore(tmp_path).load(plan.plan_id, cell=paper).cell == back.cell


def test_a_plan_without_a_cell_loads_as_the_default_cells(tmp_path):
    from pathlib import Path

    from twinfit_core.cell.config import default_cell_config, load_cell_config

    d = _plan().to_dict()
    assert "cell" not in d  # built without a cell: none recorded
    old = tmp_path / "old.json"
    old.write_text(json.dumps(d))
    plan = AssemblyPlan.load(old)
    assert plan.cell["name"] == "default" and plan.cell["model"] == "ur5e" and plan.cell["collision_model"] == "full"
    assert AssemblyPlan.load(old, cell=default_cell_config()).plan_id == plan.plan_id
    # the default cell's file is the same cell (compared by content, not by name)
    repo = Path(__file__).resolve().parents[4]
    assert AssemblyPlan.load(old, cell=load_cell_config(repo / "config" / "cell.yaml")).plan_id == plan.plan_id
    with pytest.raises(InputError, match="planned in the default cell .*arm model ur5e vs ur5_cb"):
        AssemblyPlan.load(old, cell=_paper_cell())
