#!/usr/bin/env python3
"""Write ``config/paths/builtin.csv``: the built-in bayonet's relative path, checked exactly.

The bayonet's disassembly is known by construction (see ``freeflying/builtin_assembly.py``): turn
the shaft from 90 degrees back to 0 (lug under the key slot), then lift it straight out to the
goal. The assembly direction (what the path-wise IK follows, disassembled -> assembled) is the
reverse: lower 35 mm in 0.5 mm steps, then twist to 90 degrees in 1 degree steps. Every pose is
checked with the engine's exact collision and distance queries (``validate_path``); the file is
written only if the whole path is free. The registry entry ``builtin`` points at it, so the planner
and ``make demo`` do not depend on the free-flying planner's run time for this assembly.

    PYTHONPATH=ros2_ws/src/twinfit_core python scripts/make_builtin_path.py
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from twinfit_core import se3
from twinfit_core.freeflying import TightFitEngine, validate_path, write_path
from twinfit_core.freeflying.builtin_assembly import LIFT, TWIST, builtin_assembly

REPO = Path(__file__).resolve().parents[1]
STEP_M = 0.5e-3
STEP_RAD = math.radians(1.0)


def builtin_path() -> np.ndarray:
    """(N, 4, 4): goal (lifted, untwisted) -> assembled (down, twisted by TWIST), in B1's frame."""
    n_lift = int(math.ceil(LIFT / STEP_M))
    n_twist = int(math.ceil(TWIST / STEP_RAD))
    lower = [se3.make(np.eye(3), [0.0, 0.0, z]) for z in np.linspace(LIFT, 0.0, n_lift + 1)]
    twist = [se3.make(se3.rot_z(a), np.zeros(3)) for a in np.linspace(0.0, TWIST, n_twist + 1)[1:]]
    return np.array(lower + twist)


def main() -> int:
    assembly = builtin_assembly()
    path = builtin_path()
    assert np.allclose(path[0], assembly.q_goal) and np.allclose(path[-1], assembly.q_start)
    report = validate_path(TightFitEngine(assembly.static, assembly.moving), path, STEP_M, STEP_RAD)
    if not report.ok:
        print(f"make_builtin_path: the path is not free: {'; '.join(report.problems)}", file=sys.stderr)
        return 1
    out = write_path(REPO / "config" / "paths" / "builtin.csv", path, {
        "assembly": "builtin", "direction": "disassembled goal -> assembled",
        "min_distance_m": report.min_distance, "made_by": "scripts/make_builtin_path.py"})
    print(f"make_builtin_path: wrote {out} ({len(path)} poses, min clearance {report.min_distance * 1e3:.3f} mm)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
