"""The generated wire puzzles: a ring on a bent wire with an end stop, a hook threaded on a
hook, and linked loops (a hairpin hooked into a horseshoe). Their known paths are collision-free
at the stated clearance (and collide once it is negative), the threaded part is tight on the
wire all along its ride, names rebuild the same meshes, face counts follow the target, the suite
holds the families, and the linked loops read as linked wire loops (the planner's coupled ride
is tried on them)."""

from __future__ import annotations

import coal
import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.collision.bvh import bvh_mesh
from twinfit_core.freeflying.generated import (
    FAMILIES,
    GeneratedInstance,
    build,
    generated_assembly,
    instance_name,
    parse_name,
    suite,
)
from twinfit_core.freeflying.generated.verify import path_collisions, start_clearance
from twinfit_core.freeflying.geometry.loops import assembly_linked_loops

WIRES = ["wire-ring", "hooks", "linked"]
VARIANTS = [(0.01, 500, 3), (0.002, 2000, 2), (0.001, 500, 1)]


def _distances(inst: GeneratedInstance, poses: np.ndarray) -> np.ndarray:
    """Exact mesh distances at relative poses of the known path."""
    a = inst.assembly
    static, moving = bvh_mesh(a.static.vertices, a.static.faces), bvh_mesh(a.moving.vertices, a.moving.faces)
    out = []
    for q in poses:
        res = coal.DistanceResult()
        out.append(coal.distance(static, coal.Transform3s(), moving,
                                 coal.Transform3s(np.ascontiguousarray(q[:3, :3]), np.ascontiguousarray(q[:3, 3])),
                                 coal.DistanceRequest(), res))
    return np.array(out)


@pytest.mark.parametrize("family", WIRES)
@pytest.mark.parametrize(("clearance", "faces", "seed"), VARIANTS)
def test_known_path_is_free_at_its_clearance(family: str, clearance: float, faces: int, seed: int) -> None:
    inst = build(family, clearance, faces, seed)
    a = inst.assembly
    assert family in FAMILIES
    assert a.static.report.watertight and a.moving.report.watertight
    assert np.allclose(inst.path[0], a.q_start) and np.allclose(inst.path[-1], a.q_goal)
    assert not path_collisions(inst).any()
    size = max(a.static.extent.max(), a.moving.extent.max())
    assert size == pytest.approx(1.0, rel=1e-6)
    assert inst.clearance / size == pytest.approx(clearance, rel=0.02)
    # the hole is the wire's radius plus the clearance plus at most a third for the polygons
    assert inst.clearance <= start_clearance(inst) <= 1.4 * inst.clearance
    reverse = GeneratedInstance(inst.name, family, a, inst.path[::-1], inst.clearance, inst.faces)
    assert start_clearance(reverse) > 0.02  # the goal is apart


@pytest.mark.parametrize("family", WIRES)
def test_threaded_part_is_tight_all_along_the_ride(family: str) -> None:
    """Through the bends (or round the hook) the gap stays the clearance: the wire passes through
    the threaded part's hole the whole way, so no shortcut exists before its end."""
    inst = build(family, 0.005, 2000, 4)
    ride = inst.path[: int(0.6 * len(inst.path))]
    d = _distances(inst, ride[:: max(1, len(ride) // 25)])
    assert d.min() > 0.0 and d.max() <= 1.4 * inst.clearance


@pytest.mark.parametrize("family", WIRES)
def test_negative_clearance_penetrates(family: str) -> None:
    assert path_collisions(build(family, -0.01, 500, 3)).any()


@pytest.mark.parametrize("family", WIRES)
def test_names_round_trip(family: str) -> None:
    name = instance_name(family, 0.002, 500, 7)
    assert name == f"{family}_c0.002_f500_s7"
    assert parse_name(name) == (family, 0.002, 500, 7)
    a, b = build(family, 0.002, 500, 7), generated_assembly(name)
    assert b.name == name and b.assembly.name == name
    for part in ("static", "moving"):
        pa, pb = getattr(a.assembly, part), getattr(b.assembly, part)
        assert np.array_equal(pa.faces, pb.faces)
        assert np.allclose(pa.vertices, pb.vertices, rtol=0.0, atol=1e-12)
    assert np.allclose(a.path, b.path, atol=1e-12)
    other = build(family, 0.002, 500, 8)
    assert len(other.assembly.static.faces) != len(a.assembly.static.faces) or not np.allclose(
        other.assembly.static.vertices, a.assembly.static.vertices)


@pytest.mark.parametrize("family", WIRES)
def test_face_counts_follow_the_target(family: str) -> None:
    small, large = build(family, 0.005, 2000, 0), build(family, 0.005, 20_000, 0)
    assert 1000 <= small.faces <= 4000 and 10_000 <= large.faces <= 40_000


def test_suite_holds_the_wire_puzzles() -> None:
    names = suite()
    assert len(names) >= 60
    families = {parse_name(n)[0] for n in names}
    assert set(WIRES) <= families
    assert {parse_name(n)[0] for n in names[: len(families)]} == families  # a prefix spreads over them
    wires = suite(WIRES)
    assert {parse_name(n)[0] for n in wires} == set(WIRES)
    assert len({parse_name(n)[1] for n in wires}) >= 4 and len({parse_name(n)[2] for n in wires}) >= 3


def test_linked_loops_read_as_linked_wire_loops() -> None:
    """On a suite instance both parts are wires with a loop (an end back within a few radii of
    its own body) pierced by the other part's wire: the planner's coupled ride applies. At the
    goal the loops are apart."""
    name = "linked_c0.002_f2k_s2"
    assert name in suite(["linked"])
    inst = generated_assembly(name)
    a = inst.assembly
    loops = assembly_linked_loops(a, a.q_start)
    assert loops is not None
    assert loops.static_pierced_by and loops.moving_pierced_by
    assert loops.static_loop.centre_gap > 0.0 and loops.moving_loop.centre_gap > 0.0
    assert assembly_linked_loops(a, a.q_goal) is None
    # the goal is no straight pull: the planner's direct segment (slerp about the frames' origin,
    # the horseshoe's axis) lifts the hairpin while turning it, into the horseshoe's wire
    seg = se3.interpolate(a.q_start, a.q_goal, np.linspace(0.0, 1.0, 200))
    assert path_collisions(GeneratedInstance(name, "linked", a, seg, inst.clearance, inst.faces)).any()
