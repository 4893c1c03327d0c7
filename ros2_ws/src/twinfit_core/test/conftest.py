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
