"""The generated suite: every family builds watertight parts, names rebuild the same meshes, each
known path is collision-free at its clearance (and collides once the clearance is negative), the
clearance is the stated fraction of the part size, the suite is broad enough, and the benchmark
runs the planner on its easiest instance."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
from twinfit_core.errors import InputError
from twinfit_core.freeflying.generated import (
    FAMILIES,
    build,
    generated_assembly,
    instance_name,
    parse_name,
    suite,
)
from twinfit_core.freeflying.generated.verify import path_collisions, start_clearance

LOW_FACES = 500
CLEARANCE = 0.01


@pytest.mark.parametrize("family", list(FAMILIES))
def test_family_known_path_is_free_at_its_clearance(family: str) -> None:
    inst = build(family, CLEARANCE, LOW_FACES, 3)
    a = inst.assembly
    assert a.static.report.watertight and a.moving.report.watertight
    assert np.allclose(inst.path[0], a.q_start) and np.allclose(inst.path[-1], a.q_goal)
    assert not path_collisions(inst).any()
    size = max(a.static.extent.max(), a.moving.extent.max())
    assert inst.clearance / size == pytest.approx(CLEARANCE, rel=0.02)
    # the measured gap at the assembled pose: the clearance, up to the polygons' deviation
    assert 0.8 * inst.clearance <= start_clearance(inst) <= 1.5 * inst.clearance
    # ends clear of the static part: the goal is disassembled
    assert start_clearance(type(inst)(inst.name, family, a, inst.path[::-1], inst.clearance, inst.faces)) > 0


@pytest.mark.parametrize("family", list(FAMILIES))
def test_negative_clearance_penetrates(family: str) -> None:
    assert path_collisions(build(family, -CLEARANCE, LOW_FACES, 3)).any()


@pytest.mark.parametrize("family", ["peg-chamfer", "screw", "clip"])
def test_names_round_trip(family: str) -> None:
    name = instance_name(family, 0.002, LOW_FACES, 7)
    assert parse_name(name) == (family, 0.002, LOW_FACES, 7)
    a, b = build(family, 0.002, LOW_FACES, 7), generated_assembly(name)
    assert b.name == name and b.assembly.name == name
    for part in ("static", "moving"):
        pa, pb = getattr(a.assembly, part), getattr(b.assembly, part)
        assert np.array_equal(pa.faces, pb.faces)
        assert np.allclose(pa.vertices, pb.vertices, rtol=0.0, atol=1e-12)
    assert np.allclose(a.path, b.path, atol=1e-12)
    other = build(family, 0.002, LOW_FACES, 8)
    assert not np.allclose(other.assembly.static.extent, a.assembly.static.extent)


def test_names_are_checked() -> None:
    assert instance_name("peg-chamfer", 0.002, 2000, 3) == "peg-chamfer_c0.002_f2k_s3"
    for bad in ("peg", "gear_c0.01_f2k_s0", "peg_c0.01_f2k", "peg_cx_f2k_s0"):
        with pytest.raises(InputError):
            parse_name(bad)


def test_face_counts_follow_the_target() -> None:
    small, large = build("channel-s", 0.005, 500, 0), build("channel-s", 0.005, 20_000, 0)
    assert 200 <= small.faces <= 1000 and 10_000 <= large.faces <= 40_000


def test_suite_is_broad() -> None:
    names = suite()
    families = {parse_name(n)[0] for n in names}
    assert len(names) >= 60 and len(families) >= 9
    fractions = sorted({parse_name(n)[1] for n in names})
    assert fractions[0] == 0.0005 and fractions[-1] == 0.01
    faces = sorted({parse_name(n)[2] for n in names})
    assert faces[0] <= 500 and faces[-1] >= 100_000
    assert {parse_name(n)[0] for n in names[: len(families)]} == families  # a prefix spreads over them


def test_quick_generated_bench_runs_the_planner(monkeypatch: pytest.MonkeyPatch) -> None:
    from twinfit_core.bench import freeflying

    monkeypatch.setenv("TWINFIT_BENCH_BUDGET", "8")
    args = argparse.Namespace(suite="generated", quick=True, seeds=1, workers=1, depth=None, max_iterations=None,
                              assemblies=None, families=None, max_faces=None, max_instances=None)
    result = freeflying.run(args)
    (row,) = result["rows"]
    assert row["assembly"] == freeflying.QUICK_GENERATED and row["family"] == "peg"
    (table,) = result["tables"]["per family"]
    assert table["family"] == "peg" and table["runs"] == 1
    assert set(table) >= {"found", "goal_met", "median_s", "median_depth"}
