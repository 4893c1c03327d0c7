"""bench/cross_sections.py (the evidence for the bound of a bend's depth) on the built-in bayonet's
shipped path: the LP in a hyperplane never ends worse than the pose it starts from, keeps the
moving centre on the hyperplane, and finds the free clearance where the shaft is out."""

from __future__ import annotations

import numpy as np
import pytest
from bench_scripts import REPO, bench_script
from twinfit_core.freeflying import TightFitEngine, builtin_assembly
from twinfit_core.freeflying.path_io import read_path
from twinfit_core.freeflying.planner import PlannerConfig, moving_twist_frame


@pytest.fixture(scope="module")
def cross_sections():
    return bench_script("cross_sections")


def test_best_in_section_on_the_builtin_path(cross_sections) -> None:
    a = builtin_assembly()
    engine = TightFitEngine(a.static, a.moving, resolution=2e-4)
    frame = moving_twist_frame(engine, PlannerConfig().rotation_length)
    path, _ = read_path(REPO / "config" / "paths" / "builtin.csv")
    centres = frame.world_center(path)[:, 2]
    sd = engine.signed_distance_dense(path)
    tight = int(np.argmin(sd[1:-1])) + 1  # the path's closest pose to the plate (not the assembled end)
    rng = np.random.default_rng(0)
    row = cross_sections.best_in_section(engine, frame, path, 2, float(centres[tight]), 3, 0, rng)
    # the path pose nearest the hyperplane (this one or another at the same height) moved onto it
    assert row["starts"] == 4 and abs(centres[row["path_pose"]] - centres[tight]) < 1e-6
    assert row["best_sd"] >= row["path_pose_sd"] - 1e-12
    assert row["best_sd"] < 0.005  # still in the keyhole: a fraction of a millimetre to millimetres
    # where the shaft is out of the plate, the best pose is free by more than the fit's clearance
    out = cross_sections.best_in_section(engine, frame, path, 2, float(centres.max()), 2, 0, rng)
    assert out["best_sd"] > 0.005
    # the LP holds the centre on the hyperplane (the held row) while it moves the other DOF
    from twinfit_core.freeflying.postprocess import maximize_clearance

    o = maximize_clearance(engine, path[tight], frame, fixed=cross_sections.held_row(2), iterations=30)
    assert abs(float(frame.world_center(o.pose)[2] - centres[tight])) < 1e-6
