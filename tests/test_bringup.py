"""Bringup: the launch files reference what exists; the launch-free suite runner starts and stops cleanly.

``ros2 launch`` is not available here, so the launch files are checked statically: they parse as
Python, define ``generate_launch_description``, name only installed twinfit executables and only
config files that exist. The suite runner is run for real.
"""

from __future__ import annotations

import ast
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from conftest import REPO, call_service, executable

BRINGUP = REPO / "ros2_ws" / "src" / "twinfit_bringup"
LAUNCH_FILES = sorted((BRINGUP / "launch").glob("*.launch.py"))


def _entry_points() -> set[str]:
    text = (REPO / "ros2_ws" / "src" / "twinfit_ros" / "setup.py").read_text()
    return set(re.findall(r'"(\w+) = twinfit_ros\.\w+:main"', text))


def test_there_are_a_cell_and_a_stubs_launch_file():
    names = {p.name for p in LAUNCH_FILES}
    assert {"twinfit_cell.launch.py", "twinfit_stubs.launch.py"} <= names


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=[p.name for p in LAUNCH_FILES])
def test_launch_file_parses_and_references_existing_things(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in functions
    entry_points = _entry_points()
    for call in (n for n in ast.walk(tree) if isinstance(n, ast.Call)):
        kwargs = {k.arg: k.value for k in call.keywords}
        pkg = kwargs.get("package")
        exe = kwargs.get("executable")
        if isinstance(pkg, ast.Constant) and pkg.value == "twinfit_ros" and isinstance(exe, ast.Constant):
            assert exe.value in entry_points, f"{path.name}: twinfit_ros has no executable {exe.value!r}"
        func = call.func
        if isinstance(func, ast.Name) and func.id in ("_bringup_config", "_config") and call.args:
            arg = call.args[0]
            if isinstance(arg, ast.Constant):
                    assert (BRINGUP / "config" / arg.value).is_file(), f"{path.name}: config/{arg.value} is missing"


def test_suite_file_names_installed_executables_and_existing_params():
    from twinfit_ros.suite import load_suite

    specs = load_suite(BRINGUP / "config" / "suite_stubs.yaml")
    names = {s.executable for s in specs}
    assert {"planner_node", "trajectory_streamer", "fake_ur_driver", "fake_robotiq", "recorder"} <= names
    assert sum(s.executable == "fake_ur_driver" for s in specs) == 2
    assert sum(s.executable == "fake_robotiq" for s in specs) == 2
    for s in specs:
        executable(s.package, s.executable)
        if s.params_file:
            assert (REPO / s.params_file).is_file() or (BRINGUP / "config" / s.params_file).is_file()
    for f in (BRINGUP / "config").glob("*.yaml"):
        yaml.safe_load(f.read_text())


def test_bad_suite_files_are_refused(tmp_path):
    from twinfit_core.errors import InputError
    from twinfit_ros.suite import load_suite

    for text, message in [("processes: []", "non-empty"), ("processes: [{name: a}]", "executable"),
                          ("processes: [{name: a, executable: b, colour: 1}]", "unknown keys"),
                          ("processes: [{name: a, executable: b}, {name: a, executable: c}]", "duplicate")]:
        f = tmp_path / "s.yaml"
        f.write_text(text)
        with pytest.raises(InputError, match=message):
            load_suite(f)


def test_suite_runner_starts_children_and_sigterm_stops_all(tmp_path, ros_node):
    from twinfit_interfaces.srv import GetInfo

    logs = tmp_path / "logs"
    proc = subprocess.Popen(
        [sys.executable, str(executable("twinfit_ros", "suite")), "--no-record", "--log-dir", str(logs),
         "--only", "twinfit_planner,fake_ur_left"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO, start_new_session=True,
    )
    try:
        info = call_service(ros_node, GetInfo, "/twinfit/get_info", GetInfo.Request(), timeout=30)
        assert "builtin" in info.assemblies
        pids = _child_pids(proc.pid)
        assert len(pids) == 2, f"expected 2 children, got {pids}"
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, out
    assert "started twinfit_planner" in out and "started fake_ur_left" in out
    assert "stopped (fake_ur_left=0, twinfit_planner=0)" in out
    for pid in pids:
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text().lower()
    assert (logs / "twinfit_planner.log").is_file() and (logs / "fake_ur_left.log").is_file()


def _child_pids(pid: int) -> list[int]:
    children = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(p) for p in children.read_text().split()] if children.exists() else []
