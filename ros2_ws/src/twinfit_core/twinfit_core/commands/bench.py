"""``twinfit bench NAME``: run a benchmark, print its table, save its JSON.

A benchmark is a module ``twinfit_core.bench.<name>`` with
``add_arguments(parser)`` (optional) and ``run(args) -> dict`` returning
``{"summary": {...}, "rows": [{...}, ...], "columns": [...] (optional)}``.
``all`` runs every benchmark that exists.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time
from pathlib import Path

from twinfit_core.commands._output import dumps, format_table
from twinfit_core.errors import InputError
from twinfit_core.exact_depth import EXACT_DEPTHS
from twinfit_core.fileio import atomic_write_text, to_jsonable

BENCHMARKS = ("kinematics", "freeflying", "pathwise", "execution")


def _load(name: str):
    try:
        return importlib.import_module(f"twinfit_core.bench.{name}")
    except ModuleNotFoundError as exc:
        if exc.name == f"twinfit_core.bench.{name}":
            return None
        raise


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", choices=(*BENCHMARKS, "all"), help="which benchmark")
    parser.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    parser.add_argument("--out", default=os.environ.get("TWINFIT_BENCH_DIR", "bench/results"),
                        help="directory for <name>.json (default: bench/results)")
    parser.add_argument("--quick", action="store_true", help="smaller problem sizes (smoke runs)")
    parser.add_argument("--seeds", type=int, default=None, help="number of seeds where relevant")
    parser.add_argument("--workers", type=int, default=None,
                        help="processes per plan where relevant (freeflying: parallel seeds, default 1)")
    parser.add_argument("--max-iterations", type=int, default=None, metavar="N",
                        help="freeflying: also stop each search after N iterations (plan-free --max-iterations)")
    parser.add_argument("--depth", choices=EXACT_DEPTHS, default=None,
                        help="freeflying: how the plans' exact check measures depth (plan-free --depth; default points)")
    parser.add_argument("--assemblies", type=lambda v: [a for a in v.split(",") if a], default=None,
                        help="comma-separated assembly names where relevant (e.g. builtin,16505)")
    parser.add_argument("--suite", choices=("shared", "generated"), default="shared",
                        help="freeflying: the built-in and dataset assemblies (default) or the generated suite "
                             "with them")
    parser.add_argument("--families", type=lambda v: [a for a in v.split(",") if a], default=None,
                        help="freeflying --suite generated: comma-separated families (e.g. peg,screw)")
    parser.add_argument("--max-faces", type=int, default=None, metavar="N",
                        help="freeflying --suite generated: only instances of at most N target faces")
    parser.add_argument("--max-instances", type=int, default=None, metavar="N",
                        help="freeflying --suite generated: the first N generated instances (spread over the families)")


def run(args: argparse.Namespace) -> int:
    from twinfit_core.commands._types import check_count

    check_count(args.seeds, "--seeds")
    check_count(args.workers, "--workers")
    check_count(args.max_iterations, "--max-iterations")
    check_count(getattr(args, "max_instances", None), "--max-instances")
    check_count(getattr(args, "max_faces", None), "--max-faces")
    names = BENCHMARKS if args.name == "all" else (args.name,)
    results = {}
    for name in names:
        module = _load(name)
        if module is None:
            if args.name != "all":
                raise InputError(f"benchmark '{name}' is not available in this build")
            continue
        t0 = time.perf_counter()
        result = dict(module.run(args))
        result.setdefault("name", name)
        result["wall_s"] = time.perf_counter() - t0
        result["machine"] = {"python": platform.python_version(), "cpus": os.cpu_count(),
                             "platform": platform.platform()}
        result["finished_unix"] = time.time()
        results[name] = result
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / f"{name}.json", json.dumps(to_jsonable(result), indent=2))
        if not args.json:
            print(f"\n== bench {name} ({result['wall_s']:.1f} s) -> {out / (name + '.json')}")
            if result.get("rows"):
                print(format_table(result["rows"], result.get("columns")))
            for title, table in result.get("tables", {}).items():
                print(f"\n{title}:\n{format_table(table)}")
            for key, value in result.get("summary", {}).items():
                print(f"  {key}: {value:.6g}" if isinstance(value, float) else f"  {key}: {value}")
    if args.json:
        only = results[names[0]] if len(names) == 1 and names[0] in results else results
        payload = dict(only.get("summary", {}), **{k: v for k, v in only.items() if k != "summary"}) \
            if len(names) == 1 else only
        print(dumps(payload))
    sys.stdout.flush()
    return 0
