"""The names of the path-wise IK algorithms and of the objectives that rank their results.

Defined once here (the lowest layer: no imports) for the algorithms, the placement search, the
pipeline, the CLI, the experiments and the ROS planner node.
"""

from __future__ import annotations

ALGORITHMS = ("single_cpw", "dual_cpw", "gpw", "global_split")
"""R1 holds B1 still (single-arm CPW-IK); both arms share every segment (dual CPW-IK); a greedy
split by solo effort (GPW-IK); the split chosen over the whole path (global split)."""
LABELS = {"single_cpw": "single-arm CPW-IK", "dual_cpw": "dual CPW-IK", "gpw": "GPW-IK",
          "global_split": "global split"}
"""The algorithms' names in tables and plots."""
TWO_ARM_ALGORITHMS = ("dual_cpw", "gpw", "global_split")
"""The algorithms compared against single-arm CPW-IK."""

OBJECTIVES = ("minmax", "makespan")
"""``minmax``: smallest largest joint step (the path-error bound); ``makespan``: shortest motion."""


def default_objective(algorithm: str) -> str:
    """``makespan`` for GPW-IK and the global split, ``minmax`` for the CPW-IK algorithms (as
    ``PlanAssembly.srv`` documents for the paper's three)."""
    return "makespan" if algorithm in ("gpw", "global_split") else "minmax"
