"""``twinfit view`` without a browser: the sources it reads, the model's poses, phases and clearance."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.cli import main
from twinfit_core.errors import InputError
from twinfit_core.execution.operation import PHASES
from twinfit_core.kinematics.ur5e import fk, fk_frames
from twinfit_core.viewer import ViewerModel, load_source
from twinfit_core.viewer.source import ARM_JOINTS

REPO = Path(__file__).resolve().parents[4]
REFERENCE_BAG = REPO / "bags" / "reference"


@pytest.fixture(scope="module")
def source():
    return load_source(REFERENCE_BAG)


@pytest.fixture(scope="module")
def model(source):
    m = ViewerModel.build(source.plan, executed=source.executed, label=source.label)
    m.compute_clearance(samples=60)
    return m


def test_bag_source_has_the_plan_and_the_executed_joint_states(source):
    assert source.label.endswith("rosbag")  # a demo run directory resolves to its rosbag/
    assert source.plan.waypoints > 2 and source.plan.assembly == "builtin"
    ex = source.executed
    assert ex is not None and all(name in ex.joints for name in ARM_JOINTS)
    assert ex.command_times[0] == 0.0 and np.all(np.diff(ex.command_times) > 0)
    assert ex.positions(0.0).shape == (12,)


def test_plan_file_and_plan_id_resolve_to_the_same_plan(source, tmp_path):
    file = source.plan.save(tmp_path / f"{source.plan.plan_id}.npz")
    by_file = load_source(file)
    by_id = load_source(source.plan.plan_id, plan_dir=tmp_path)
    for got in (by_file.plan, by_id.plan):
        assert got.plan_id == source.plan.plan_id
        np.testing.assert_array_equal(got.joint_path, source.plan.joint_path)
    assert by_file.executed is None and by_id.executed is None


def test_phases_are_the_operation_in_order(model):
    names = [p.name for p in model.phases]
    assert names == [p for p in PHASES if p in names]
    assert {"transfer", "close", "assembly", "release", "retreat", "return"} <= set(names)
    ends = [(p.start, p.end) for p in model.phases]
    assert ends[0][0] == 0.0 and all(a[1] == pytest.approx(b[0]) for a, b in zip(ends, ends[1:], strict=False))
    assert ends[-1][1] == pytest.approx(model.planned_duration)
    mid = {p.name: (p.start + p.end) / 2 for p in model.phases if p.end > p.start}
    assert all(model.state(t).phase == name for name, t in mid.items())


def test_poses_at_t_match_forward_kinematics(model):
    bodies = model.bodies()
    for t in np.linspace(0.0, model.planned_duration, 7):
        state = model.state(float(t))
        for a, arm in enumerate(("left", "right")):
            expected = model.cell.arm(arm).base_pose @ fk_frames(state.q[6 * a:6 * a + 6])
            np.testing.assert_allclose(state.frames[a], expected, atol=1e-12)
        poses = model.poses(state, bodies)
        for b in bodies:
            if b.arm is not None:
                np.testing.assert_allclose(poses[b.key][0], state.frames[0 if b.arm == "left" else 1, b.frame] @ b.local)
        assert sum(visible for key, (_, visible) in poses.items() if "finger_left_pad" in key) == 2  # one per arm


def test_parts_follow_the_grasps_and_the_relative_path(model):
    plan, tcp = model.plan, model.cell.tool.tool0_tcp
    start = next(p for p in model.phases if p.name == "assembly")
    s0 = model.state(start.start)
    assert s0.parts_held and s0.grip == {"left": "closed", "right": "closed"}
    np.testing.assert_allclose(s0.parts["B1"], plan.static_pose, atol=1e-6)
    np.testing.assert_allclose(s0.parts["B2"], plan.moving_pose, atol=1e-6)
    left_tcp = model.cell.left.base_pose @ fk(s0.q[:6], tool=tcp)
    np.testing.assert_allclose(s0.parts["B1"], left_tcp @ plan.left_grasp, atol=1e-9)
    end = model.state(start.end - 1e-9)
    np.testing.assert_allclose(se3.inverse(end.parts["B1"]) @ end.parts["B2"], plan.relative_path[-1], atol=1e-4)
    after = model.state(next(p for p in model.phases if p.name == "retreat").end)
    assert after.grip["right"] == "open" and after.grip["left"] == "closed"
    np.testing.assert_allclose(se3.inverse(after.parts["B1"]) @ after.parts["B2"], plan.relative_path[-1], atol=1e-9)
    before = model.state(0.0)
    assert not before.parts_held and before.grip == {"left": "open", "right": "open"}
    np.testing.assert_allclose(model.relative_path_points(s0)[0], plan.moving_pose[:3, 3], atol=1e-6)


def test_clearance_is_positive_and_names_bodies_of_the_scene(model):
    c = model.clearance
    assert len(c.times) == 60 and np.all(np.isfinite(c.distance))
    assert np.all(c.distance > model.worlds["open"].margin)  # the planner's plan is collision-free
    keys = {b.key for b in model.bodies()}
    for t, d, pair in zip(c.times, c.distance, c.pairs, strict=True):
        state = model.state(float(t))
        assert (state.clearance, state.pair) == (d, pair)
        assert pair is not None and set(model.pair_keys(pair, state)) <= keys
    # the closest pair's distance is the world's own exact minimum distance
    world = model.worlds["holding"]
    q = np.array([model.state(float(t)).q for t in c.times if model.state(float(t)).phase == "assembly"])
    d, _ = world.closest_pairs(q, c.horizon)
    np.testing.assert_allclose(d, world.check(q, early_exit=False, distance_horizon=c.horizon).min_distance)


def test_clearance_samples_are_bounded(model):
    with pytest.raises(InputError, match="samples"):
        model.compute_clearance(samples=10**6)
    with pytest.raises(InputError, match="horizon"):
        model.compute_clearance(samples=10, horizon=-1.0)


def test_executed_arms_follow_the_plan_phase_by_phase(model):
    pairs = model.alignment()
    assert len(pairs) == len(model.executed.command_times)
    names = [p.name for p in model.phases]
    for name in ("transfer", "assembly", "retreat"):
        nxt = model.phases[names.index(name) + 1]  # its motion has ended (settled) when the next phase starts
        ex, plan = model.executed_state(nxt.start), model.state(nxt.start)
        assert ex.phase == plan.phase == nxt.name
        assert np.max(np.abs(ex.q - plan.q)) < 0.02
    assert model.duration >= model.planned_duration


@pytest.mark.parametrize("arg, message", [
    ("{tmp}/missing.npz", "does not exist"),
    ("{tmp}/notes.txt", "neither a plan file"),
    ("{tmp}", "not a bag directory"),
    ("{tmp}/broken.npz", "not a readable twinfit plan"),
    ("nosuchplan", "not found in"),
])
def test_bad_input_is_one_line_and_exit_2(arg, message, tmp_path, monkeypatch, capsys):
    (tmp_path / "notes.txt").write_text("hello")
    (tmp_path / "broken.npz").write_bytes(b"PK\x03\x04 not a zip")
    monkeypatch.setenv("TWINFIT_PLAN_DIR", str(tmp_path / "store"))
    text = arg.format(tmp=tmp_path)
    with pytest.raises(InputError, match=message):
        load_source(text)
    assert main(["view", text, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("twinfit view: error:") and message in err and "\n" not in err


def test_a_bag_without_a_plan_is_refused(tmp_path):
    from twinfit_core.bags import BagWriter

    bag = tmp_path / "bag"
    with BagWriter(bag) as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        JointState = w.typestore.types["sensor_msgs/msg/JointState"]
        Header = w.typestore.types["std_msgs/msg/Header"]
        Time = w.typestore.types["builtin_interfaces/msg/Time"]
        w.write("/joint_states", 1, JointState(header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""),
                                               name=["left_shoulder_pan_joint"], position=np.zeros(1),
                                               velocity=np.zeros(0), effort=np.zeros(0)))
    with pytest.raises(InputError, match="no /twinfit/plan message"):
        load_source(bag)


def test_command_rejects_bad_numbers(capsys):
    assert main(["view", str(REFERENCE_BAG), "--samples", "1"]) == 2
    assert "--samples" in capsys.readouterr().err
