"""Tables and plots of experiment records (:mod:`twinfit_core.experiment`).

An output directory accumulates runs: ``runs.json`` holds the latest record per (assembly,
algorithm, collisions, cell, collision model) (:func:`run_key`; a record without a cell is the
default cell's, with the full collision model); every update rewrites, atomically, ``results.json`` (all records), ``results.csv``
(one row per record), ``table.md`` (ours beside the published numbers, and the reductions against
single-arm CPW-IK measured in the same directory) and, when matplotlib is installed, the plots
``makespan_box.png``, ``success_rate.png`` and ``path_error_box.png``. The published numbers are
those of the package data file (:func:`twinfit_core.experiment.load_paper_results`).

Beside each success rate (valid / trials, with its 95 % interval) the table gives the executable
count and rate (executable / checked valid placements, 95 % Wilson interval, and how many were not
checked), and under the table the refusal reasons, with counts, of the runs where none is executable.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from twinfit_core.algorithms import ALGORITHMS, LABELS, TWO_ARM_ALGORITHMS
from twinfit_core.cell.choice import record_or_default
from twinfit_core.experiment import (
    PUBLISHED_ASSEMBLIES,
    PUBLISHED_REDUCTION_PCT,
    PUBLISHED_SUCCESS_RATE,
    REFERENCE_CODE,
)
from twinfit_core.fileio import atomic_write_bytes as _atomic_write
from twinfit_core.fileio import to_jsonable

CSV_COLUMNS = ("assembly", "algorithm", "collisions", "cell", "collision_model", "objective", "waypoints", "workers", "trials", "valid", "success_rate",
               "success_rate_ci95_low", "success_rate_ci95_high", "executable", "checked", "not_checked",
               "executable_rate", "executable_rate_ci95_low", "executable_rate_ci95_high", "check_s_mean",
               "budget_s", "wall_s",
               "published_success_rate", "seconds", "seconds_per_valid", "trials_per_s",
               "makespan_deg_best", "makespan_deg_median", "makespan_deg_mean", "path_error_m_best",
               "path_error_m_median", "path_error_m_mean", "stopped_reason")


def load_runs(out_dir: str | Path) -> list[dict[str, Any]]:
    f = Path(out_dir) / "runs.json"
    if not f.is_file():
        return []
    try:
        runs = json.loads(f.read_text())
    except (OSError, ValueError):
        return []  # a damaged accumulation file: start over (each run is written again below)
    return [r for r in runs if isinstance(r, dict) and "assembly" in r and "algorithm" in r]


def update_runs(out_dir: str | Path, record: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Add ``record`` (replacing the previous one of its :func:`run_key`) and rewrite all outputs."""
    return update_report(out_dir, record)[0]


def update_report(out_dir: str | Path, record: Mapping[str, Any]) -> tuple[list[dict[str, Any]], dict[str, Path]]:
    """:func:`update_runs`, also returning the files written (:func:`write_report`)."""
    runs = [r for r in load_runs(out_dir) if run_key(r) != run_key(record)]
    runs.append(dict(to_jsonable(record)))
    runs.sort(key=lambda r: (not r.get("collisions", True), *_cell_of(r), str(r["assembly"]),
                             _alg_index(r["algorithm"])))
    return runs, write_report(out_dir, runs)


def _cell_of(r: Mapping[str, Any]) -> tuple[str, str]:
    """``(cell name, collision model)`` of a record; ``("default", "full")`` for one without a cell."""
    cell = record_or_default(r.get("cell"))
    return str(cell.get("name", "default")), str(cell.get("collision_model", "full"))


def run_key(r: Mapping[str, Any]) -> tuple[str, str, bool, str, str]:
    """Runs are kept per assembly, algorithm, collision checks (on / kinematics only), cell and
    collision model: records of two cells or collision models never replace each other."""
    return (str(r["assembly"]), str(r["algorithm"]), bool(r.get("collisions", True)), *_cell_of(r))


def _alg_index(a: str) -> int:
    return ALGORITHMS.index(a) if a in ALGORITHMS else len(ALGORITHMS)


def write_report(out_dir: str | Path, runs: Sequence[Mapping[str, Any]]) -> dict[str, Path]:
    out = Path(out_dir)
    files = {"runs": out / "runs.json", "json": out / "results.json", "csv": out / "results.csv",
             "markdown": out / "table.md"}
    payload = json.dumps(to_jsonable(list(runs)), indent=1).encode()
    _atomic_write(files["runs"], payload)
    summary = {"runs": list(runs), "reductions": reductions(runs), "published": {
        "success_rate": PUBLISHED_SUCCESS_RATE, "reduction_pct": PUBLISHED_REDUCTION_PCT,
        "reference_code": {f"{a}/{b}": v for (a, b), v in REFERENCE_CODE.items()}}}
    _atomic_write(files["json"], json.dumps(to_jsonable(summary), indent=1).encode())
    _atomic_write(files["csv"], to_csv(runs).encode())
    _atomic_write(files["markdown"], markdown_table(runs).encode())
    files.update(plots(out, runs))
    return files


def _cell_label(r: Mapping[str, Any]) -> str:
    """``cell / collision model`` of a record, for the tables."""
    name, model = _cell_of(r)
    return f"{name} / {model}"


def _flat(r: Mapping[str, Any]) -> dict[str, Any]:
    row = {k: r.get(k) for k in CSV_COLUMNS}
    row["cell"], row["collision_model"] = _cell_of(r)
    for m in ("makespan_deg", "path_error_m"):
        for s in ("best", "median", "mean"):
            row[f"{m}_{s}"] = (r.get(m) or {}).get(s)
    for key in ("success_rate", "executable_rate"):
        ci = r.get(f"{key}_ci95") or [None, None]
        row[f"{key}_ci95_low"], row[f"{key}_ci95_high"] = ci[0], ci[1]
    row["check_s_mean"] = (r.get("check_s") or {}).get("mean")
    return row


def to_csv(runs: Sequence[Mapping[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(CSV_COLUMNS))
    w.writeheader()
    for r in runs:
        w.writerow({k: ("" if v is None else v) for k, v in _flat(r).items()})
    return buf.getvalue()


def _get(runs: Sequence[Mapping[str, Any]], assembly: str, algorithm: str, collisions: bool = True,
         cell: tuple[str, str] | None = None) -> Mapping[str, Any] | None:
    """The run of ``assembly`` and ``algorithm`` with those collision checks (and, given, that
    ``(cell, collision model)``: :func:`_cell_of`), the first one if several."""
    for r in runs:
        if r["assembly"] == assembly and r["algorithm"] == algorithm and bool(r.get("collisions", True)) == collisions \
                and (cell is None or _cell_of(r) == cell):
            return r
    return None


def _num(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f


def reductions(runs: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Per assembly and two-arm algorithm: % reduction of makespan (mean, best) and mean path error
    against the single-arm run of the same assembly (positive = better than single-arm)."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for single in (r for r in runs if r["algorithm"] == "single_cpw"):
        col = bool(single.get("collisions", True))
        cell = _cell_of(single)
        a = single["assembly"] if col else f"{single['assembly']} (kinematics only)"
        if cell != ("default", "full"):
            a += f" [{_cell_label(single)}]"
        for alg in TWO_ARM_ALGORITHMS:
            other = _get(runs, single["assembly"], alg, col, cell)
            if other is None:
                continue
            red = {}
            for key, metric, stat in (("makespan_mean", "makespan_deg", "mean"),
                                      ("makespan_best", "makespan_deg", "best"),
                                      ("path_error_mean", "path_error_m", "mean")):
                base = _num((single.get(metric) or {}).get(stat))
                val = _num((other.get(metric) or {}).get(stat))
                red[key] = 100.0 * (1.0 - val / base) if base > 0 and math.isfinite(val) else math.nan
            out.setdefault(a, {})[alg] = red
    return out


def _fmt(v: Any, spec: str = ".3g", pct: bool = False) -> str:
    f = _num(v)
    if not math.isfinite(f):
        return "–"
    return f"{100 * f:.1f}%" if pct else format(f, spec)


def _rate(rate: Any, ci: Any) -> str:
    """``12.3% [8.1, 17.0]`` (the interval in %), or the rate alone."""
    text = _fmt(rate, pct=True)
    if isinstance(ci, Sequence) and len(ci) == 2 and all(math.isfinite(_num(x)) for x in ci):
        text += f" [{100 * _num(ci[0]):.1f}, {100 * _num(ci[1]):.1f}]"
    return text


def executable_cell(r: Mapping[str, Any]) -> str:
    """``executable/checked = rate [interval]`` (and how many were not checked), or why there is none."""
    if r.get("executable") is None:
        if not r.get("collisions", True):
            return "not checked (kinematics)"
        return "not checked" + (" (nothing executable)" if r.get("not_executable", "").startswith("no plan of") else "")
    text = f"{r['executable']}/{r.get('checked', 0)}"
    if r.get("checked"):
        text += f" = {_rate(r.get('executable_rate'), r.get('executable_rate_ci95'))}"
    if r.get("not_checked"):
        text += f", {r['not_checked']} not checked"
    return text


def _cell_text(text: str) -> str:
    return str(text).replace("|", "/").replace("\n", " ")


def markdown_table(runs: Sequence[Mapping[str, Any]]) -> str:
    lines = ["# Placement-search experiments", "",
             "Ours: this code on this machine, in each row's cell and collision model (default / full: two UR5e "
             "with 2F-85 grippers; arms, grippers, parts, table). "
             "Published: the two-arm paper's success rates; reference code: the published code run here.", "",
             "Success: valid / trials [95 % interval]. Executable: placements the trajectory streamer would "
             "execute, of the checked valid ones [95 % Wilson interval]; check: mean seconds per placement; "
             "wall: the whole run against its budget.", "",
             "| assembly | algorithm | collisions | cell / collision model | waypoints | trials | valid | success | published | executable | "
             "check (s) | s / valid | trials/s | makespan best / median / mean (deg) | path error median (mm) | "
             "wall / budget (s) | stop |",
             "|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---|"]
    for r in runs:
        mk = r.get("makespan_deg") or {}
        pe = r.get("path_error_m") or {}
        lines.append(
            f"| {r['assembly']} | {LABELS.get(r['algorithm'], r['algorithm'])} | "
            f"{'full' if r.get('collisions', True) else 'none (kinematics)'} | {_cell_text(_cell_label(r))} | "
            f"{r.get('waypoints', '')} | "
            f"{r.get('trials')} | {r.get('valid')} | {_rate(r.get('success_rate'), r.get('success_rate_ci95'))} | "
            f"{_fmt(r.get('published_success_rate'), pct=True)} | {executable_cell(r)} | "
            f"{_fmt((r.get('check_s') or {}).get('mean'), '.2f')} | {_fmt(r.get('seconds_per_valid'))} | "
            f"{_fmt(r.get('trials_per_s'))} | {_fmt(mk.get('best'), '.1f')} / {_fmt(mk.get('median'), '.1f')} / "
            f"{_fmt(mk.get('mean'), '.1f')} | {_fmt(_num(pe.get('median')) * 1e3, '.3g')} | "
            f"{_fmt(r.get('wall_s'), '.1f')} / {_fmt(r.get('budget_s'), 'g')} | {r.get('stopped_reason', '')} |")
    refused = [r for r in runs if r.get("executable") == 0 and r.get("refusals")]
    if refused:
        lines += ["", "## Why none is executable (refusals of the checked valid placements)", "",
                  "| assembly | algorithm | refusals | reason (numbers as #) |", "|---|---|---:|---|"]
        for r in refused:
            for reason, n in r["refusals"].items():
                lines.append(f"| {r['assembly']} | {LABELS.get(r['algorithm'], r['algorithm'])} | {n} | "
                             f"{_cell_text(reason)} |")
    refs = [(r, REFERENCE_CODE[(r["assembly"], r["algorithm"])]) for r in runs
            if (r["assembly"], r["algorithm"]) in REFERENCE_CODE]
    if refs:
        lines += ["", "## Against the published reference code (run on this machine)", "",
                  "| assembly | algorithm | ref. success | ref. s / valid | ref. makespan best / median | "
                  "ours success | ours s / valid | ours makespan best / median | speed-up per valid |",
                  "|---|---|---:|---:|---|---:|---:|---|---:|"]
        for r, ref in refs:
            mk = r.get("makespan_deg") or {}
            spv = _num(r.get("seconds_per_valid"))
            speed = ref["seconds_per_valid"] / spv if spv > 0 else math.nan
            lines.append(
                f"| {r['assembly']} | {LABELS.get(r['algorithm'], r['algorithm'])} | "
                f"{_fmt(ref['success_rate'], pct=True)} | {ref['seconds_per_valid']:.1f} | "
                f"{ref['makespan_best_deg']:.1f} / {ref['makespan_median_deg']:.1f} | "
                f"{_fmt(r.get('success_rate'), pct=True)} | {_fmt(spv)} | {_fmt(mk.get('best'), '.1f')} / "
                f"{_fmt(mk.get('median'), '.1f')} | {_fmt(speed, '.3g')}x |")
    red = reductions(runs)
    lines += ["", "## Reductions against single-arm CPW-IK (same directory's runs; published average)", "",
              "| assembly | algorithm | makespan (mean sol.) | makespan (best sol.) | path error (mean) |",
              "|---|---|---:|---:|---:|"]
    for a, algs in red.items():
        for alg, v in algs.items():
            lines.append(f"| {a} | {LABELS[alg]} | {_fmt(v['makespan_mean'], '.1f')}% | "
                         f"{_fmt(v['makespan_best'], '.1f')}% | {_fmt(v['path_error_mean'], '.1f')}% |")
    for alg in TWO_ARM_ALGORITHMS:
        p = {k: PUBLISHED_REDUCTION_PCT[k].get(alg) for k in PUBLISHED_REDUCTION_PCT}
        if all(v is None for v in p.values()):  # not in the paper (the global split)
            continue
        lines.append(f"| published (avg. of {len(PUBLISHED_ASSEMBLIES)}) | {LABELS[alg]} | {_fmt(p['makespan_mean'], '.1f')}% | "
                     f"{_fmt(p['makespan_best'], '.1f')}% | {_fmt(p['path_error_mean'], '.1f')}% |")
    return "\n".join(lines) + "\n"


def plots(out: Path, runs: Sequence[Mapping[str, Any]]) -> dict[str, Path]:
    """Box plots of makespan and path error per assembly and algorithm, bars of success rates."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return {}
    written: dict[str, Path] = {}
    assemblies = list(dict.fromkeys(r["assembly"] for r in runs))
    for key, metric, scale, ylabel in (("makespan_box", "makespan_deg", 1.0, "makespan (deg)"),
                                       ("path_error_box", "path_error_m", 1e3, "path error (mm)")):
        data, labels = [], []
        for r in runs:
            vals = [v * scale for v in (r.get("values") or {}).get(metric, []) if v is not None and math.isfinite(v)]
            if vals:
                data.append(vals)
                labels.append(f"{r['assembly']}\n{LABELS.get(r['algorithm'], r['algorithm'])}")
        if not data:
            continue
        fig, ax = plt.subplots(figsize=(max(4.0, 1.3 * len(data)), 4.0))
        ax.boxplot(data)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
        ax.set_ylabel(ylabel)
        ax.set_title(f"{ylabel} of the valid placements")
        fig.tight_layout()
        written[key] = _save_fig(fig, out / f"{key}.png")
        plt.close(fig)
    if runs:
        fig, ax = plt.subplots(figsize=(max(4.0, 1.6 * len(assemblies)), 4.0))
        width = 0.13
        for j, alg in enumerate(ALGORITHMS):
            ours = [_num((_get(runs, a, alg) or _get(runs, a, alg, False) or {}).get("success_rate"))
                    for a in assemblies]
            pub = [_num(PUBLISHED_SUCCESS_RATE.get(alg, {}).get(a)) for a in assemblies]
            xs = [i + (2 * j - 2.5) * width for i in range(len(assemblies))]
            ax.bar(xs, ours, width, label=f"{LABELS[alg]} (ours)")
            ax.bar([x + width for x in xs], pub, width, label=f"{LABELS[alg]} (published)", alpha=0.45)
        ax.set_xticks(range(len(assemblies)), assemblies)
        ax.set_ylabel("success rate (valid / trials)")
        ax.legend(fontsize=6)
        fig.tight_layout()
        written["success_rate"] = _save_fig(fig, out / "success_rate.png")
        plt.close(fig)
    return written


def _save_fig(fig: Any, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    _atomic_write(path, buf.getvalue())
    return path
