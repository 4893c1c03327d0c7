"""``twinfit ik X Y Z QX QY QZ QW``: all analytic IK solutions of a UR5e TCP pose.

The pose is given in the arm's ``base`` frame (DH frame 0, the UR controller's Base; use
``--frame base_link`` for the REP-103 ``<prefix>base_link``, turned by pi about z). It is the TCP
pose (``T_base_tcp = T_base_tool0 @ T_tool0_tcp``) unless ``--flange`` is given, in which case it is
the pose of ``tool0`` itself. The tool transform and the arm's DH parameters come from ``--cell
config/cell.yaml`` if given, else they are a translation of 0.16 m along tool0's z axis (the Robotiq
2F-85 fingertip centre) and the UR5e.
Exit code 0 if at least one solution exists, 1 if the pose is unreachable, 2 on bad input.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.commands._output import dumps, format_table
from twinfit_core.errors import InputError
from twinfit_core.kinematics import ur5e

DEFAULT_TCP_Z = 0.16  # m along tool0 z: Robotiq 2F-85 fingertip centre incl. coupling


def default_tool() -> np.ndarray:
    """``T_tool0_tcp`` of the default gripper: 0.16 m along tool0's z axis."""
    tool = np.eye(4)
    tool[2, 3] = DEFAULT_TCP_Z
    return tool


def add_arguments(parser: argparse.ArgumentParser) -> None:
    for name in ("x", "y", "z"):
        parser.add_argument(name, help=f"TCP position {name} in metres")
    for name in ("qx", "qy", "qz", "qw"):
        parser.add_argument(name, help=f"orientation quaternion {name} (normalized here)")
    parser.add_argument("--arm", choices=("left", "right"), default="left",
                        help="arm whose joint-name prefix is used in the output (default: left)")
    parser.add_argument("--flange", action="store_true",
                        help="the pose is of the flange (tool0), not of the TCP")
    parser.add_argument("--frame", choices=("base", "base_link"), default="base",
                        help="frame the pose is given in (default: base = DH frame 0)")
    parser.add_argument("--cell", default=None,
                        help="cell config (e.g. config/cell.yaml) to take the TCP from")
    parser.add_argument("--json", action="store_true", help="print the solutions as JSON (radians)")


def _parse_pose(args: argparse.Namespace) -> np.ndarray:
    values = []
    for name in ("x", "y", "z", "qx", "qy", "qz", "qw"):
        raw = getattr(args, name)
        try:
            value = float(raw)
        except (TypeError, ValueError):
            raise InputError(f"{name} must be a number, got {raw!r}") from None
        if not math.isfinite(value):
            raise InputError(f"{name} must be finite, got {raw!r}")
        values.append(value)
    quat = np.array(values[3:])
    norm = float(np.linalg.norm(quat))
    if norm < 1e-9:
        raise InputError("the quaternion (qx qy qz qw) must not be zero")
    return se3.from_xyz_quat(np.array(values[:3]), quat / norm)


def _cell_tool_and_params(path: str) -> tuple[np.ndarray, ur5e.URParams]:
    """The cell's TCP transform and arm kinematics (``kinematics`` block; default the UR5e)."""
    try:
        config_module = importlib.import_module("twinfit_core.cell.config")
    except ModuleNotFoundError:
        print("twinfit ik: note: cell configuration support is not available in this build; "
              f"using the default TCP ({DEFAULT_TCP_Z} m along tool0 z)", file=sys.stderr)
        return default_tool(), ur5e.UR5E
    config = config_module.load_cell_config(path)  # raises InputError on a bad file
    return np.asarray(config.tool.tool0_tcp, dtype=float), config.kinematics.params


def solve(args: argparse.Namespace) -> dict[str, Any]:
    """The command's result as a dict (also used by tests)."""
    pose = _parse_pose(args)
    if args.frame == "base_link":
        pose = se3.inverse(ur5e.T_BASE_LINK_BASE) @ pose
    tool, params = _cell_tool_and_params(args.cell) if args.cell else (default_tool(), ur5e.UR5E)
    if args.flange:
        tool = None
    solutions, valid = ur5e.ik(pose, params, tool=tool)
    names = ur5e.joint_names(f"{args.arm}_")
    found = []
    for k in np.flatnonzero(valid):
        s, e, w = ur5e.branch_parts(int(k))
        found.append({
            "branch": int(k),
            "shoulder": ur5e.SHOULDER_LABELS[s],
            "elbow": ur5e.ELBOW_LABELS[e],
            "wrist": ur5e.WRIST_LABELS[w],
            "positions": [float(v) for v in solutions[k]],
        })
    return {
        "arm": args.arm,
        "frame": f"{args.arm}_{args.frame}",
        "target": "flange" if args.flange else "tcp",
        "tool0_tcp": None if tool is None else tool,
        "joint_names": names,
        "reachable": bool(found),
        "solutions": found,
    }


def run(args: argparse.Namespace) -> int:
    result = solve(args)
    if args.json:
        print(dumps(result))
    elif result["solutions"]:
        short = [n.removeprefix(f"{args.arm}_").removesuffix("_joint") for n in result["joint_names"]]
        rows = []
        for sol in result["solutions"]:
            row: dict[str, Any] = {k: sol[k] for k in ("branch", "shoulder", "elbow", "wrist")}
            for name, value in zip(short, sol["positions"], strict=True):
                row[f"{name} deg"] = f"{math.degrees(value):8.3f}"
            rows.append(row)
        print(f"{len(rows)} IK solution(s) of the {result['target']} pose in {result['frame']} "
              f"(joints {args.arm}_*, degrees):")
        print(format_table(rows))
    if not result["solutions"]:
        print(f"twinfit ik: the {result['target']} pose is not reachable by the {args.arm} arm "
              "(no IK solution)", file=sys.stderr)
        return 1
    return 0
