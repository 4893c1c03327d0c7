"""Sweeps: a table of experiments (assemblies x algorithms x seeds x options) on a pool or on Ray.

A sweep file (YAML) names the axes and the settings every cell shares::

    assemblies: [az, abc, "16505", "06397"]
    algorithms: [single_cpw, dual_cpw, gpw]
    seeds: [0, 1, 2]
    options: [{}, {cell: paper, collision_model: arms_only}]   # optional: one entry per variant
    valid: 100                           # valid placements per cell
    time_budget_s: 120                   # per cell
    max_trials: null                     # optional trial cap per cell
    paths: {abc: paths/abc.npz}          # optional relative path files (else config/paths/NAME.*)

Every cell is one :func:`twinfit_core.experiment.run_experiment` with one worker process, so a cell's
record depends on its seed only (not on where it ran) when it stops by ``valid`` or ``max_trials``.
:func:`run_sweep` runs the cells on a local process pool or as Ray tasks (``ray_address``:
``local`` starts a private Ray instance, ``auto`` or ``HOST:PORT`` joins a cluster) and writes
``results.json`` (cells and pooled rows), ``table.md`` (pooled over seeds, with the published
numbers and 95 % intervals) and the plots (:func:`write_sweep_report`).
"""

from __future__ import annotations

import itertools
import json
import math
import multiprocessing
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from twinfit_core.algorithms import ALGORITHMS, LABELS
from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.fileio import atomic_write_bytes, to_jsonable

OPTION_KEYS = ("collisions", "cell", "collision_model", "region", "objective", "densify", "freeflying_budget_s")
"""Per-variant settings a sweep may vary (keyword arguments of the cell's experiment)."""
Z95 = 1.959963984540054


@dataclass(frozen=True)
class Cell:
    """One experiment of a sweep."""

    assembly: str
    algorithm: str
    seed: int
    option: Mapping[str, Any]
    valid: int
    time_budget_s: float
    max_trials: int | None = None
    path_file: str | None = None

    @property
    def variant(self) -> str:
        """The option as a short label (``default`` when empty)."""
        return ",".join(f"{k}={v}" for k, v in sorted(self.option.items())) or "default"


@dataclass
class Sweep:
    cells: list[Cell] = field(default_factory=list)
    source: str = ""


def _list(data: Mapping[str, Any], key: str, where: str, default: Any = None) -> list[Any]:
    value = data.get(key, default)
    if value is None or isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or not value:
        raise InputError(f"{where}: '{key}' must be a non-empty list")
    return list(value)


def parse_sweep(data: Any, where: str = "sweep", base_dir: Path | None = None) -> Sweep:
    """The cells of a sweep mapping (see the module doc); bad content is one :class:`InputError`."""
    if not isinstance(data, Mapping):
        raise InputError(f"{where}: expected a mapping with assemblies, algorithms, seeds, valid, time_budget_s")
    unknown = sorted(set(data) - {"assemblies", "algorithms", "seeds", "options", "valid", "time_budget_s",
                                  "max_trials", "paths"})
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}")
    assemblies = [str(a) for a in _list(data, "assemblies", where)]
    algorithms = [str(a) for a in _list(data, "algorithms", where)]
    for a in algorithms:
        if a not in ALGORITHMS:
            raise InputError(f"{where}: unknown algorithm {a!r}; expected one of {', '.join(ALGORITHMS)}")
    try:
        seeds = [int(s) for s in _list(data, "seeds", where, [0])]
        valid = int(data.get("valid", 0))
        budget = float(data.get("time_budget_s", 0.0))
        max_trials = None if data.get("max_trials") is None else int(data["max_trials"])
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: seeds, valid, time_budget_s and max_trials must be numbers ({exc})") from None
    if any(s < 0 for s in seeds) or valid < 1 or not (math.isfinite(budget) and budget > 0):
        raise InputError(f"{where}: seeds must be >= 0, valid >= 1 and time_budget_s > 0")
    if max_trials is not None and max_trials < 1:
        raise InputError(f"{where}: max_trials must be >= 1")
    options = _list(data, "options", where, [{}])
    for o in options:
        if not isinstance(o, Mapping) or set(o) - set(OPTION_KEYS):
            raise InputError(f"{where}: every option must be a mapping of {', '.join(OPTION_KEYS)}, got {o!r}")
    paths = data.get("paths") or {}
    if not isinstance(paths, Mapping):
        raise InputError(f"{where}: 'paths' must map assembly names to path files")
    base = base_dir or Path.cwd()
    files: dict[str, str | None] = {}
    for a in assemblies:
        given = paths.get(a)
        if given is not None:
            f = Path(str(given))
            f = f if f.is_absolute() else base / f
            if not f.is_file():
                raise InputError(f"{where}: paths.{a}: {f} does not exist")
            files[a] = str(f)
        else:
            found = default_path_file(a)
            files[a] = str(found) if found is not None else None
    cells = [Cell(a, alg, s, dict(o), valid, budget, max_trials, files[a])
             for o, a, alg, s in itertools.product(options, assemblies, algorithms, seeds)]
    return Sweep(cells=cells, source=where)


def load_sweep(path: str | Path) -> Sweep:
    f = Path(path)
    try:
        data = yaml.safe_load(f.read_text())
    except OSError as exc:
        raise InputError(f"cannot read sweep file {f}: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise InputError(f"{f}: not YAML ({str(exc).splitlines()[0]})") from None
    return parse_sweep(data, str(f), f.resolve().parent)


def default_path_file(name: str) -> Path | None:
    """``config/paths/NAME.*`` (or under ``$TWINFIT_PATHS``), as the path-wise benchmark finds it."""
    from twinfit_core.bench.pathwise import path_file

    return path_file(name)


def run_cell(cell: Cell) -> dict[str, Any]:
    """The experiment record of one cell (one worker process; no report files)."""
    from twinfit_core.cell.choice import cell_for_assembly, cell_record, load_cell_choice
    from twinfit_core.experiment import resolve_assembly, run_experiment
    from twinfit_core.pathwise.problem import PathwiseConfig

    option = dict(cell.option)
    collisions = bool(option.pop("collisions", True))
    choice = option.pop("cell", None)
    model = option.pop("collision_model", None)
    t0 = time.monotonic()
    assembly = resolve_assembly(cell.assembly)
    cell_config, source = load_cell_choice(choice, model)
    cell_config = cell_for_assembly(cell_config, assembly)
    record = run_experiment(assembly, cell.algorithm, valid=cell.valid, time_budget_s=cell.time_budget_s,
                            seed=cell.seed, workers=1, path_file=cell.path_file, max_trials=cell.max_trials,
                            pathwise=PathwiseConfig(check_collisions=collisions), cell=cell_config, **option)
    record["cell"] = cell_record(cell_config, choice, source)
    record["variant"] = cell.variant
    record["cell_wall_s"] = time.monotonic() - t0
    return dict(to_jsonable(record))


Progress = Callable[[int, int, Cell, dict[str, Any]], None]


def run_sweep(sweep: Sweep, *, workers: int = 1, ray_address: str | None = None,
              progress: Progress | None = None) -> list[dict[str, Any]]:
    """Records of every cell, in the sweep's order (a pool of ``workers`` processes, or Ray)."""
    if not sweep.cells:
        raise InputError("the sweep has no cells")
    if ray_address is not None:
        return _run_ray(sweep.cells, ray_address, progress)
    if workers < 1:
        raise InputError("workers must be >= 1")
    out: list[dict[str, Any] | None] = [None] * len(sweep.cells)
    if workers == 1:
        for i, cell in enumerate(sweep.cells):
            out[i] = run_cell(cell)
            if progress:
                progress(i + 1, len(sweep.cells), cell, out[i] or {})
        return [r for r in out if r is not None]
    methods = multiprocessing.get_all_start_methods()
    context = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        pending: dict[Future[dict[str, Any]], int] = {pool.submit(run_cell, c): i for i, c in enumerate(sweep.cells)}
        done_count = 0
        while pending:
            done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for fut in done:
                i = pending.pop(fut)
                out[i] = fut.result()
                done_count += 1
                if progress:
                    progress(done_count, len(sweep.cells), sweep.cells[i], out[i] or {})
    return [r for r in out if r is not None]


def _run_ray(cells: Sequence[Cell], address: str, progress: Progress | None) -> list[dict[str, Any]]:
    try:
        import ray
    except ImportError:
        raise TwinfitError("--ray needs the ray package (pip install -r requirements/python.txt)") from None
    started = False
    try:
        if address == "local":
            ray.init(include_dashboard=False, log_to_driver=False)
            started = True
        else:
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise TwinfitError(f"cannot reach a Ray cluster at {address!r}: {str(exc).splitlines()[0]}") from None
    try:
        task = ray.remote(num_cpus=1)(run_cell)
        refs = [task.remote(c) for c in cells]
        index = {ref: i for i, ref in enumerate(refs)}
        out: list[dict[str, Any] | None] = [None] * len(cells)
        remaining = list(refs)
        while remaining:
            ready, remaining = ray.wait(remaining, num_returns=1)
            for ref in ready:
                i = index[ref]
                try:
                    out[i] = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    cause = exc.cause if isinstance(getattr(exc, "cause", None), Exception) else exc
                    if isinstance(cause, TwinfitError):
                        raise cause from None
                    raise TwinfitError(f"a sweep cell failed on Ray ({cells[i].assembly}, {cells[i].algorithm}, "
                                       f"seed {cells[i].seed}): {str(cause).splitlines()[0]}") from None
                if progress:
                    progress(sum(r is not None for r in out), len(cells), cells[i], out[i] or {})
        return [r for r in out if r is not None]
    finally:
        if started:
            ray.shutdown()


# ------------------------------------------------------------------------------------------- report


def wilson_interval(successes: int, trials: int) -> tuple[float, float]:
    """95 % Wilson score interval of a rate (``(nan, nan)`` without trials)."""
    if trials <= 0:
        return math.nan, math.nan
    p = successes / trials
    denom = 1.0 + Z95 ** 2 / trials
    centre = (p + Z95 ** 2 / (2 * trials)) / denom
    half = Z95 * math.sqrt(p * (1.0 - p) / trials + Z95 ** 2 / (4 * trials ** 2)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def _finite(values: Any) -> list[float]:
    return [float(v) for v in (values or []) if v is not None and math.isfinite(float(v))]


def pooled_rows(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per (variant, assembly, algorithm): the seeds pooled (trials, valid, rates, values)."""
    groups: dict[tuple[str, str, str], list[Mapping[str, Any]]] = {}
    for r in records:
        groups.setdefault((str(r.get("variant", "default")), str(r["assembly"]), str(r["algorithm"])), []).append(r)
    rows = []
    for (variant, assembly, algorithm), rs in groups.items():
        trials = sum(int(r.get("trials") or 0) for r in rs)
        valid = sum(int(r.get("valid") or 0) for r in rs)
        lo, hi = wilson_interval(valid, trials)
        makespan = [v for r in rs for v in _finite((r.get("values") or {}).get("makespan_deg"))]
        error = [v for r in rs for v in _finite((r.get("values") or {}).get("path_error_m"))]
        executable = [r.get("executable") for r in rs if isinstance(r.get("executable"), (int, float))]
        published = rs[0].get("published_success_rate")
        row: dict[str, Any] = {
            "variant": variant, "assembly": assembly, "algorithm": algorithm, "seeds": sorted(r["seed"] for r in rs),
            "trials": trials, "valid": valid, "success_rate": valid / trials if trials else math.nan,
            "success_rate_ci95": [lo, hi], "published_success_rate": published,
            "makespan_deg_mean": sum(makespan) / len(makespan) if makespan else math.nan,
            "makespan_deg_median": _median(makespan), "path_error_m_median": _median(error),
            "executable": int(sum(executable)) if executable else None,
            "executable_rate": (sum(executable) / valid) if executable and valid else None,
            "not_executable": sorted({str(r.get("not_executable")) for r in rs if r.get("not_executable")}),
            "seconds": sum(float(r.get("seconds") or 0.0) for r in rs),
            "failures": _summed(r.get("failures") for r in rs),
            "collision_pairs": _summed(r.get("collision_pairs") for r in rs),
        }
        if published is not None and trials:
            row["published_within_or_below"] = bool(float(published) <= hi)
        rows.append(row)
    order = {a: i for i, a in enumerate(ALGORITHMS)}
    rows.sort(key=lambda r: (r["variant"], r["assembly"], order.get(r["algorithm"], len(order))))
    return rows


def _summed(tables: Any) -> dict[str, int]:
    """Count tables added up (missing ones skipped), largest first."""
    out: dict[str, int] = {}
    for t in tables:
        for k, n in (t or {}).items():
            out[str(k)] = out.get(str(k), 0) + int(n)
    return dict(sorted(out.items(), key=lambda kv: (-kv[1], kv[0])))


def _median(v: Sequence[float]) -> float:
    if not v:
        return math.nan
    s = sorted(v)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


def reductions(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, float]]:
    """Per variant and two-arm algorithm: the mean-makespan reduction (%) against single-arm CPW-IK,
    averaged over the assemblies where both have valid placements."""
    out: dict[str, dict[str, float]] = {}
    by = {(r["variant"], r["assembly"], r["algorithm"]): r for r in rows}
    for variant in sorted({r["variant"] for r in rows}):
        per: dict[str, list[float]] = {}
        for (v, assembly, alg), r in by.items():
            base = by.get((v, assembly, "single_cpw"))
            if v != variant or alg == "single_cpw" or base is None:
                continue
            a, b = float(r["makespan_deg_mean"]), float(base["makespan_deg_mean"])
            if math.isfinite(a) and math.isfinite(b) and b > 0:
                per.setdefault(alg, []).append(100.0 * (1.0 - a / b))
        out[variant] = {alg: sum(v) / len(v) for alg, v in per.items()}
    return out


def _pct(v: Any) -> str:
    return "-" if v is None or not math.isfinite(float(v)) else f"{100.0 * float(v):.1f} %"


def _num(v: Any, spec: str) -> str:
    return "-" if v is None or not math.isfinite(float(v)) else format(float(v), spec)


def summary_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """One line per (assembly, algorithm), one column per variant: success rate (executable rate)."""
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    by = {(r["variant"], r["assembly"], r["algorithm"]): r for r in rows}
    keys = list(dict.fromkeys((r["assembly"], r["algorithm"]) for r in rows))
    lines = ["| assembly | algorithm | published | " + " | ".join(variants) + " |",
             "|---|---|---|" + "---|" * len(variants)]
    for assembly, algorithm in keys:
        cells = []
        for v in variants:
            r = by.get((v, assembly, algorithm))
            cells.append("-" if r is None else f"{_pct(r['success_rate'])} ({_pct(r['executable_rate'])})")
        published = next((r.get("published_success_rate") for r in rows
                          if (r["assembly"], r["algorithm"]) == (assembly, algorithm)), None)
        lines.append(f"| {assembly} | {LABELS.get(algorithm, algorithm)} | {_pct(published)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def markdown_table(rows: Sequence[Mapping[str, Any]]) -> str:
    from twinfit_core.experiment import PUBLISHED_REDUCTION_PCT

    lines = ["Success rate (executable rate) per variant:", "", summary_table(rows), "| variant | assembly | algorithm | seeds | valid / trials | success rate [95 % CI] | published | "
             "executable rate | makespan mean (deg) | path error median (mm) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lo, hi = r["success_rate_ci95"]
        lines.append(
            f"| {r['variant']} | {r['assembly']} | {LABELS.get(r['algorithm'], r['algorithm'])} | "
            f"{len(r['seeds'])} | {r['valid']} / {r['trials']} | {_pct(r['success_rate'])} "
            f"[{_pct(lo)}, {_pct(hi)}] | {_pct(r['published_success_rate'])} | {_pct(r['executable_rate'])} | "
            f"{_num(r['makespan_deg_mean'], '.1f')} | {_num(1e3 * float(r['path_error_m_median']), '.3f')} |")
    lines += ["", "Mean makespan below single-arm CPW-IK, averaged over the assemblies (published in brackets):", ""]
    for variant, algs in reductions(rows).items():
        parts = [f"{LABELS.get(a, a)} {v:.1f} %" + (f" [{PUBLISHED_REDUCTION_PCT['makespan_mean'][a]:.1f} %]"
                                                     if a in PUBLISHED_REDUCTION_PCT.get("makespan_mean", {}) else "")
                 for a, v in sorted(algs.items(), key=lambda kv: ALGORITHMS.index(kv[0]))]
        lines.append(f"- {variant}: " + (", ".join(parts) or "no assembly with single-arm CPW-IK and another"))
    lines += ["", "Why trials failed (counts), and the bodies of the collisions (the three most frequent pairs):", "",
              "| variant | assembly | algorithm | failures | collisions by pair |", "|---|---|---|---|---|"]
    for r in rows:
        fails = ", ".join(f"{k} {n}" for k, n in (r.get("failures") or {}).items()) or "-"
        pairs = ", ".join(f"{k.replace('|', ' / ')} {n}" for k, n in list((r.get("collision_pairs") or {}).items())[:3])
        lines.append(f"| {r['variant']} | {r['assembly']} | {LABELS.get(r['algorithm'], r['algorithm'])} | {fails} | "
                     f"{pairs or '-'} |")
    return "\n".join(lines) + "\n"


def write_sweep_report(out_dir: str | Path, records: Sequence[Mapping[str, Any]],
                       meta: Mapping[str, Any] | None = None) -> dict[str, Path]:
    """``results.json``, ``table.md`` and the plots under ``out_dir`` (each written atomically)."""
    out = Path(out_dir)
    rows = pooled_rows(records)
    files = {"json": out / "results.json", "markdown": out / "table.md"}
    payload = {"meta": dict(meta or {}), "rows": rows, "reductions_pct": reductions(rows), "cells": list(records)}
    atomic_write_bytes(files["json"], json.dumps(to_jsonable(payload), indent=1).encode())
    atomic_write_bytes(files["markdown"], markdown_table(rows).encode())
    files.update(_plots(out, records, rows))
    return files


def _plots(out: Path, records: Sequence[Mapping[str, Any]], rows: Sequence[Mapping[str, Any]]) -> dict[str, Path]:
    """Box plots of makespan and path error per assembly (algorithms side by side) and success rates
    with their 95 % intervals beside the published ones."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return {}
    import io

    written: dict[str, Path] = {}

    def save(fig: Any, name: str) -> None:
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        plt.close(fig)
        atomic_write_bytes(out / f"{name}.png", buf.getvalue())
        written[name] = out / f"{name}.png"

    keys = list(dict.fromkeys((r["variant"], r["assembly"]) for r in rows))
    for metric, scale, label in (("makespan_deg", 1.0, "makespan (deg)"), ("path_error_m", 1e3, "path error (mm)")):
        fig, axes = plt.subplots(1, len(keys), figsize=(max(4.0, 3.2 * len(keys)), 3.6), squeeze=False)
        for ax, (variant, assembly) in zip(axes[0], keys, strict=True):
            data, labels = [], []
            for alg in ALGORITHMS:
                vals = [scale * v for r in records if r.get("variant", "default") == variant
                        and r["assembly"] == assembly and r["algorithm"] == alg
                        for v in _finite((r.get("values") or {}).get(metric))]
                if vals:
                    data.append(vals)
                    labels.append(LABELS.get(alg, alg))
            if data:
                ax.boxplot(data)
                ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=6, rotation=20)
            ax.set_title(f"{assembly} ({variant})", fontsize=8)
            ax.set_ylabel(label, fontsize=8)
        fig.tight_layout()
        save(fig, "makespan_box" if metric == "makespan_deg" else "path_error_box")
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(rows)), 3.8))
    xs = list(range(len(rows)))
    rates = [float(r["success_rate"]) for r in rows]
    lo = [max(0.0, rate - float(r["success_rate_ci95"][0])) for rate, r in zip(rates, rows, strict=True)]
    hi = [max(0.0, float(r["success_rate_ci95"][1]) - rate) for rate, r in zip(rates, rows, strict=True)]
    ax.errorbar(xs, rates, yerr=[lo, hi], fmt="o", capsize=3, label="ours (95 % CI)")
    pub = [(x, float(r["published_success_rate"])) for x, r in zip(xs, rows, strict=True)
           if r.get("published_success_rate") is not None]
    if pub:
        ax.scatter([p[0] for p in pub], [p[1] for p in pub], marker="x", color="k", label="published")
    ax.set_xticks(xs, [f"{r['assembly']}\n{LABELS.get(r['algorithm'], r['algorithm'])}\n{r['variant']}" for r in rows],
                  fontsize=5)
    ax.set_ylabel("success rate (valid / trials)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save(fig, "success_rate")
    return written


def print_progress(done: int, total: int, cell: Cell, record: Mapping[str, Any]) -> None:
    """One line per finished cell on stderr."""
    print(f"[sweep] {done}/{total} {cell.assembly} {cell.algorithm} seed {cell.seed} {cell.variant}: "
          f"{record.get('valid')} valid of {record.get('trials')} trials in {float(record.get('seconds') or 0):.1f} s",
          file=sys.stderr, flush=True)
