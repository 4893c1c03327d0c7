"""Post-processing of a search's path into a free-flying path checked exactly (:mod:`.process`).

:mod:`.stages` holds the single stages (shortcuts, smoothing, re-interpolation, exact pushes, restarts);
:mod:`.process` runs them, repairs poses too deep and gives the exact check's verdict.
"""

from twinfit_core.freeflying.postprocess.process import (
    POLISH_STALL_ROUNDS,
    PostprocessConfig,
    PostprocessResult,
    polish_by_points,
    postprocess_path,
)
from twinfit_core.freeflying.postprocess.stages import (
    Restarts,
    exact_clearance,
    exact_push,
    greedy_shortcut,
    path_lengths,
    path_tangent,
    reinterpolate,
    restart_clearance,
    shortcut,
    smooth,
    step_sizes,
)

__all__ = ["POLISH_STALL_ROUNDS", "PostprocessConfig", "PostprocessResult", "Restarts", "exact_clearance",
           "exact_push", "greedy_shortcut", "path_lengths", "path_tangent", "polish_by_points", "postprocess_path",
           "reinterpolate", "restart_clearance", "shortcut", "smooth", "step_sizes"]
