"""The published placement-search experiments: one assembly x one algorithm per run.

:func:`run_experiment` resolves an assembly (``builtin``, a registry name of a dataset assembly or
a dataset folder), gets its relative path (``path_file``, else the free-flying planner through the
pipeline's cache), runs the placement search until ``valid`` valid placements or the time budget,
and returns one JSON-ready *record*: ``trials``, ``valid``, ``success_rate``, ``seconds``,
``seconds_per_valid``, ``trials_per_s`` and for ``makespan_deg``, ``makespan_s``, ``path_error_m``
and ``path_error_bound_m`` an object ``{best, median, mean, n}`` over the valid placements, plus
the raw per-placement values (for the box plots) and the published numbers to compare with.
``not_executable`` is '' or why no plan is made (``best_plan_id`` ''): nothing can be executed in
the cell whatever the placement (:func:`~twinfit_core.pipeline.home_problem`; the search still runs,
the published metric being path-wise IK's), or none of the valid placements is executable.

Executability: each valid placement is checked by the process that found it, beside the search
(:func:`~twinfit_core.pipeline.execution_problem` of its joint path, the trajectory streamer's own
check; :class:`ExecutionCheckFactory`); the best executable one is the plan. The record gives
``executable`` (how many), ``checked``, ``not_checked`` (found when the budget had run out),
``executable_rate`` (executable / checked, = executable / valid when all were checked) with its 95 %
Wilson interval ``executable_rate_ci95`` beside ``success_rate`` and ``success_rate_ci95``,
``refusals`` (why the others are not executable: counts per reason with its numbers blanked,
:func:`refusal_kind`, and ``refusal_examples``), ``check_s`` (the checks' durations) and per valid
placement ``verdicts`` (trial, executable, reason, check_s). Without collision checks
(``pathwise.check_collisions`` False) nothing is checked.

Budget: ``time_budget_s`` bounds the whole run from ``started`` (default: the call; the command's
start for ``twinfit experiment``): loading and checking an imported path, the grasps, the search and
its checks; the search gets what is left less :data:`FINISH_RESERVE_S` (and :data:`REPORT_RESERVE_S`
when the command writes the report). Neither a trial nor a check
is interrupted, so the run may exceed the budget by one trial and one check (and the plan); the
record says ``budget_s``, ``wall_s`` and ``over_budget_s``. A free-flying path planned here has its
own budget (``freeflying_budget_s``), not counted in ``time_budget_s``.
:mod:`twinfit_core.experiment_report` turns records into JSON/CSV, a markdown table and plots.

Dataset folders and scales (mesh units -> metres) are the assembly registry's
(:mod:`twinfit_core.datasets`); the published numbers are package data (:data:`PAPER_RESULTS`).
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import is_dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from twinfit_core.algorithms import default_objective
from twinfit_core.collision.edges import EdgeCache
from twinfit_core.datasets import DATASET_DIRS, DATASET_SCALES, DEFAULT_SCALE, datasets_root, registry_name
from twinfit_core.errors import InputError
from twinfit_core.progress import ProgressCallback

PAPER_RESULTS = Path(__file__).resolve().parent / "data" / "paper_results.yaml"
"""The published numbers (package data)."""


def load_paper_results(path: str | Path = PAPER_RESULTS) -> dict[str, Any]:
    """The published numbers of :data:`PAPER_RESULTS`: ``assemblies``, ``success_rate``
    (algorithm -> assembly -> rate), ``reduction_pct`` (metric -> algorithm -> %) and
    ``reference_code`` (one mapping per run with its ``assembly`` and ``algorithm``)."""
    data = yaml.safe_load(Path(path).read_text())
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a mapping of the published numbers")
    return data


_PAPER = load_paper_results()
PUBLISHED_ASSEMBLIES: tuple[str, ...] = tuple(str(a) for a in _PAPER["assemblies"])
"""The assemblies of the published tables (registry names)."""
PUBLISHED_SUCCESS_RATE: dict[str, dict[str, float]] = {
    str(alg): {str(a): float(v) for a, v in rates.items()} for alg, rates in _PAPER["success_rate"].items()}
"""Success rates of the published two-arm results (valid placements / trials)."""
PUBLISHED_REDUCTION_PCT: dict[str, dict[str, float]] = {
    str(k): {str(alg): float(v) for alg, v in algs.items()} for k, algs in _PAPER["reduction_pct"].items()}
"""Published reductions (%) against single-arm CPW-IK, averaged over the published assemblies."""
REFERENCE_CODE: dict[tuple[str, str], dict[str, float]] = {
    (str(r["assembly"]), str(r["algorithm"])): {k: v for k, v in r.items() if k not in ("assembly", "algorithm")}
    for r in _PAPER["reference_code"]}
"""The published reference code run on this code's development machine, by (assembly, algorithm)."""

METRICS = ("makespan_deg", "makespan_s", "path_error_m", "path_error_bound_m")
FINISH_RESERVE_S = 2.0
"""Of the budget, what is kept for after the search: the workers' exit, the plan, the record."""
REPORT_RESERVE_S = 1.5
"""Kept too when the report files (tables, plots) are written after the run (``twinfit experiment``)."""
CI_Z = 1.959963984540054
"""The normal quantile of a two-sided 95 % interval."""
REGIONS = ("default", "toward_moving_arm")
"""Placement regions of :func:`run_experiment`: the cell's default box with uniform rotations, or
the same box with B2 arriving from the moving arm's half-space (``toward_moving_arm_region``)."""


def canonical_name(name_or_dir: str) -> str:
    """The registry name of a dataset folder or of its own name; another folder -> its last component."""
    name = Path(name_or_dir).name if ("/" in name_or_dir or Path(name_or_dir).is_dir()) else name_or_dir
    return registry_name(name)


def resolve_assembly(name_or_dir: str, scale: float | None = None) -> Any:
    """``builtin``, a dataset assembly's registry name (or its folder's name) or a dataset folder."""
    if name_or_dir == "builtin":
        from dataclasses import replace

        from twinfit_core.freeflying import builtin_assembly

        if scale is not None:
            raise InputError("--scale applies to dataset folders only; the built-in assembly is in metres")
        return replace(builtin_assembly(), name="builtin")
    folder = Path(name_or_dir).expanduser()
    if not folder.is_dir():
        rel = DATASET_DIRS.get(name_or_dir)
        if rel is None:
            raise InputError(f"unknown assembly {name_or_dir!r}: give 'builtin', one of "
                             f"{', '.join(DATASET_DIRS)} or a dataset folder (0.obj, 1.obj, properties.json)")
        root = datasets_root()
        if root is None or not (root / rel).is_dir():
            raise InputError(f"dataset folder for {name_or_dir!r} not found (set TWINFIT_DATASETS to the "
                             f"tight-assemblies folder)")
        folder = root / rel
    if not (folder / "properties.json").is_file():
        raise InputError(f"{folder} is not a dataset assembly folder (no properties.json)")
    key = folder.name
    s = float(scale) if scale is not None else DATASET_SCALES.get(key, DEFAULT_SCALE)
    if not (math.isfinite(s) and s > 0):
        raise InputError(f"--scale must be > 0, got {scale}")
    from twinfit_core.freeflying.assembly import load_dataset_assembly

    loaded = load_dataset_assembly(folder, s)
    if getattr(loaded, "name", None) != canonical_name(key):
        try:
            loaded.name = canonical_name(key)
        except (AttributeError, TypeError):  # frozen dataclass
            from dataclasses import replace

            loaded = replace(loaded, name=canonical_name(key))
    return loaded


def read_relative_path(path_file: str | Path) -> np.ndarray:
    """A relative path file: ``.npy`` holding an ``(N+1, 4, 4)`` array, else any path file format
    (:func:`twinfit_core.freeflying.read_path`)."""
    p = Path(path_file)
    if not p.is_file():
        raise InputError(f"path file {p} does not exist")
    if p.suffix.lower() == ".npy":
        try:
            path = np.load(p, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            raise InputError(f"{p} is not a readable .npy array ({exc})") from None
    else:
        from twinfit_core.freeflying import read_path

        data = read_path(p)
        path = data[0] if isinstance(data, tuple) else getattr(data, "path", data)
    path = np.asarray(path, dtype=float)
    if path.ndim != 3 or path.shape[1:] != (4, 4) or len(path) < 2:
        raise InputError(f"{p}: a relative path is an (N+1, 4, 4) array of poses with N >= 1, got {path.shape}")
    return path


def stats(values: Sequence[float]) -> dict[str, float]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(float(x))], dtype=float)
    if v.size == 0:
        return {"best": math.nan, "median": math.nan, "mean": math.nan, "n": 0}
    return {"best": float(v.min()), "median": float(np.median(v)), "mean": float(v.mean()), "n": int(v.size)}


def wilson_interval(successes: int, n: int, z: float = CI_Z) -> list[float] | None:
    """The Wilson score interval ``[low, high]`` of a proportion ``successes / n`` (None for n = 0)."""
    if n <= 0:
        return None
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / denom
    return [0.0 if successes == 0 else max(0.0, centre - half), 1.0 if successes == n else min(1.0, centre + half)]


_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def refusal_kind(reason: str) -> str:
    """A refusal's reason with its numbers (times, ratios, indices) blanked to ``#``, so that the
    same refusal at different places counts as one."""
    return _NUMBER.sub("#", str(reason)).strip()


def _operation_end(cell: Any, problem: Any, operation: Any) -> Any:
    """What :func:`~twinfit_core.pipeline.execution_problem` checks after the release, as the
    planner builds it (:func:`~twinfit_core.pipeline.operation_end`, else the world after the
    release)."""
    from twinfit_core import pipeline

    if problem.static_part is None or problem.moving_part is None:
        return None
    make = getattr(pipeline, "operation_end", None)
    if make is not None:
        return make(cell, problem.static_part, problem.moving_part, problem.left_grasp, problem.right_grasp,
                    problem.relative_path[-1], operation)
    return pipeline.after_release_world(cell, problem.static_part, problem.moving_part, problem.left_grasp,
                                        problem.relative_path[-1])


def _with_edge_cache(end: Any) -> Any:
    """``end`` (an ``OperationEnd``) checking through an :class:`~twinfit_core.collision.edges.EdgeCache`
    of its world when its checker is a world's ``check_edges``; anything else as it is."""
    checker = getattr(end, "collision_free", None)
    world = getattr(checker, "__self__", None)
    if world is None or isinstance(checker, EdgeCache) or getattr(checker, "__name__", "") != "check_edges" \
            or not is_dataclass(end):
        return end
    return replace(end, collision_free=EdgeCache(world))


class ExecutionCheckFactory:
    """Builds, in each search process, the executability check of a valid placement's joint path:
    :func:`~twinfit_core.pipeline.execution_problem` in ``cell`` with ``operation`` (an
    ``OperationConfig``, None = default) and what follows the release built once per process
    (:func:`_operation_end`). Picklable (the pool workers get it).

    The world after the release is the same for every placement of the problem, so its edge
    verdicts are kept across the checks of the process: the end's checker becomes an
    :class:`~twinfit_core.collision.edges.EdgeCache` of that world (``cache_edges``; the same
    verdicts, each edge checked once: route legs shared by candidate routes, the put-down poses)."""

    def __init__(self, cell: Any, operation: Any = None, cache_edges: bool = True) -> None:
        self.cell = cell
        self.operation = operation
        self.cache_edges = cache_edges

    def __call__(self, problem: Any) -> Callable[[np.ndarray], str]:
        from twinfit_core import pipeline

        end = _operation_end(self.cell, problem, self.operation)
        if self.cache_edges:
            end = _with_edge_cache(end)
        cell, operation = self.cell, self.operation

        def check(joint_path: np.ndarray) -> str:
            return pipeline.execution_problem(joint_path, cell, operation=operation, after_release=end)

        return check


def run_experiment(assembly: str | Any, algorithm: str, *, valid: int = 100, time_budget_s: float = 600.0,
                   seed: int = 0, workers: int | None = None, path_file: str | Path | None = None,
                   scale: float | None = None, objective: str | None = None,
                   relative_path: np.ndarray | None = None, max_trials: int | None = None,
                   progress: ProgressCallback | None = None,
                   should_stop: Callable[[], bool] | None = None, pathwise: Any = None,
                   freeflying_budget_s: float = 120.0, region: str = "default",
                   densify: bool = False, started: float | None = None, cell: Any = None,
                   operation: Any = None, reserve_s: float = FINISH_RESERVE_S) -> dict[str, Any]:
    """One experiment record (see the module doc). ``assembly``: a name/folder or an Assembly;
    ``region``: one of :data:`REGIONS`. A ``path_file`` is checked (and with ``densify`` first
    re-interpolated) by :func:`twinfit_core.path_import.check_imported_path`: its report is the
    record's ``path_check``. ``started``: the ``time.monotonic()`` the budget counts from (default:
    now); ``reserve_s``: of the budget, kept for after the search; ``cell``: default :func:`~twinfit_core.cell.config.default_cell_config`; ``operation``: the
    ``OperationConfig`` checked (default: its default)."""
    from dataclasses import replace

    from twinfit_core import pipeline
    from twinfit_core.pathwise.placement import PlacementSearch, SearchConfig, SearchResult, default_workers
    from twinfit_core.pathwise.problem import PathwiseConfig

    t_start = time.monotonic() if started is None else float(started)
    if not (math.isfinite(float(time_budget_s)) and time_budget_s > 0):
        raise InputError(f"the time budget must be a positive number of seconds, got {time_budget_s}")
    if int(valid) < 1:
        raise InputError(f"valid (number of valid placements) must be >= 1, got {valid}")
    if region not in REGIONS:
        raise InputError(f"region must be one of {', '.join(REGIONS)}, got {region!r}")
    deadline = t_start + float(time_budget_s)

    asm = resolve_assembly(assembly, scale) if isinstance(assembly, str) else assembly
    name = canonical_name(str(getattr(asm, "name", assembly)))
    t0 = time.monotonic()
    source = "given"
    path_check = None
    if densify and (path_file is None or relative_path is not None):
        raise InputError("densify applies to an imported path: give a path file")
    if relative_path is None:
        if path_file is not None:
            from twinfit_core.path_import import check_imported_path

            relative_path, path_check = check_imported_path(read_relative_path(path_file), asm, pathwise=pathwise,
                                                            densify_path=densify, where=str(path_file))
            source = "file"
        else:
            relative_path = pipeline.free_flying_path(asm, seed=seed, time_budget_s=freeflying_budget_s)
            source = "free_flying"
    path_s = time.monotonic() - t0
    if source == "free_flying":
        deadline += path_s  # the free-flying planner has its own budget
    if cell is None:
        from twinfit_core.cell.config import default_cell_config

        cell = default_cell_config()
    objective = objective or default_objective(algorithm)
    problem = pipeline.build_problem(asm, relative_path, cell)
    placement_region = None
    if region == "toward_moving_arm":
        from twinfit_core.pathwise.region import toward_moving_arm_region

        placement_region = toward_moving_arm_region(problem, algorithm, math.radians(90.0))
    pathwise = replace(pathwise or PathwiseConfig(), objective=objective)
    collisions = bool(getattr(pathwise, "check_collisions", True))
    not_executable = ""
    check_factory = None
    if collisions:
        why = pipeline.home_problem(cell, operation, _operation_end(cell, problem, operation))
        if why:
            # nothing can be executed whatever the placement: the published metric is path-wise IK's,
            # so search anyway, without checks, and say why no plan is made
            not_executable = f"no plan of {getattr(asm, 'name', name)!r} can be executed: {why}"
        else:
            check_factory = ExecutionCheckFactory(cell, operation)
    search_budget = deadline - time.monotonic() - float(reserve_s)
    n_workers = int(workers or default_workers())
    search_t0 = time.monotonic()
    if search_budget > 0:
        config = SearchConfig(algorithm=algorithm, pathwise=pathwise, valid_target=int(valid),
                              time_budget_s=float(search_budget), seed=int(seed), workers=n_workers,
                              max_trials=max_trials, region=placement_region, objective=objective)
        search = PlacementSearch(problem, config, world_factory=pipeline.fitted_world if collisions else None,
                                 check_factory=check_factory).run(progress=progress, should_stop=should_stop)
    else:  # loading the path and choosing the grasps took the whole budget
        config = None
        search = SearchResult(trials=0, valid=0, success_rate=0.0, seconds=0.0, stopped_reason="budget",
                              workers=n_workers)
    plan = None
    chosen = -1
    if search.placements and config is not None:
        if check_factory is None:
            chosen = 0 if not not_executable else -1
        else:
            chosen = next((i for i, v in enumerate(search.placements) if v.verdict == ""), -1)
        if chosen >= 0:
            plan = pipeline.plan_from_search(asm, problem, config, search, planning_s=time.monotonic() - search_t0,
                                             index=chosen)
            if check_factory is not None:
                plan.metrics["skipped_not_executable"] = float(chosen)
        elif check_factory is not None and not not_executable:
            checked = search.checked
            if checked:
                first = next(v.verdict for v in search.placements if v.verdict)
                not_executable = (f"none of the {checked} checked valid placements is executable (best first: "
                                  f"{first})")
            else:
                not_executable = "no valid placement was checked: the time budget ran out first"
            if search.not_checked and checked:
                not_executable += f"; {search.not_checked} not checked (the time budget ran out)"
    record = make_record(name, algorithm, search, waypoints=int(len(relative_path)), seed=seed,
                         objective=objective, path_source=source, path_s=path_s,
                         plan_id=plan.plan_id if plan else "", checked=check_factory is not None)
    record["collisions"] = collisions
    record["region"] = region
    record["not_executable"] = not_executable
    record["path_check"] = path_check.to_dict() if path_check is not None else None
    wall = time.monotonic() - t_start
    record.update(budget_s=float(time_budget_s), wall_s=wall, over_budget_s=max(0.0, wall - float(time_budget_s)),
                  search_budget_s=max(0.0, float(search_budget)))
    return record


def execution_summary(search: Any, checked: bool) -> dict[str, Any]:
    """The record's executability fields (see the module doc) of a search whose valid placements
    carry the verdicts of their checks (``checked``: whether checks ran at all)."""
    placements = list(search.placements)
    verdicts = [{"trial": int(v.trial), "executable": v.executable, "reason": v.verdict or "",
                 "check_s": float(v.check_seconds)} for v in placements]
    if not checked:
        return {"executable": None, "checked": 0, "not_checked": len(placements), "executable_rate": None,
                "executable_rate_ci95": None, "refusals": {}, "refusal_examples": {},
                "check_s": stats([]), "verdicts": verdicts}
    done = [v for v in placements if v.verdict is not None]
    executable = sum(v.verdict == "" for v in done)
    refusals: dict[str, int] = {}
    examples: dict[str, str] = {}
    for v in done:
        if v.verdict:
            kind = refusal_kind(v.verdict)
            refusals[kind] = refusals.get(kind, 0) + 1
            examples.setdefault(kind, v.verdict)
    refusals = dict(sorted(refusals.items(), key=lambda kv: (-kv[1], kv[0])))
    times = [float(v.check_seconds) for v in done]
    check_s = dict(stats(times), total=float(sum(times)), max=float(max(times)) if times else math.nan)
    return {"executable": executable, "checked": len(done), "not_checked": len(placements) - len(done),
            "executable_rate": executable / len(done) if done else None,
            "executable_rate_ci95": wilson_interval(executable, len(done)),
            "refusals": refusals, "refusal_examples": {k: examples[k] for k in refusals},
            "check_s": check_s, "verdicts": verdicts}


def make_record(assembly: str, algorithm: str, search: Any, *, waypoints: int, seed: int, objective: str,
                path_source: str = "", path_s: float = 0.0, plan_id: str = "", checked: bool = False) -> dict[str, Any]:
    values = {m: [float(v.result.metrics.get(m, math.nan)) for v in search.placements] for m in METRICS}
    record: dict[str, Any] = {
        "assembly": assembly, "algorithm": algorithm, "objective": objective, "seed": seed,
        "workers": search.workers, "waypoints": waypoints, "trials": search.trials, "valid": search.valid,
        "success_rate": search.success_rate, "success_rate_ci95": wilson_interval(search.valid, search.trials),
        "seconds": search.seconds,
        "seconds_per_valid": search.seconds_per_valid if search.valid else None,
        "trials_per_s": search.trials_per_s, "trial_seconds": search.trial_seconds,
        "stopped_reason": search.stopped_reason, "failures": dict(search.failures),
        "collision_pairs": dict(search.collision_pairs),
        "path_source": path_source, "path_s": path_s, "best_plan_id": plan_id,
        "best_trial": search.placements[0].trial if search.placements else None,
    }
    record.update(execution_summary(search, checked))
    for m in METRICS:
        record[m] = stats(values[m])
    record["values"] = {m: values[m] for m in ("makespan_deg", "path_error_m")}
    record["published_success_rate"] = PUBLISHED_SUCCESS_RATE.get(algorithm, {}).get(assembly)
    ref = REFERENCE_CODE.get((assembly, algorithm))
    if ref is not None:
        record["reference_code"] = dict(ref)
        if search.valid:
            record["speedup_vs_reference_code"] = ref["seconds_per_valid"] / search.seconds_per_valid
    return record
