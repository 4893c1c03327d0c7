"""The published placement-search experiments: one assembly x one algorithm per run.

:func:`run_experiment` resolves an assembly (``builtin``, a registry name of a dataset assembly or
a dataset folder), gets its relative path (``path_file``, else the free-flying planner through the
pipeline's cache), runs the placement search until ``valid`` valid placements or the time budget,
and returns one JSON-ready *record*: ``trials``, ``valid``, ``success_rate``, ``seconds``,
``seconds_per_valid``, ``trials_per_s`` and for ``makespan_deg``, ``makespan_s``, ``path_error_m``
and ``path_error_bound_m`` an object ``{best, median, mean, n}`` over the valid placements, plus
the raw per-placement values (for the box plots) and the published numbers to compare with.
``not_executable`` is '' or why no placement can be executed in the cell
(:class:`~twinfit_core.pipeline.NotExecutableError`): the search still runs, the published metric
being path-wise IK's, but no plan is made (``best_plan_id`` '').
:mod:`twinfit_core.experiment_report` turns records into JSON/CSV, a markdown table and plots.

Dataset folders and scales (mesh units -> metres) are the assembly registry's
(:mod:`twinfit_core.datasets`); the published numbers are package data (:data:`PAPER_RESULTS`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from twinfit_core.algorithms import default_objective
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


def run_experiment(assembly: str | Any, algorithm: str, *, valid: int = 100, time_budget_s: float = 600.0,
                   seed: int = 0, workers: int | None = None, path_file: str | Path | None = None,
                   scale: float | None = None, objective: str | None = None,
                   relative_path: np.ndarray | None = None, max_trials: int | None = None,
                   progress: ProgressCallback | None = None,
                   should_stop: Callable[[], bool] | None = None, pathwise: Any = None,
                   freeflying_budget_s: float = 120.0, region: str = "default",
                   densify: bool = False) -> dict[str, Any]:
    """One experiment record (see the module doc). ``assembly``: a name/folder or an Assembly;
    ``region``: one of :data:`REGIONS`. A ``path_file`` is checked (and with ``densify`` first
    re-interpolated) by :func:`twinfit_core.path_import.check_imported_path`: its report is the
    record's ``path_check``."""
    from twinfit_core import pipeline

    if region not in REGIONS:
        raise InputError(f"region must be one of {', '.join(REGIONS)}, got {region!r}")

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
    placement_region = None
    if region == "toward_moving_arm":
        from twinfit_core.cell.config import default_cell_config
        from twinfit_core.pathwise.region import toward_moving_arm_region

        problem = pipeline.build_problem(asm, relative_path, default_cell_config())
        placement_region = toward_moving_arm_region(problem, algorithm, math.radians(90.0))
    search_args = dict(objective=objective, valid_target=valid, time_budget_s=time_budget_s, seed=seed,
                       workers=workers, relative_path=relative_path, progress=progress, should_stop=should_stop,
                       max_trials=max_trials, pathwise=pathwise, region=placement_region)
    not_executable = ""
    try:
        plan, search = pipeline.plan_assembly(asm, algorithm, **search_args)
    except pipeline.NotExecutableError as exc:
        # the published metric is path-wise IK's: search anyway, and say that no plan can run
        not_executable = str(exc)
        _, search = pipeline.plan_assembly(asm, algorithm, check_execution=False, **search_args)
        plan = None
    record = make_record(name, algorithm, search, waypoints=int(len(relative_path)), seed=seed,
                         objective=objective or default_objective(algorithm), path_source=source,
                         path_s=path_s, plan_id=plan.plan_id if plan else "")
    record["collisions"] = bool(getattr(pathwise, "check_collisions", True)) if pathwise is not None else True
    record["region"] = region
    record["not_executable"] = not_executable
    record["path_check"] = path_check.to_dict() if path_check is not None else None
    return record


def make_record(assembly: str, algorithm: str, search: Any, *, waypoints: int, seed: int, objective: str,
                path_source: str = "", path_s: float = 0.0, plan_id: str = "") -> dict[str, Any]:
    values = {m: [float(v.result.metrics.get(m, math.nan)) for v in search.placements] for m in METRICS}
    record: dict[str, Any] = {
        "assembly": assembly, "algorithm": algorithm, "objective": objective, "seed": seed,
        "workers": search.workers, "waypoints": waypoints, "trials": search.trials, "valid": search.valid,
        "success_rate": search.success_rate, "seconds": search.seconds,
        "seconds_per_valid": search.seconds_per_valid if search.valid else None,
        "trials_per_s": search.trials_per_s, "trial_seconds": search.trial_seconds,
        "stopped_reason": search.stopped_reason, "failures": dict(search.failures),
        "path_source": path_source, "path_s": path_s, "best_plan_id": plan_id,
        "best_trial": search.placements[0].trial if search.placements else None,
    }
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
