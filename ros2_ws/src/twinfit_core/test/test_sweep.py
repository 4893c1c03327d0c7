"""Sweeps: parsing (one-line errors), the same records on a process pool and on a local Ray instance,
pooled rows with Wilson intervals, and the report files (table, JSON, plots) on a real run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from twinfit_core.algorithms import LABELS
from twinfit_core.errors import InputError
from twinfit_core.sweep import (
    load_sweep,
    parse_sweep,
    pooled_rows,
    run_sweep,
    wilson_interval,
    write_sweep_report,
)

ROOT = Path(__file__).resolve().parents[4]
SMALL = {"assemblies": ["builtin"], "algorithms": ["single_cpw", "gpw"], "seeds": [0, 1],
         "options": [{"collisions": False}], "valid": 2, "max_trials": 6, "time_budget_s": 120,
         "paths": {"builtin": str(ROOT / "config" / "paths" / "builtin.csv")}}


def test_wilson_interval_known_values() -> None:
    lo, hi = wilson_interval(10, 100)
    assert math.isclose(lo, 0.0552, abs_tol=5e-4) and math.isclose(hi, 0.1744, abs_tol=5e-4)
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(20, 20)[1] == 1.0
    assert all(math.isnan(x) for x in wilson_interval(0, 0))


@pytest.mark.parametrize("data, message", [
    ([], "expected a mapping"),
    ({"assemblies": [], "algorithms": ["gpw"], "valid": 1, "time_budget_s": 1}, "'assemblies' must be"),
    ({"assemblies": ["builtin"], "algorithms": ["fast"], "valid": 1, "time_budget_s": 1}, "unknown algorithm"),
    ({"assemblies": ["builtin"], "algorithms": ["gpw"], "valid": 0, "time_budget_s": 1}, "valid >= 1"),
    ({"assemblies": ["builtin"], "algorithms": ["gpw"], "valid": 1, "time_budget_s": 1, "speed": 2}, "unknown key"),
    ({"assemblies": ["builtin"], "algorithms": ["gpw"], "valid": 1, "time_budget_s": 1,
      "options": [{"warp": 1}]}, "every option must be"),
    ({"assemblies": ["builtin"], "algorithms": ["gpw"], "valid": 1, "time_budget_s": 1,
      "paths": {"builtin": "nowhere.csv"}}, "does not exist"),
])
def test_bad_sweeps_are_one_line_errors(data: object, message: str) -> None:
    with pytest.raises(InputError, match=message) as err:
        parse_sweep(data)
    assert "\n" not in str(err.value)


def test_a_sweep_file_expands_to_its_cells(tmp_path: Path) -> None:
    f = tmp_path / "sweep.yaml"
    f.write_text("assemblies: [builtin]\nalgorithms: [gpw, dual_cpw]\nseeds: [0, 1, 2]\nvalid: 3\n"
                 "time_budget_s: 10\noptions: [{}, {collisions: false}]\n")
    sweep = load_sweep(f)
    assert len(sweep.cells) == 12
    assert {c.variant for c in sweep.cells} == {"default", "collisions=False"}
    assert all(c.path_file and c.path_file.endswith("builtin.csv") for c in sweep.cells)  # config/paths
    (tmp_path / "bad.yaml").write_text("assemblies: [builtin\n")
    with pytest.raises(InputError, match="not YAML"):
        load_sweep(tmp_path / "bad.yaml")


def _core(records: list[dict]) -> list[tuple]:
    return [(r["assembly"], r["algorithm"], r["seed"], r["variant"], r["trials"], r["valid"],
             tuple(round(v, 6) for v in r["values"]["makespan_deg"])) for r in records]


@pytest.fixture(scope="module")
def pool_records() -> list[dict]:
    return run_sweep(parse_sweep(SMALL), workers=2)


def test_pool_and_inline_give_the_same_records(pool_records: list[dict]) -> None:
    inline = run_sweep(parse_sweep({**SMALL, "algorithms": ["gpw"]}), workers=1)
    assert _core(inline) == [c for c in _core(pool_records) if c[1] == "gpw"]
    assert all(r["valid"] >= 1 and r["trials"] <= 6 for r in pool_records)


def test_ray_local_gives_the_same_records_as_the_pool(pool_records: list[dict]) -> None:
    pytest.importorskip("ray", reason="ray is not installed (requirements/python.txt)")
    on_ray = run_sweep(parse_sweep(SMALL), ray_address="local")
    assert _core(on_ray) == _core(pool_records)


def test_report_pools_the_seeds_and_writes_table_json_and_plots(pool_records: list[dict], tmp_path: Path) -> None:
    rows = pooled_rows(pool_records)
    assert len(rows) == 2
    for row in rows:
        parts = [r for r in pool_records if r["algorithm"] == row["algorithm"]]
        assert row["trials"] == sum(r["trials"] for r in parts) and row["valid"] == sum(r["valid"] for r in parts)
        lo, hi = row["success_rate_ci95"]
        assert lo <= row["success_rate"] <= hi
    files = write_sweep_report(tmp_path, pool_records, {"sweep": "small"})
    table = files["markdown"].read_text()
    assert "single-arm CPW-IK" in table and "GPW-IK" in table and "[95 % CI]" in table
    # the summary: one line per assembly and algorithm, the success rate of each variant in it
    for row in rows:
        line = next(ln for ln in table.splitlines() if ln.startswith(f"| {row['assembly']} | ") and
                    f" {LABELS[row['algorithm']]} |" in ln)
        assert f"{100.0 * row['success_rate']:.1f} %" in line
    assert sum(row.get("failures", {}).get(k, 0) for row in rows for k in row.get("failures", {})) == \
        sum(r["trials"] - r["valid"] for r in pool_records)
    data = json.loads(files["json"].read_text())
    assert len(data["cells"]) == 4 and len(data["rows"]) == 2 and "collisions=False" in data["reductions_pct"]
    for name in ("makespan_box", "path_error_box", "success_rate"):
        assert name in files and files[name].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_sweep_writes_the_report_and_refuses_mixed_arguments(tmp_path: Path) -> None:
    import subprocess
    import sys

    f = tmp_path / "sweep.yaml"
    f.write_text("assemblies: [builtin]\nalgorithms: [gpw]\nseeds: [0]\nvalid: 1\nmax_trials: 4\n"
                 "time_budget_s: 60\noptions: [{collisions: false}]\n")
    run = subprocess.run([sys.executable, "-m", "twinfit_core.cli", "experiment", "--sweep", str(f),
                          "--out-dir", str(tmp_path / "out"), "--json", "--quiet"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    out = json.loads(run.stdout)
    assert out["rows"][0]["algorithm"] == "gpw" and out["rows"][0]["valid"] == 1
    assert (tmp_path / "out" / "table.md").is_file() and (tmp_path / "out" / "results.json").is_file()
    bad = subprocess.run([sys.executable, "-m", "twinfit_core.cli", "experiment", "--sweep", str(f),
                          "--assembly", "builtin"], capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "not with --sweep" in bad.stderr and "Traceback" not in bad.stderr
    lone = subprocess.run([sys.executable, "-m", "twinfit_core.cli", "experiment", "--assembly", "builtin"],
                          capture_output=True, text=True, timeout=120)
    assert lone.returncode != 0 and "required (or --sweep FILE)" in lone.stderr and "Traceback" not in lone.stderr
