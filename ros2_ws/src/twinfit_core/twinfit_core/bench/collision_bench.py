"""Collision benchmark: full dual-arm cell configurations per second (one core).

Scenario ("arms near each other above the table"): the left arm holds B1 (a 50 x 40 x 80 mm box), the
right arm B2 (a 25 mm radius, 70 mm cylinder, 48 sections), both grasped between the fingertips with
the gripper opening set to the part's width. The two TCPs face each other about the assembly point
(0, 0.4, 0.25) m (in front of the base line, where a UR5e works comfortably at B = 0.9 m), 0.24 m apart
along x, with random offsets of +-0.1 m and tilts of +-0.4 rad, and each arm takes the elbow-up IK
solution (highest elbow, then highest wrist). Every check covers both arms, both grippers, both
parts (convex hull against far links, real mesh near the other gripper), and the table.

``run(args)`` returns ``{"summary": {"collision_configs_per_s": ...}, "rows": [...]}``; rows are the
scenario checked with and without early exit, random joint configurations for comparison, and edge
checks. ``configs_per_s`` is wall-clock (best of 3), ``configs_per_cpu_s`` uses the process CPU time,
which is what one core delivers when the machine is shared.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray

from twinfit_core import se3
from twinfit_core.cell.config import default_cell_config
from twinfit_core.collision.world import CellCollisionWorld
from twinfit_core.kinematics.ur5e import fk_frames, ik

ASSEMBLY_POINT = np.array([0.0, 0.4, 0.25])


def bench_parts() -> dict[str, tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64], float]]:
    """Per arm: ``(vertices, faces, T_tcp_part, gripper opening)`` of the benchmark's parts."""
    b1 = trimesh.creation.box((0.05, 0.04, 0.08))
    b2 = trimesh.creation.cylinder(radius=0.025, height=0.07, sections=48)
    return {"left": (np.asarray(b1.vertices), np.asarray(b1.faces), se3.make(np.eye(3), [0.0, 0.0, 0.02]), 0.04),
            "right": (np.asarray(b2.vertices), np.asarray(b2.faces), se3.make(np.eye(3), [0.0, 0.0, 0.015]), 0.05)}


def bench_world() -> CellCollisionWorld:
    """The default cell with B1 (box) in the left gripper and B2 (cylinder) in the right one."""
    world = CellCollisionWorld(default_cell_config())
    for arm, (V, F, grasp, opening) in bench_parts().items():
        world.set_part(arm, V, F, grasp, opening=opening)
    return world


def near_configurations(world: CellCollisionWorld, n: int, rng: np.random.Generator,
                        spread: float = 0.1, tilt: float = 0.4, separation: float = 0.24) -> NDArray[np.float64]:
    """``(n, 12)`` configurations with the two TCPs facing each other near :data:`ASSEMBLY_POINT`.

    The TCPs are ``separation`` apart along world x (plus random offsets up to ``spread`` per axis and
    tilts up to ``tilt`` rad).
    """
    out = np.empty((0, 12))
    cfg = world.config
    while len(out) < n:
        m = 2 * (n - len(out)) + 16
        qs = []
        for arm, sign in (("left", -1.0), ("right", 1.0)):
            # TCP z towards the other arm (world -sign * x), random roll and tilt
            face = se3.rot_y(np.full(m, -sign * np.pi / 2)) @ se3.rot_z(rng.uniform(-np.pi, np.pi, m))
            R = se3.exp_so3(rng.uniform(-tilt, tilt, (m, 3))) @ face
            p = ASSEMBLY_POINT + np.array([sign * separation / 2, 0.0, 0.0]) + rng.uniform(-spread, spread, (m, 3))
            T_base_tcp = se3.inverse(cfg.arm(arm).base_pose) @ se3.make(R, p)
            sol, valid = ik(T_base_tcp, tool=cfg.tool.tool0_tcp)
            frames = fk_frames(sol)  # (m, 8, 7, 4, 4)
            score = np.where(valid, frames[..., 2, 2, 3] + 0.3 * frames[..., 4, 2, 3], -np.inf)
            k = np.argmax(score, axis=1)
            ok = np.isfinite(score[np.arange(m), k])
            qs.append(np.where(ok[:, None], sol[np.arange(m), k], np.nan))
        both = np.concatenate(qs, axis=1)
        out = np.concatenate([out, both[np.isfinite(both).all(axis=1)]])
    return out[:n]


def _rate(world: CellCollisionWorld, q: NDArray[np.float64], repeats: int,
          **kw: Any) -> tuple[float, float, float]:
    """``(configs per wall second, configs per CPU second, colliding fraction)``, best of ``repeats``."""
    world.check(q[:64], **kw)  # warm up
    best_wall = best_cpu = np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        res = world.check(q, **kw)
        best_wall = min(best_wall, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return len(q) / best_wall, len(q) / max(best_cpu, 1e-9), float(res.colliding.mean())


def add_arguments(parser: argparse.ArgumentParser) -> None:  # pragma: no cover - CLI plumbing
    pass


def run_collision(args: Any) -> dict[str, Any]:
    quick = bool(getattr(args, "quick", False))
    n = 2000 if quick else 20000
    repeats = 1 if quick else 3
    rng = np.random.default_rng(0)
    world = bench_world()
    q_near = near_configurations(world, n, rng)
    q_rand = rng.uniform(-np.pi, np.pi, (n, 12))
    rows = []
    for label, q, kw in (("near, early exit", q_near, {}),
                         ("near, full min distance", q_near, {"early_exit": False}),
                         ("random joints, early exit", q_rand, {})):
        wall, cpu, frac = _rate(world, q, repeats, **kw)
        rows.append({"scenario": label, "configs": len(q), "configs_per_s": wall, "configs_per_cpu_s": cpu,
                     "colliding_fraction": frac})
    # edges between near configurations and a random joint step of up to 0.05 rad per joint
    qa = q_near[: n // 10]
    qb = qa + rng.uniform(-0.05, 0.05, qa.shape)
    t0, c0 = time.perf_counter(), time.process_time()
    world.check_edges(qa, qb)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    rows.append({"scenario": "edges |dq|<=0.05 rad", "configs": len(qa), "configs_per_s": len(qa) / wall,
                 "configs_per_cpu_s": len(qa) / max(cpu, 1e-9), "colliding_fraction": float("nan"),
                 "samples_per_edge": float(world.edge_segments(qa, qb).mean() + 1)})
    return {"summary": {"collision_configs_per_s": rows[0]["configs_per_s"],
                        "collision_configs_per_cpu_s": rows[0]["configs_per_cpu_s"],
                        "collision_colliding_fraction": rows[0]["colliding_fraction"],
                        "collision_full_distance_configs_per_s": rows[1]["configs_per_s"],
                        "collision_edges_per_s": rows[3]["configs_per_s"]},
            "rows": rows, "columns": ["scenario", "configs", "configs_per_s", "configs_per_cpu_s",
                                      "colliding_fraction", "samples_per_edge"]}


def run(args: Any) -> dict[str, Any]:
    return run_collision(args)
