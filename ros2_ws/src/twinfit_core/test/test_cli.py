"""The twinfit CLI contract: help, one-line errors with exit 2, bench JSON files."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from twinfit_core import cli
from twinfit_core.commands import _output

CORE = Path(__file__).resolve().parents[1]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "twinfit_core.cli", *args], capture_output=True, text=True,
                          cwd=CORE, timeout=120)


def test_help_lists_available_subcommands():
    out = run_cli("--help")
    assert out.returncode == 0
    assert "bench" in out.stdout


def test_bad_arguments_give_one_line_and_exit_2():
    out = run_cli("no-such-command")
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0
    assert "Traceback" not in out.stderr


def test_unavailable_benchmark_is_a_clean_error(monkeypatch, capsys, tmp_path):
    from twinfit_core.commands import bench

    monkeypatch.setattr(bench, "_load", lambda name: None)
    assert cli.main(["bench", "execution", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "not available" in err and err.count("\n") == 1


def test_json_output_has_no_nan_and_table_formats():
    text = _output.dumps({"a": float("nan"), "b": [1.5, 2]})
    assert json.loads(text) == {"a": None, "b": [1.5, 2]}
    table = _output.format_table([{"x": 1.0, "y": "a"}, {"x": 2.25}])
    assert table.splitlines()[0].split() == ["x", "y"]


@pytest.mark.parametrize("name", ["kinematics"])
def test_bench_writes_json_file(name, tmp_path):
    out = run_cli("bench", name, "--quick", "--out", str(tmp_path))
    if out.returncode == 2 and "not available" in out.stderr:
        pytest.skip(f"benchmark {name} not in this build")
    assert out.returncode == 0, out.stderr
    data = json.loads((tmp_path / f"{name}.json").read_text())
    assert data["name"] == name and data["summary"]
    assert not list(tmp_path.glob(".*.tmp"))
