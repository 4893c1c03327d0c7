"""What ``twinfit view`` shows: a plan file, a stored plan id, or a bag (with the executed motion).

:func:`load_source` resolves the one argument of the command:

- a plan file (``.npz`` / ``.json``, :meth:`AssemblyPlan.load`);
- a bag directory (rosbag2 MCAP, as the recorder or ``make demo`` writes it), or a ``make demo``
  run directory holding one in ``rosbag/``: the plan is the bag's last ``/twinfit/plan`` message
  (the planner latches every plan it makes; the demo executes the last one), or the same plan's
  ``.npz`` in the run's ``plans/`` store when it is there (exact numbers, no quaternion round
  trip); the executed motion is the bag's ``/joint_states`` (:class:`ExecutedMotion`);
- a plan id of the default plan store (``$TWINFIT_PLAN_DIR``, else ``~/.cache/twinfit/plans``,
  where the planner node saves its plans).

Everything is read without ROS (rosbags, :mod:`twinfit_core.bags`); bad input raises a one-line
:class:`InputError`.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from twinfit_core.errors import InputError
from twinfit_core.kinematics.ur5e import joint_names
from twinfit_core.plan import AssemblyPlan
from twinfit_core.plan_fields import plan_from_fields
from twinfit_core.plan_store import PLAN_ID_PATTERN, PlanStore

PLAN_TOPIC = "/twinfit/plan"
JOINT_STATES_TOPIC = "/joint_states"
ARMS = ("left", "right")
#: joint names of /joint_states: the UR driver's prefixed arm joints, the 2F-85 knuckles
ARM_JOINTS = tuple(joint_names("left_") + joint_names("right_"))
KNUCKLE_JOINTS = {arm: f"{arm}_robotiq_85_left_knuckle_joint" for arm in ARMS}
#: commands the trajectory streamer sends, one group per phase of the operation it runs
COMMAND_SUFFIXES = ("/joint_trajectory", "/robotiq_gripper/command")
COMMAND_GROUP_S = 0.3  # commands of both arms for one phase go out within this


def default_plan_dir() -> Path:
    """The planner node's plan store: ``$TWINFIT_PLAN_DIR``, else ``~/.cache/twinfit/plans``."""
    env = os.environ.get("TWINFIT_PLAN_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "twinfit" / "plans"


@dataclass
class ExecutedMotion:
    """The joint states a bag recorded, on the time base of the execution: ``t = 0`` at the first
    command the streamer sent (``command_times`` are the starts of its command groups, one per phase
    it ran). ``joints`` maps a joint name to ``(times (M,), positions (M,))``."""

    joints: dict[str, tuple[np.ndarray, np.ndarray]]
    command_times: np.ndarray
    start_ns: int

    @property
    def duration(self) -> float:
        ends = [float(t[-1]) for t, _ in self.joints.values() if len(t)]
        return max(ends) if ends else 0.0

    def positions(self, t: float) -> np.ndarray:
        """The 12 arm joints ``[left 6 | right 6]`` at ``t`` (linear between samples, held at the ends)."""
        return np.array([float(np.interp(t, *self.joints[name])) for name in ARM_JOINTS])

    def knuckle(self, arm: str, t: float) -> float | None:
        """The arm's 2F-85 knuckle angle (rad) at ``t``, None when the bag has none."""
        series = self.joints.get(KNUCKLE_JOINTS[arm])
        return None if series is None else float(np.interp(t, *series))


@dataclass
class ViewSource:
    """A plan to show, where it came from, and the executed motion of a bag (or None)."""

    plan: AssemblyPlan
    label: str
    executed: ExecutedMotion | None = None
    notes: list[str] = field(default_factory=list)


def load_source(arg: str | os.PathLike[str], plan_dir: str | os.PathLike[str] | None = None) -> ViewSource:
    """Resolve ``PLAN_OR_BAG`` (see the module doc); InputError with one line when it is none of them."""
    text = str(arg)
    path = Path(text).expanduser()
    if path.is_file():
        if path.suffix.lower() in (".npz", ".json"):
            return ViewSource(AssemblyPlan.load(path), f"plan file {path}")
        if path.suffix == ".mcap":
            return load_bag(path.parent)
        raise InputError(f"{path} is neither a plan file (.npz, .json) nor a bag directory")
    if path.is_dir():
        bag = bag_dir(path)
        if bag is None:
            raise InputError(f"{path} is not a bag directory (no metadata.yaml or .mcap file, no rosbag/ inside)")
        return load_bag(bag)
    if PLAN_ID_PATTERN.fullmatch(text):
        store = PlanStore(plan_dir if plan_dir is not None else default_plan_dir())
        try:
            return ViewSource(store.load(text), f"plan {text} of the plan store {store.directory}")
        except InputError as exc:
            raise InputError(f"{text} is no file or directory, and {exc}") from None
    raise InputError(f"{path} does not exist (give a plan file, a bag directory or a stored plan id)")


def bag_dir(path: Path) -> Path | None:
    """``path`` if it is a rosbag2 directory, its ``rosbag/`` if that is one (a demo run), else None."""
    for candidate in (path, path / "rosbag"):
        if candidate.is_dir() and ((candidate / "metadata.yaml").is_file() or any(candidate.glob("*.mcap"))):
            return candidate
    return None


def load_bag(bag: Path) -> ViewSource:
    """The plan and the executed motion of a bag (see the module doc)."""
    from twinfit_core.bags import bag_info, read_messages

    info = bag_info(bag)  # one-line InputError for an unreadable or unclosed bag
    topics = info["topics"]
    if not topics.get(PLAN_TOPIC, {}).get("count"):
        raise InputError(f"bag {bag} has no {PLAN_TOPIC} message: it holds no plan to show")
    commands = [t for t in topics if t.endswith(COMMAND_SUFFIXES)]
    plan_msg: Any = None
    samples: dict[str, tuple[list[int], list[float]]] = {}
    command_ns: list[int] = []
    try:
        for topic, t_ns, msg in read_messages(bag, [PLAN_TOPIC, JOINT_STATES_TOPIC, *commands]):
            if topic == PLAN_TOPIC:
                plan_msg = msg
            elif topic == JOINT_STATES_TOPIC:
                for name, pos in zip(msg.name, msg.position, strict=False):
                    times, values = samples.setdefault(str(name), ([], []))
                    times.append(t_ns)
                    values.append(float(pos))
            else:
                command_ns.append(t_ns)
    except InputError:
        raise
    except Exception as exc:  # rosbags' own reader and deserialization errors
        raise InputError(f"cannot read bag {bag}: {type(exc).__name__}: {exc}") from None
    plan = plan_from_message(plan_msg)
    notes: list[str] = []
    stored = bag.parent / "plans" / f"{plan.plan_id}.npz"
    if stored.is_file():
        plan = AssemblyPlan.load(stored)
    executed = executed_motion(samples, command_ns, int(info["start_ns"]))
    if executed is None:
        notes.append(f"the bag has no complete {JOINT_STATES_TOPIC} of both arms: only the plan is shown")
    return ViewSource(plan, f"bag {bag}", executed, notes)


def executed_motion(samples: dict[str, tuple[list[int], list[float]]], command_ns: Iterable[int],
                    bag_start_ns: int) -> ExecutedMotion | None:
    """:class:`ExecutedMotion` of raw joint-state samples (name -> receive times ns, positions) and
    the streamer's command times; None when some arm joint was never recorded."""
    if any(name not in samples for name in ARM_JOINTS):
        return None
    cmd = np.sort(np.asarray(list(command_ns), dtype=np.int64))
    start = int(cmd[0]) if len(cmd) else int(bag_start_ns)
    groups: list[float] = []
    for t in cmd:
        s = (int(t) - start) * 1e-9
        if not groups or s - groups[-1] > COMMAND_GROUP_S:
            groups.append(s)
    joints = {}
    for name, (times, values) in samples.items():
        t = (np.asarray(times, dtype=np.int64) - start) * 1e-9
        order = np.argsort(t, kind="stable")
        joints[name] = (t[order], np.asarray(values, dtype=float)[order])
    return ExecutedMotion(joints, np.asarray(groups), start)


def plan_from_message(msg: Any) -> AssemblyPlan:
    """A core plan from a ``twinfit_interfaces/msg/Plan`` deserialized by rosbags."""
    try:
        return plan_from_fields(msg)
    except InputError as exc:
        raise InputError(f"the bag's {exc}") from None
    except (AttributeError, TypeError, ValueError) as exc:
        raise InputError(f"the bag's {PLAN_TOPIC} message is not a twinfit plan: {exc}") from None
