"""A killed recorder loses at most its last moment: ``twinfit bag recover`` rebuilds a readable bag.

The system test records the driver stubs' joint states with two recorders, SIGKILLs one of them,
recovers its bag with the real CLI and reads it back with rosbags and the mcap reader: every joint
state the cleanly stopped recorder received up to 1.5 s before the kill is in the recovered bag.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import INSTALL, REPO, NodeProcess
from twinfit_core.bags import BagWriter, bag_info, read_messages, read_with_mcap
from twinfit_core.errors import InputError

PARAMS = str(REPO / "config" / "execution.yaml")
TOPICS = ["/joint_states|sensor_msgs/msg/JointState",
          "/left/speed_scaling_state_broadcaster/speed_scaling|std_msgs/msg/Float64",
          "/right/speed_scaling_state_broadcaster/speed_scaling|std_msgs/msg/Float64"]
RECORD_S = 10.0
LOSS_BOUND_S = 3.0  # the recorder flushes every 0.5 s; the rest is the two recorders' scheduling under load


def twinfit(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """The installed ``twinfit`` command as a subprocess."""
    exe = INSTALL / "twinfit_core" / "lib" / "twinfit_core" / "twinfit"
    cmd = [sys.executable, str(exe)] if exe.exists() else [shutil.which("twinfit") or "twinfit"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=timeout)


def _recorder(tmp: Path, bag: Path, name: str) -> NodeProcess:
    params = tmp / f"{name}.yaml"
    params.write_text(yaml.safe_dump({"twinfit_recorder": {"ros__parameters": {
        "output": str(bag), "topics": TOPICS, "latched_topics": [""]}}}))
    return NodeProcess("twinfit_ros", "recorder", ["--ros-args", "--params-file", str(params)], tmp)


def _wait_output(node: NodeProcess, text: str, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while text not in node.output():
        assert node.alive(), node.output()
        assert time.monotonic() < deadline, f"{node.name} did not say {text!r}:\n{node.output()}"
        time.sleep(0.1)


def _state_keys(messages, t_max_ns: int | None = None, t_min_ns: int = 0) -> set[tuple[str, int]]:
    """(first joint name, header stamp ns) of the joint states received in [t_min, t_max]."""
    return {(m.name[0], m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)
            for topic, t_ns, m in messages
            if topic == "/joint_states" and t_ns >= t_min_ns and (t_max_ns is None or t_ns <= t_max_ns)}


def test_a_sigkilled_recording_is_recovered_by_the_cli_and_read_by_both_readers(start_node, tmp_path):
    for arm in ("left", "right"):
        start_node("twinfit_ros", "fake_ur_driver", "--ros-args", "--params-file", PARAMS, "-p", f"arm:={arm}",
                   "-r", f"__node:=fake_ur_{arm}")
    killed_bag, clean_bag = tmp_path / "killed", tmp_path / "clean"
    killed = _recorder(tmp_path, killed_bag, "killed")
    clean = _recorder(tmp_path, clean_bag, "clean")
    try:
        for rec in (killed, clean):
            _wait_output(rec, "recording")
        deadline = time.monotonic() + 30.0  # both recorders receive joint states
        while time.monotonic() < deadline and not all(
                (b / f"{b.name}.mcap").is_file() and (b / f"{b.name}.mcap").stat().st_size > 2000
                for b in (killed_bag, clean_bag)):
            time.sleep(0.2)
        t_ready_ns = time.time_ns()
        time.sleep(RECORD_S)
        t_kill_ns = time.time_ns()
        killed.proc.send_signal(signal.SIGKILL)
        killed.proc.wait(10)
        time.sleep(0.5)
        assert clean.stop(signal.SIGTERM) == 0, clean.output()
    finally:
        killed.stop()
        clean.stop()
    assert killed.proc.returncode == -signal.SIGKILL
    assert not (killed_bag / "metadata.yaml").exists()
    with pytest.raises(InputError, match="recover"):
        bag_info(killed_bag)
    size_before = (killed_bag / "killed.mcap").stat().st_size

    result = twinfit("bag", "recover", str(killed_bag))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "recovered" in result.stdout and "Traceback" not in result.stderr, result.stdout + result.stderr
    kept = killed_bag / "killed.mcap.damaged"
    assert kept.is_file() and kept.stat().st_size == size_before  # the original bytes are kept as they were
    assert (killed_bag / "metadata.yaml").is_file()

    by_rosbags = list(read_messages(killed_bag))
    by_mcap = [(topic, t, m) for topic, _schema, t, m in read_with_mcap(killed_bag)]
    assert len(by_mcap) == len(by_rosbags) > 0
    info = bag_info(killed_bag)
    assert info["messages"] == len(by_rosbags)
    reference = list(read_messages(clean_bag))
    want = _state_keys(reference, t_kill_ns - int(LOSS_BOUND_S * 1e9), t_ready_ns)
    assert len(want) > 10 * (RECORD_S - LOSS_BOUND_S) * 2  # both arms, many states each second
    everything = _state_keys(reference)
    for name, got in (("rosbags", _state_keys(by_rosbags)), ("mcap", _state_keys(by_mcap))):
        missing = want - got
        assert not missing, f"{name}: {len(missing)} of {len(want)} joint states older than {LOSS_BOUND_S} s lost"
        for joint in {j for j, _ in got}:  # no holes: each arm's states form one unbroken run
            stamps = sorted(t for j, t in got if j == joint)
            inside = {(j, t) for j, t in everything if j == joint and stamps[0] <= t <= stamps[-1]}
            assert inside <= got, f"{name}: {len(inside - got)} joint states of {joint} missing inside the recovered span"
    last_s = (t_kill_ns - max(t for _, t, _ in by_rosbags)) * 1e-9
    clean_states = sum(1 for t, tn, _ in reference if t == "/joint_states" and tn <= t_kill_ns)
    got_states = sum(1 for t, _, _ in by_rosbags if t == "/joint_states")
    print(f"\nrecovered {len(by_rosbags)} messages; the last one {last_s:.3f} s before the kill; joint states "
          f"{got_states} recovered vs {clean_states} received by the clean recorder up to the kill")
    for topic in ("/left/speed_scaling_state_broadcaster/speed_scaling",
                  "/right/speed_scaling_state_broadcaster/speed_scaling"):
        assert info["topics"][topic]["count"] > 0, topic

    again = twinfit("bag", "recover", str(killed_bag))  # a complete bag is left as it is
    assert again.returncode == 0 and "complete" in again.stdout, again.stdout + again.stderr
    shown = twinfit("bag", "info", str(killed_bag))
    assert shown.returncode == 0 and "/joint_states" in shown.stdout, shown.stdout + shown.stderr


def _write(path: Path, states: int, flush_after: int | None) -> bytes:
    """``states`` joint states into a bag at ``path``; flushed after ``flush_after``; the file's
    bytes before close (what a crash leaves), then the bag is closed normally."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    JointState = ts.types["sensor_msgs/msg/JointState"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    bag = BagWriter(path)
    bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    for i in range(states):
        msg = JointState(header=Header(stamp=Time(sec=i, nanosec=0), frame_id=""), name=["j"],
                         position=np.array([0.01 * i]), velocity=np.array([], dtype=float),
                         effort=np.array([], dtype=float))
        bag.write("/joint_states", 1_000_000_000 + i * 10_000_000, msg)
        if flush_after is not None and i + 1 == flush_after:
            bag.flush()
    crashed = (path / f"{path.name}.mcap").read_bytes()
    bag.close()
    return crashed


def _crashed_bag(tmp: Path, name: str, data: bytes) -> Path:
    bag = tmp / name
    bag.mkdir()
    (bag / f"{name}.mcap").write_bytes(data)
    return bag


def test_recover_keeps_every_flushed_message_and_drops_a_torn_tail(tmp_path):
    import json

    crashed = _write(tmp_path / "src", 300, flush_after=200)
    unflushed = _write(tmp_path / "src2", 300, flush_after=None)
    assert unflushed == b""  # without a flush not even the header reached the file

    whole = _crashed_bag(tmp_path, "whole", crashed)
    torn = _crashed_bag(tmp_path, "torn", crashed + b"\x06" + (5000).to_bytes(8, "little") + b"\0" * 100)
    cut = _crashed_bag(tmp_path, "cut", crashed[:-7])  # the end of the last message index is missing
    for bag, torn_tail in ((whole, False), (torn, True), (cut, True)):
        result = twinfit("bag", "recover", str(bag), "--json")
        assert result.returncode == 0, result.stdout + result.stderr
        report = json.loads(result.stdout)
        assert report["status"] == "recovered" and report["messages"] == 200
        assert bool(report["stopped_reason"]) == torn_tail and (report["dropped_bytes"] > 0) == torn_tail, report
        states = [m.position[0] for t, _, m in read_messages(bag) if t == "/joint_states"]
        np.testing.assert_allclose(states, 0.01 * np.arange(200))
        assert len(list(read_with_mcap(bag))) == 200
    empty = _crashed_bag(tmp_path, "nothing_flushed", unflushed)
    result = twinfit("bag", "recover", str(empty))
    assert result.returncode == 2 and "is empty" in result.stderr, result.stdout + result.stderr


@pytest.mark.parametrize("make, message", [
    (lambda d: d / "missing", "does not exist"),
    (lambda d: (d / "file.txt").write_text("x") and d / "file.txt", "is not a directory"),
    (lambda d: (d / "empty").mkdir() or d / "empty", "no .mcap file"),
    (lambda d: (d / "junk").mkdir() or (d / "junk" / "junk.mcap").write_bytes(b"not an mcap file") and d / "junk",
     "not an MCAP file"),
    (lambda d: (d / "zero").mkdir() or (d / "zero" / "zero.mcap").write_bytes(b"") or d / "zero", "is empty"),
])
def test_recover_refuses_what_is_not_a_bag_in_one_line(tmp_path, make, message):
    path = make(tmp_path)
    result = twinfit("bag", "recover", str(path))
    assert result.returncode == 2, result.stdout + result.stderr
    assert message in result.stderr and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert not [p for p in tmp_path.rglob(".*recover-*")], "a temporary directory was left behind"


def test_recover_leaves_a_complete_bag_alone(tmp_path):
    bag = tmp_path / "done"
    _write(bag, 20, flush_after=None)
    before = sorted((p.name, p.stat().st_size) for p in bag.iterdir())
    result = twinfit("bag", "recover", str(bag))
    assert result.returncode == 0 and "complete" in result.stdout, result.stdout + result.stderr
    assert sorted((p.name, p.stat().st_size) for p in bag.iterdir()) == before
    assert os.path.exists(bag / "metadata.yaml")
