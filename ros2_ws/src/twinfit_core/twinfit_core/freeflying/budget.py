"""When a search loop stops: the time budget, a cancel request or the iteration limit."""

from __future__ import annotations

import time
from collections.abc import Callable


def stop_reason(t0: float, time_budget_s: float, iterations: int, max_iterations: int | None,
                should_stop: Callable[[], bool] | None) -> str | None:
    """Why a search that started at ``t0`` (``time.perf_counter()``) stops before its next
    iteration: "time budget", "cancelled" or "iteration limit"; None while it goes on."""
    if time.perf_counter() - t0 >= time_budget_s:
        return "time budget"
    if should_stop is not None and should_stop():
        return "cancelled"
    if max_iterations is not None and iterations >= max_iterations:
        return "iteration limit"
    return None
