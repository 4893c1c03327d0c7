"""The outcome every path search of this package returns."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass
class SearchOutcome:
    """A search's verdict: ``path`` (N, 4, 4) relative poses from the start, to the goal (or to a
    free pose) when ``success``, else the furthest it got; ``stats`` holds the search's counters."""

    success: bool
    message: str
    path: FloatArray
    stats: dict[str, Any] = field(default_factory=dict)
