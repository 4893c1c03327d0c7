"""Experiments: records, the report files (JSON/CSV/markdown/plots) and a real tiny run via the CLI."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from twinfit_core.experiment import PUBLISHED_SUCCESS_RATE, canonical_name, stats
from twinfit_core.experiment_report import load_runs, markdown_table, reductions, update_runs

REQUIRED = ("trials", "valid", "success_rate", "seconds", "seconds_per_valid", "makespan_deg", "path_error_m")


def _record(assembly: str, algorithm: str, makespans: list[float], errors: list[float], trials: int = 50):
    return {"assembly": assembly, "algorithm": algorithm, "objective": "minmax", "seed": 0, "workers": 2,
            "waypoints": 100, "trials": trials, "valid": len(makespans), "success_rate": len(makespans) / trials,
            "seconds": 10.0, "seconds_per_valid": 10.0 / len(makespans), "trials_per_s": trials / 10.0,
            "stopped_reason": "target", "makespan_deg": stats(makespans), "path_error_m": stats(errors),
            "values": {"makespan_deg": makespans, "path_error_m": errors},
            "published_success_rate": PUBLISHED_SUCCESS_RATE[algorithm].get(assembly)}


def test_stats_and_names():
    s = stats([3.0, 1.0, 2.0, math.nan, None])
    assert s == {"best": 1.0, "median": 2.0, "mean": 2.0, "n": 3}
    assert math.isnan(stats([])["best"])
    assert canonical_name("abc_light") == "abc"
    assert canonical_name("/x/y/general/16505") == "16505"


def test_report_accumulates_runs_and_computes_reductions(tmp_path):
    update_runs(tmp_path, _record("16505", "single_cpw", [200.0, 100.0], [2e-4, 4e-4]))
    update_runs(tmp_path, _record("16505", "gpw", [50.0, 150.0], [1e-4, 1e-4]))
    update_runs(tmp_path, _record("16505", "dual_cpw", [90.0, 90.0, 90.0], [3e-4]))
    runs = update_runs(tmp_path, _record("16505", "dual_cpw", [120.0, 60.0], [1.5e-4, 1.5e-4]))  # replaces
    assert [r["algorithm"] for r in runs] == ["single_cpw", "dual_cpw", "gpw"]
    assert len(load_runs(tmp_path)) == 3
    red = reductions(runs)["16505"]
    # single: mean 150, best 100, error mean 3e-4 ; dual: mean 90, best 60, error 1.5e-4 ; gpw: 100, 50, 1e-4
    assert red["dual_cpw"]["makespan_mean"] == pytest.approx(40.0)
    assert red["dual_cpw"]["makespan_best"] == pytest.approx(40.0)
    assert red["dual_cpw"]["path_error_mean"] == pytest.approx(50.0)
    assert red["gpw"]["makespan_mean"] == pytest.approx(100 / 3)
    assert red["gpw"]["makespan_best"] == pytest.approx(50.0)
    summary = json.loads((tmp_path / "results.json").read_text())
    assert summary["reductions"]["16505"]["gpw"]["makespan_best"] == pytest.approx(50.0)
    with open(tmp_path / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["algorithm"] for r in rows] == ["single_cpw", "dual_cpw", "gpw"]
    assert float(rows[1]["makespan_deg_best"]) == 60.0
    md = (tmp_path / "table.md").read_text()
    assert "| 16505 | dual CPW-IK | full |" in md and "28.6%" in md  # published dual success on 16505
    assert "36.7" in md  # the reference code's seconds per valid placement
    assert "| 16505 | GPW-IK | 33.3% | 50.0% | 66.7% |" in md
    for png in ("makespan_box.png", "path_error_box.png", "success_rate.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_markdown_without_single_arm_has_no_measured_reductions():
    md = markdown_table([_record("az", "gpw", [10.0], [1e-4])])
    assert "| az | GPW-IK | full |" in md and "15.6%" in md  # published GPW success on az
    assert "| az | GPW-IK | " in md.split("## Reductions")[0]
    assert "| az |" not in md.split("## Reductions")[1]


def _tiny_path(tmp_path):
    """A 12-pose relative path for the ``box_dataset`` boxes (B2 turned over B1, lowered)."""
    from twinfit_core import se3

    goal = se3.make(se3.rot_x(math.pi), [0.0, 0.0, 0.12])
    assembled = se3.make(se3.rot_x(math.pi) @ se3.rot_z(0.5), [0.0, 0.0, 0.05])
    path_file = tmp_path / "path.npy"
    np.save(path_file, se3.interpolate(goal, assembled, np.linspace(0.0, 1.0, 12)))
    return path_file


@pytest.mark.parametrize("algorithm", ["single_cpw", "gpw"])
def test_cli_experiment_json_on_a_tiny_real_run(tmp_path, box_dataset, capsys, algorithm):
    from twinfit_core.cli import main

    folder, path_file = box_dataset, _tiny_path(tmp_path)
    out_dir = tmp_path / "report"
    rc = main(["experiment", "--assembly", str(folder), "--scale", "1", "--path", str(path_file), "--algorithm",
               algorithm, "--valid", "2", "--time-budget", "120", "--workers", "1", "--seed", "1", "--json",
               "--quiet", "--out-dir", str(out_dir)])
    out = json.loads(capsys.readouterr().out)
    for key in REQUIRED:
        assert key in out, key
    for key in ("makespan_deg", "path_error_m"):
        assert set(out[key]) >= {"best", "median", "mean"}
    assert out["assembly"] == "boxes" and out["algorithm"] == algorithm and out["waypoints"] == 12
    assert rc == 0 and out["valid"] == 2 and out["stopped_reason"] == "target"
    assert out["not_executable"] == "" and out["best_plan_id"]
    assert out["success_rate"] == pytest.approx(2 / out["trials"])
    assert out["seconds_per_valid"] == pytest.approx(out["seconds"] / 2)
    assert 0 < out["makespan_deg"]["best"] <= out["makespan_deg"]["median"] <= max(out["values"]["makespan_deg"])
    assert out["path_error_m"]["best"] >= 0
    runs = json.loads((out_dir / "runs.json").read_text())
    assert [(r["assembly"], r["algorithm"]) for r in runs] == [("boxes", algorithm)]
    assert (out_dir / "table.md").is_file() and (out_dir / "results.csv").is_file()


def test_cli_experiment_checks_the_large_pair_of_06397_and_plans_it(capsys):
    """06397's static part (0.5 m at the reference scale) would reach into the table with R1 at
    home: the operation puts the pair down at a pose chosen for its size instead, so the valid
    placements are checked one by one and the record gives the executable rate and a plan."""
    from pathlib import Path

    from twinfit_core.cli import main
    from twinfit_core.freeflying import datasets_root

    root = datasets_root()
    if root is None or not (root / "general" / "06397").is_dir():
        pytest.skip("dataset ../shared/datasets/tight-assemblies not found")
    path_file = Path(__file__).resolve().parents[4] / "config" / "paths" / "06397.npy"
    rc = main(["experiment", "--assembly", "06397", "--path", str(path_file), "--algorithm", "dual_cpw",
               "--valid", "1", "--max-trials", "150", "--workers", "1", "--json", "--quiet", "--no-report"])
    out = json.loads(capsys.readouterr().out)
    assert rc == (0 if out["valid"] else 1)
    assert out["trials"] == 150 and out["stopped_reason"] == "max_trials"
    if not out["valid"]:  # valid placements are rare on this path: the cell no longer refuses up front
        assert out["not_executable"] == "" and out["checked"] == 0
        return
    assert out["checked"] >= 1 and out["executable"] + out.get("not_checked", 0) <= out["valid"]
    if out["executable"]:
        assert out["not_executable"] == "" and out["best_plan_id"]
        assert 0.0 < out["executable_rate"] <= 1.0
    else:
        assert out["not_executable"] and out["refusals"]


def test_cli_experiment_bad_input(capsys):
    from twinfit_core.cli import main

    assert main(["experiment", "--assembly", "no-such-assembly", "--algorithm", "gpw", "--valid", "1"]) == 2
    assert "unknown assembly" in capsys.readouterr().err


def test_cli_experiment_in_the_toward_moving_arm_region(tmp_path, box_dataset, capsys):
    from twinfit_core.cli import main

    folder, path_file = box_dataset, _tiny_path(tmp_path)
    args = ["experiment", "--assembly", str(folder), "--scale", "1", "--path", str(path_file), "--algorithm",
            "dual_cpw", "--valid", "1", "--time-budget", "120", "--workers", "1", "--seed", "1", "--json",
            "--quiet", "--no-report"]
    assert main(args + ["--region", "toward_moving_arm"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["region"] == "toward_moving_arm" and out["valid"] == 1
    with pytest.raises(SystemExit) as exc:  # an argparse error: one line, exit code 2
        main(args + ["--region", "sideways"])
    assert exc.value.code == 2 and "sideways" in capsys.readouterr().err


def test_records_of_two_cells_or_collision_models_are_kept_apart(tmp_path):
    from twinfit_core.cell.choice import cell_record, load_cell_choice
    from twinfit_core.experiment_report import run_key

    def in_cell(record, choice, model=None):
        cell, source = load_cell_choice(choice, model)
        return dict(record, cell=cell_record(cell, choice, source))

    old = _record("16505", "single_cpw", [200.0, 100.0], [2e-4, 4e-4])  # written before cells were recorded
    assert run_key(old) == run_key(in_cell(old, "default")) == ("16505", "single_cpw", True, "default", "full")
    update_runs(tmp_path, old)
    update_runs(tmp_path, in_cell(_record("16505", "single_cpw", [300.0], [1e-4]), "paper"))
    update_runs(tmp_path, in_cell(_record("16505", "single_cpw", [310.0], [1e-4]), "paper", "full"))
    update_runs(tmp_path, in_cell(_record("16505", "gpw", [150.0], [1e-4]), "paper"))
    runs = update_runs(tmp_path, in_cell(_record("16505", "single_cpw", [250.0], [1e-4]), "paper"))  # replaces
    keys = [run_key(r) for r in runs]
    assert len(keys) == len(set(keys)) == 4
    paper_single = [r for r in runs if run_key(r) == ("16505", "single_cpw", True, "paper", "arms_only")]
    assert [r["makespan_deg"]["best"] for r in paper_single] == [250.0]
    assert any(r["makespan_deg"]["best"] == 100.0 and "cell" not in r for r in runs)  # the old record stays
    # reductions pair runs of the same cell and collision model only
    red = reductions(runs)
    assert red["16505 [paper / arms_only]"]["gpw"]["makespan_mean"] == pytest.approx(40.0)
    assert "gpw" not in red.get("16505", {}) and "gpw" not in red.get("16505 [paper / full]", {})
    md = (tmp_path / "table.md").read_text()
    for label in ("default / full", "paper / arms_only", "paper / full"):
        assert f"| 16505 | single-arm CPW-IK | full | {label} |" in md
    with open(tmp_path / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted((r["cell"], r["collision_model"]) for r in rows if r["algorithm"] == "single_cpw") == [
        ("default", "full"), ("paper", "arms_only"), ("paper", "full")]
