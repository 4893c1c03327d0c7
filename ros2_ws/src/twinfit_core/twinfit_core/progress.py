"""Progress reporting for long work: a callback type and a stderr printer."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping
from typing import Any, TextIO

ProgressCallback = Callable[[Mapping[str, Any]], None]
"""Called with a small dict of counters (e.g. ``{"trials": 12, "valid": 3}``)."""


def silent(_: Mapping[str, Any]) -> None:
    """A progress callback that ignores everything."""


class StderrProgress:
    """Prints at most ``rate_hz`` lines a second to stderr (or ``stream``)."""

    def __init__(self, label: str, rate_hz: float = 2.0, stream: TextIO | None = None) -> None:
        self.label = label
        self.period = 1.0 / rate_hz
        self.stream = stream if stream is not None else sys.stderr
        self._last = 0.0
        self._start = time.monotonic()

    def __call__(self, info: Mapping[str, Any], force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < self.period:
            return
        self._last = now
        fields = " ".join(f"{k}={_fmt(v)}" for k, v in info.items())
        print(f"[{self.label} {now - self._start:6.1f}s] {fields}", file=self.stream, flush=True)


PROGRESS_PERIOD_S = 2.0
"""Seconds between two lines of :class:`StageProgress` (a new stage is told at once)."""


class StageProgress:
    """Progress lines of a run with a time budget on stderr (or ``stream``)::

        [plan-free   12.3s of 20s] search: iterations=412 tree_size=3001 best_distance_to_goal=0.0412

    ``elapsed()`` is the run's clock (the budget's: from the process start for a command),
    ``stage()`` the stage under way when a report does not name one (``info["stage"]``, with
    ``info["step"]`` beside it). At most one line every ``period_s`` seconds, except that the
    first report of a new stage prints at once. :meth:`stage_started` lines wait for the
    stage's first report or log line (a stage that ends in an input error before any work
    prints nothing: the error stays the one line). Usable as a :data:`ProgressCallback` and as
    the ``log`` of the engine build (:meth:`log`)."""

    HIDDEN = ("stage", "step", "elapsed_s")  # in the line's prefix, or the clock's own

    def __init__(self, label: str, elapsed: Callable[[], float], budget_s: float | None = None,
                 stage: Callable[[], str | None] | None = None, period_s: float = PROGRESS_PERIOD_S,
                 stream: TextIO | None = None) -> None:
        self.label = label
        self.elapsed = elapsed
        self.budget_s = budget_s
        self.stage = stage
        self.period = float(period_s)
        self.stream = stream if stream is not None else sys.stderr
        self._last = -float("inf")
        self._last_stage: str | None = None
        self._pending: str | None = None  # a stage_started line not printed yet

    def _prefix(self) -> str:
        t = self.elapsed()
        of = "" if self.budget_s is None else f" of {self.budget_s:g}s"
        return f"[{self.label} {t:6.1f}s{of}]"

    def _print(self, text: str) -> None:
        self._last = time.monotonic()
        print(f"{self._prefix()} {text}", file=self.stream, flush=True)

    def _flush_pending(self) -> bool:
        if self._pending is None:
            return False
        text, self._pending = self._pending, None
        self._print(text)
        return True

    def __call__(self, info: Mapping[str, Any], force: bool = False) -> None:
        stage = info.get("stage") or (self.stage() if self.stage is not None else None) or "run"
        force = self._flush_pending() or force
        new = stage != self._last_stage
        if not (force or new) and time.monotonic() - self._last < self.period:
            return
        self._last_stage = stage
        step = info.get("step")
        head = f"{stage} ({step})" if step else str(stage)
        fields = " ".join(f"{k}={_fmt(v)}" for k, v in info.items() if k not in self.HIDDEN)
        self._print(f"{head}: {fields}" if fields else head)

    def stage_started(self, name: str, left_s: float | None = None) -> None:
        """A line for a stage just entered (its name and the budget left)."""
        self._last_stage = name
        left = "" if left_s is None else f" ({left_s:.1f} s of the budget left)"
        self._pending = f"{name}: started{left}"  # printed with the stage's first report

    def log(self, line: str) -> None:
        """A free-form line (always printed), under the stage under way."""
        stage = (self.stage() if self.stage is not None else None) or "run"
        self._flush_pending()
        self._last_stage = stage
        self._print(f"{stage}: {line}")


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
