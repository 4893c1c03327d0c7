"""Execution monitoring without ROS: the trajectory clock under speed scaling, tracking error,
stale joint states, and the decision to abort."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class TrajectoryClock:
    """Time along a trajectory as a scaled controller sees it: advances at ``speed_scaling`` x wall
    time from ``start`` (wall seconds) on; 0 before."""

    start: float
    tau: float = 0.0
    last: float | None = None

    def advance(self, now: float, speed_scaling: float = 1.0) -> float:
        if now <= self.start:
            self.last = now
            return 0.0
        prev = self.start if self.last is None or self.last < self.start else self.last
        self.tau += max(now - prev, 0.0) * float(np.clip(speed_scaling, 0.0, 1.0))
        self.last = now
        return self.tau


@dataclass(frozen=True)
class MonitorConfig:
    tracking_error_rad: float = 0.05  # abort above this largest joint error
    stale_s: float = 0.2  # abort if the newest joint state is older
    scaling_mismatch: float = 0.05  # abort if the two arms' speed scalings differ more (one time base)


@dataclass(frozen=True)
class MonitorVerdict:
    ok: bool
    reason: str
    tracking_error_rad: float


def tracking_error(expected: np.ndarray, measured: np.ndarray) -> float:
    """Largest absolute joint error (rad)."""
    return float(np.max(np.abs(np.asarray(expected) - np.asarray(measured)))) if np.size(expected) else 0.0


def assess(config: MonitorConfig, *, now: float, expected: np.ndarray, measured: np.ndarray | None,
           last_state_time: float | None, speed_scalings: tuple[float, float] = (1.0, 1.0)) -> MonitorVerdict:
    """One monitoring step: stale joint states, tracking error, unequal speed scaling."""
    if measured is None or last_state_time is None:
        return MonitorVerdict(False, "no joint states received", float("nan"))
    age = now - last_state_time
    err = tracking_error(expected, measured)
    if age > config.stale_s:
        return MonitorVerdict(False, f"joint states stale ({age:.2f} s old, limit {config.stale_s} s)", err)
    if err > config.tracking_error_rad:
        j = int(np.argmax(np.abs(np.asarray(expected) - np.asarray(measured))))
        return MonitorVerdict(False, f"tracking error {err:.4f} rad on joint {j} above "
                                     f"{config.tracking_error_rad} rad", err)
    if abs(speed_scalings[0] - speed_scalings[1]) > config.scaling_mismatch:
        return MonitorVerdict(False, f"speed scaling differs between the arms ({speed_scalings[0]:.2f} vs "
                                     f"{speed_scalings[1]:.2f}): the arms would leave their common time base",
                              err)
    return MonitorVerdict(True, "", err)
