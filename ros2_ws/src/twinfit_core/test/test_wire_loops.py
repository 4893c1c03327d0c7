"""bench/wire_loops.py (the wire puzzles' gaps) on two linked key rings made here (one
turn and a bit of wire coiled so the ends lie over the body): the wire's diameter, the gap
between the coil's layers at each end and which rings the other pierces."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bench_scripts import bench_script
from test_threading import tube_mesh
from twinfit_core import se3
from twinfit_core.freeflying.meshes import part_from_arrays

R, r = 0.05, 0.004  # ring radius and wire radius (metres)
PITCH = 3.0 * r  # the coil rises this much a turn: its layers 1 r apart where they overlap


@pytest.fixture(scope="module")
def wire_loops():
    return bench_script("wire_loops")


def key_ring():
    """1.3 turns of wire about the z axis, rising ``PITCH`` a turn (a key ring with its gap)."""
    a = np.linspace(0.0, 2.6 * math.pi, 600)
    curve = np.stack([R * np.cos(a), R * np.sin(a), PITCH * a / (2 * math.pi)], axis=1)
    mesh = tube_mesh(curve, r, sections=20)
    return part_from_arrays(mesh.vertices, mesh.faces, "key ring")


def test_linked_key_rings_too_tight_for_the_other_wire(wire_loops, tmp_path) -> None:
    ring = key_ring()
    # the second ring upright (xz plane), centred on the first one's wire: each through the other
    linked = se3.make(se3.rot_x(math.pi / 2), [R, 0.0, 0.0])
    report = wire_loops.measure(ring, ring, linked, tmp_path)
    for role in ("static", "moving"):
        part = report[role]
        assert part["wire"] and part["diameter"] == pytest.approx(2 * r, rel=0.05)
        assert len(part["loops"]) == 2  # each end lies over the body
        for loop in part["loops"]:
            assert loop["centre_gap"] == pytest.approx(PITCH, rel=0.1)
            assert loop["surface_gap"] == pytest.approx(PITCH - 2 * r, rel=0.15)
            assert loop["slack_for_other_wire"] == pytest.approx(PITCH - 4 * r, rel=0.15)  # -r: no way through
            assert loop["pierced_by"], role  # linked: the other ring passes through
    far = se3.make(se3.rot_x(math.pi / 2), [4 * R, 0.0, 0.0])
    apart = wire_loops.measure(ring, ring, far, tmp_path)
    assert all(not loop["pierced_by"] for role in ("static", "moving") for loop in apart[role]["loops"])
