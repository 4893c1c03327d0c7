"""``twinfit plan-free DIR``: tight free-flying path of a two-part assembly.

DIR holds ``0.obj`` (static part), ``1.obj`` (moving part) and ``properties.json`` as in the
tight-assemblies dataset (without it, the meshes are taken as placed assembled and the goal is
:func:`~twinfit_core.freeflying.assembly.default_goal`, said in a warning); the word ``builtin`` selects the project's built-in assembly. Other
inputs: ``--static FILE --moving FILE --assembled-pose X Y Z A B C --goal-pose X Y Z A B C``
(``--static-pose`` and ``--assembled-pose`` default to identity, ``--goal-pose`` to the default goal; poses in the dataset form ``R = Rx(c) Ry(b) Rz(a)``).
``--scale`` multiplies the meshes and pose translations (e.g. dataset units -> metres); every
length printed is in the scaled units (the built-in assembly is in metres and takes no scale).

The path runs from the assembled pose to the goal (disassembly; the assembly motion is its
reverse) and is post-processed and checked exactly (coal) before it is reported.
Progress goes to stderr. ``--out PATH`` writes the path (``.csv``, ``.npz`` or ``.json``, see
``twinfit_core.freeflying.paths``) atomically, only when a path was found, unless
``--keep-partial`` asks for the partial best path too (then written with ``success: false``
metadata where the format has metadata). Exit 0 when found, 1 when not found within the
budget (a one-line reason on stderr), 2 on bad input.

``--time-budget`` covers the whole run, from the process's start (from the call when another
program runs the command, ``cli.main([...])``): the interpreter's start-up and imports, loading the meshes, building (or loading) the distance fields, the search,
post-processing, the exact check and writing the path. A field build stops at the deadline
(nothing is cached; the run fails with that reason). The search gets what is left less a quarter
of it (``PlannerConfig.postprocess_share``), which post-processing and the exact check get at
least; post-processing is anytime and stops at the deadline with the last path it checked in
full, or the search's path marked unchecked (``exact_check``: ``unchecked``, not a success) when
the deadline came before any check was complete. Past the deadline only the step under way runs
to its end (``RUNS_TO_ITS_END``), then the interpreter's exit (about half a second, after the
report). ``--json``'s ``budget`` gives each stage's seconds (``stages``, adding up to
``total_s``), the seconds each ran past the deadline (``outside_budget``, ``ran_outside``) and the
stages cut short. Progress lines (stage, time used of the budget, the stage's own numbers) go to
stderr every few seconds, and at once when a stage starts; ``--quiet`` silences them. The
parts' warnings (an open mesh) go to stderr and into ``warnings``.
Mesh limits (file size, counts, the distance fields' build memory estimated from their grid)
refuse a part before the work they bound: ``--max-mesh-file-mb``, ``--max-mesh-vertices``,
``--max-mesh-faces``, ``--max-field-mb``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.commands._output import dumps
from twinfit_core.commands._types import check_seconds, check_seed
from twinfit_core.errors import InputError
from twinfit_core.exact_depth import DEFAULT_EXACT_DEPTH, EXACT_DEPTHS
from twinfit_core.progress import StageProgress


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from twinfit_core.freeflying.auto import ALGORITHMS

    parser.add_argument("dir", nargs="?", default=None,
                        help="assembly folder (0.obj, 1.obj and, optionally, properties.json) or 'builtin'")
    parser.add_argument("--static", default=None, help="mesh of the static part (instead of DIR)")
    parser.add_argument("--moving", default=None, help="mesh of the moving part (instead of DIR)")
    parser.add_argument("--static-pose", nargs=6, type=float, default=None, metavar="V",
                        help="static part pose x y z a b c (default: identity)")
    parser.add_argument("--assembled-pose", nargs=6, type=float, default=None, metavar="V",
                        help="moving part's assembled pose x y z a b c (default: identity, the meshes placed "
                             "as assembled)")
    parser.add_argument("--goal-pose", nargs=6, type=float, default=None, metavar="V",
                        help="moving part's disassembled goal pose x y z a b c (default: moved away from the "
                             "static part until their bounding spheres are apart)")
    parser.add_argument("--scale", type=float, default=None,
                        help="unit factor for meshes and poses (default 1; builtin: its own units)")
    parser.add_argument("--seed", type=int, default=0, help="random seed, an integer >= 0 (default 0)")
    parser.add_argument("--time-budget", type=float, default=60.0,
                        help="budget in s of the whole run from the process's start: start-up, loading, distance "
                             "fields, search, post-processing, the exact check and writing (default 60; the search "
                             "leaves a quarter of what is left for post-processing, which keeps the last path it "
                             "checked in full; a path the budget left unchecked is reported so)")
    parser.add_argument("--max-iterations", type=int, default=None, metavar="N",
                        help="also stop the search after N iterations (each worker's, with --workers): unlike "
                             "a time budget, the same result on any machine (default: time budget only)")
    parser.add_argument("--step", type=float, default=None,
                        help="slide step eta (default 0.005 x the engine's scale)")
    parser.add_argument("--algorithm", choices=ALGORITHMS, default="auto",
                        help="search: auto (default: threading where a part is a wire, then connect or "
                             "sliding by the assembled clearance), threading, connect or sliding")
    parser.add_argument("--workers", type=int, default=1,
                        help="searches with different seeds at once, one process (core) each; of the paths that pass "
                             "the exact check, the one found in the fewest iterations wins and the output "
                             "names its seed (default 1)")
    parser.add_argument("--depth", choices=EXACT_DEPTHS, default=DEFAULT_EXACT_DEPTH,
                        help="how the exact check measures a colliding pose's depth: points (default: exact "
                             "point-mesh distances at the dense samples) or field (the distance fields at the "
                             "same samples: faster post-processing, but only accurate to about their "
                             "resolution, which can exceed the tolerance)")
    parser.add_argument("--out", default=None, help="write the path here (.csv, .npz or .json)")
    parser.add_argument("--keep-partial", action="store_true",
                        help="with --out, also write the partial best path when none is found")
    parser.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr (warnings still)")
    from twinfit_core.freeflying.geometry.meshes import DEFAULT_MESH_LIMITS as lim

    parser.add_argument("--max-mesh-file-mb", type=float, default=None, metavar="MB",
                        help=f"largest mesh file read (default {lim.max_file_bytes / 2**20:g})")
    parser.add_argument("--max-mesh-vertices", type=int, default=None, metavar="N",
                        help=f"most vertices of a part (default {lim.max_vertices})")
    parser.add_argument("--max-mesh-faces", type=int, default=None, metavar="N",
                        help=f"most triangles of a part (default {lim.max_faces})")
    parser.add_argument("--max-field-mb", type=float, default=None, metavar="MB",
                        help="most memory one part's distance field may take to build, estimated from its grid "
                             f"before anything is allocated (default {lim.max_field_bytes / 2**20:g})")


def mesh_limits(args: argparse.Namespace) -> Any:
    """The :class:`~twinfit_core.freeflying.geometry.meshes.MeshLimits` of the ``--max-*`` options."""
    from twinfit_core.freeflying.geometry.meshes import MeshLimits

    return MeshLimits.from_mapping({"max_file_mb": args.max_mesh_file_mb, "max_vertices": args.max_mesh_vertices,
                                    "max_faces": args.max_mesh_faces, "max_field_mb": args.max_field_mb},
                                   "options --max-*")


def load_problem(args: argparse.Namespace) -> Any:
    """The :class:`~twinfit_core.freeflying.assembly.Assembly` the arguments describe."""
    from dataclasses import replace

    from twinfit_core.freeflying import assembly as asm

    limits = mesh_limits(args)
    scale = args.scale
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise InputError(f"--scale must be a positive number, got {scale}")
    if args.static or args.moving:
        if args.dir is not None:
            raise InputError("give either DIR or --static/--moving, not both")
        if not (args.static and args.moving):
            raise InputError("--static and --moving go together")
        from twinfit_core.freeflying.geometry.meshes import load_part

        s = 1.0 if scale is None else float(scale)
        poses = []
        for name, value in (("static", args.static_pose), ("assembled", args.assembled_pose),
                            ("goal", args.goal_pose)):
            v = np.asarray([0.0] * 6 if value is None else value, dtype=float)
            if not np.all(np.isfinite(v)):
                raise InputError(f"--{name}-pose must be six finite numbers")
            v[:3] *= s
            poses.append(se3.from_xyz_euler_zyx(v))
        static, moving = load_part(args.static, s, limits=limits), load_part(args.moving, s, limits=limits)
        metadata = {}
        if args.goal_pose is None:
            poses[2] = asm.default_goal(static, moving, poses[0], poses[1])
            metadata["assumed"] = (f"no --goal-pose: the goal is the assembled pose moved "
                                   f"{float(np.linalg.norm(poses[2][:3, 3] - poses[1][:3, 3])):.4g} away from "
                                   f"the static part")
        if args.assembled_pose is None:
            metadata["assumed"] = ("no --assembled-pose: the parts are taken as assembled where their meshes are"
                                   + (f"; {metadata['assumed']}" if "assumed" in metadata else ""))
        return asm.Assembly(name=Path(args.moving).stem, static=static, moving=moving, static_pose=poses[0],
                            assembled_pose=poses[1], goal_pose=poses[2], scale=s, metadata=metadata)
    if args.dir is None:
        raise InputError("give an assembly folder (0.obj, 1.obj, properties.json), 'builtin', "
                         "or --static/--moving with poses")
    if args.dir == "builtin":
        if scale is not None:
            raise InputError("the built-in assembly is made in metres; --scale does not apply to it")
        from twinfit_core.freeflying.builtin_assembly import builtin_assembly

        built = builtin_assembly()
        return replace(built, static=replace(built.static, limits=limits), moving=replace(built.moving, limits=limits))
    folder = Path(args.dir)
    if not folder.is_dir():
        raise InputError(f"assembly folder {folder} does not exist (or say 'builtin')")
    missing = [n for n in ("0.obj", "1.obj") if not (folder / n).is_file()]
    if missing:
        raise InputError(f"assembly folder {folder} lacks {', '.join(missing)}")
    return asm.load_dataset_assembly(folder, scale=scale, limits=limits)


def relative_problem(assembly: Any) -> tuple[np.ndarray, np.ndarray]:
    """Assembled and goal poses of the moving part relative to the static part."""
    return assembly.q_start, assembly.q_goal


def summary(result: Any, assembly: Any, seconds: float) -> dict[str, Any]:
    st = result.stats
    return {
        "assembly": getattr(assembly, "name", ""),
        "success": bool(result.success),
        "message": result.message,
        "seconds": seconds,
        "planning_s": result.planning_s,
        "iterations": result.iterations,
        "tree_size": result.tree_size,
        "poses": int(result.path.shape[0]),
        "start_penetration": st.get("start_penetration"),
        "max_penetration_before": st.get("max_penetration_before"),
        "max_penetration": st.get("max_penetration"),
        "allowed_penetration": st.get("allowed_penetration"),
        "min_clearance": st.get("min_clearance"),
        "path_length_translation": st.get("path_length_translation"),
        "path_length_rotation": st.get("path_length_rotation"),
        "max_step_translation": st.get("max_step_translation"),
        "max_step_rotation": st.get("max_step_rotation"),
        "exact_check_s": st.get("exact_check_s"),
        "best_distance_to_goal": result.best_distance_to_goal,
        "engine_build_s": st.get("engine_build_s"),
        "workers": st.get("workers", 1),
        "linked_loops": st.get("linked_loops"),  # why a search failed: the parts are linked wire loops
    }


BUDGET_COVERS = ("the process's start-up (interpreter and imports), loading the meshes, the distance fields, the "
                 "search, post-processing, the exact check and writing the result")
RUNS_TO_ITS_END = ("the step under way at the deadline: start-up, loading the meshes (bounded by the --max-mesh-* "
                   "limits), one step of a distance field's build or of the exact check's setup (a kd-tree of "
                   "surface samples, the band's dilation or a block of exact distances: up to a few seconds on "
                   "parts of 100k faces), one search iteration, one post-processing step or exact-check call "
                   "(about 0.5 s), writing the path; then the interpreter's exit, after the report (about half "
                   "a second)")
SEARCH_STAGES = ("search", "waiting for workers")


def run(args: argparse.Namespace) -> int:
    from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying
    from twinfit_core.freeflying.budget import OutOfTime, RunClock, process_age_s
    from twinfit_core.freeflying.geometry.engine import TightFitEngine

    check_seed(args.seed)
    check_seconds(args.time_budget, "--time-budget")
    if args.workers < 1:
        raise InputError(f"--workers must be at least 1, got {args.workers}")
    if args.max_iterations is not None and args.max_iterations < 1:
        raise InputError(f"--max-iterations must be at least 1, got {args.max_iterations}")
    if args.step is not None and not (np.isfinite(args.step) and args.step > 0):
        raise InputError(f"--step must be a positive finite number, got {args.step}")
    if args.out is not None:
        suffix = Path(args.out).suffix.lower()
        if suffix not in (".csv", ".npz", ".json"):
            raise InputError(f"--out must end in .csv, .npz or .json, got {args.out}")
        if not Path(args.out).parent.exists() and str(Path(args.out).parent) not in ("", "."):
            raise InputError(f"folder of --out {args.out} does not exist")
    # the budget counts from the process's start (its start-up and imports are part of the run)
    # when this process is the command; from here when it runs inside another program (main([...]))
    age = process_age_s() if sys.argv[1:2] == ["plan-free"] else None
    clock = RunClock(args.time_budget, started_ago=age or 0.0,
                     origin="process start" if age is not None else "command start")
    progress = None
    if not args.quiet:
        progress = StageProgress("plan-free", clock.elapsed, args.time_budget, stage=lambda: clock.stage_name)
        clock.on_stage = lambda name, c: progress.stage_started(name, c.left())
    log = None if progress is None else progress.log

    clock.enter("loading meshes")
    assembly = load_problem(args)
    warnings = [*assembly.static.report.warnings, *assembly.moving.report.warnings]
    if assembly.metadata.get("assumed"):
        warnings.append(str(assembly.metadata["assumed"]))
    for w in warnings:  # even with --quiet: they qualify the result
        print(f"twinfit plan-free: warning: {w}", file=sys.stderr, flush=True)
    if log is not None:
        log(f"{getattr(assembly, 'name', '')}: {len(assembly.static.faces)} + {len(assembly.moving.faces)} faces")
    q_start, q_goal = relative_problem(assembly)
    clock.enter("distance fields")
    built = time.perf_counter()
    try:
        engine = TightFitEngine(assembly.static, assembly.moving, exact_depth=args.depth, log=log,
                                should_stop=clock.deadline.passed)
    except OutOfTime as exc:
        return _out_of_time(args, assembly, q_start, clock, str(exc), warnings, ["distance fields"])
    if args.depth == "points":  # what the exact check by points needs (else its first call builds it)
        clock.enter("exact-check setup")
        if log is not None:
            log("building the exact point-mesh distances of both parts (for the exact check by points)")
        try:
            took = engine.prepare_exact(should_stop=clock.deadline.passed)
        except OutOfTime as exc:
            return _out_of_time(args, assembly, q_start, clock, str(exc), warnings, ["exact-check setup"])
        if log is not None:
            log(f"exact point-mesh distances of both parts ready in {took:.2f} s")
    if log is not None:
        log(f"{getattr(assembly, 'name', '')}: engine ready, scale {float(engine.scale):.4g}; "
            f"{max(0.0, clock.left()):.1f} s of the budget left for the search and post-processing")
    left = clock.left()
    if left <= 0:
        return _out_of_time(args, assembly, q_start, clock,
                            f"start-up, loading and the engine took {clock.elapsed():.1f} s", warnings)
    config = PlannerConfig(seed=args.seed, time_budget_s=left, step=args.step, algorithm=args.algorithm,
                           workers=args.workers, max_iterations=args.max_iterations)
    build_s = time.perf_counter() - built  # the fields, and the exact check's setup
    result = plan_free_flying(engine, q_start, q_goal, config, progress=progress, clock=clock)
    result.stats["engine_build_s"] = build_s
    return _report(args, result, assembly, clock, warnings)


def _out_of_time(args: argparse.Namespace, assembly: Any, q_start: np.ndarray, clock: Any, why: str,
                 warnings: list[str], cut: list[str] | None = None) -> int:
    """The outcome of a run whose budget ended before the search could start."""
    from twinfit_core.freeflying.auto import FreeFlyingResult

    result = FreeFlyingResult(False, f"no path found within the budget of {args.time_budget:g} s: {why}",
                              q_start[None], 0, 1, 0.0, float("nan"),
                              {"budget_cut": [*(cut or []), "search", "post-processing"]})
    return _report(args, result, assembly, clock, warnings)


def budget_report(args: argparse.Namespace, result: Any, clock: Any) -> dict[str, Any]:
    """The ``budget`` of the output: the clock's seconds per stage (they add up to ``total_s``),
    the seconds each stage ran past the deadline (``outside_budget``, ``ran_outside``), what the
    budget covers and what runs to its end at the deadline, and the stages it cut short."""
    rep = clock.report()
    stages = rep["stages"]
    return {
        "time_budget_s": args.time_budget, "counted_from": clock.origin,
        "covers": BUDGET_COVERS, "runs_to_its_end": RUNS_TO_ITS_END,
        "stages": stages, "outside_budget": rep["outside_budget"], "ran_outside": list(rep["outside_budget"]),
        "loading_s": sum(stages.get(k, 0.0) for k in ("loading meshes", "distance fields", "exact-check setup")),
        "search_s": sum(stages.get(k, 0.0) for k in SEARCH_STAGES),
        "postprocess_s": stages.get("post-processing", 0.0) + stages.get("exact check", 0.0),
        "total_s": rep["total_s"], "over_s": rep["over_s"],
        "cut_short": list(dict.fromkeys(result.stats.get("budget_cut", []))),
    }


def _report(args: argparse.Namespace, result: Any, assembly: Any, clock: Any, warnings: list[str]) -> int:
    """Prints (and with ``--out`` writes) the outcome; the exit code."""
    clock.enter("writing the result")
    out = summary(result, assembly, clock.elapsed())
    out["depth_measure"] = args.depth
    out["seed"] = int(result.stats.get("worker_seed", args.seed))  # the seed of the path given (see --workers)
    out["exact_check"] = result.stats.get("exact_check")  # passed, failed, unchecked (None: no path to check)
    out["warnings"] = warnings
    out["budget"] = budget_report(args, result, clock)
    if args.out is not None and (result.success or args.keep_partial):
        from twinfit_core.freeflying.paths import write_path

        write_path(args.out, result.path, metadata={k: v for k, v in out.items() if k != "message"})
        out["out"] = str(args.out)
    out["budget"] = budget_report(args, result, clock)  # writing included
    out["seconds"] = out["budget"]["total_s"]
    if args.json:
        print(dumps(out))
    else:
        _print_summary(out)
    if not result.success:
        print(f"twinfit plan-free: {result.message}", file=sys.stderr)
        return 1
    return 0


def _print_summary(out: dict[str, Any]) -> None:
    def f(key: str, fmt: str = ".4g") -> str:
        v = out.get(key)
        return "n/a" if v is None else format(v, fmt)

    state = "path found" if out["success"] else "NOT FOUND"
    print(f"{out['assembly']}: {state} - {out['message']}")
    print(f"  planning {f('planning_s', '.2f')} s ({out['iterations']} iterations, tree {out['tree_size']}), "
          f"total {f('seconds', '.2f')} s")
    if out["success"]:
        rot = out.get("path_length_rotation")
        rot_deg = "n/a" if rot is None else f"{np.degrees(rot):.1f} deg"
        print(f"  {out['poses']} poses, length {f('path_length_translation')} (translation), {rot_deg}")
        print(f"  penetration: start {f('start_penetration')}, before post-processing "
              f"{f('max_penetration_before')}, final max {f('max_penetration')} "
              f"(allowed {f('allowed_penetration')}); min clearance {f('min_clearance')}")
        print(f"  exact checks {f('exact_check_s', '.2f')} s")
    else:
        print(f"  best distance to goal {f('best_distance_to_goal')}")
    if out.get("exact_check") == "unchecked":
        print("  exact check: NOT DONE (the budget ended first): the path is unchecked")
    budget = out.get("budget") or {}
    if budget:
        cut = ", ".join(budget["cut_short"]) or "nothing"
        print(f"  budget {budget['time_budget_s']:g} s from the {budget['counted_from']}: used "
              f"{budget['total_s']:.1f} s, cut short: {cut}")
        print("  stages: " + ", ".join(f"{k} {v:.2f} s" for k, v in budget["stages"].items()))
        outside = budget["outside_budget"]
        print("  ran outside the budget: " + (", ".join(f"{k} {v:.2f} s" for k, v in outside.items()) or "nothing"))
    if out.get("out"):
        print(f"  written to {out['out']}")
