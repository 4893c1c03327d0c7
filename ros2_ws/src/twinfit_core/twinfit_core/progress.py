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


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
