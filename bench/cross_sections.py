"""Best clearance a pose can have in cross-sections of a tight passage (evidence for a bound).

Every path from the assembled pose out through a passage crosses each hyperplane
``{moving part's centre . axis = c}`` between them; so no path is shallower there than the best
pose *in* that hyperplane. For values ``c`` around a path's deepest pose, this script maximizes
the least signed distance over the other five DOF (the planner's sequential LP,
``maximize_clearance`` with the centre's motion along ``axis`` held at zero) from the path's
own pose moved onto the hyperplane and from ``--starts`` random perturbations of it, then
refines the best by exact point-mesh distances at the samples. It is a multi-start local
search, not a proof; ``--random N`` adds the best of ``N`` uniformly sampled poses as starts.

Instead of a planned path, ``--spine +|-`` makes one: from the assembled pose, the centre moved
``--spine-step`` at a time along ``+axis`` or ``-axis`` up to ``--spine-to``, each pose the
best of the LP in its hyperplane started from the last (a ridge of clearance through the
passage), written with ``--spine-out``.

    python bench/cross_sections.py ../shared/datasets/tight-assemblies/general/16505 PATH.csv \
        --axis z --around 0.015 --step 0.0025
    python bench/cross_sections.py ../shared/datasets/tight-assemblies/general/16505 --spine + \
        --spine-to 0.95 --centre 0.655 --around 0.0075
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from twinfit_core.freeflying.assembly import load_dataset_assembly
from twinfit_core.freeflying.engine import TightFitEngine
from twinfit_core.freeflying.path_io import read_path, write_path
from twinfit_core.freeflying.planner import PlannerConfig, moving_twist_frame
from twinfit_core.freeflying.postprocess import maximize_clearance
from twinfit_core.freeflying.sliding import apply_twist

AXES = {"x": 0, "y": 1, "z": 2}


def held_row(axis: int) -> np.ndarray:
    """The scaled-twist row ``maximize_clearance`` holds at zero: the centre's motion along ``axis``."""
    row = np.zeros((1, 6))
    row[0, axis] = 1.0
    return row


def best_in_section(engine, frame, q_path: np.ndarray, axis: int, value: float, starts: int, random: int,
                    rng: np.random.Generator) -> dict[str, float]:
    """The best least signed distance found in the hyperplane ``centre[axis] = value``."""
    L = float(engine.scale)
    centres = frame.world_center(q_path)[:, axis]
    k = int(np.argmin(np.abs(centres - value)))
    move = np.zeros(6)
    move[axis] = value - centres[k]
    q0 = apply_twist(q_path[k][None], move[None], frame)[0]
    held = held_row(axis)
    free = np.ones(6, dtype=bool)
    free[axis] = False
    candidates = [q0]
    for _ in range(starts):
        xi = np.concatenate([rng.normal(size=3) * 0.002 * L, rng.normal(size=3) * 0.03])
        candidates.append(apply_twist(q0[None], (xi * free)[None], frame)[0])
    if random:
        xi = np.concatenate([rng.uniform(-0.0075, 0.0075, (random, 3)) * L, rng.uniform(-0.08, 0.08, (random, 3))],
                            axis=1) * free
        poses = apply_twist(np.broadcast_to(q0, (random, 4, 4)), xi, frame)
        sd = np.concatenate([engine.signed_distance_dense(poses[i:i + 4096]) for i in range(0, random, 4096)])
        candidates.extend(poses[np.argsort(-sd)[:starts + 1]])
    found = [maximize_clearance(engine, q, frame, fixed=held, iterations=200, max_radius=0.005 * L)
             for q in candidates]
    values = np.array([o.signed_distance for o in found])
    best = found[int(np.argmax(values))]
    exact = maximize_clearance(engine, best.pose, frame, fixed=held, iterations=100, max_radius=0.002 * L,
                               exact=True)
    return {"value": value, "path_pose": k, "path_pose_sd": float(engine.signed_distance_dense(q0[None])[0]),
            "best_sd": float(values.max()), "median_sd": float(np.median(values)),
            "best_sd_exact": float(exact.signed_distance), "starts": len(candidates)}


def spine(engine, frame, q_start: np.ndarray, axis: int, sign: float, step: float, to: float) -> np.ndarray:
    """Poses of locally best clearance in hyperplanes ``centre[axis] = c``, ``c`` from the start's
    value to ``to`` by ``step`` (each LP started from the previous pose moved by ``step``)."""
    L = float(engine.scale)
    held = held_row(axis)
    q = maximize_clearance(engine, q_start, frame, fixed=held, iterations=100, max_radius=0.005 * L).pose
    poses = [q]
    move = np.zeros(6)
    move[axis] = sign * step
    while sign * (float(frame.world_center(q)[axis]) - to) < 0:
        q = apply_twist(q[None], move[None], frame)[0]
        q = maximize_clearance(engine, q, frame, fixed=held, iterations=100, max_radius=0.005 * L).pose
        poses.append(q)
    return np.asarray(poses)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("assembly", type=Path, help="dataset folder (0.obj, 1.obj, properties.json)")
    parser.add_argument("path", type=Path, nargs="?", help="a planned path (CSV/NPZ/JSON) through the passage")
    parser.add_argument("--spine", choices=["+", "-"], help="make the path instead (see above)")
    parser.add_argument("--spine-step", type=float, default=0.01)
    parser.add_argument("--spine-to", type=float, default=0.95)
    parser.add_argument("--spine-out", type=Path)
    parser.add_argument("--axis", choices=sorted(AXES), default="z")
    parser.add_argument("--around", type=float, default=0.015, help="half-width of the scan around the deepest pose")
    parser.add_argument("--step", type=float, default=0.0025)
    parser.add_argument("--centre", type=float, help="scan around this value instead of the deepest pose's")
    parser.add_argument("--starts", type=int, default=12)
    parser.add_argument("--random", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="write the rows here")
    args = parser.parse_args()
    assembly = load_dataset_assembly(args.assembly)
    engine = TightFitEngine(assembly.static, assembly.moving)
    frame = moving_twist_frame(engine, PlannerConfig().rotation_length)
    axis = AXES[args.axis]
    if args.spine:
        t = time.perf_counter()
        path = spine(engine, frame, assembly.q_start, axis, 1.0 if args.spine == "+" else -1.0, args.spine_step,
                     args.spine_to)
        print(f"spine: {len(path)} poses in {time.perf_counter() - t:.1f} s")
        if args.spine_out:
            write_path(args.spine_out, path, {"spine": args.spine, "axis": args.axis, "step": args.spine_step})
    elif args.path is not None:
        path, _ = read_path(args.path)
    else:
        parser.error("give a path or --spine")
    depth = np.asarray(engine.penetration_exact(path))
    deepest = int(np.argmax(depth))
    centres = frame.world_center(path)[:, axis]
    c0 = float(centres[deepest])
    if args.centre is not None:
        deepest = int(np.argmin(np.abs(centres - args.centre)))
        c0 = float(args.centre)
    # the passage's stretch of the path: the poses around the deepest one within the scan
    near = np.abs(centres - c0) <= 2 * args.around
    lo = hi = deepest
    while lo > 0 and near[lo - 1]:
        lo -= 1
    while hi + 1 < len(path) and near[hi + 1]:
        hi += 1
    stretch = path[lo:hi + 1]
    print(f"{args.assembly.name}: scan around pose {deepest} ({depth[deepest]:.6f} deep), centre {args.axis} = {c0:.4f}")
    rng = np.random.default_rng(args.seed)
    rows = []
    for value in c0 + np.arange(-args.around, args.around + 1e-12, args.step):
        t = time.perf_counter()
        row = best_in_section(engine, frame, stretch, axis, float(value), args.starts, args.random, rng)
        row["seconds"] = time.perf_counter() - t
        rows.append(row)
        print(f"  {args.axis} = {value:+.4f}: path {row['path_pose_sd']:+.6f}  best {row['best_sd']:+.6f}  "
              f"median {row['median_sd']:+.6f}  exact {row['best_sd_exact']:+.6f}  ({row['starts']} starts, "
              f"{row['seconds']:.1f} s)", flush=True)
    worst = min(rows, key=lambda r: r["best_sd"])
    print(f"narrowest section: {args.axis} = {worst['value']:+.4f}, best pose found {-worst['best_sd']:.6f} deep "
          f"(exact {-worst['best_sd_exact']:.6f})")
    if args.json:
        args.json.write_text(json.dumps({"assembly": str(args.assembly), "path": str(args.path), "axis": args.axis,
                                         "deepest_pose": deepest, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
