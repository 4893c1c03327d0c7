"""``twinfit bench kinematics``: UR5e IK / FK throughput and IK correctness against ur-analytic-ik.

IK: a batch of random reachable flange poses (FK of uniform random configurations in [-pi, pi]^6),
solved by :func:`twinfit_core.kinematics.ur5e.ik` (best of a few repeats), beside the oracle
``ur_analytic_ik.ur5e.inverse_kinematics`` called pose by pose on the same poses in the same run.
Correctness: max FK round-trip error of every valid solution, and how many oracle solutions are not
among ours. FK: configurations per second of :func:`~twinfit_core.kinematics.ur5e.fk` (batch).

Collision hook: if the module ``twinfit_core.bench.collision_bench`` exists, its
``run_collision(args) -> {"summary": {...}, "rows": [...]}`` is called and its summary keys (e.g.
``collision_configs_per_s``) and rows are merged into this benchmark's result.
"""

from __future__ import annotations

import argparse
import importlib
import time
from typing import Any

import numpy as np

from twinfit_core.kinematics import ur5e

COLUMNS = ["case", "batch", "per_s", "best_s", "note"]


def _best_time(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def random_reachable_poses(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(q (n, 6), T (n, 4, 4))``: uniform random configurations and their flange poses."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, size=(n, 6))
    return q, ur5e.fk(q)


def count_missing_vs_oracle(T: np.ndarray, solutions: np.ndarray, valid: np.ndarray,
                            oracle_solutions: list[list[np.ndarray]], tol: float = 1e-6) -> tuple[int, int]:
    """``(missing, oracle_total)``: oracle solutions with no valid solution of ours within ``tol`` rad."""
    missing = 0
    total = 0
    for i, sols in enumerate(oracle_solutions):
        if not sols:
            continue
        ref = np.asarray(sols, dtype=float)  # (m, 6)
        total += len(ref)
        d = np.abs(np.angle(np.exp(1j * (solutions[i][None, :, :] - ref[:, None, :])))).max(axis=-1)
        d = np.where(valid[i][None, :], d, np.inf)
        missing += int(np.count_nonzero(d.min(axis=1) > tol))
    return missing, total


def _oracle():
    try:
        return importlib.import_module("ur_analytic_ik")
    except ModuleNotFoundError:
        return None


def run_kinematics(args: argparse.Namespace) -> dict[str, Any]:
    quick = bool(getattr(args, "quick", False))
    n_ik = 2_000 if quick else 10_000
    n_fk = 10_000 if quick else 100_000
    repeats = 3 if quick else 7
    rows: list[dict[str, Any]] = []
    summary: dict[str, Any] = {}

    _, T = random_reachable_poses(n_ik, seed=0)
    ur5e.ik(T[:100])  # warm up
    t_ik = _best_time(lambda: ur5e.ik(T), repeats)
    solutions, valid = ur5e.ik(T)
    back = ur5e.fk(solutions)
    err_pos = np.linalg.norm(back[..., :3, 3] - T[:, None, :3, 3], axis=-1)
    err_rot = np.abs(back[..., :3, :3] - T[:, None, :3, :3]).max(axis=(-1, -2))
    summary["ik_poses_per_s"] = n_ik / t_ik
    summary["ik_batch"] = n_ik
    summary["ik_max_fk_error_m"] = float(np.where(valid, err_pos, 0.0).max())
    summary["ik_max_fk_error_rot"] = float(np.where(valid, err_rot, 0.0).max())
    summary["ik_valid_solutions"] = int(valid.sum())
    rows.append({"case": "ik numpy (batch)", "batch": n_ik, "per_s": summary["ik_poses_per_s"],
                 "best_s": t_ik, "note": f"best of {repeats}"})

    oracle = _oracle()
    if oracle is not None:
        Tc = [np.ascontiguousarray(t, dtype=np.float64) for t in T]
        solve = oracle.ur5e.inverse_kinematics
        t0 = time.perf_counter()
        oracle_solutions = [solve(t) for t in Tc]
        t_oracle = time.perf_counter() - t0
        summary["ik_oracle_poses_per_s"] = n_ik / t_oracle
        summary["ik_speedup_vs_oracle"] = summary["ik_poses_per_s"] / summary["ik_oracle_poses_per_s"]
        missing, total = count_missing_vs_oracle(T, solutions, valid, oracle_solutions)
        summary["ik_solutions_missing_vs_oracle"] = missing
        summary["ik_oracle_solutions"] = total
        rows.append({"case": "ik ur-analytic-ik (per pose)", "batch": n_ik,
                     "per_s": summary["ik_oracle_poses_per_s"], "best_s": t_oracle, "note": "one pass"})
    else:
        summary["ik_oracle_poses_per_s"] = None
        summary["ik_speedup_vs_oracle"] = None
        summary["ik_solutions_missing_vs_oracle"] = None
        rows.append({"case": "ik ur-analytic-ik (per pose)", "batch": n_ik, "per_s": None,
                     "best_s": None, "note": "ur-analytic-ik not installed"})

    q_fk, _ = random_reachable_poses(n_fk, seed=1)
    t_fk = _best_time(lambda: ur5e.fk(q_fk), repeats)
    summary["fk_configs_per_s"] = n_fk / t_fk
    rows.append({"case": "fk numpy (batch)", "batch": n_fk, "per_s": summary["fk_configs_per_s"],
                 "best_s": t_fk, "note": f"best of {repeats}"})
    t_frames = _best_time(lambda: ur5e.fk_frames(q_fk), repeats)
    summary["fk_frames_configs_per_s"] = n_fk / t_frames
    rows.append({"case": "fk_frames numpy (batch, 7 frames)", "batch": n_fk,
                 "per_s": summary["fk_frames_configs_per_s"], "best_s": t_frames,
                 "note": f"best of {repeats}"})
    return {"summary": summary, "rows": rows, "columns": COLUMNS}


def _collision_part(args: argparse.Namespace) -> dict[str, Any] | None:
    """The collision benchmark of the cell, if that module is built (owned by the collision world)."""
    try:
        module = importlib.import_module("twinfit_core.bench.collision_bench")
    except ModuleNotFoundError as exc:
        if exc.name != "twinfit_core.bench.collision_bench":
            raise
        return None
    return dict(module.run_collision(args))


def run(args: argparse.Namespace) -> dict[str, Any]:
    result = run_kinematics(args)
    collision = _collision_part(args)
    if collision is None:
        result["summary"].setdefault("collision_configs_per_s", None)
    else:
        result["summary"].update(collision.get("summary", {}))
        for row in collision.get("rows", []):
            row = dict(row)
            if "case" not in row:
                row["case"] = f"collision: {row.get('scenario', '')}".rstrip(": ")
            result["rows"].append(row)
        for column in collision.get("columns", []):
            if column not in result["columns"]:
                result["columns"].append(column)
    return result
