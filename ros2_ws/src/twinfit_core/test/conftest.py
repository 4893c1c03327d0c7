"""Fixtures shared by the core tests."""

from __future__ import annotations

import json
import math

import pytest


@pytest.fixture
def box_dataset(tmp_path):
    """A dataset-style folder (0.obj, 1.obj, properties.json) of two 4 cm boxes, in metres: B2
    assembled turned by 0.5 rad and pi over B1 at 5 cm, disassembled at 12 cm."""
    import trimesh

    folder = tmp_path / "boxes"
    folder.mkdir()
    box = trimesh.creation.box((0.04, 0.04, 0.04))
    for i in (0, 1):
        box.export(folder / f"{i}.obj")
    (folder / "properties.json").write_text(json.dumps(
        {"q1": [0, 0, 0, 0, 0, 0], "q2_start": [0, 0, 0.05, 0.5, 0, math.pi], "q2_end": [0, 0, 0.12, 0, 0, math.pi]}))
    return folder


@pytest.fixture(scope="session")
def assembly_16505():
    """``general/16505`` of the dataset at its own scale (skipped when the dataset is absent)."""
    from twinfit_core.freeflying import datasets_root, load_dataset_assembly

    root = datasets_root()
    if root is None or not (root / "general" / "16505").is_dir():
        pytest.skip("dataset ../shared/datasets/tight-assemblies not found")
    return load_dataset_assembly(root / "general" / "16505")


@pytest.fixture(scope="session")
def demo_plan():
    """The pipeline's own plan of the built-in bayonet in the default cell (GPW-IK, seed 0, the
    stored built-in path config/paths/builtin.csv): the plan ``make demo`` executes."""
    from pathlib import Path

    from twinfit_core import pipeline
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.freeflying import paths as path_io
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly

    relative_path = path_io.read_path(Path(__file__).resolve().parents[4] / "config" / "paths" / "builtin.csv")[0]
    plan, _ = pipeline.plan_assembly(builtin_assembly(), "gpw", valid_target=1, time_budget_s=60.0, seed=0,
                                     workers=1, cell=default_cell_config(), relative_path=relative_path)
    assert plan is not None
    return plan


@pytest.fixture(scope="session")
def builtin_problem():
    """The built-in bayonet's path-wise problem in the default cell on its stored path
    (config/paths/builtin.csv) and the collision world of it."""
    from pathlib import Path

    from twinfit_core import pipeline
    from twinfit_core.cell.config import default_cell_config
    from twinfit_core.experiment import read_relative_path
    from twinfit_core.freeflying.builtin_assembly import builtin_assembly
    from twinfit_core.pathwise import make_world

    path_file = Path(__file__).resolve().parents[4] / "config" / "paths" / "builtin.csv"
    if not path_file.is_file():
        pytest.skip("config/paths/builtin.csv not found")
    problem = pipeline.build_problem(builtin_assembly(), read_relative_path(path_file), default_cell_config())
    return problem, make_world(problem)
