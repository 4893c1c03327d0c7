"""Wire loops and whether two wires' loops are linked (twinfit_core.freeflying.geometry.loops), on two key
rings made here (1.3 turns of wire coiled so that each end lies over the body: a loop at each
end), on the dataset's wire puzzles, and in the planner's "not found" message."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from test_wire_threading import tube_mesh
from twinfit_core import se3
from twinfit_core.freeflying.geometry.loops import assembly_linked_loops, piercings
from twinfit_core.freeflying.geometry.meshes import part_from_arrays

R, r = 0.05, 0.004  # ring radius and wire radius (metres)
PITCH = 3.0 * r  # the coil rises this much a turn: its layers 1 r apart where they overlap
DATASET = Path(__file__).resolve().parents[4].parent / "shared" / "datasets" / "tight-assemblies"


def key_ring(turns: float = 1.3):
    a = np.linspace(0.0, turns * 2.0 * math.pi, 600)
    curve = np.stack([R * np.cos(a), R * np.sin(a), PITCH * a / (2 * math.pi)], axis=1)
    mesh = tube_mesh(curve, r, sections=20)
    return part_from_arrays(mesh.vertices, mesh.faces, "key ring")


LINKED = se3.make(se3.rot_x(math.pi / 2), [R, 0.0, 0.0])  # the second ring upright on the first one's wire
APART = se3.make(se3.rot_x(math.pi / 2), [4 * R, 0.0, 0.0])


def test_piercings_count_the_segments_through_a_loop() -> None:
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    through = np.array([[0.5, 0.5, -1.0], [0.5, 0.5, 1.0], [2.0, 2.0, 1.0], [2.0, 2.0, -1.0]])
    assert piercings(square, through) == [0]  # the last segment passes outside
    assert piercings(square, through[::-1]) == [2]
    assert piercings(square, through + [0.0, 0.0, 5.0]) == []  # above the square: no crossing


def test_key_rings_are_linked_loops_only_where_each_passes_through_the_other(tmp_path) -> None:
    ring = key_ring()
    parts = SimpleNamespace(static=ring, moving=ring, cache_dir=tmp_path)
    linked = assembly_linked_loops(parts, LINKED)
    assert linked is not None
    for loop in (linked.static_loop, linked.moving_loop):
        assert loop.centre_gap == pytest.approx(PITCH, rel=0.1)  # the end lies one pitch over the body
    assert linked.static_pierced_by and linked.moving_pierced_by
    assert "linked wire loops" in linked.describe()
    assert assembly_linked_loops(parts, APART) is None
    # half a turn of wire has no loop: nothing to link
    arc = key_ring(turns=0.5)
    assert assembly_linked_loops(SimpleNamespace(static=arc, moving=ring, cache_dir=tmp_path), LINKED) is None
    # parts without meshes (an engine stand-in): no diagnosis, no error
    assert assembly_linked_loops(SimpleNamespace(), LINKED) is None


def test_a_failed_plan_of_linked_key_rings_says_they_are_linked(tmp_path) -> None:
    from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying
    from twinfit_core.freeflying.geometry.engine import TightFitEngine

    ring = key_ring()
    engine = TightFitEngine(ring, ring, cache_dir=tmp_path)
    goal = se3.make(se3.rot_x(math.pi / 2), [R, 0.0, 0.5])
    cfg = PlannerConfig(seed=0, max_iterations=30, postprocess=False, algorithm="connect")
    result = plan_free_flying(engine, LINKED, goal, cfg)
    assert not result.success
    assert "no path found" in result.message and "linked wire loops" in result.message
    assert "only the coupled ride (algorithm auto or linked) takes linked loops apart" in result.message
    assert "linked wire loops" in result.stats["linked_loops"]
    # the coupled ride asked for where the parts are not linked (apart; linking them is no straight move): fails at once
    not_linked = plan_free_flying(engine, APART, LINKED, PlannerConfig(seed=0, algorithm="linked", postprocess=False))
    assert not not_linked.success and "not linked wire loops" in not_linked.message
    assert not_linked.planning_s < 10.0


def test_ride_pairs_take_the_crossed_pairs_first_with_each_wires_loop_end_as_waypoint() -> None:
    from twinfit_core.freeflying.geometry.loops import LinkedLoops, WireLoop
    from twinfit_core.freeflying.search.linked import ride_pairs

    linked = LinkedLoops(WireLoop(tip=374, body=88, centre_gap=0.38), WireLoop(tip=0, body=313, centre_gap=0.34),
                         (311,), (165,))
    rides = [(SimpleNamespace(rail_part=part, end=end), 100) for part, ends in (("static", (0, 374)),
                                                                                ("moving", (0, 530)))
             for end in ends]
    pairs = ride_pairs(rides, linked)
    ends = [(first[0].end, second[0].end) for first, second, _ in pairs]
    # crossed first (static to its tip and moving away from its tip, then the other way round)
    assert ends == [(374, 530), (0, 0), (0, 530), (374, 0)]
    assert [waypoint for _, _, waypoint in pairs] == [(374, 313), (88, 0), (88, 313), (374, 0)]
    assert ride_pairs([r for r in rides if r[0].rail_part == "static"], linked) == []  # no second ride


@pytest.mark.parametrize("name, past_the_crux", [("puzzle/az", True), ("puzzle/alpha", False)])
def test_the_planner_takes_the_linked_puzzles_apart_by_the_coupled_ride(name: str, past_the_crux: bool) -> None:
    """The dataset's az and alpha (linked hooks): the coupled ride (az: past its crux, the second
    ride; alpha: its second crossed pair undoes both links) and the goal; post-processed and
    checked by exact point depths."""
    if not (DATASET / name).is_dir():
        pytest.skip(f"the dataset is not at {DATASET} (../shared beside the repository)")
    from twinfit_core.freeflying.assembly import load_dataset_assembly
    from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying
    from twinfit_core.freeflying.geometry.centerline import cached_centerline
    from twinfit_core.freeflying.geometry.engine import TightFitEngine

    a = load_dataset_assembly(DATASET / name)
    engine = TightFitEngine(a.static, a.moving, exact_depth="points")
    moving_line = cached_centerline(a.moving.vertices, a.moving.faces, getattr(engine, "cache_dir", None))
    rides = [0, len(moving_line.frames) - 1]  # the static wire to its first end, the moving one to its last
    phases = []
    result = plan_free_flying(engine, a.q_start, a.q_goal, PlannerConfig(seed=0, time_budget_s=240.0),
                              progress=lambda p: phases.append(p.get("phase", "")))
    assert result.success, result.message
    assert result.stats["algorithm"] == "linked" and "slid apart together" in result.message
    assert result.stats["linked_rides"] == rides  # (static wire's end, moving wire's end)
    if past_the_crux:  # the moving loop at the static loop's end, the static loop at the moving loop's body
        crux = result.stats["linked_crux"]
        assert abs(crux["static_index"]) <= 20 and abs(crux["moving_index"] - 313) <= 20
        assert any(p.startswith("hoop past the crux") for p in phases)
    else:
        assert result.stats["linked_coupled_ended"] == "both links undone"
        assert not any(p.startswith("hoop past the crux") for p in phases)
    assert any("coupled ride" in p for p in phases) and any("to the goal" in p for p in phases)
    np.testing.assert_allclose(result.path[0], a.q_start)
    np.testing.assert_allclose(result.path[-1], a.q_goal)
    assert result.stats["max_penetration"] <= result.stats["allowed_penetration"]
    # checked again here: exact point depths of every pose of the final path
    assert float(np.max(engine.penetration_exact(result.path))) <= result.stats["allowed_penetration"] + 1e-12


def test_a_coupled_ride_cut_by_its_budget_fails_cleanly_with_what_it_rode() -> None:
    if not (DATASET / "puzzle/alpha").is_dir():
        pytest.skip(f"the dataset is not at {DATASET} (../shared beside the repository)")
    from twinfit_core.freeflying.assembly import load_dataset_assembly
    from twinfit_core.freeflying.geometry.engine import TightFitEngine
    from twinfit_core.freeflying.search.context import moving_twist_frame
    from twinfit_core.freeflying.search.linked import LinkedConfig, plan_linked

    a = load_dataset_assembly(DATASET / "puzzle/alpha")
    engine = TightFitEngine(a.static, a.moving)
    linked = assembly_linked_loops(engine, a.q_start)  # the centre lines found (or read) outside the budget
    found = plan_linked(engine, a.q_start, a.q_goal, moving_twist_frame(engine), LinkedConfig(time_budget_s=2.0),
                        linked=linked)
    assert not found.success
    assert found.message.startswith("no coupled ride took the loops apart (time budget)")
    assert found.stats["coupled"] and found.stats["coupled"][0]["ended"] == "time budget"
    assert "time budget" in found.message.split("(time budget)")[1]  # each ride's end is named
    np.testing.assert_allclose(found.path[0], a.q_start)  # the partial best: the ride's clear start
    assert found.stats["crux"]["static_index"] is not None


@pytest.mark.parametrize("name, linked", [("puzzle/az", True), ("puzzle/alpha", True), ("puzzle/abc_light", False),
                                          ("general/09301", False)])
def test_the_datasets_linked_puzzles_are_az_and_alpha(name: str, linked: bool) -> None:
    if not (DATASET / name).is_dir():
        pytest.skip(f"the dataset is not at {DATASET} (../shared beside the repository)")
    from twinfit_core.freeflying.assembly import load_dataset_assembly
    from twinfit_core.freeflying.geometry.field_cache import default_cache_dir

    a = load_dataset_assembly(DATASET / name)
    parts = SimpleNamespace(static=a.static, moving=a.moving, cache_dir=default_cache_dir())
    found = assembly_linked_loops(parts, a.q_start)
    assert (found is not None) == linked
    assert assembly_linked_loops(parts, a.q_goal) is None  # taken apart
