"""``twinfit bench freeflying``: the tight free-flying planner on the dataset and built-in assemblies.

One row per assembly and seed: ``found`` (the search reached the goal), ``success`` (and the
post-processed path passed the exact check), ``seconds``: time to the first path (= ``planning_s``;
engine build and post-processing not included), ``total_s`` (search + post-processing),
iterations, tree size, poses, path length (translation in the assembly's units, rotation in
rad), start penetration, max penetration before and after post-processing, min clearance after
it (all exactly checked, input units), ``start_penetration_points`` / ``max_penetration_points``:
the same depths with every pose that coal finds colliding re-measured by exact point-mesh
distances at the dense samples (:meth:`TightFitEngine.sample_depth_exact`, free of the fields'
interpolation error; ``points_check_s`` is its time),
``local_optimum_depth``: the deepest pose that post-processing's 6-DOF clearance optimizer left
at a local optimum still too deep, exact-check time and the peak RSS so far of this process
or of the largest worker process (``ru_maxrss``: monotonic over the run, so a row shows the
largest footprint up to and including it; forked workers share the engine's pages with this
process, so two processes take less than twice that). ``goal_met`` is the issue's target: solved within 60 s with
``max_penetration <= start_penetration + 0.0005`` in dataset units (the built-in, in metres:
0.00025 of its size); ``goal_met_total``: that, with the whole plan (``total_s``: search,
post-processing and exact checks) within 60 s; ``goal_met_points``: found within 60 s with
``max_penetration_points <= start_penetration_points + 0.0005`` (both depths by exact point
distances; the field's depth check need not pass). The summary also gives, per assembly, engine queries per CPU second with
one pose per call and with 48 poses in one call (``sd_*``, ``sd_grad_*`` on the search engine's
2,048 samples per part, ``penetration_exact_*`` on the full engine).

Assemblies: ``puzzle/az``, ``puzzle/abc_light``, ``general/16505``, ``general/06397``,
``puzzle/alpha``, ``general/09301`` from ``$TWINFIT_DATASETS`` or
``../shared/datasets/tight-assemblies`` (skipped with a note when absent) and ``builtin``;
``args.assemblies`` (a list, when the caller provides it; ``16505`` stands for
``general/16505``; ``NAME@SCALE`` loads it at that scale, e.g. ``abc_light@0.1`` is the
planner node's registry entry ``abc`` in metres, planned as the node plans it: post-processing
allows its default 0.00025 L, while ``goal_met`` asks for the goal's 0.0005 scaled alike) or
``$TWINFIT_BENCH_ASSEMBLIES`` (comma-separated) selects some.
``--seeds N`` (default 5, also for ``make bench``); ``--workers N``: each plan searches ``N``
seeds at once, one process each (:mod:`twinfit_core.freeflying.parallel`; ``worker_seed`` is
the seed of the path found, ``seed`` the plan's); ``--depth`` (default points, as
``plan-free --depth``): how the plans' exact check measures depth, so ``goal_met`` is judged by
it (with ``field``, ``goal_met_points`` still re-measures by points); ``--quick``: the built-in and
``general/06397``, 1 seed, 20 s budget. ``$TWINFIT_BENCH_BUDGET`` overrides the 60 s budget;
``--max-iterations N`` also stops every search after ``N`` iterations (a work budget: the rows'
paths are then the same on any machine, only their times differ; ``goal_met`` still asks for
60 s).
"""

from __future__ import annotations

import os
import resource
import sys
import time
from typing import Any

import numpy as np

from twinfit_core.exact_depth import DEFAULT_EXACT_DEPTH

DATASET = ("puzzle/az", "puzzle/abc_light", "general/16505", "general/06397", "puzzle/alpha", "general/09301")
COLUMNS = ["assembly", "seed", "worker_seed", "found", "success", "goal_met", "goal_met_total", "goal_met_points", "seconds", "total_s", "iterations",
           "tree_size", "poses",
           "path_length_translation", "path_length_rotation", "start_penetration", "max_penetration_before",
           "max_penetration", "start_penetration_points", "max_penetration_points", "min_clearance",
           "local_optimum_depth", "exact_check_s", "points_check_s", "peak_rss_mb", "message"]


def _peak_rss_mb() -> float:
    """Largest resident set of this process or any worker process it waited for (KiB on Linux)."""
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return max(own, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss) / 1024.0


def _selection(args: Any) -> list[str]:
    chosen = getattr(args, "assemblies", None)
    if not chosen and os.environ.get("TWINFIT_BENCH_ASSEMBLIES"):
        chosen = [s.strip() for s in os.environ["TWINFIT_BENCH_ASSEMBLIES"].split(",") if s.strip()]
    if chosen:
        return list(chosen)
    if getattr(args, "quick", False):
        return ["builtin", "general/06397"]
    return ["builtin", *DATASET]


def _load(name: str) -> Any:
    """The assembly of a row name: ``builtin``, a dataset folder (``general/16505`` or ``16505``),
    the latter optionally with ``@SCALE`` (``abc_light@0.1`` is the registry's ``abc`` in metres,
    as the planner node loads it); None when the dataset is absent."""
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
    if name == "builtin":
        from twinfit_core.freeflying.builtin_assembly import builtin_assembly

        if scale is not None:
            raise InputError("the built-in assembly is made in metres: it takes no '@' scale")
        return builtin_assembly()
    root = datasets_root()
    if root is None:
        return None
    if not (root / name).is_dir():  # a short name: "16505" for "general/16505"
        matches = [d for d in DATASET if d.split("/")[-1] == name]
        if not matches or not (root / matches[0]).is_dir():
            return None
        name = matches[0]
    return load_dataset_assembly(root / name, scale)


def _engine_rates(engine: Any, q_start: Any, count: int = 48) -> dict[str, float]:
    """Signed-distance queries per CPU second near the assembled pose (search engine's samples):
    one pose per call vs all ``count`` poses in one call, and the exact checks per pose."""
    from twinfit_core import se3
    from twinfit_core.freeflying.planner import search_engine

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
    from twinfit_core.freeflying.engine import TightFitEngine
    from twinfit_core.freeflying.planner import PlannerConfig, plan_free_flying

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
        exact_tol = 0.00025 * engine.scale if name == "builtin" else 0.0005 * assembly.scale
        # a scaled row plans as the planner node does: its post-processing allows the default
        # 0.00025 L (09301, az, alpha: less than the goal's 0.0005 scaled); the goal judges it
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
                "assembly": name, "seed": seed, "workers": int(st.get("workers", 1)),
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
    return {"summary": summary, "rows": rows, "columns": COLUMNS}
