"""``config/paths/az.npy``, the path-wise benchmarks' path of the linked wire puzzle, checked
against the dataset's meshes with coal, pose by pose: no pose collides, the steps are the
planner's, it runs from the disassembled pose to the assembled one, and the loops are linked at
the assembled end and not at the other."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from twinfit_core import se3

REPO = Path(__file__).resolve().parents[4]

AZ_SCALE = 0.07  # the path's translations are metres: the dataset's units times this


@pytest.fixture(scope="module")
def az():
    from twinfit_core.freeflying import datasets_root, load_dataset_assembly

    root = datasets_root()
    if root is None or not (root / "puzzle" / "az").is_dir():
        pytest.skip("dataset ../shared/datasets/tight-assemblies not found")
    path_file = REPO / "config" / "paths" / "az.npy"
    if not path_file.is_file():
        pytest.skip(f"{path_file} is not in this tree (installed package only)")
    path = np.load(path_file)
    path[:, :3, 3] /= AZ_SCALE  # back to the dataset's units
    return load_dataset_assembly(root / "puzzle" / "az"), path


def test_the_az_path_takes_the_linked_loops_apart_without_a_collision(az) -> None:
    import coal
    from twinfit_core.collision.bvh import bvh_mesh
    from twinfit_core.freeflying.geometry.field_cache import default_cache_dir
    from twinfit_core.freeflying.geometry.loops import assembly_linked_loops
    from twinfit_core.freeflying.search.context import moving_twist_frame

    assembly, path = az
    assert se3.is_rigid(path).all()
    dt, dr = se3.distance(path[0], assembly.q_goal)
    assert dt < 1e-9 and dr < 1e-9  # the assembly direction: from the disassembled pose ...
    dt, dr = se3.distance(path[-1], assembly.q_start)
    assert dt < 1e-9 and dr < 1e-9  # ... to the assembled one
    static = bvh_mesh(assembly.static.vertices, assembly.static.faces)
    moving = bvh_mesh(assembly.moving.vertices, assembly.moving.faces)
    identity = coal.Transform3s()
    request, hits = coal.CollisionRequest(), []
    for i, q in enumerate(path):
        result = coal.CollisionResult()
        if coal.collide(static, identity, moving, coal.Transform3s(q[:3, :3], q[:3, 3]), request, result):
            hits.append(i)
    assert not hits, f"{len(hits)} poses collide (first {hits[:5]})"
    # the post-processing's steps (PlannerConfig's defaults: 0.005 L, and that over rho in rad)
    L = float(max(np.max(assembly.static.extent), np.max(assembly.moving.extent)))  # TightFitEngine.scale
    rho = moving_twist_frame(assembly).rho  # the planner's, from the moving part's vertices
    dt, dr = se3.distance(path[:-1], path[1:])
    assert dt.max() <= 0.005 * L * (1 + 1e-6) and dr.max() <= 0.005 * L / rho * (1 + 1e-6)
    # linked where assembled (each loop pierced by the other wire), apart where disassembled
    parts = SimpleNamespace(static=assembly.static, moving=assembly.moving, cache_dir=default_cache_dir())
    assert assembly_linked_loops(parts, assembly.q_start) is not None
    assert assembly_linked_loops(parts, path[0]) is None
