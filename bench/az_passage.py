"""The way az's two linked loops come apart, found step by step, and the path it gives.

az's parts are congruent wires, each a loop (0 -> 313 along the centre line, closed by a gap
narrower than the other wire) and a tail with a hook, the loops linked
(``bench/wire_loops.py``). No search of the planner finds the way out (RRT-Connect: nothing in
600 s). This script finds it with the moving loop ridden like a hoop along the static loop:

1. *Sections*: poses whose hoop plane (the moving loop's best-fit plane) contains the static
   centre line's point ``sigma`` and which the static wire pierces only there; 100,000 sampled
   (hoop tilt against the wire's tangent up to 80 degrees, spin, offset in the hoop), the best
   six checked for their piercings and pushed out by the clearance LP held in the section
   (``maximize_clearance`` with one fixed row); the clearest kept. At sigma = 60, 40, 30, 24,
   18, 10, 0 (the static loop's end is 0): every section has room (0.08 at 24, where the
   static wire's end crosses over its own body 0.30 apart, centre to centre).
2. *Hops* between them (RRT-Connect, iteration caps, exact collision checks): start -> 60 -> 40,
   and 18 -> 10 -> 0 -> goal. The two ends are different classes of pose: from 40 the moving
   wire still runs through the static loop, from 18 on it does not. A *ride* (each index carried
   by the static wire's frames and pushed out by the same LP) from the 18 pose back up the wire
   to 35, and a longer RRT-Connect from that pose to the 40 pose, join them: on the way the hoop
   leaves the static wire's end, the moving wire's tail end leaves the static loop, and the hoop
   threads back on.
3. The path is post-processed like a planned one (the fields' rounds, then exact point depths)
   and checked exactly.

    python bench/az_passage.py ../shared/datasets/tight-assemblies/puzzle/az --out bench/paths/az.npy

writes the path in the assembly direction, translations scaled to metres by 0.07 (the reference
work's scale for az, ``twinfit_core.experiment.DATASET_SCALES``), and prints the figures as JSON.
Deterministic (seeded samples, iteration caps); about 5 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from twinfit_core import se3
from twinfit_core.freeflying.assembly import load_dataset_assembly
from twinfit_core.freeflying.centerline import Centerline, cached_centerline, extend_straight
from twinfit_core.freeflying.connect import ConnectConfig, plan_connect
from twinfit_core.freeflying.engine import TightFitEngine
from twinfit_core.freeflying.loops import piercings, wire_loops
from twinfit_core.freeflying.planner import (
    PlannerConfig,
    SlidingContext,
    moving_twist_frame,
    postprocess_config,
)
from twinfit_core.freeflying.postprocess import maximize_clearance, polish_by_points, postprocess_path
from twinfit_core.freeflying.sliding import TwistFrame

SECTIONS = (60, 40, 30, 24, 18, 10, 0)
SAMPLES = 100_000
TIP_EXTENSION = 0.15  # the loops' polygons continue this far past the centre lines' ends (mesh units)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


class Hoop:
    """The static wire (the rail) and the moving loop (the hoop) of az."""

    def __init__(self, rail: Centerline, hoop: Centerline) -> None:
        self.rail, self.hoop = rail, hoop
        body = next(loop.body for loop in wire_loops(hoop) if loop.tip == 0)  # the moving loop: end 0 -> body 313
        frames = extend_straight(rail.frames, TIP_EXTENSION, rail.step)
        self.pad = (len(frames) - len(rail.frames)) // 2
        self.rail_points = frames[:, :3, 3]
        hoop_frames = extend_straight(hoop.frames, TIP_EXTENSION, hoop.step)
        self.hoop_pad = (len(hoop_frames) - len(hoop.frames)) // 2
        self.hoop_loop = hoop_frames[: self.hoop_pad + body + 1, :3, 3]  # its end's stretch and the loop
        self.centre = hoop.points[: body + 1].mean(axis=0)
        _, _, vt = np.linalg.svd(hoop.points[: body + 1] - self.centre)
        self.basis = np.stack([vt[0], vt[1], vt[2]], axis=1)

    def threaded_at(self, q: np.ndarray) -> list[int]:
        """Static centre-line indices where the static wire pierces the hoop at ``q``."""
        return [h - self.pad for h in piercings(se3.transform_points(q, self.hoop_loop), self.rail_points)]

    def row(self, q: np.ndarray, sigma: int, frame: TwistFrame) -> np.ndarray:
        """The scaled-twist row whose zero keeps the static point ``sigma`` in the hoop's plane."""
        axis = q[:3, :3] @ self.basis[:, 2]
        r = self.rail.points[sigma] - frame.world_center(q)
        return np.concatenate([axis, np.cross(r, axis) / frame.rho])

    def samples(self, sigma: int, count: int, rng: np.random.Generator) -> np.ndarray:
        p, t = self.rail.points[sigma], self.rail.frames[sigma, :3, 0]
        n1 = _unit(np.cross(t, np.eye(3)[np.argmin(np.abs(t))]))
        n2 = np.cross(t, n1)
        tilt = rng.uniform(0, np.radians(80), count)
        azimuth = rng.uniform(0, 2 * np.pi, count)
        spin = rng.uniform(0, 2 * np.pi, count)
        axis = np.cos(tilt)[:, None] * t + np.sin(tilt)[:, None] * (np.cos(azimuth)[:, None] * n1
                                                                    + np.sin(azimuth)[:, None] * n2)
        e1 = _unit(np.cross(axis, np.eye(3)[np.argmin(np.abs(axis), axis=1)]))
        e2 = np.cross(axis, e1)
        f1 = np.cos(spin)[:, None] * e1 + np.sin(spin)[:, None] * e2
        f2 = np.cross(axis, f1)
        R = np.stack([f1, f2, axis], axis=2) @ self.basis.T
        radius = 0.38 * np.sqrt(rng.uniform(0, 1, count))
        angle = rng.uniform(0, 2 * np.pi, count)
        offset = radius[:, None] * (np.cos(angle)[:, None] * f1 + np.sin(angle)[:, None] * f2)
        return se3.make(R, p - offset - np.einsum("nij,j->ni", R, self.centre))


def best_in_section(engine: TightFitEngine, hoop: Hoop, sigma: int, frame: TwistFrame,
                    rng: np.random.Generator) -> tuple[np.ndarray, float]:
    Q = hoop.samples(sigma, SAMPLES, rng)
    sd = np.concatenate([engine.signed_distance(Q[i:i + 20000]) for i in range(0, len(Q), 20000)])
    kept = []
    for i in np.argsort(-sd)[:3000]:
        hits = hoop.threaded_at(Q[i])
        if len(hits) == 1 and abs(hits[0] - sigma) <= 2:
            kept.append(i)
        if len(kept) >= 6:
            break
    best, best_q = -math.inf, None
    for i in kept:
        opt = maximize_clearance(engine, Q[i], frame, fixed=hoop.row(Q[i], sigma, frame)[None], iterations=25)
        hits = hoop.threaded_at(opt.pose)
        if len(hits) == 1 and abs(hits[0] - sigma) <= 3 and opt.signed_distance > best:
            best, best_q = opt.signed_distance, opt.pose
    if best_q is None:
        raise SystemExit(f"section {sigma}: no pose threaded there")
    return best_q, best


def ride(engine: TightFitEngine, hoop: Hoop, q: np.ndarray, sigma0: int, sigma1: int,
         frame: TwistFrame) -> np.ndarray:
    """The hoop carried index by index along the static wire, each step pushed out in its section."""
    frames = hoop.rail.frames
    d = 1 if sigma1 > sigma0 else -1
    out = [q]
    for s in range(sigma0, sigma1, d):
        qn = frames[s + d] @ se3.inverse(frames[s]) @ q
        q = maximize_clearance(engine, qn, frame, fixed=hoop.row(qn, s + d, frame)[None], iterations=10).pose
        out.append(q)
    return np.array(out)


def hop(engine: TightFitEngine, a: np.ndarray, b: np.ndarray, frame: TwistFrame, what: str,
        log: list[dict[str, Any]]) -> np.ndarray:
    found = plan_connect(engine, a, b, frame, ConnectConfig(seed=0, time_budget_s=600.0, max_iterations=6000))
    log.append({"hop": what, "found": found.success, "iterations": found.iterations, "seconds": round(found.seconds, 2)})
    if not found.success:
        raise SystemExit(f"hop {what}: {found.message}")
    return found.path


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("directory", help="the dataset's puzzle/az folder")
    parser.add_argument("--out", type=Path, required=True, help="the path (.npy, assembly direction, metres)")
    parser.add_argument("--scale", type=float, default=0.07, help="translations to metres (default 0.07)")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    a = load_dataset_assembly(args.directory)
    engine = TightFitEngine(a.static, a.moving)  # the search's: depths by the fields
    frame = moving_twist_frame(engine)
    hoop = Hoop(cached_centerline(a.static.vertices, a.static.faces, engine.cache_dir),
                cached_centerline(a.moving.vertices, a.moving.faces, engine.cache_dir))
    rng = np.random.default_rng(0)
    section: dict[int, np.ndarray] = {}
    report: dict[str, Any] = {"sections": {}, "hops": []}
    for sigma in SECTIONS:
        section[sigma], sd = best_in_section(engine, hoop, sigma, frame, rng)
        report["sections"][sigma] = round(sd, 5)
        print(f"section {sigma}: best clearance {sd:.4f}", file=sys.stderr, flush=True)
    back = ride(engine, hoop, section[18], 18, 35, frame)  # from 18 back up the wire to 35
    log = report["hops"]
    pieces = [hop(engine, a.q_start, section[60], frame, "start -> 60", log),
              hop(engine, section[60], section[40], frame, "60 -> 40", log),
              hop(engine, back[-1], section[40], frame, "35 (ridden from 18) -> 40", log)[::-1],
              back[::-1],
              hop(engine, section[18], section[10], frame, "18 -> 10", log),
              hop(engine, section[10], section[0], frame, "10 -> 0", log),
              hop(engine, section[0], a.q_goal, frame, "0 -> goal", log)]
    raw = np.concatenate([pieces[0]] + [p[1:] for p in pieces[1:]])
    report["raw_poses"] = len(raw)
    search_s = time.perf_counter() - t0
    engine = TightFitEngine(a.static, a.moving, exact_depth="points")  # the final check: exact point depths
    L = float(engine.scale)
    ctx = SlidingContext(engine, frame, 0.005 * L, 0.25, 0.001 * L, np.random.default_rng(0))
    cfg = postprocess_config(PlannerConfig(exact_tolerance=0.0005), L, frame, ctx.threshold)
    by_field = postprocess_path(engine, raw, cfg, frame=frame, context=ctx, depth="field", clearance=False)
    post = polish_by_points(engine, by_field.path, cfg, frame=frame, context=ctx)
    report.update({"success": post.ok, "message": post.message, "search_s": round(search_s, 1),
                   "total_s": round(time.perf_counter() - t0, 1), "poses": len(post.path),
                   **{k: post.stats[k] for k in ("max_penetration", "allowed_penetration", "min_clearance",
                                                   "path_length_translation", "path_length_rotation")
                      if k in post.stats}})
    print(json.dumps(report, indent=1, default=float))
    if not post.ok:
        return 1
    path = post.path[::-1].copy()  # the assembly direction
    path[:, :3, 3] *= args.scale
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp.npy")
    np.save(tmp, path)
    tmp.replace(args.out)
    print(f"wrote {args.out} ({len(path)} poses, metres)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
