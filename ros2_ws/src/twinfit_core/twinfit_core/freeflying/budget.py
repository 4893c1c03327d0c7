"""When a search loop stops: the time budget, a cancel request or an iteration limit."""

from __future__ import annotations

import time
from collections.abc import Callable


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
