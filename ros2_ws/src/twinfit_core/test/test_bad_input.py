"""Bad input through the real ``twinfit`` CLI: one line on stderr, exit 2, no traceback, nothing
allocated beyond the limits; warnings and the time budget reach the user."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

CORE = Path(__file__).resolve().parents[1]
POSE0 = ["0", "0", "0", "0", "0", "0"]


def run_cli(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "twinfit_core.cli", *args], capture_output=True, text=True,
                          cwd=CORE, timeout=timeout)


def assert_one_line_error(out: subprocess.CompletedProcess, *words: str) -> str:
    assert out.returncode == 2, (out.returncode, out.stderr[-2000:])
    assert "Traceback" not in out.stderr, out.stderr[-2000:]
    lines = [x for x in out.stderr.strip().splitlines() if ": warning: " not in x]  # warnings qualify, apart
    assert len(lines) == 1, out.stderr[-2000:]
    err = lines[0]
    for w in words:
        assert w in err, err
    return err


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> Path:
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def box(size: float, open_top: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A cube of edge ``size`` centred at the origin, outward faces (the top pair left out when open)."""
    v = (np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) - 0.5) * size
    f = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    if open_top:
        f = [t for t in f if not all(v[i, 2] > 0 for i in t)]
    return v, np.array(f)


def free_pair(tmp_path: Path, static: Path, size: float) -> list[str]:
    """Arguments of a plan-free run: a small cube moving from beside ``static`` to further away."""
    cube = write_obj(tmp_path / "moving.obj", *box(size))
    d = 3 * size
    return ["plan-free", "--static", str(static), "--moving", str(cube), "--static-pose", *POSE0,
            "--assembled-pose", str(d), "0", "0", "0", "0", "0", "--goal-pose", str(2 * d), "0", "0", "0", "0", "0"]


def test_a_sparse_mesh_is_refused_with_the_memory_of_its_field_before_allocating_it(tmp_path):
    # two faces a tenth of a millimetre wide, a metre apart: their box at the spacing the faces
    # ask for is billions of cells
    tri = np.array([[0, 0, 0], [1e-4, 0, 0], [0, 1e-4, 0]])
    v = np.vstack([tri, tri + [1.0, 1.0, 1.0]])
    sparse = write_obj(tmp_path / "sparse.obj", v, np.array([[0, 1, 2], [3, 4, 5]]))
    assert sparse.stat().st_size < 400
    out = run_cli(*free_pair(tmp_path, sparse, 0.01), "--time-budget", "60", "--quiet", timeout=120)
    err = assert_one_line_error(out, "distance field", "would need about", "max_field_mb", "limit of 3 GB")
    assert "MemoryError" not in err


def test_the_field_memory_limit_is_configurable(tmp_path):
    cube = write_obj(tmp_path / "static.obj", *box(0.02))
    out = run_cli(*free_pair(tmp_path, cube, 0.01), "--time-budget", "30", "--quiet", "--max-field-mb", "0.001")
    assert_one_line_error(out, "distance field", "limit of 1.02 kB")
    bad = run_cli(*free_pair(tmp_path, cube, 0.01), "--max-field-mb", "-3")
    assert_one_line_error(bad, "max_field_mb")


def test_mesh_file_and_count_limits_refuse_before_the_work(tmp_path):
    cube = write_obj(tmp_path / "static.obj", *box(0.02))
    out = run_cli(*free_pair(tmp_path, cube, 0.01), "--max-mesh-file-mb", "0.0001")
    assert_one_line_error(out, "static.obj", "more than the limit", "max_file_mb")
    out = run_cli(*free_pair(tmp_path, cube, 0.01), "--max-mesh-faces", "6")
    assert_one_line_error(out, "12 faces", "max_faces")


@pytest.mark.parametrize("content", [bytes(range(256)) * 8, b"v 0 0 0\nv 1 0 0\n\x00\x01\x02\xff\xfe" * 50],
                         ids=["binary", "text-then-binary"])
def test_unreadable_mesh_bytes_are_one_line(tmp_path, content):
    junk = tmp_path / "junk.obj"
    junk.write_bytes(content)
    out = run_cli(*free_pair(tmp_path, junk, 0.01), "--quiet")
    err = assert_one_line_error(out, "cannot read mesh", "junk.obj")
    assert "charset_normalizer" not in err and "No module" not in err


@pytest.mark.parametrize("args,words", [
    (["plan-free", "builtin", "--seed", "-1"], ["--seed", ">= 0"]),
    (["plan-free", "builtin", "--time-budget", "inf"], ["--time-budget", "positive finite"]),
    (["plan-free", "builtin", "--time-budget", "nan"], ["--time-budget"]),
    (["plan", "--seed", "-3"], ["--seed", ">= 0"]),
    (["plan", "--free-flying-budget", "-5"], ["--free-flying-budget", "positive finite"]),
    (["plan", "--time-budget", "inf"], ["--time-budget"]),
    (["plan-free", "builtin", "--seed", "x"], ["--seed"]),
], ids=["seed", "budget-inf", "budget-nan", "plan-seed", "ff-budget", "plan-budget-inf", "seed-not-int"])
def test_bad_numbers_are_one_line_errors(args, words):
    assert_one_line_error(run_cli(*args, timeout=60), *words)


@pytest.mark.parametrize("props", [
    {"q1": ["a", 0, 0, 0, 0, 0], "q2_start": [0] * 6, "q2_end": [0, 0, 1, 0, 0, 0]},
    {"q1": [0] * 6, "q2_start": [0, 0, None, 0, 0, 0], "q2_end": [0, 0, 1, 0, 0, 0]},
    {"q1": [0] * 6, "q2_start": [0] * 6, "q2_end": [0, 0, True, 0, 0, 0]},
    {"q1": [0] * 6, "q2_start": [0] * 6, "q2_end": "up"},
], ids=["string", "null", "bool", "not-a-list"])
def test_non_numeric_properties_are_one_line_errors(tmp_path, props):
    folder = tmp_path / "asm"
    folder.mkdir()
    write_obj(folder / "0.obj", *box(0.02))
    write_obj(folder / "1.obj", *box(0.01))
    (folder / "properties.json").write_text(json.dumps(props))
    assert_one_line_error(run_cli("plan-free", str(folder), "--quiet", timeout=60), "properties.json",
                          "six finite numbers")
    (folder / "properties.json").write_bytes(b"\xff\xfe{\x00")
    assert_one_line_error(run_cli("plan-free", str(folder), "--quiet", timeout=60), "cannot read",
                          "properties.json")


def test_an_open_mesh_warns_on_stderr_and_in_the_json(tmp_path):
    open_box = write_obj(tmp_path / "open.obj", *box(0.02, open_top=True))
    out = run_cli(*free_pair(tmp_path, open_box, 0.01), "--time-budget", "30", "--max-iterations", "200",
                  "--quiet", "--json")
    assert out.returncode in (0, 1), out.stderr[-2000:]
    assert "Traceback" not in out.stderr
    warn = [line for line in out.stderr.splitlines() if "warning:" in line]
    assert warn and "watertight" in warn[0], out.stderr
    got = json.loads(out.stdout)
    assert got["warnings"] and "watertight" in got["warnings"][0]


def test_the_time_budget_covers_the_whole_run_and_is_reported(tmp_path):
    budget = 8.0
    out = run_cli("plan-free", "builtin", "--time-budget", str(budget), "--json", "--quiet", timeout=240)
    assert out.returncode in (0, 1), out.stderr[-2000:]
    got = json.loads(out.stdout)
    b = got["budget"]
    assert b["time_budget_s"] == budget and "the search" in b["covers"] and "exact check" in b["covers"]
    assert b["loading_s"] + b["search_s"] <= budget + 1.0
    # past the deadline only the exact check of the path kept, and the step under way, may run
    assert b["total_s"] <= budget + max(5.0, 2 * (got.get("exact_check_s") or 0.0)), b
    assert b["over_s"] == pytest.approx(max(0.0, b["total_s"] - budget), abs=1e-6)
    if got["success"]:
        assert isinstance(b["cut_short"], list)
    else:
        assert got["message"]
