"""``twinfit bench freeflying``: the tight free-flying planner on the dataset and built-in assemblies.

One row per assembly and seed (:data:`COLUMNS`): whether the search found a path and whether the
post-processed path passed the exact check, the time to the first path (``seconds`` = ``planning_s``,
engine build and post-processing excluded) and in total (``total_s``), search sizes, path length,
penetration depths before and after post-processing (exactly checked, input units; the ``*_points``
columns re-measure every colliding pose by exact point-mesh distances), and the peak RSS of this
process or of its largest worker (``ru_maxrss``, monotonic over the run). ``goal_met``: solved within
60 s with ``max_penetration <= start_penetration + 0.0005`` dataset units (the built-in, in metres:
0.00025 of its size); ``goal_met_total`` counts post-processing and exact checks in the 60 s too;
``goal_met_points`` judges both depths by points. The summary adds, per assembly, engine queries
per CPU second, one pose per call and batched.

Assemblies: ``builtin`` and :data:`DATASET` from ``$TWINFIT_DATASETS`` (skipped with a note when
absent); ``args.assemblies`` or ``$TWINFIT_BENCH_ASSEMBLIES`` (comma-separated) select some (a short
name stands for its dataset folder; ``NAME@SCALE`` loads it at that scale and plans it as the planner
node does). ``--seeds N`` (default 5); ``--workers N``: seeds searched at once, one process each;
``--depth``: how the exact check measures depth; ``--quick``: two assemblies, 1 seed, 20 s budget;
``$TWINFIT_BENCH_BUDGET`` overrides the 60 s budget; ``--max-iterations N`` is a work budget (the
paths are then the same on any machine, only their times differ).

``--suite generated``: the generated instances (:func:`twinfit_core.freeflying.generated.suite`,
``--families`` and ``--max-faces`` filter them, ``--max-instances N`` keeps the first N, spread
over the families), then the built-in and the dataset assemblies; ``--quick`` there is the
easiest instance alone. Generated rows meet the goal with ``0.0005 L``. The result's ``tables``
add one row per family: runs, found, goal met, median time and depth above the start.
``--suite shared`` (default): the built-in and the dataset assemblies.
"""

from __future__ import annotations

import os
import resource
import sys
import time
from typing import Any

import numpy as np

from twinfit_core.datasets import DATASET_ASSEMBLIES
from twinfit_core.exact_depth import DEFAULT_EXACT_DEPTH

DATASET = DATASET_ASSEMBLIES
"""The dataset folders of the assembly registry."""
COLUMNS = ["assembly", "family", "seed", "worker_seed", "found", "success", "goal_met", "goal_met_total", "goal_met_points", "seconds", "total_s", "iterations",
           "tree_size", "poses",
           "path_length_translation", "path_length_rotation", "start_penetration", "max_penetration_before",
           "max_penetration", "start_penetration_points", "max_penetration_points", "min_clearance",
           "local_optimum_depth", "exact_check_s", "points_check_s", "peak_rss_mb", "message"]


def _peak_rss_mb() -> float:
    """Largest resident set of this process or any worker process it waited for (KiB on Linux)."""
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return max(own, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss) / 1024.0


QUICK_GENERATED = "peg_c0.01_f2k_s4"
"""The generated suite's easiest instance: a peg in a blind hole at 1 % clearance."""


def _generated_selection(args: Any) -> list[str]:
    from twinfit_core.freeflying.generated import suite

    if getattr(args, "quick", False):
        return [QUICK_GENERATED]
    names = suite(getattr(args, "families", None), getattr(args, "max_faces", None))
    limit = getattr(args, "max_instances", None)
    names = names[:int(limit)] if limit else names
    return [*names, "builtin", *DATASET]


def family_of(name: str) -> str:
    """The family of a row: the generated family, ``builtin`` or ``shared`` (dataset)."""
    from twinfit_core.errors import InputError
    from twinfit_core.freeflying.generated import parse_name

    if name == "builtin":
        return "builtin"
    try:
        return parse_name(name)[0]
    except InputError:
        return "shared"


def _selection(args: Any) -> list[str]:
    if getattr(args, "suite", None) == "generated" and not getattr(args, "assemblies", None):
        return _generated_selection(args)
    chosen = getattr(args, "assemblies", None)
    if not chosen and os.environ.get("TWINFIT_BENCH_ASSEMBLIES"):
        chosen = [s.strip() for s in os.environ["TWINFIT_BENCH_ASSEMBLIES"].split(",") if s.strip()]
    if chosen:
        return list(chosen)
    if getattr(args, "quick", False):
        return ["builtin", "general/06397"]
    return ["builtin", *DATASET]


def _load(name: str) -> Any:
    """The assembly of a row name: ``builtin``, a dataset folder (``general/NAME`` or ``NAME``),
    the latter optionally with ``@SCALE`` (loaded at that scale, as the planner node loads its
    registry entries); None when the dataset is absent."""
    from twinfit_core.errors import InputError
    from twinfit_core.freeflying.assembly import datasets_root, load_dataset_assembly

    name, _, scale_text = name.partition("@")
    scale = None
    if scale_text:
        try:
            scale = float(scale_text)
        except ValueError:
            raise InputError(f"assembly {name}@{scale_text}: the scale after '@' must be a number") from None
        if not (np.isfinite(scale) and scale > 0):
            raise InputError(f"assembly {name}@{scale_text}: the scale must be > 0")
    if family_of(name) not in ("builtin", "shared"):
        from twinfit_core.freeflying.generated import generated_assembly

        return generated_assembly(name).assembly
    if name == "builtin":
        from twinfit_core.freeflying.builtin_assembly import builtin_assembly

        if scale is not None:
            raise InputError("the built-in assembly is made in metres: it takes no '@' scale")
        return builtin_assembly()
    root = datasets_root()
    if root is None:
        return None
    if not (root / name).is_dir():  # a short name: "NAME" for "general/NAME"
        matches = [d for d in DATASET if d.split("/")[-1] == name]
        if not matches or not (root / matches[0]).is_dir():
            return None
        name = matches[0]
    return load_dataset_assembly(root / name, scale)


def _engine_rates(engine: Any, q_start: Any, count: int = 48) -> dict[str, float]:
    """Signed-distance queries per CPU second near the assembled pose (search engine's samples):
    one pose per call vs all ``count`` poses in one call, and the exact checks per pose."""
    from twinfit_core import se3
    from twinfit_core.freeflying.geometry.engine import search_engine

    rng = np.random.default_rng(0)
    xi = rng.normal(size=(count, 6)) * np.r_[[0.001 * engine.scale] * 3, [0.003] * 3]
    Q = np.asarray(q_start) @ se3.make(se3.exp_so3(xi[:, 3:]), xi[:, :3])
    search = search_engine(engine, 2048)
    out: dict[str, float] = {}
    for key, call in (("sd", search.signed_distance), ("sd_grad", search.signed_distance_grad),
                      ("penetration_exact", engine.penetration_exact)):
        call(Q[:2])  # warm-up: the compiled loops load at their first call (the first assembly's rates)
        c = time.process_time()
        for q in Q:
            call(q[None])
        single = time.process_time() - c
        c = time.process_time()
        call(Q)
        batched = time.process_time() - c
        out[f"{key}_single_per_cpu_s"] = count / max(single, 1e-9)
        out[f"{key}_batched_per_cpu_s"] = count / max(batched, 1e-9)
    # the sliding search's one-pose calls: the nearby lookup on the same poses (all within a
    # few thousandths of L of each other, as the steps of a slide are)
    warm = search.nearby_lookup()  # warm-up, as above: an anchor, then a query near it
    warm.signed_distance_grad(Q[0])
    warm.signed_distance_grad(Q[1])
    nearby = search.nearby_lookup()
    c = time.process_time()
    for q in Q:
        nearby.signed_distance_grad(q)
    out["sd_grad_nearby_single_per_cpu_s"] = count / max(time.process_time() - c, 1e-9)
    return out


def run(args: Any) -> dict[str, Any]:
    from twinfit_core.errors import InputError
    from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying
    from twinfit_core.freeflying.geometry.engine import TightFitEngine

    quick = bool(getattr(args, "quick", False))
    seeds = int(args.seeds) if getattr(args, "seeds", None) else (1 if quick else 5)
    budget = float(os.environ.get("TWINFIT_BENCH_BUDGET", 20.0 if quick else 60.0))
    workers = int(getattr(args, "workers", None) or 1)
    depth = getattr(args, "depth", None) or DEFAULT_EXACT_DEPTH
    max_iterations = getattr(args, "max_iterations", None)
    if max_iterations is not None and int(max_iterations) < 1:
        raise InputError(f"--max-iterations must be at least 1, got {max_iterations}")
    rows: list[dict[str, Any]] = []
    notes: list[str] = []
    rates: dict[str, dict[str, float]] = {}
    for name in _selection(args):
        assembly = _load(name)
        if assembly is None:
            notes.append(f"{name}: dataset not found, skipped")
            continue
        t0 = time.perf_counter()
        engine = TightFitEngine(assembly.static, assembly.moving, exact_depth=depth)
        build_s = time.perf_counter() - t0
        rates[name] = _engine_rates(engine, assembly.q_start)
        # the goal's 0.0005 is in dataset units (meshes about 2 wide, loaded at their own scale);
        # the built-in (metres) gets the same fraction of its size, 0.00025 L
        family = family_of(name)
        exact_tol = {"builtin": 0.00025 * engine.scale, "shared": 0.0005 * assembly.scale}.get(
            family, 0.0005 * engine.scale)
        # a scaled row plans as the planner node does: its post-processing allows the default
        # 0.00025 L, which may be less than the goal's 0.0005 scaled; the goal judges it
        plan_tol = None if "@" in name else exact_tol
        for seed in range(seeds):
            print(f"[bench freeflying] {name} seed {seed} (budget {budget:g} s)", file=sys.stderr, flush=True)
            t1 = time.perf_counter()
            result = plan_free_flying(engine, assembly.q_start, assembly.q_goal,
                                      PlannerConfig(seed=seed, time_budget_s=budget, exact_tolerance=plan_tol,
                                                    workers=workers, max_iterations=max_iterations))
            total_s = time.perf_counter() - t1
            st = result.stats
            points_depth = points_start = points_s = None
            if st.get("found") and len(result.path):
                # every pose coal finds colliding, re-measured by exact point-mesh distances
                c = time.perf_counter()
                colliding = engine.collide_exact(result.path)
                by_points = np.zeros(len(result.path))
                if np.any(colliding):
                    by_points[colliding] = engine.sample_depth_exact(result.path[colliding])
                points_depth, points_start = float(by_points[1:].max(initial=by_points[0])), float(by_points[0])
                points_s = time.perf_counter() - c
            row = {
                "assembly": name, "family": family, "seed": seed, "workers": int(st.get("workers", 1)),
                "worker_seed": int(st.get("worker_seed", seed)), "found": bool(st.get("found", False)),
                "success": bool(result.success),
                "seconds": result.planning_s, "planning_s": result.planning_s, "total_s": total_s,
                "iterations": result.iterations, "tree_size": result.tree_size,
                "poses": int(st["poses"]) if "poses" in st else 0,
                "path_length_translation": st.get("path_length_translation"),
                "path_length_rotation": st.get("path_length_rotation"),
                "start_penetration": st.get("start_penetration"),
                "max_penetration_before": st.get("max_penetration_before"),
                "max_penetration": st.get("max_penetration"),
                "start_penetration_points": points_start,
                "max_penetration_points": points_depth,
                "points_check_s": points_s,
                "min_clearance": st.get("min_clearance"),
                "local_optimum_depth": st.get("worst_local_optimum_depth"),
                "exact_check_s": st.get("exact_check_s"),
                "engine_build_s": build_s,
                "best_distance_to_goal": result.best_distance_to_goal,
                "peak_rss_mb": _peak_rss_mb(),
                "message": result.message,
            }
            row["goal_met"] = bool(result.success and result.planning_s <= 60.0
                                   and st.get("max_penetration", np.inf)
                                   <= st.get("start_penetration", 0.0) + exact_tol + 1e-12)
            # the same goal with the whole plan (search, post-processing, exact checks) within 60 s
            row["goal_met_total"] = bool(row["goal_met"] and total_s <= 60.0)
            # the same goal with both depths measured by exact point-mesh distances
            row["goal_met_points"] = bool(st.get("found") and result.planning_s <= 60.0 and points_depth is not None
                                          and points_depth <= (points_start or 0.0) + exact_tol + 1e-12)
            rows.append(row)
    by_assembly: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_assembly.setdefault(r["assembly"], []).append(r)
    solved = [r for r in rows if r["success"]]
    summary: dict[str, Any] = {
        "runs": len(rows),
        "found_rate": sum(r["found"] for r in rows) / len(rows) if rows else 0.0,
        "success_rate": len(solved) / len(rows) if rows else 0.0,
        "goal_met_rate": sum(r["goal_met"] for r in rows) / len(rows) if rows else 0.0,
        "goal_met_total_rate": sum(r["goal_met_total"] for r in rows) / len(rows) if rows else 0.0,
        "goal_met_points_rate": sum(r["goal_met_points"] for r in rows) / len(rows) if rows else 0.0,
        "assemblies_solved": sum(any(r["success"] for r in rs) for rs in by_assembly.values()),
        "assemblies": len(by_assembly),
        "median_seconds_solved": float(np.median([r["seconds"] for r in solved])) if solved else None,
        "peak_rss_mb": _peak_rss_mb(),
        "budget_s": budget,
        "seeds": seeds,
        "workers": workers,
        "depth": depth,
        "max_iterations": max_iterations,
    }
    for name, rs in by_assembly.items():
        summary[f"success_rate[{name}]"] = sum(r["success"] for r in rs) / len(rs)
        for key, value in rates.get(name, {}).items():
            summary[f"{key}[{name}]"] = value
    if notes:
        summary["notes"] = "; ".join(notes)
    return {"summary": summary, "rows": rows, "columns": COLUMNS, "tables": {"per family": family_table(rows)}}


def family_table(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per family: runs, found, goal met, median time to the first path (found runs) and the
    median depth above the start (found runs; input units)."""
    by_family: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_family.setdefault(r.get("family") or family_of(r["assembly"]), []).append(r)
    out = []
    for family, rs in by_family.items():
        found = [r for r in rs if r["found"]]
        depth = [max(0.0, (r.get("max_penetration") or 0.0) - (r.get("start_penetration") or 0.0)) for r in found]
        out.append({"family": family, "runs": len(rs), "found": sum(r["found"] for r in rs),
                    "goal_met": sum(r["goal_met"] for r in rs),
                    "goal_met_rate": sum(r["goal_met"] for r in rs) / len(rs),
                    "median_s": float(np.median([r["seconds"] for r in found])) if found else None,
                    "median_depth": float(np.median(depth)) if depth else None})
    return out
