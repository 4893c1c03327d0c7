"""Which cell a plan or an experiment runs in: ``--cell paper|default|FILE.yaml`` and ``--collision-model``.

- ``default``: the built-in UR5e + Robotiq 2F-85 cell (:func:`~twinfit_core.cell.config.default_cell_config`,
  identical to ``config/cell.yaml``).
- ``paper``: ``config/cell_paper.yaml`` -- the published numbers' setup: a simulated UR5 (CB-series
  DH of the reference implementation's configuration files), no gripper bodies, each part held on the
  tool axis a per-assembly distance beyond the flange (``tool.part_d6``), arms-only collisions.
- any other value: a cell YAML file.

``collision_model`` (``full`` / ``arms_only``), when given, replaces the file's. A cell with
``tool.part_d6`` is then specialized to the assembly (:func:`cell_for_assembly`), and
:func:`cell_record` is what the plan and experiment records state about it.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from twinfit_core.cell.bounds import part_diameter
from twinfit_core.cell.config import (
    COLLISION_MODELS,
    DH_NAMES,
    CellConfig,
    default_cell_config,
    load_cell_config,
)
from twinfit_core.errors import InputError

CELL_NAMES: tuple[str, str] = ("default", "paper")
PAPER_CELL_FILE = Path("config") / "cell_paper.yaml"
"""The paper cell, relative to the repository (or ``$TWINFIT_ROOT``)."""


def paper_cell_path() -> Path:
    """``$TWINFIT_ROOT/config/cell_paper.yaml``, else the repository's (found from this file)."""
    root = os.environ.get("TWINFIT_ROOT")
    candidates = [Path(root) / PAPER_CELL_FILE] if root else []
    candidates += [p / PAPER_CELL_FILE for p in Path(__file__).resolve().parents]
    found = next((c for c in candidates if c.is_file()), None)
    if found is None:
        raise InputError(f"--cell paper: {PAPER_CELL_FILE} not found (set TWINFIT_ROOT to the repository)")
    return found


def load_cell_choice(choice: str | None, collision_model: str | None = None) -> tuple[CellConfig, str]:
    """``(cell, source)`` for a ``--cell`` value (None = default) and an optional collision model;
    ``source`` is "default", the paper file's path or the given file's. One-line InputError otherwise."""
    if collision_model is not None and collision_model not in COLLISION_MODELS:
        raise InputError(f"--collision-model must be one of {', '.join(COLLISION_MODELS)}, got {collision_model!r}")
    name = "default" if choice is None else str(choice)
    if name == "default":
        cell, source = default_cell_config(), "default"
    elif name == "paper":
        path = paper_cell_path()
        cell, source = load_cell_config(path), str(path)
    elif name.endswith((".yaml", ".yml")):
        if not Path(name).expanduser().is_file():
            raise InputError(f"--cell: no such cell file {name!r}")
        cell, source = load_cell_config(Path(name).expanduser()), name
    else:
        raise InputError(f"--cell must be one of {', '.join(CELL_NAMES)} or a cell YAML file, got {name!r}")
    if collision_model is not None and collision_model != cell.collision_model:
        cell = replace(cell, collision_model=collision_model)
    return cell, source


def part_d6(cell: CellConfig, assembly: Any) -> float | None:
    """The tool distance d6 (m, from DH frame 5 along the tool axis) of ``assembly`` in ``cell``:
    its ``tool.part_d6`` entry, else ``kinematics.d6 + part_d6_clearance +`` the larger part's radius
    (half its diameter), else None (the cell's TCP stays)."""
    table = dict(cell.tool.part_d6)
    name = str(getattr(assembly, "name", ""))
    if name in table:
        return float(table[name])
    if cell.tool.part_d6_clearance is None or assembly is None:
        return None
    radius = 0.5 * max(part_diameter(np.asarray(p.vertices, dtype=float)) for p in (assembly.static, assembly.moving))
    return float(cell.kinematics.params.d6 + cell.tool.part_d6_clearance + radius)


def cell_for_assembly(cell: CellConfig, assembly: Any) -> CellConfig:
    """``cell`` with its TCP on the tool axis at :func:`part_d6` for ``assembly``: ``tcp_xyz = (0, 0,
    d6 - kinematics.d6)`` beyond the flange, ``tcp_rpy`` kept; the cell itself without per-assembly data.
    FK with this tool equals FK of the same arm with ``d6`` as its last DH length."""
    d6 = part_d6(cell, assembly)
    if d6 is None:
        return cell
    beyond = d6 - cell.kinematics.params.d6
    if beyond < 0:
        raise InputError(f"tool.part_d6 of {getattr(assembly, 'name', 'the assembly')!r} ({d6} m) is shorter "
                         f"than the arm's own d6 ({cell.kinematics.params.d6} m)")
    return replace(cell, tool=replace(cell.tool, tcp_xyz=(0.0, 0.0, float(beyond))))


def cell_record(cell: CellConfig, choice: str | None, source: str) -> dict[str, Any]:
    """What a plan / experiment record states about its cell (JSON-ready)."""
    k = cell.kinematics
    return {"name": "default" if choice is None else str(choice), "source": source, "model": k.model,
            "dh": {n: float(getattr(k.params, n)) for n in DH_NAMES}, "collision_model": cell.collision_model,
            "gripper": cell.tool.gripper, "tcp_xyz": [float(v) for v in cell.tool.tcp_xyz],
            "tcp_rpy": [float(v) for v in cell.tool.tcp_rpy], "base_distance": float(cell.base_distance)}
