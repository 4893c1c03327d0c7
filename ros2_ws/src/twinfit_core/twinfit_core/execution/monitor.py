"""Execution monitoring without ROS: the trajectory clock under speed scaling, tracking error,
stale, non-finite or future-stamped joint states, pauses, and the decision to abort.

Speed scaling arrives in the driver's units: the UR driver's ``speed_scaling_state_broadcaster``
publishes the factor in percent (100 = full speed, 0 = paused or stopped); :func:`scaling_factor`
turns a raw value into the fraction the clock and the checks use (NaN stays NaN: a fault).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SCALING_UNITS = ("percent", "fraction")


def scaling_factor(raw: float | None, units: str = "percent") -> float:
    """The speed scaling as a fraction in [0, 1] of a raw driver value in ``units`` (``percent`` as
    the UR driver publishes it, or ``fraction``); ``None`` (nothing received) is full speed, a
    non-finite value stays NaN (the monitor's fault)."""
    if units not in SCALING_UNITS:
        raise ValueError(f"speed scaling units must be one of {', '.join(SCALING_UNITS)}, got {units!r}")
    if raw is None:
        return 1.0
    value = float(raw)
    if not math.isfinite(value):
        return math.nan
    if units == "percent":
        value /= 100.0
    return min(max(value, 0.0), 1.0)


@dataclass
class TrajectoryClock:
    """Time along a trajectory as a scaled controller sees it. The controller takes the message up
    at ``start`` (wall seconds) and from then on advances its own clock at ``speed_scaling`` x wall
    time; the trajectory begins once that clock has counted ``delay`` (the message's stamp lies that
    far ahead at reception), so at a factor below 1 the wait for the stamp is stretched too. 0 before
    the trajectory begins. A message taken up after its stamp (``delay`` < 0) is sampled at the current
    time of its time base, as a joint_trajectory_controller samples it: it starts ``-delay`` along.
    ``speed_scaling`` is a fraction (:func:`scaling_factor`); a non-finite one does not advance the
    clock (the monitor stops)."""

    start: float
    delay: float = 0.0
    elapsed: float = 0.0  # the controller's scaled time since ``start``
    last: float | None = None

    @property
    def tau(self) -> float:
        return max(self.elapsed - self.delay, 0.0)

    def advance(self, now: float, speed_scaling: float = 1.0) -> float:
        if now <= self.start:
            self.last = now
            return self.tau
        prev = self.start if self.last is None or self.last < self.start else self.last
        factor = float(speed_scaling)
        factor = float(np.clip(factor, 0.0, 1.0)) if math.isfinite(factor) else 0.0
        self.elapsed += max(now - prev, 0.0) * factor
        self.last = now
        return self.tau


@dataclass(frozen=True)
class MonitorConfig:
    tracking_error_rad: float = 0.05  # abort above this largest joint error
    stale_s: float = 0.2  # abort if the newest joint state is older
    scaling_mismatch: float = 0.05  # abort if the two arms' speed scalings (fractions) differ more
    pause_timeout_s: float = 5.0  # abort if both arms stay paused (factor <= pause_factor) this long
    pause_factor: float = 0.005  # a factor at or below this is a pause (the UR driver reports 0)
    future_stamp_s: float = 0.1  # abort if a joint state is stamped this far beyond now (clock skew)


@dataclass(frozen=True)
class MonitorVerdict:
    ok: bool
    reason: str
    tracking_error_rad: float
    #: the fault needs no motion to be stopped: the arms are paused (a hold is sent instead)
    paused: bool = False


@dataclass
class PauseWatch:
    """Since when the speed scaling has said paused (both arms at or below ``pause_factor``)."""

    since: float | None = None

    def update(self, now: float, factors: tuple[float, float], pause_factor: float) -> float:
        """Seconds paused so far (0 while running)."""
        if all(math.isfinite(f) and f <= pause_factor for f in factors):
            if self.since is None:
                self.since = now
            return now - self.since
        self.since = None
        return 0.0


def tracking_error(expected: np.ndarray, measured: np.ndarray) -> float:
    """Largest absolute joint error (rad); NaN if any value is not finite."""
    if not np.size(expected):
        return 0.0
    d = np.abs(np.asarray(expected, dtype=np.float64) - np.asarray(measured, dtype=np.float64))
    return float(np.max(d)) if np.all(np.isfinite(d)) else math.nan


def nonfinite_problem(values: np.ndarray | None, what: str = "joint states") -> str:
    """A one-line reason if ``values`` hold NaN or infinite numbers, else ''."""
    if values is None:
        return ""
    arr = np.asarray(values, dtype=np.float64).reshape(-1)
    bad = np.flatnonzero(~np.isfinite(arr))
    if not len(bad):
        return ""
    return f"{what} contain NaN or infinite values (index {int(bad[0])}: {arr[bad[0]]})"


def assess(config: MonitorConfig, *, now: float, expected: np.ndarray, measured: np.ndarray | None,
           last_state_time: float | None, speed_scalings: tuple[float, float] = (1.0, 1.0),
           newest_state_time: float | None = None, paused_s: float = 0.0) -> MonitorVerdict:
    """One monitoring step: non-finite or stale or future-stamped joint states, tracking error,
    non-finite or unequal speed scalings (fractions), and a pause that lasted ``paused_s`` (from a
    :class:`PauseWatch`) beyond ``pause_timeout_s``. ``last_state_time``: the oldest stamp of the
    states used; ``newest_state_time``: their newest (default the oldest)."""
    if measured is None or last_state_time is None:
        return MonitorVerdict(False, "no joint states received", float("nan"))
    problem = nonfinite_problem(measured)
    if problem:
        return MonitorVerdict(False, problem, float("nan"))
    newest = last_state_time if newest_state_time is None else newest_state_time
    if not (math.isfinite(last_state_time) and math.isfinite(newest)):
        return MonitorVerdict(False, "joint state stamps are not finite", float("nan"))
    err = tracking_error(expected, measured)
    ahead = newest - now
    if ahead > config.future_stamp_s:
        return MonitorVerdict(False, f"joint states stamped {ahead:.2f} s in the future (limit "
                                     f"{config.future_stamp_s} s): the drivers' and this node's clocks disagree",
                              err)
    age = now - last_state_time
    if age > config.stale_s:
        return MonitorVerdict(False, f"joint states stale ({age:.2f} s old, limit {config.stale_s} s)", err)
    if not math.isfinite(err):
        return MonitorVerdict(False, "the expected state contains NaN or infinite values", err)
    if err > config.tracking_error_rad:
        j = int(np.argmax(np.abs(np.asarray(expected) - np.asarray(measured))))
        return MonitorVerdict(False, f"tracking error {err:.4f} rad on joint {j} above "
                                     f"{config.tracking_error_rad} rad", err)
    problem = nonfinite_problem(np.asarray(speed_scalings, dtype=np.float64), "speed scalings")
    if problem:
        return MonitorVerdict(False, problem, err)
    if abs(speed_scalings[0] - speed_scalings[1]) > config.scaling_mismatch:
        return MonitorVerdict(False, f"speed scaling differs between the arms ({100 * speed_scalings[0]:.1f} % vs "
                                     f"{100 * speed_scalings[1]:.1f} %, tolerance {100 * config.scaling_mismatch:.1f} "
                                     f"%): the arms would leave their common time base", err)
    if paused_s > config.pause_timeout_s:
        return MonitorVerdict(False, f"paused for {config.pause_timeout_s:.1f} s (speed scaling "
                                     f"{100 * max(speed_scalings):.1f} %: paused or protective stop)", err, paused=True)
    return MonitorVerdict(True, "", err)
