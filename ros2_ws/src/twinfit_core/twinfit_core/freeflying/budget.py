"""One run's time budget: when a search loop stops, the deadline every stage shares, and the
seconds each stage took.

:class:`RunClock` is the budget of one run (``twinfit plan-free``, or one call of
:func:`~twinfit_core.freeflying.auto.plan_free_flying`): a :class:`Deadline` and the run's stages
in order, timed back to back (each :meth:`RunClock.enter` ends the stage under way), so the
stages' seconds add up to the run's. A stage that is still running at the deadline counts its
seconds past it as run outside the budget (:meth:`RunClock.report`). The command line starts
its clock at the process's own start (:func:`process_age_s`), so the interpreter's start-up and
imports are in the budget too.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterator
from typing import Any


def stop_reason(t0: float, time_budget_s: float, iterations: int, max_iterations: int | None,
                should_stop: Callable[[], bool] | None,
                iteration_limit: Callable[[], int | None] | None = None) -> str | None:
    """Why a search that started at ``t0`` (``time.perf_counter()``) stops before its next
    iteration: "time budget", "cancelled", "iteration limit" or "outpaced" (``iteration_limit()``,
    a limit that can change during the search: another worker's path needs fewer iterations
    than this search can still find one in); None while it goes on."""
    if time.perf_counter() - t0 >= time_budget_s:
        return "time budget"
    if should_stop is not None and should_stop():
        return "cancelled"
    if max_iterations is not None and iterations >= max_iterations:
        return "iteration limit"
    if iteration_limit is not None:
        limit = iteration_limit()
        if limit is not None and iterations >= limit:
            return "outpaced"
    return None


class OutOfTime(Exception):
    """A stage that cannot keep a partial result (a distance field's build) ran out of its budget."""


class Deadline:
    """The end of a run's time budget on the ``time.perf_counter()`` clock, handed down to every
    stage (search, post-processing, the exact check) so that they share one budget."""

    def __init__(self, at: float) -> None:
        self.at = float(at)

    @classmethod
    def after(cls, seconds: float) -> Deadline:
        return cls(time.perf_counter() + float(seconds))

    def left(self) -> float:
        """Seconds until the deadline (negative once passed)."""
        return self.at - time.perf_counter()

    def passed(self) -> bool:
        return time.perf_counter() >= self.at


def process_age_s() -> float | None:
    """Seconds since this process started (``/proc/self/stat``, Linux), None where unknown: the
    command line's budget counts the interpreter's start-up and imports with it."""
    try:
        with open("/proc/self/stat", "rb") as fh:
            stat = fh.read()
        with open("/proc/uptime", "rb") as fh:
            uptime = float(fh.read().split()[0])
        # fields after the command name (which may hold spaces): state is field 3, starttime 22
        start_ticks = int(stat[stat.rindex(b")") + 2:].split()[19])
        return max(0.0, uptime - start_ticks / float(os.sysconf("SC_CLK_TCK")))
    except (OSError, ValueError, IndexError):
        return None


StageListener = Callable[[str, "RunClock"], None]


class RunClock:
    """The budget of one run and the seconds of its stages (module doc).

    ``budget_s`` counts from ``started_ago`` seconds before now (the process's start for the
    command line, 0: from now), which is booked as the stage ``first_stage``; ``origin`` says
    which for the reports. ``on_stage(name, clock)`` is told every stage the first time it is
    entered (progress lines)."""

    def __init__(self, budget_s: float, started_ago: float = 0.0, first_stage: str = "start-up",
                 on_stage: StageListener | None = None, origin: str = "call") -> None:
        now = time.perf_counter()
        self.origin = origin
        self.budget_s = float(budget_s)
        self.start = now - max(0.0, float(started_ago))
        self.deadline = Deadline(self.start + self.budget_s)
        self.on_stage = on_stage
        self._seconds: dict[str, float] = {}
        self._outside: dict[str, float] = {}
        self._current: str | None = None
        self._seen: set[str] = set()  # stages entered (each is announced to on_stage once)
        self._since = self.start
        if started_ago > 0:
            self._current = first_stage
            self._close(now)
            self._current = None

    @property
    def stage_name(self) -> str | None:
        """The stage under way (None before the first)."""
        return self._current

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def left(self) -> float:
        return self.deadline.left()

    def _close(self, now: float) -> None:
        if self._current is not None:
            name = self._current
            self._seconds[name] = self._seconds.get(name, 0.0) + (now - self._since)
            outside = now - max(self._since, self.deadline.at)
            if outside > 0:
                self._outside[name] = self._outside.get(name, 0.0) + outside
            self._seconds.setdefault(name, 0.0)
        self._since = now

    def enter(self, name: str) -> str | None:
        """Ends the stage under way and starts ``name`` (nothing when it is the one under way);
        returns the stage that was under way."""
        previous = self._current
        if name == previous:
            return previous
        self._close(time.perf_counter())
        self._current = name
        first = name not in self._seen
        self._seen.add(name)
        if first and self.on_stage is not None:
            self.on_stage(name, self)
        return previous

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """``name`` for the duration of the block, then the stage that was under way again."""
        previous = self.enter(name)
        try:
            yield
        finally:
            if previous is not None:
                self.enter(previous)

    def report(self) -> dict[str, Any]:
        """Seconds per stage (in the order first entered; they add up to ``total_s``, the clock's
        start to now), seconds past the deadline per stage (``outside_budget``) and the total."""
        now = time.perf_counter()
        self._close(now)
        stages = {k: round(v, 4) for k, v in self._seconds.items()}
        total = now - self.start
        return {"time_budget_s": self.budget_s, "stages": stages,
                "outside_budget": {k: round(self._outside[k], 4) for k in self._seconds
                                   if self._outside.get(k, 0.0) > 0.0005},
                "total_s": total, "over_s": max(0.0, total - self.budget_s)}
