"""Measures the bottleneck of dataset assembly general/16505, independently of any planner path.

16505 is a sleeve (the moving part: a round hole of radius ~0.06, 0.24 long, along its mesh z
axis through ``HOLE_CENTRE``) on a round rod (the static part, radius ~0.048) that is bent near
both ends: every disassembly slides the sleeve over one of the two bends. This script follows
the rod's centreline (perpendicular sections of the static mesh), places the sleeve on it at
arc positions ``--from``..``--to`` (step ``--step``) towards the +z or -z end, and at each
position maximizes the least signed distance over the other 5 DOF with the hole centre held at
its place along the rod (``maximize_clearance`` with a progress row; exact point-mesh values
by default), from every roll angle of ``--rolls`` about the hole axis. Every local optimum is
re-measured with brute-force point-triangle distances (all triangles) and coal's collision
check. The deepest position's best optimum is what the route through that bend needs at least,
as far as local optimization from these starts can tell.

    source env.sh
    python scripts/bottleneck_16505.py --end=+z --from 0.66 --to 0.73 --rolls 4
    python scripts/bottleneck_16505.py --end=-z --from 0.66 --to 0.73 --rolls 4

Prints one line per position and writes nothing. Depths are in dataset units (the tolerance is
0.0005 beyond the assembled pose's own, which is 0 here).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import trimesh
from twinfit_core import se3
from twinfit_core.freeflying.assembly import datasets_root, load_dataset_assembly
from twinfit_core.freeflying.engine import TightFitEngine
from twinfit_core.freeflying.planner import moving_twist_frame
from twinfit_core.freeflying.postprocess import maximize_clearance
from twinfit_core.freeflying.sdf import MeshDistance, closest_point_on_triangles

HOLE_CENTRE = np.array([-0.051, 0.0037, 0.0])  # moving mesh frame (sections of 1.obj)
HOLE_AXIS = np.array([0.0, 0.0, 1.0])
HALF_LENGTH = 0.12  # half the sleeve's length along the hole


def centreline(static: trimesh.Trimesh, start: np.ndarray, direction: np.ndarray, step: float) -> np.ndarray:
    """Section centroids of the rod, each section perpendicular to the last chord."""
    def centroid(origin: np.ndarray, normal: np.ndarray) -> np.ndarray | None:
        section = static.section(plane_origin=origin, plane_normal=normal)
        if section is None:
            return None
        loops = [d.mean(axis=0) for d in section.discrete]
        return min(loops, key=lambda c: float(np.linalg.norm(c - origin)))

    first = centroid(start, direction)
    assert first is not None, "no section of the rod at the start"
    points = [first]
    tangent = direction / np.linalg.norm(direction)
    for _ in range(int(2.0 / step)):
        nxt = centroid(points[-1] + step * tangent, tangent)
        if nxt is None or np.linalg.norm(nxt - points[-1]) > 3 * step:
            break
        tangent = (nxt - points[-1]) / np.linalg.norm(nxt - points[-1])
        points.append(nxt)
    return np.asarray(points)


def sleeve_pose(points: np.ndarray, arc: np.ndarray, i: int, roll: float) -> np.ndarray:
    """The sleeve's hole along the chord of the rod over its length around point ``i``."""
    index = np.arange(len(points), dtype=float)

    def at(s: float) -> np.ndarray:
        x = float(np.clip(np.interp(s, arc, index), 0.0, len(points) - 1.001))
        k = int(np.floor(x))
        return points[k] + (x - k) * (points[k + 1] - points[k])

    p0, p1 = at(arc[i] - HALF_LENGTH), at(arc[i] + HALF_LENGTH)
    axis = (p1 - p0) / np.linalg.norm(p1 - p0)
    centre = 0.25 * (p0 + p1) + 0.5 * points[i]
    v = np.cross(HOLE_AXIS, axis)
    angle = float(np.arccos(np.clip(HOLE_AXIS @ axis, -1.0, 1.0)))
    R = se3.exp_so3(axis * roll) @ se3.exp_so3(v / max(np.linalg.norm(v), 1e-12) * angle)
    return se3.make(R, centre - R @ HOLE_CENTRE)


def progress_row(q: np.ndarray, frame) -> np.ndarray:
    """Scaled-twist row of the hole centre's velocity along the hole axis (held at 0)."""
    R = q[:3, :3]
    centre = R @ HOLE_CENTRE + q[:3, 3]
    axis = R @ HOLE_AXIS
    return np.concatenate([axis, np.cross(centre - frame.world_center(q), axis) / frame.rho])


def brute_force_depth(engine: TightFitEngine, q: np.ndarray, candidates: int = 10) -> float:
    """Deepest of the ``candidates`` deepest dense samples per side, measured against ALL triangles."""
    exact_static, exact_moving = engine._mesh_distances()
    R, t = q[:3, :3], q[:3, 3]
    _, xm, _, _ = engine.dense_tree_moving.near(engine.sdf_static, R, t, 0.0, engine._slack)
    _, ys, _, _ = engine.dense_tree_static.near(engine.sdf_moving, R.T, -R.T @ t, 0.0, engine._slack)
    worst = 0.0
    for mesh, pts in ((exact_static, xm), (exact_moving, ys)):
        if not len(pts):
            continue
        pts = pts[np.argsort(mesh.signed(pts))[:candidates]]
        worst = max(worst, -min(_signed_all_faces(mesh, p) for p in pts))
    return worst


def _signed_all_faces(mesh: MeshDistance, p: np.ndarray) -> float:
    n_faces = len(mesh.faces)
    d2, closest, feature = closest_point_on_triangles(np.repeat(p[None], n_faces, axis=0), mesh.vertices,
                                                      mesh.faces, np.arange(n_faces))
    i = int(np.argmin(d2))
    normal = mesh.feature_normals[i, feature[i]]
    return float(np.sign((p - closest[i]) @ normal) * np.sqrt(d2[i]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--end", choices=("+z", "-z"), default="+z", help="which bend (write --end=-z)")
    parser.add_argument("--from", dest="lo", type=float, default=0.66, help="first arc position")
    parser.add_argument("--to", dest="hi", type=float, default=0.72, help="last arc position")
    parser.add_argument("--step", type=float, default=0.01, help="centreline step (arc length)")
    parser.add_argument("--rolls", type=int, default=4, help="roll angles about the hole axis per position")
    parser.add_argument("--field", action="store_true", help="optimize the fields' values (default: exact)")
    args = parser.parse_args(argv)
    root = datasets_root()
    if root is None or not (root / "general" / "16505").is_dir():
        print("dataset ../shared/datasets/tight-assemblies not found", file=sys.stderr)
        return 2
    assembly = load_dataset_assembly(root / "general" / "16505")
    engine = TightFitEngine(assembly.static, assembly.moving)
    frame = moving_twist_frame(engine)
    static = trimesh.Trimesh(assembly.static.vertices, assembly.static.faces, process=False)
    sign = 1.0 if args.end == "+z" else -1.0
    start_centre = se3.transform_points(assembly.q_start, HOLE_CENTRE[None])[0]
    points = centreline(static, start_centre, np.array([0.0, 0.0, sign]), args.step)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    rolls = np.arange(args.rolls) * (2 * np.pi / args.rolls)
    print(f"16505 {args.end} bend: centreline {len(points)} points, {arc[-1]:.3f} long; assembled pose "
          f"signed distance {engine.signed_distance_dense(assembly.q_start)[0]:.6f}", flush=True)
    cpu0 = time.process_time()
    worst = np.inf
    for i in np.flatnonzero((arc >= args.lo - 1e-9) & (arc <= args.hi + 1e-9)):
        results = []
        for roll in rolls:
            q0 = sleeve_pose(points, arc, int(i), float(roll))
            opt = maximize_clearance(engine, q0, frame, fixed=progress_row(q0, frame)[None], iterations=60,
                                     exact=not args.field)
            results.append(opt)
        best = max(results, key=lambda o: o.signed_distance)
        worst = min(worst, best.signed_distance)
        depths = ", ".join(f"{-o.signed_distance:.6f}" for o in results)
        print(f"arc {arc[i]:.3f} (centre {np.round(points[i], 3).tolist()}): least depth {-best.signed_distance:.6f} "
              f"(brute force {brute_force_depth(engine, best.pose):.6f}, coal collides "
              f"{bool(engine.collide_exact(best.pose)[0])}, converged {sum(o.converged for o in results)}"
              f"/{len(results)}); per roll [{depths}]; cpu {time.process_time() - cpu0:.0f} s", flush=True)
    print(f"deepest position's least depth: {-worst:.6f} (goal 0.0005)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
