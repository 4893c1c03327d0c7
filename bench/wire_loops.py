"""Wire puzzles measured: how thick each wire is, how wide its loop's gap is, what pierces it.

For each part that is a wire (a centre line, :mod:`twinfit_core.freeflying.centerline`) this
reports its thickness (the median over the centre line of the least plus the largest distance
from the centre point to the surface in its normal plane: the diameter, even where the centre
line runs off-centre), and for each free end the *loop* it closes: the centre-line point farthest
along the wire that comes back nearest to the end, the distance between their centre points and
the narrowest surface gap between the end's stretch and that body's stretch. A gap narrower
than the other part's wire cannot let that wire through, so the parts come apart only round the
end caps. At the assembled pose, the other part's centre-line segments that pierce the loop's
spanning surface (a fan of triangles from the loop's centroid, the loop closed by its gap's
chord) say which loops are linked.

    python bench/wire_loops.py ../shared/datasets/tight-assemblies/puzzle/az --json out.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from twinfit_core import se3
from twinfit_core.freeflying.centerline import Centerline, cached_centerline, extend_straight
from twinfit_core.freeflying.loops import piercings
from twinfit_core.freeflying.loops import wire_loops as find_loops
from twinfit_core.freeflying.meshes import Part

SURFACE_SAMPLES = 200_000


def surface_points(part: Part, count: int = SURFACE_SAMPLES, seed: int = 0) -> np.ndarray:
    """Points spread evenly over the part's surface."""
    mesh = trimesh.Trimesh(part.vertices, part.faces, process=False)
    points, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(points, dtype=float)


def owners(curve: Centerline, points: np.ndarray) -> np.ndarray:
    """The centre-line index nearest to each point, on the centre line continued straight four
    radii past its ends (the centre line stops about three radii short of the wire's ends; the
    end's own surface would otherwise count as the nearest stretch of body): indices below 0
    and above ``len(curve.points) - 1`` are past the ends."""
    frames = extend_straight(curve.frames, 4.0 * curve.radius, curve.step)
    pad = (len(frames) - len(curve.frames)) // 2
    return cKDTree(frames[:, :3, 3]).query(points)[1] - pad


def wire_diameter(curve: Centerline, points: np.ndarray, owner: np.ndarray) -> float:
    """Median over the centre line of (least + largest) surface distance in the normal plane
    (``owner``: :func:`owners` of ``points``)."""
    inside = (owner >= 0) & (owner < len(curve.points))
    points, owner = points[inside], owner[inside]
    offset = points - curve.points[owner]
    tangent = curve.frames[owner, :3, 0]
    radial = np.linalg.norm(offset - np.sum(offset * tangent, axis=1, keepdims=True) * tangent, axis=1)
    k = len(curve.points)
    least = np.full(k, np.inf)
    most = np.zeros(k)
    np.minimum.at(least, owner, radial)
    np.maximum.at(most, owner, radial)
    counts = np.bincount(owner, minlength=k)
    full = counts >= 20  # enough of the section sampled
    return float(np.median(least[full] + most[full]))


STRETCH_RADII = 6.0  # the gap is the narrowest between the stretches this long either side


def loop_gaps(curve: Centerline, points: np.ndarray, owner: np.ndarray) -> list[dict[str, Any]]:
    """For each end of the centre line that closes a loop (``twinfit_core.freeflying.loops.wire_loops``): the body point,
    the centre-line distance and the narrowest surface gap between the two stretches
    (``STRETCH_RADII`` along the wire either side: where the strands cross, as in alpha, the
    pinch is a few radii from the end). ``owner``: :func:`owners` of ``points``."""
    k = len(curve.points)
    half = int(np.ceil(STRETCH_RADII * curve.radius / curve.step))
    out = []
    for loop in find_loops(curve):
        end, body, centre_gap = loop.tip, loop.body, loop.centre_gap
        near_end = points[(owner < half) if end == 0 else (owner > k - 1 - half)]  # with the end's cap
        near_body = points[np.abs(owner - body) <= half]
        gap = float(cKDTree(near_end).query(near_body)[0].min()) if len(near_end) and len(near_body) else float("nan")
        out.append({"end": end, "body": body, "centre_gap": centre_gap, "surface_gap": gap})
    return out


def measure(static: Part, moving: Part, q_rel: np.ndarray, cache_dir: Path | None) -> dict[str, Any]:
    """Both parts' wires, loops and piercings at the relative pose ``q_rel`` (moving in static)."""
    curves = {"static": cached_centerline(static.vertices, static.faces, cache_dir),
              "moving": cached_centerline(moving.vertices, moving.faces, cache_dir)}
    parts = {"static": static, "moving": moving}
    placed = {"static": None if curves["static"] is None else curves["static"].points,
              "moving": None if curves["moving"] is None else se3.transform_points(q_rel, curves["moving"].points)}
    report: dict[str, Any] = {}
    for role, curve in curves.items():
        if curve is None:
            report[role] = {"wire": False}
            continue
        points = surface_points(parts[role])
        owner = owners(curve, points)
        loops = loop_gaps(curve, points, owner)
        other = "moving" if role == "static" else "static"
        for loop in loops:
            lo, hi = sorted((loop["end"], loop["body"]))
            ring = placed[role][lo:hi + 1]
            loop["pierced_by"] = [] if placed[other] is None else piercings(ring, placed[other])
        report[role] = {"wire": True, "length": curve.length, "points": len(curve.points), "step": curve.step,
                        "radius_medial": curve.radius, "diameter": wire_diameter(curve, points, owner), "loops": loops}
    for role, other in (("static", "moving"), ("moving", "static")):
        if report[role].get("wire") and report[other].get("wire"):
            for loop in report[role]["loops"]:
                loop["slack_for_other_wire"] = loop["surface_gap"] - report[other]["diameter"]
    return report


def main() -> None:
    from twinfit_core.freeflying.assembly import load_dataset_assembly
    from twinfit_core.freeflying.engine import default_cache_dir

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("directory", help="dataset assembly folder (0.obj, 1.obj, properties.json)")
    parser.add_argument("--json", type=Path, default=None, help="write the measurements here")
    args = parser.parse_args()
    assembly = load_dataset_assembly(args.directory)
    report = measure(assembly.static, assembly.moving, assembly.q_start, default_cache_dir())
    for role in ("static", "moving"):
        r = report[role]
        if not r.get("wire"):
            print(f"{role}: not a wire")
            continue
        print(f"{role}: length {r['length']:.3f}, diameter {r['diameter']:.4f} (medial radius {r['radius_medial']:.4f})")
        for loop in r["loops"]:
            print(f"  end {loop['end']} -> body {loop['body']}: centre gap {loop['centre_gap']:.4f}, surface gap "
                  f"{loop['surface_gap']:.4f}, slack for the other wire {loop.get('slack_for_other_wire', float('nan')):+.4f},"
                  f" pierced by the other's segments {loop['pierced_by']}")
    if args.json is not None:
        args.json.write_text(json.dumps({"assembly": str(args.directory), **report}, indent=1))


if __name__ == "__main__":
    main()
