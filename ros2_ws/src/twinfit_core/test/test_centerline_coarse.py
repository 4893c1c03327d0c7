"""Centre lines of coarse polygonal tubes: on the wire's axis, not on its faces' bisectors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from twinfit_core.freeflying.generated import generated_assembly
from twinfit_core.freeflying.geometry.centerline import centerline


def _known_line(name: str) -> tuple[np.ndarray, np.ndarray]:
    """The wire's true centre line, densely (where the known path carries the ring's centre
    along it), and the wire's mesh vertices."""
    inst = generated_assembly(name)
    ring = inst.assembly.moving.vertices
    centre = ring.mean(axis=0)  # a closed torus: its vertices are symmetric about its centre
    pts = np.einsum("nij,j->ni", inst.path[:, :3, :3], centre) + inst.path[:, :3, 3]
    dense = np.concatenate([np.linspace(a, b, 6, endpoint=False) for a, b in zip(pts[:-1], pts[1:], strict=True)])
    return dense, inst.assembly.static.vertices


@pytest.mark.parametrize("name", ["wire-ring_c0.001_f500_s1", "wire-ring_c0.002_f2k_s2"])
def test_the_centerline_of_a_coarse_wire_is_on_its_axis(name):
    dense, V = _known_line(name)
    faces = generated_assembly(name).assembly.static.faces
    found = centerline(V, faces)
    assert found is not None and not found.closed
    tree = cKDTree(dense)
    # the wire's radius: its section vertices' distance from the true line
    radius = float(np.median(tree.query(V)[0]))
    gap, index = tree.query(found.points)
    along = (index > 0) & (index < len(dense) - 1)  # where the known path runs alongside
    assert np.count_nonzero(along) > 0.5 * len(gap)
    # a skeleton of the medial points alone is half a radius off on such tubes
    assert float(np.max(gap[along])) < 0.1 * radius
    assert float(np.mean(gap[along])) < 0.02 * radius
    # the radius is the wire's (its sections' area), not the medial points' shorter depth
    assert found.radius == pytest.approx(radius, rel=0.1)
    assert found.spread < 0.6  # a wire: its medial points stay near the line
