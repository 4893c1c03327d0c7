"""Checks of the subcommands' numeric options: a bad value is an :class:`InputError` (one line,
exit 2) before any work starts.

A numpy seed must be a non-negative integer; a time budget a positive finite number of seconds
(an infinite budget never ends a search that cannot succeed).
"""

from __future__ import annotations

import math

from twinfit_core.errors import InputError


def check_seed(value: int, flag: str = "--seed") -> int:
    if value < 0:
        raise InputError(f"{flag} must be an integer >= 0 (a random seed), got {value}")
    return value


def check_seconds(value: float, flag: str) -> float:
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"{flag} must be a positive finite number of seconds, got {value}")
    return value


def check_count(value: int | None, flag: str, least: int = 1) -> int | None:
    """An optional count: None or an integer >= ``least``."""
    if value is not None and value < least:
        raise InputError(f"{flag} must be an integer >= {least}, got {value}")
    return value


def check_positive(value: float | None, flag: str) -> float | None:
    """An optional positive finite number."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise InputError(f"{flag} must be a positive finite number, got {value}")
    return value
