"""Which cell a plan or an experiment runs in: ``--cell paper|default|FILE.yaml`` and ``--collision-model``.

- ``default``: the built-in UR5e + Robotiq 2F-85 cell (:func:`~twinfit_core.cell.config.default_cell_config`,
  identical to ``config/cell.yaml``).
- ``paper``: ``config/cell_paper.yaml`` -- the published numbers' setup: a simulated UR5 (CB-series
  DH of the reference implementation's configuration files), no gripper bodies, each part held on the
  tool axis a per-assembly distance beyond the flange (``tool.part_d6``), arms-only collisions.
- any other value: a cell YAML file.

``collision_model`` (``full`` / ``arms_only``), when given, replaces the file's. A cell with
``tool.part_d6`` is then specialized to the assembly (:func:`cell_for_assembly`), and
:func:`cell_record` is what the plan and experiment records state about it. :func:`cell_mismatch`
says why a recorded cell is not the one in use (by content: the arm model and its DH lengths, the
collision model, the gripper, the base distance and a fixed TCP; the name only for the message), so
that a plan is not executed in a cell it was not planned in; a record without a cell is the default
cell's (:func:`record_or_default`).
"""

from __future__ import annotations

import math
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
    cell = replace(cell, name=name)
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


def cell_record(cell: CellConfig, choice: str | None = None, source: str | None = None) -> dict[str, Any]:
    """What a plan / experiment record states about its cell (JSON-ready). ``choice``: the
    ``--cell`` value (default: the cell's own name, else "default"); ``source``: where it was read
    (default: the name)."""
    k = cell.kinematics
    name = str(choice) if choice is not None else (cell.name or "default")
    return {"name": name, "source": name if source is None else str(source), "model": k.model,
            "dh": {n: float(getattr(k.params, n)) for n in DH_NAMES}, "collision_model": cell.collision_model,
            "gripper": cell.tool.gripper, "tcp_xyz": [float(v) for v in cell.tool.tcp_xyz],
            "tcp_rpy": [float(v) for v in cell.tool.tcp_rpy], "base_distance": float(cell.base_distance)}


def default_cell_record() -> dict[str, Any]:
    """The record of the built-in cell: what a plan or experiment record without a cell stands for."""
    return cell_record(default_cell_config(), "default", "default")


def record_or_default(record: Any) -> dict[str, Any]:
    """``record`` (a :func:`cell_record`) where there is one, else :func:`default_cell_record`
    (records written before cells were recorded were all made in the default cell)."""
    return dict(record) if isinstance(record, dict) and record else default_cell_record()


DH_TOLERANCE_M = 1e-9
"""DH lengths, base distances and TCP offsets (m) closer than this are the same."""


def cell_mismatch(record: Any, cell: CellConfig) -> str:
    """Why the recorded cell ``record`` (:func:`cell_record`; missing = the default cell) is not
    ``cell``, '' when it is: the arm model or its DH lengths, the collision model, the gripper or the
    base distance differ, or the TCP where ``cell``'s is fixed (a cell with per-assembly tool
    distances, ``tool.part_d6``, sets it per assembly, so there the TCP is not compared)."""
    rec = record_or_default(record)
    ours = cell_record(cell)
    why = []
    if str(rec.get("model")) != ours["model"]:
        why.append(f"arm model {rec.get('model')} vs {ours['model']}")
    else:
        dh = rec.get("dh") or {}
        off = [n for n in DH_NAMES if abs(float(dh.get(n, math.nan)) - ours["dh"][n]) > DH_TOLERANCE_M
               or not math.isfinite(float(dh.get(n, math.nan)))]
        if off:
            why.append(f"DH {', '.join(off)} differ")
    for key, what in (("collision_model", "collision model"), ("gripper", "gripper")):
        if str(rec.get(key)) != ours[key]:
            why.append(f"{what} {rec.get(key)} vs {ours[key]}")
    if not abs(float(rec.get("base_distance", math.nan)) - ours["base_distance"]) <= DH_TOLERANCE_M:
        why.append(f"base distance {rec.get('base_distance')} m vs {ours['base_distance']} m")
    fixed_tcp = not cell.tool.part_d6 and cell.tool.part_d6_clearance is None
    if fixed_tcp and not why:
        tcp = [*(rec.get("tcp_xyz") or []), *(rec.get("tcp_rpy") or [])]
        mine = [*ours["tcp_xyz"], *ours["tcp_rpy"]]
        if len(tcp) != 6 or max(abs(float(a) - b) for a, b in zip(tcp, mine, strict=True)) > DH_TOLERANCE_M:
            why.append(f"TCP {rec.get('tcp_xyz')} vs {ours['tcp_xyz']}")
    if not why:
        return ""
    return (f"planned in the {rec.get('name', 'default')} cell ({rec.get('model')}, collision model "
            f"{rec.get('collision_model')}), not in the cell in use ({ours['name']}: {ours['model']}, collision "
            f"model {ours['collision_model']}; {'; '.join(why)})")
