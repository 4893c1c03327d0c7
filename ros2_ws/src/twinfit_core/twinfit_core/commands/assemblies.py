"""``twinfit assemblies list|export``: the built-in assembly and the dataset's, as folders.

``list`` prints each known assembly (the built-in ``bayonet`` and, when the dataset is found,
its ``<group>/<name>`` folders) with its parts' sizes. ``export NAME OUT`` writes ``OUT/0.obj`` (static),
``OUT/1.obj`` (moving) and ``OUT/properties.json`` (``q1``, ``q2_start``, ``q2_end`` as
``x, y, z, a, b, c`` with ``R = Rx(c) Ry(b) Rz(a)``), the layout ``twinfit plan-free`` reads.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import trimesh

from twinfit_core import se3
from twinfit_core.commands._output import dumps, format_table
from twinfit_core.errors import InputError
from twinfit_core.freeflying.assembly import (
    DATASET_ASSEMBLIES,
    Assembly,
    datasets_root,
    load_dataset_assembly,
)
from twinfit_core.freeflying.builtin_assembly import builtin_assembly

BUILTIN = "bayonet"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    ls = sub.add_parser("list", help="list the known assemblies")
    ls.add_argument("--json", action="store_true", help="machine-readable output on stdout")
    ex = sub.add_parser("export", help="write NAME as OUT/0.obj, OUT/1.obj, OUT/properties.json")
    ex.add_argument("name", help=f"'{BUILTIN}' or a dataset assembly such as general/16505")
    ex.add_argument("out", type=Path, help="output folder (created)")
    ex.add_argument("--scale", type=float, default=None, help="dataset scale factor (default 1)")
    ex.add_argument("--json", action="store_true", help="machine-readable output on stdout")


def load_named(name: str, scale: float | None = None) -> Assembly:
    if name == BUILTIN:
        return builtin_assembly()
    root = datasets_root()
    if root is None or not (root / name).is_dir():
        known = ", ".join((BUILTIN,) + (DATASET_ASSEMBLIES if root else ()))
        raise InputError(f"unknown assembly '{name}' (known: {known})")
    return load_dataset_assembly(root / name, scale=scale)


def _row(name: str, a: Assembly) -> dict[str, object]:
    return {"name": name, "static": a.static.name, "moving": a.moving.name,
            "static_faces": len(a.static.faces), "moving_faces": len(a.moving.faces),
            "static_extent": [round(float(x), 6) for x in a.static.extent],
            "moving_extent": [round(float(x), 6) for x in a.moving.extent],
            "watertight": a.static.report.watertight and a.moving.report.watertight}


def _write_atomic(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def export(a: Assembly, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for fname, part in (("0.obj", a.static), ("1.obj", a.moving)):
        data = trimesh.exchange.obj.export_obj(part.to_trimesh(), include_normals=False, include_texture=False,
                                              digits=12)
        _write_atomic(out / fname, data.encode())
        written.append(out / fname)
    props = {key: [float(v) for v in se3.to_xyz_euler_zyx(T)]
             for key, T in (("q1", a.static_pose), ("q2_start", a.assembled_pose), ("q2_end", a.goal_pose))}
    props["source"] = a.name
    _write_atomic(out / "properties.json", json.dumps(props, indent=2).encode())
    written.append(out / "properties.json")
    return written


def run(args: argparse.Namespace) -> int:
    if args.action == "list":
        names = [BUILTIN] + (list(DATASET_ASSEMBLIES) if datasets_root() else [])
        rows = [_row(n, load_named(n)) for n in names if n == BUILTIN or (datasets_root() / n).is_dir()]
        print(dumps(rows) if args.json else format_table(rows))
        return 0
    written = export(load_named(args.name, args.scale), args.out)
    if args.json:
        print(dumps({"name": args.name, "files": [str(p) for p in written]}))
    else:
        print("\n".join(str(p) for p in written))
    return 0
