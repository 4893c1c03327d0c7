"""The newest joint states and speed scalings, taken when the monitor asks for them.

A UR5e driver publishes ``/joint_states`` at its control rate (500 Hz on a real e-series, 100 Hz
on the stubs), the grippers add theirs, and each arm publishes its speed scaling: hundreds to
thousands of messages a second, of which the monitor needs only the newest. Delivered as rclpy
callbacks, each one costs the executor's Python dispatch, enough to keep a core busy and leave
the subscription unserved while the goal thread works (stale-state aborts). Here the
subscriptions are in a callback group that no executor waits on (:class:`TakenByHand`):
:meth:`StateTap.poll` takes whatever is queued (a bounded queue: the middleware drops older
messages, only the newest matter), in the thread that needs the state. The subscriptions stay
on the node, so remappings apply to them.

Taking uses ``Subscription.handle.take_message``, the call rclpy's own executors make.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64


class TakenByHand(CallbackGroup):
    """A callback group whose entities executors leave alone: their messages are taken by hand."""

    def can_execute(self, entity: Any) -> bool:
        return False

    def beginning_execution(self, entity: Any) -> bool:
        return False

    def ending_execution(self, entity: Any) -> None:
        pass


class StateTap:
    """Joint positions (by name) with their stamps, and one speed scaling per arm (raw, in the
    driver's units: the streamer converts, ``twinfit_core.execution.monitor.scaling_factor``)."""

    def __init__(self, node: Node, joint_state_topic: str, scaling_topics: dict[str, str],
                 now: Callable[[], float], depth: int = 50) -> None:
        self._now = now
        self._lock = threading.Lock()
        self._positions: dict[str, float] = {}
        self._stamps: dict[str, float] = {}
        self._scalings: dict[str, float | None] = {arm: None for arm in scaling_topics}
        group = TakenByHand()
        self._states = node.create_subscription(JointState, joint_state_topic, _unused, depth, callback_group=group)
        self._scaling_subs = {arm: node.create_subscription(Float64, topic, _unused, 10, callback_group=group)
                          for arm, topic in scaling_topics.items()}

    def poll(self) -> int:
        """Takes every queued message (the newest win); returns how many."""
        with self._lock:
            states = _take_all(self._states)
            taken = len(states)
            for msg in states:
                stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                t = stamp if stamp > 0 else self._now()
                for name, pos in zip(msg.name, msg.position, strict=False):
                    self._positions[name] = float(pos)
                    self._stamps[name] = t
            for arm, sub in self._scaling_subs.items():
                for msg in _take_all(sub):
                    self._scalings[arm] = float(msg.data)
                    taken += 1
        return taken

    def joints(self, names: Iterable[str]) -> tuple[np.ndarray, list[float]] | None:
        """Positions of ``names`` and their stamps, after a :meth:`poll`; None until all have come."""
        self.poll()
        names = list(names)
        with self._lock:
            if not all(n in self._positions for n in names):
                return None
            return np.array([self._positions[n] for n in names]), [self._stamps[n] for n in names]

    def scaling(self, arm: str) -> float | None:
        """The newest raw speed scaling of ``arm`` in the driver's units; None until one has come."""
        with self._lock:
            return self._scalings[arm]


def _unused(_msg: Any) -> None:  # never called: no executor runs the group's callbacks
    pass


def _take_all(sub: Any) -> list[Any]:
    out = []
    with sub.handle:
        while True:
            taken = sub.handle.take_message(sub.msg_type, sub.raw)
            if taken is None:
                return out
            out.append(taken[0])
