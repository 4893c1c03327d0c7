"""Several seeds searched at once, one process each: the first path found wins.

How long a search takes to reach the goal depends a lot on its seed (``puzzle/abc_light``:
44-49 s for seeds 0 and 3, more than 60 s for seeds 1, 2 and 4), so on a machine with ``N``
free cores ``N`` searches with different seeds find a path sooner than one.

Worker 0 is the calling process with ``config.seed``; worker ``k >= 1`` is a forked process
(sharing the engine, no start-up) that searches with :func:`worker_seed` ``(config.seed, k)``.
The first worker whose search reaches the goal claims the win (one shared integer, under its
lock), the others stop at their next iteration, and the winner post-processes its own path:
the result is exactly :func:`~twinfit_core.freeflying.planner.plan_free_flying` with that
worker's seed and one worker, which ``stats["worker"]`` and ``stats["worker_seed"]`` name
(``--seed`` that value to reproduce it). When no worker finds a path, worker 0's partial best
is returned. Every worker has the same deadline (the calling process's start plus
``config.time_budget_s``); a worker's ``planning_s`` counts from that start too (its start-up,
``stats["worker_start_s"]``, included). Progress is worker 0's.

Forking is only safe while the calling process runs no other Python thread (rclpy's
executors, for one: a forked child could wait forever on a lock such a thread held); then, and
where ``fork`` does not exist, the plan runs in this process alone (``stats["worker_notes"]``
says so). Spawned processes are not used: they re-import the caller's main module, which
hangs an unguarded script. On this 2-core machine two searches at once run at 0.84-0.90x the
speed of one alone (``puzzle/abc_light``, 300 iterations: 12.0 s alone, 13.3 and 14.4 s
together).
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import queue as queue_module
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

NO_WINNER = -1
STOPPED = -2  # every worker stops (the caller cancelled or worker 0's search ended)
JOIN_S = 10.0  # the winning worker exits this soon after sending its result


def worker_seed(seed: int, worker: int) -> int:
    """The seed of worker ``worker`` (``seed`` itself for worker 0): a 31-bit integer derived
    from both, so the workers' random streams are unrelated and any result can be re-run
    with one worker and ``--seed`` this value."""
    if worker == 0:
        return int(seed)
    return int(np.random.SeedSequence([int(seed), int(worker)]).generate_state(1)[0] >> 1)


def _claim(winner: Any, worker: int) -> bool:
    with winner.get_lock():
        if winner.value == NO_WINNER:
            winner.value = worker
        return winner.value == worker


def _worker(engine: Any, q_start: Any, q_goal: Any, config: Any, worker: int, t0: float, winner: Any,
            results: Any) -> None:
    """A forked worker: a search until ``t0 + config.time_budget_s`` (``time.monotonic``) or
    another worker's win, post-processing if it won; the result (or the error) goes to
    ``results``."""
    try:
        if winner.value != NO_WINNER:
            return
        from twinfit_core.freeflying.planner import plan_free_flying

        start = time.monotonic()
        budget = t0 + float(config.time_budget_s) - start
        if budget <= 0 or winner.value != NO_WINNER:
            return
        result = plan_free_flying(engine, q_start, q_goal, dataclasses.replace(config, time_budget_s=budget),
                                  should_stop=lambda: winner.value not in (NO_WINNER, worker),
                                  on_found=lambda: _claim(winner, worker))
        result.stats["worker_start_s"] = start - t0  # from the call to this worker's search
        results.put((worker, result if winner.value == worker else None, result.message))
    except BaseException as exc:  # reported to the caller, which goes on with its own search
        results.put((worker, None, f"worker {worker} failed: {type(exc).__name__}: {exc}"))


def plan_in_parallel(engine: Any, q_start: ArrayLike, q_goal: ArrayLike, config: Any,
                     progress: Callable[[dict[str, Any]], None] | None = None,
                     should_stop: Callable[[], bool] | None = None) -> Any:
    """:func:`~twinfit_core.freeflying.planner.plan_free_flying` with ``config.workers``
    searches at once (module docstring)."""
    from twinfit_core.freeflying.planner import plan_free_flying

    n = int(config.workers)
    single = dataclasses.replace(config, workers=1)
    if threading.active_count() > 1 or "fork" not in mp.get_all_start_methods():
        result = plan_free_flying(engine, q_start, q_goal, single, progress=progress, should_stop=should_stop)
        result.stats.update({"workers": 1, "worker": 0, "worker_seed": int(config.seed),
                             "worker_notes": f"{n} workers asked for, 1 used: this process runs other threads "
                                             "(forking it is unsafe)" if "fork" in mp.get_all_start_methods()
                                             else f"{n} workers asked for, 1 used: no fork on this system"})
        return result
    t0 = time.monotonic()
    ctx = mp.get_context("fork")
    winner = ctx.Value("i", NO_WINNER)
    results = ctx.Queue()
    procs = []
    for k in range(1, n):
        cfg = dataclasses.replace(single, seed=worker_seed(config.seed, k))
        proc = ctx.Process(target=_worker, name=f"twinfit-plan-worker-{k}", daemon=True,
                           args=(engine, np.asarray(q_start), np.asarray(q_goal), cfg, k, t0, winner,
                                 results))
        proc.start()
        procs.append(proc)

    def stop_own() -> bool:
        if should_stop is not None and should_stop():
            with winner.get_lock():
                if winner.value == NO_WINNER:
                    winner.value = STOPPED
            return True
        return winner.value not in (NO_WINNER, 0)

    def with_worker(p: dict[str, Any]) -> None:
        if progress is not None:
            progress({**p, "worker": 0, "workers": n})

    own = plan_free_flying(engine, q_start, q_goal, single, progress=with_worker, should_stop=stop_own,
                           on_found=lambda: _claim(winner, 0))
    chosen, won, notes = _collect(own, procs, winner, results)
    chosen.stats.update({"workers": n, "worker": max(won, 0), "worker_seed": worker_seed(config.seed, max(won, 0))})
    if notes:
        chosen.stats["worker_notes"] = "; ".join(notes)
    if won > 0:
        chosen.planning_s = float(chosen.planning_s) + float(chosen.stats.get("worker_start_s", 0.0))
    return chosen


def _collect(own: Any, procs: list[Any], winner: Any, results: Any) -> tuple[Any, int, list[str]]:
    """Worker 0's result unless another worker won (then its result, waiting while it
    post-processes); every worker stopped and joined, failures noted."""
    with winner.get_lock():
        if winner.value == NO_WINNER:
            winner.value = STOPPED  # worker 0's search ended without a path: the others stop too
    won = int(winner.value)
    chosen, notes = own, []
    if won > 0:
        proc = procs[won - 1]
        while True:
            try:
                worker, result, message = results.get(timeout=0.5)
            except queue_module.Empty:
                if not proc.is_alive():
                    break
                continue
            if worker == won:
                if result is not None:
                    chosen = result
                else:
                    notes.append(message)
                break
            if "failed" in message:
                notes.append(message)
        if chosen is own:
            own.success = False
            own.message = f"worker {won} found a path but returned none ({'; '.join(notes) or 'it exited'})"
    while True:  # failures reported so far
        try:
            _, _, message = results.get_nowait()
        except (queue_module.Empty, OSError, ValueError):
            break
        if message and "failed" in message:
            notes.append(message)
    for p in procs:
        if won > 0 and p is procs[won - 1]:
            p.join(JOIN_S)  # it has sent its result and exits
        if p.is_alive():
            # a loser has nothing to report (and may still be starting up): no need to wait.
            # The shared integer is not touched after this (a killed worker may hold its lock).
            p.terminate()
        p.join(JOIN_S)
    return chosen, won, notes


__all__ = ["plan_in_parallel", "worker_seed"]
