"""How the free-flying planner's final exact check measures a colliding pose's depth, and how deep it accepts.

A module of its own (no numpy, coal or mesh imports) so that a node can validate its parameter
at start-up without loading the engine. :class:`~twinfit_core.freeflying.geometry.engine.TightFitEngine`
explains the two measures (``exact_depth``); ``points`` is what every entry point (``twinfit
plan-free``, ``twinfit bench freeflying``, the planner node, ``pipeline.plan_assembly``) uses
unless told otherwise.
"""

from __future__ import annotations

EXACT_DEPTHS = ("field", "points")
DEFAULT_EXACT_DEPTH = "points"  # the fields alone are only accurate to about their resolution
EXACT_TOLERANCE_FRACTION = 0.00025  # exact depth accepted beyond the start's, as a fraction of the parts' size L


def check_exact_depth(value: object, what: str = "depth") -> str:
    """``value`` as a depth measure name, or :class:`~twinfit_core.errors.InputError` naming ``what``."""
    from twinfit_core.errors import InputError

    if value not in EXACT_DEPTHS:
        raise InputError(f"{what} must be one of {', '.join(EXACT_DEPTHS)}, got {value!r}")
    return str(value)
