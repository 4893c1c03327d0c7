"""``twinfit bench execution``: time parameterization of the built-in assembly's plan.

Plans the built-in assembly with ``gpw`` (``twinfit_core.pipeline.plan_assembly``), times the
assembly motion with the UR5e limits and reports the execution time against the constant-speed
bound and against the rest-to-rest bound (what the acceleration/jerk limits cost to start and
stop), the largest velocity/acceleration/jerk over their limits on the controller's quintic
spline (500 Hz + knots), and the moving part's deviation from the planned relative path (FK of
both arms on the sampled trajectory), and what stopping at every path point would take
(``stop_and_go_s``). ``--quick`` or a failing planner fall back to a synthetic dual-arm path (both
TCPs 0.1 m along their tool z by IK, 201 points) and say so in ``source``; a row for a long
synthetic path (10 rad, 2,000 points) shows the ratio where start/stop costs little.

Stops (``stop_*`` in the summary): at ``STOP_INSTANTS`` decision instants spread over the assembly
motion, the controlled stop of :func:`twinfit_core.execution.stop.stop_along_path` (lead 0.2 s)
against the straight ruckig deceleration from the same state (the fallback off the plan):
how far each leaves the planned motion (largest joint distance to the densely sampled plan,
``*_off_plan_rad``) and the parts' relative pose (``*_relative_deviation_m``, FK), the longest
stop, and how many stops of each kind.

Executability check (the table "executability check per valid placement", without ``--quick``):
seconds per check of the plan's joint path as the experiments check each valid placement
(:func:`executability_checks`).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from twinfit_core.cell.config import default_cell_config
from twinfit_core.execution.deviation import relative_deviation
from twinfit_core.execution.operation import tool_z_line
from twinfit_core.execution.path_timing import parameterize_path, rest_to_rest_bound
from twinfit_core.execution.stop import stop_along_path
from twinfit_core.execution.timing import check_limits, stop_trajectory, ur5e_limits
from twinfit_core.experiment import ExecutionCheckFactory
from twinfit_core.freeflying.builtin_assembly import builtin_assembly
from twinfit_core.pipeline import build_problem

STOP_INSTANTS = 16


def stop_and_go_bound(path: np.ndarray, limits) -> float:
    """Time of stopping at every path point: the sum over segments of the fastest rest-to-rest
    motion of the segment's largest joint move (what "not stop-and-go" saves)."""
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    moves = np.max(np.abs(np.diff(path, axis=0)), axis=1)
    total = 0.0
    otg, inp, traj = Ruckig(1), InputParameter(1), Trajectory(1)
    inp.max_velocity = [float(limits.velocity[0])]
    inp.max_acceleration = [float(limits.acceleration[0])]
    inp.max_jerk = [float(limits.jerk[0])]
    for d in moves[moves > 1e-12]:
        inp.current_position, inp.target_position = [0.0], [float(d)]
        if otg.calculate(inp, traj) in (Result.Working, Result.Finished):
            total += float(traj.duration)
    return total


SYNTHETIC_START = np.array([0.3, -1.2, 1.5, -1.9, -1.57, 0.2, -0.3, -1.3, 1.6, -1.8, -1.57, -0.1])


def _off_plan(q: np.ndarray, reference: np.ndarray, chunk: int = 16) -> float:
    """Largest distance (max joint, rad) of states ``q`` from the nearest ``reference`` state."""
    return max(float(np.max(np.min(np.max(np.abs(c[:, None, :] - reference[None]), axis=2), axis=1)))
               for c in np.array_split(q, max(1, q.shape[0] // chunk)))


def stop_figures(timing, limits, path: np.ndarray, cell, g_left, g_right, instants: int = STOP_INSTANTS,
                 lead_s: float = 0.2) -> dict[str, Any]:
    """Path stops vs straight ruckig stops at ``instants`` decision times (see the module doc)."""
    tr = timing.trajectory
    plan = tr.spline()
    reference = plan.evaluate(np.linspace(0.0, tr.duration, 8000))[0]
    step = float(np.max(np.abs(np.diff(reference, axis=0))))
    new_off, old_off, new_rel, old_rel, longest, cpu = [], [], [], [], 0.0, 0.0
    kinds: dict[str, int] = {}
    for t_now in np.linspace(0.0, tr.duration, instants + 2)[1:-1]:
        c0 = time.process_time()
        stop = stop_along_path(tr, float(t_now), limits, lead_s=lead_s)
        cpu += time.process_time() - c0
        kinds[stop.kind] = kinds.get(stop.kind, 0) + 1
        longest = max(longest, stop.duration_after_now)
        q_new = stop.trajectory.spline().evaluate(np.arange(stop.t_start, stop.t_rest, 0.002))[0]
        p, v, a, _ = plan.evaluate(stop.t_start)  # the straight stop from the same state
        straight = stop_trajectory(p[0], v[0], a[0], limits)
        q_old = straight.spline().evaluate(np.arange(0.0, straight.duration, 0.002))[0]
        for q, off, rel in ((q_new, new_off, new_rel), (q_old, old_off, old_rel)):
            if q.shape[0] == 0:
                continue
            off.append(_off_plan(q, reference))
            rel.append(relative_deviation(q, path, cell, g_left, g_right).max_translation_m)
    return {"stop_instants": instants, "stop_kinds": kinds, "stop_plan_sample_step_rad": step,
            "stop_off_plan_rad": max(new_off, default=0.0), "straight_stop_off_plan_rad": max(old_off, default=0.0),
            "stop_relative_deviation_m": max(new_rel, default=0.0),
            "straight_stop_relative_deviation_m": max(old_rel, default=0.0),
            "stop_longest_s": longest, "stop_cpu_ms_mean": 1e3 * cpu / instants}


def _builtin_plan(quick: bool):
    if quick:
        return None, "synthetic (--quick)"
    try:
        try:
            from twinfit_core.freeflying.assembly import builtin_assembly
        except ImportError:
            from twinfit_core.freeflying.builtin_assembly import builtin_assembly
        from twinfit_core.pipeline import plan_assembly

        plan, _ = plan_assembly(builtin_assembly(), "gpw", time_budget_s=60.0)
        if plan is None:
            return None, "synthetic (gpw found no valid placement for the built-in assembly)"
        return plan, f"builtin gpw plan {plan.plan_id}"
    except Exception as exc:  # noqa: BLE001 - any planner failure falls back, and is reported
        return None, f"synthetic (planner unavailable: {type(exc).__name__}: {exc})"


def executability_checks(plan: Any, cell: Any, repeats: int = 2) -> list[dict[str, Any]]:
    """Seconds per executability check of ``plan``'s joint path as the experiments run it in a
    search process (:class:`~twinfit_core.experiment.ExecutionCheckFactory`: the operation from
    home, its routes, timing and collision checks): the first check of a process, the same
    placement checked again (edge verdicts of the world after the release remembered), and the
    check without that cache. The verdicts must agree."""
    problem = build_problem(builtin_assembly(), plan.relative_path, cell, plan.left_grasp, plan.right_grasp)
    out = []
    for label, cache, n in (("first check of a process", True, 1), ("the same placement again", True, repeats),
                            ("without the edge cache", False, 1)):
        factory = ExecutionCheckFactory(cell, cache_edges=cache)
        check = factory(problem)
        if label == "the same placement again":
            check(plan.joint_path)  # warm the process's cache
        t0 = time.perf_counter()
        verdicts = [check(plan.joint_path) for _ in range(n)]
        out.append({"check": label, "s_per_check": (time.perf_counter() - t0) / n,
                    "verdict": verdicts[0] or "executable"})
    if len({row["verdict"] for row in out}) != 1:
        raise RuntimeError(f"the executability checks disagree: {[row['verdict'] for row in out]}")
    return out


def run(args: Any) -> dict[str, Any]:
    cell = default_cell_config()
    lim = cell.limits
    limits = ur5e_limits(velocity=lim.velocity[0], acceleration=lim.acceleration[0], jerk=lim.jerk[0])
    plan, source = _builtin_plan(bool(getattr(args, "quick", False)))
    if plan is None:
        path = tool_z_line(SYNTHETIC_START, cell, 0.1, 2000, ("left", "right"))
        g_left = g_right = np.eye(4)
        tolerance = float("nan")
    else:
        path, g_left, g_right = plan.joint_path, plan.left_grasp, plan.right_grasp
        tolerance = float(plan.metrics.get("path_error_bound_m", float("nan")))
    rows = []
    summary: dict[str, Any] = {}
    u = np.linspace(0.0, 1.0, 2000)[:, None]
    rng = np.random.default_rng(1)
    long_path = rng.uniform(-0.2, 0.2, 12) + rng.uniform(-1, 1, 12) * 10.0 * u
    long_path = long_path + 0.05 * np.sin(2 * np.pi * u * rng.uniform(0.5, 1.5, 12))
    cases = [("assembly", path, 1.0), ("assembly", path, 0.5), ("long synthetic 10 rad", long_path, 1.0)]
    for name, case_path, scale in cases:
        lim_s = limits.scaled(scale)
        t0 = time.perf_counter()
        timing = parameterize_path(case_path, lim_s)
        wall = time.perf_counter() - t0
        tr = timing.trajectory
        report = check_limits(tr, lim_s, 500.0)
        spline = tr.spline()
        q = spline.evaluate(np.arange(0.0, spline.duration, 0.002))[0]
        dev = relative_deviation(q, case_path, cell, g_left, g_right)
        r2r = rest_to_rest_bound(case_path, lim_s)
        row = {"path": name, "speed_scale": scale, "points_in": int(case_path.shape[0]),
               "points_out": int(tr.positions.shape[0]),
               "execution_s": tr.duration, "constant_speed_bound_s": timing.constant_speed_bound_s,
               "ratio": tr.duration / max(timing.constant_speed_bound_s, 1e-12),
               "rest_to_rest_bound_s": r2r, "ratio_to_rest_to_rest": tr.duration / max(r2r, 1e-12),
               "stop_and_go_s": stop_and_go_bound(case_path, lim_s),
               "max_velocity_over_limit": report.velocity_ratio,
               "max_acceleration_over_limit": report.acceleration_ratio,
               "max_jerk_over_limit": report.jerk_ratio,
               "max_relative_pose_deviation_m": dev.max_translation_m,
               "max_relative_rotation_deviation_rad": dev.max_rotation_rad,
               "path_spline_deviation_rad": timing.path_deviation_rad,
               "iterations": timing.iterations, "timing_wall_s": wall}
        rows.append(row)
        if not summary:
            summary = dict(row)
            summary.update(stop_figures(timing, lim_s, case_path, cell, g_left, g_right))
    summary["source"] = source
    summary["plan_tolerance_m"] = tolerance
    summary["long_path_ratio"] = rows[-1]["ratio"]
    tables = {}
    if plan is not None:
        checks = executability_checks(plan, cell)
        tables["executability check per valid placement"] = checks
        summary["executability_check_s"] = checks[0]["s_per_check"]
    columns = ["path", "speed_scale", "points_in", "points_out", "execution_s", "constant_speed_bound_s", "ratio",
               "rest_to_rest_bound_s", "ratio_to_rest_to_rest", "stop_and_go_s", "max_velocity_over_limit",
               "max_acceleration_over_limit", "max_jerk_over_limit", "max_relative_pose_deviation_m",
               "timing_wall_s"]
    return {"summary": summary, "rows": rows, "columns": columns, "tables": tables}
