"""twinfit suite: the launch-free process runner (``make up``) for machines without ``ros2 launch``.

Starts the processes of a suite file (default: ``twinfit_bringup/config/suite_stubs.yaml``: the
planner, the trajectory streamer, two fake UR5e drivers, two fake Robotiq grippers and the
recorder) as child processes with their parameters, prints where their logs are, and waits.
SIGINT (Ctrl-C) or SIGTERM stops them all: SIGINT to each, in reverse start order, then SIGKILL
after ``--stop-timeout`` seconds. If a child exits on its own, the others are stopped and the suite
exits 1.

Suite file::

    processes:
      - name: planner                  # unique; also the log file name
        package: twinfit_ros           # default twinfit_ros
        executable: planner_node
        params_file: config/planner.yaml   # optional, relative to the working directory
        args: ["-p", "workers:=1"]     # optional extra --ros-args arguments
        optional: false                # true: skipped (with a note) if not installed
        role: recorder                 # optional; ``--no-record`` skips role recorder

Usage: ``suite [--config FILE] [--record DIR | --no-record] [--log-dir DIR] [--only a,b]``.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from twinfit_core.errors import InputError


@dataclass(frozen=True)
class ProcessSpec:
    """One child process of the suite."""

    name: str
    executable: str
    package: str = "twinfit_ros"
    params_file: str = ""
    args: tuple[str, ...] = ()
    optional: bool = False
    role: str = ""
    env: dict[str, str] = field(default_factory=dict)


def bringup_config_dirs() -> list[Path]:
    """The installed ``share/twinfit_bringup/config`` directories, then the source tree's."""
    dirs = []
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        d = Path(prefix) / "share" / "twinfit_bringup" / "config"
        if prefix and d.is_dir():
            dirs.append(d)
    for parent in Path(__file__).resolve().parents:
        for d in (parent / "twinfit_bringup" / "config", parent / "src" / "twinfit_bringup" / "config"):
            if d.is_dir():
                dirs.append(d)
    return dirs


def bringup_config(name: str) -> Path | None:
    """The first ``twinfit_bringup/config/<name>`` that exists (installed first, then source)."""
    return next((d / name for d in bringup_config_dirs() if (d / name).is_file()), None)


def find_executable(package: str, name: str) -> Path | None:
    """``<prefix>/lib/<package>/<name>`` of the first AMENT_PREFIX_PATH entry (or repo install) with it."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for parent in Path(__file__).resolve().parents:
        if (parent / "ros2_ws" / "install").is_dir():
            prefixes.append(str(parent / "ros2_ws" / "install" / package))
            break
    for prefix in prefixes:
        candidate = Path(prefix) / "lib" / package / name
        if candidate.is_file():
            return candidate
    return None


def load_suite(path: str | os.PathLike[str]) -> list[ProcessSpec]:
    """Read and validate a suite file."""
    import yaml

    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise InputError(f"cannot read suite file {p}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise InputError(f"{p}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict) or not isinstance(data.get("processes"), list) or not data["processes"]:
        raise InputError(f"{p}: expected a mapping with a non-empty 'processes' list")
    specs: list[ProcessSpec] = []
    known = {"name", "executable", "package", "params_file", "args", "optional", "role", "env"}
    for i, raw in enumerate(data["processes"]):
        where = f"{p}: processes[{i}]"
        if not isinstance(raw, dict) or not raw.get("name") or not raw.get("executable"):
            raise InputError(f"{where}: needs 'name' and 'executable'")
        unknown = set(raw) - known
        if unknown:
            raise InputError(f"{where}: unknown keys {sorted(unknown)}")
        args = raw.get("args") or []
        if not isinstance(args, list) or not all(isinstance(a, str) for a in args):
            raise InputError(f"{where}: args must be a list of strings")
        spec = ProcessSpec(
            name=str(raw["name"]), executable=str(raw["executable"]), package=str(raw.get("package", "twinfit_ros")),
            params_file=str(raw.get("params_file") or ""), args=tuple(args), optional=bool(raw.get("optional")),
            role=str(raw.get("role") or ""), env={str(k): str(v) for k, v in (raw.get("env") or {}).items()},
        )
        if spec.name in {s.name for s in specs}:
            raise InputError(f"{where}: duplicate name {spec.name!r}")
        specs.append(spec)
    return specs


class Suite:
    """Child processes started from specs; :meth:`stop` ends them (also as a context manager)."""

    def __init__(self, specs: Sequence[ProcessSpec], log_dir: str | os.PathLike[str],
                 extra_args: dict[str, list[str]] | None = None, env: dict[str, str] | None = None,
                 echo: TextIO | None = None) -> None:
        self.specs = list(specs)
        self.log_dir = Path(log_dir)
        self.extra_args = extra_args or {}
        self.env = {**os.environ, **(env or {})}
        self.echo = echo
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.logs: dict[str, Path] = {}
        self._files: list[Any] = []

    def __enter__(self) -> Suite:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def command(self, spec: ProcessSpec) -> list[str] | None:
        exe = find_executable(spec.package, spec.executable)
        if exe is None:
            if spec.optional:
                return None
            raise InputError(f"{spec.package}/{spec.executable} is not installed (run `make build`)")
        ros_args: list[str] = []
        if spec.params_file:
            params = Path(spec.params_file)
            if not params.is_absolute() and not params.is_file():
                params = bringup_config(params.name) or params
            if not params.is_file():
                raise InputError(f"suite process {spec.name}: params file {spec.params_file} not found")
            ros_args += ["--params-file", str(params)]
        ros_args += list(spec.args) + self.extra_args.get(spec.name, [])
        return [sys.executable, str(exe), *(["--ros-args", *ros_args] if ros_args else [])]

    def start(self) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        commands = {spec.name: self.command(spec) for spec in self.specs}  # all checked before any starts
        for spec in self.specs:
            cmd = commands[spec.name]
            if cmd is None:
                self._say(f"skipping {spec.name}: {spec.package}/{spec.executable} is not installed")
                continue
            log = self.log_dir / f"{spec.name}.log"
            fh = open(log, "wb")  # noqa: SIM115 - closed in stop()
            self._files.append(fh)
            self.procs[spec.name] = subprocess.Popen(
                cmd, stdout=fh, stderr=subprocess.STDOUT, env={**self.env, **spec.env}, start_new_session=True
            )
            self.logs[spec.name] = log
            self._say(f"started {spec.name} (pid {self.procs[spec.name].pid}), log {log}")

    def exited(self) -> dict[str, int]:
        """Children that have exited, with their exit codes."""
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def stop(self, timeout: float = 10.0) -> dict[str, int]:
        """SIGINT to every child in reverse order, SIGKILL after ``timeout``; exit codes by name."""
        for name in reversed(list(self.procs)):
            proc = self.procs[name]
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout
        codes: dict[str, int] = {}
        for name in reversed(list(self.procs)):
            proc = self.procs[name]
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self._say(f"{name} did not stop within {timeout:g} s: killing it")
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
            codes[name] = proc.returncode
        for fh in self._files:
            fh.close()
        self._files.clear()
        return codes

    def _say(self, text: str) -> None:
        if self.echo is not None:
            print(f"twinfit suite: {text}", file=self.echo, flush=True)


def default_suite_file() -> Path | None:
    return bringup_config("suite_stubs.yaml")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="suite", description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="suite file (default: twinfit_bringup/config/suite_stubs.yaml)")
    parser.add_argument("--record", metavar="DIR", help="bag directory of the recorder (default: bags/rec-<time>)")
    parser.add_argument("--no-record", action="store_true", help="do not start the recorder")
    parser.add_argument("--log-dir", default="", help="child logs (default: log/suite-<time>)")
    parser.add_argument("--only", default="", help="comma-separated process names to start")
    parser.add_argument("--stop-timeout", type=float, default=10.0)
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    from rclpy.utilities import remove_ros_args

    args = build_parser().parse_args(remove_ros_args(list(sys.argv[1:] if argv is None else argv)))
    try:
        config = Path(args.config) if args.config else default_suite_file()
        if config is None:
            raise InputError("no suite file: give --config FILE")
        specs = load_suite(config)
        if args.no_record:
            specs = [s for s in specs if s.role != "recorder"]
        if args.only:
            wanted = {n.strip() for n in args.only.split(",") if n.strip()}
            unknown = wanted - {s.name for s in specs}
            if unknown:
                raise InputError(f"--only: unknown process names {sorted(unknown)}")
            specs = [s for s in specs if s.name in wanted]
        extra = {}
        if args.record:
            extra = {s.name: ["-p", f"output:={args.record}"] for s in specs if s.role == "recorder"}
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        suite = Suite(specs, Path(args.log_dir or f"log/suite-{stamp}"), extra, echo=sys.stdout)
        suite.start()
    except InputError as exc:
        print(f"twinfit suite: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None

    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"twinfit suite: {len(suite.procs)} processes running; Ctrl-C stops them", flush=True)
    code = 0
    while not stop.wait(0.5):
        dead = suite.exited()
        if dead:
            for name, rc in dead.items():
                print(f"twinfit suite: {name} exited with code {rc} (log {suite.logs[name]})", file=sys.stderr)
            code = 1
            break
    codes = suite.stop(args.stop_timeout)
    bad = {n: c for n, c in codes.items() if c not in (0, -signal.SIGINT, 130)}
    print(f"twinfit suite: stopped ({', '.join(f'{n}={c}' for n, c in codes.items())})", flush=True)
    raise SystemExit(code or (1 if bad else 0))


if __name__ == "__main__":
    main()
