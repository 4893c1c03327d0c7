"""Several seeds searched at once, one process each: the path found in the fewest iterations wins.

How long a search takes to reach the goal depends a lot on its seed (``puzzle/abc_light``:
44-49 s for seeds 0 and 3, more than 60 s for seeds 1, 2 and 4), so on a machine with ``N``
free cores ``N`` searches with different seeds find a path sooner than one.

Worker 0 is the calling process with ``config.seed``; worker ``k >= 1`` is a forked process
(sharing the engine, no start-up) that searches with :func:`worker_seed` ``(config.seed, k)``.
The winner is the worker whose search reaches the goal after the fewest iterations (ties: the
lower worker number), not the first in time, so the result does not depend on which process
the machine happened to run faster: it is exactly
:func:`~twinfit_core.freeflying.planner.plan_free_flying` with that worker's seed and one
worker, which ``stats["worker"]`` and ``stats["worker_seed"]`` name (``--seed`` that value to
reproduce it). A search that finds a path records ``(iterations, worker)`` in one shared
record (under its lock) when it beats the record, and then post-processes its path at once
(it may still be beaten; then that work is dropped); every search stops as soon as it can no
longer beat the record (``iteration_limit``: it would need more iterations). The call returns
when every search has ended, with the record holder's post-processed result; when no worker
finds a path, worker 0's partial best. Every worker has the same deadline (the calling
process's start plus ``config.time_budget_s``): only a search the deadline cuts short before
it reaches the record's iteration count can make the result depend on timing, as the budget
does for one search. A worker's ``planning_s`` counts from the call (its start-up,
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

JOIN_S = 10.0  # a worker exits this soon after sending its result
POLL_S = 0.05  # how often the caller looks whether the other searches have ended
NOBODY = -1


def worker_seed(seed: int, worker: int) -> int:
    """The seed of worker ``worker`` (``seed`` itself for worker 0): a 31-bit integer derived
    from both, so the workers' random streams are unrelated and any result can be re-run
    with one worker and ``--seed`` this value."""
    if worker == 0:
        return int(seed)
    return int(np.random.SeedSequence([int(seed), int(worker)]).generate_state(1)[0] >> 1)


class Record:
    """The fewest iterations any worker has found a path in, and by whom (shared memory)."""

    def __init__(self, ctx: Any, workers: int) -> None:
        self._best = ctx.Array("q", [0, NOBODY])  # (iterations, worker)
        self._searching = ctx.Array("b", [1] * workers)  # whose search has not ended yet
        self._cancel = ctx.Value("b", 0)

    def claim(self, worker: int, iterations: int) -> bool:
        """Records a path found after ``iterations``; True when it holds the record now."""
        with self._best.get_lock():
            best_n, best_w = int(self._best[0]), int(self._best[1])
            if best_w == NOBODY or (iterations, worker) < (best_n, best_w):
                self._best[0], self._best[1] = iterations, worker
            return int(self._best[1]) == worker

    def limit(self, worker: int) -> int | None:
        """Iterations ``worker``'s search may complete and still beat the record (None: no
        record yet): its next path would be found after one more."""
        with self._best.get_lock():
            best_n, best_w = int(self._best[0]), int(self._best[1])
        if best_w == NOBODY:
            return None
        return best_n if worker < best_w else best_n - 1

    def holder(self) -> int:
        with self._best.get_lock():
            return int(self._best[1])

    def ended(self, worker: int) -> None:
        self._searching[worker] = 0

    def still_searching(self, procs: list[Any]) -> bool:
        """Whether a worker's search may still beat the record (a dead worker's has ended)."""
        return any(self._searching[k] and procs[k - 1].is_alive() for k in range(1, len(self._searching)))

    def cancel(self) -> None:
        self._cancel.value = 1

    @property
    def cancelled(self) -> bool:
        return bool(self._cancel.value)


def _worker(engine: Any, q_start: Any, q_goal: Any, config: Any, worker: int, t0: float, record: Record,
            results: Any) -> None:
    """A forked worker: a search until ``t0 + config.time_budget_s`` (``time.monotonic``), a
    cancel or the record out of its reach, post-processing when it set the record; the result
    (or the error) goes to ``results``."""
    try:
        from twinfit_core.freeflying.planner import plan_free_flying

        start = time.monotonic()
        budget = t0 + float(config.time_budget_s) - start
        if budget <= 0 or record.cancelled:
            record.ended(worker)
            results.put((worker, None, "no time left"))
            return

        def found(iterations: int) -> bool:
            record.ended(worker)  # the search is over; post-processing follows if it holds the record
            return record.claim(worker, iterations)

        result = plan_free_flying(engine, q_start, q_goal, dataclasses.replace(config, time_budget_s=budget),
                                  should_stop=lambda: record.cancelled, on_found=found,
                                  iteration_limit=lambda: record.limit(worker))
        record.ended(worker)
        result.stats["worker_start_s"] = start - t0  # from the call to this worker's search
        results.put((worker, result if result.stats.get("found") or result.success else None, result.message))
    except BaseException as exc:  # reported to the caller, which goes on with its own search
        record.ended(worker)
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
    record = Record(ctx, n)
    results = ctx.Queue()
    procs = []
    for k in range(1, n):
        cfg = dataclasses.replace(single, seed=worker_seed(config.seed, k))
        proc = ctx.Process(target=_worker, name=f"twinfit-plan-worker-{k}", daemon=True,
                           args=(engine, np.asarray(q_start), np.asarray(q_goal), cfg, k, t0, record, results))
        proc.start()
        procs.append(proc)

    def cancelled() -> bool:
        if should_stop is not None and should_stop():
            record.cancel()
        return record.cancelled

    def found(iterations: int) -> bool:
        record.ended(0)
        return record.claim(0, iterations)

    def with_worker(p: dict[str, Any]) -> None:
        if progress is not None:
            progress({**p, "worker": 0, "workers": n})

    own = plan_free_flying(engine, q_start, q_goal, single, progress=with_worker, should_stop=cancelled,
                           on_found=found, iteration_limit=lambda: record.limit(0))
    record.ended(0)
    chosen, won, notes = _collect(own, procs, record, results, t0 + float(config.time_budget_s), cancelled)
    chosen.stats.update({"workers": n, "worker": max(won, 0), "worker_seed": worker_seed(config.seed, max(won, 0))})
    if notes:
        chosen.stats["worker_notes"] = "; ".join(notes)
    if won > 0:
        chosen.planning_s = float(chosen.planning_s) + float(chosen.stats.get("worker_start_s", 0.0))
    return chosen


def _collect(own: Any, procs: list[Any], record: Record, results: Any, deadline: float,
             cancelled: Callable[[], bool]) -> tuple[Any, int, list[str]]:
    """Once no search can beat the record any more: worker 0's result unless another worker
    holds the record (then its result, waiting while it post-processes); every worker
    stopped and joined, failures noted."""
    while record.still_searching(procs) and not cancelled():
        if time.monotonic() > deadline + JOIN_S:  # a worker past the deadline is stuck: stop it
            record.cancel()
            break
        time.sleep(POLL_S)
    won = record.holder()
    chosen, notes, messages = own, [], {}
    if won > 0:
        proc = procs[won - 1]
        while won not in messages:
            try:
                worker, result, message = results.get(timeout=0.5)
            except queue_module.Empty:
                if not proc.is_alive():
                    break
                continue
            messages[worker] = (result, message)
        result, message = messages.get(won, (None, "it exited"))
        if result is not None:
            chosen = result
        else:
            own.success = False
            own.message = f"worker {won} found a path but returned none ({message})"
    while True:  # failures reported so far
        try:
            worker, _, message = results.get_nowait()
        except (queue_module.Empty, OSError, ValueError):
            break
        messages[worker] = (None, message)
    notes.extend(m for _, m in messages.values() if m and "failed" in m)
    record.cancel()  # a worker still post-processing a beaten path has nothing to give
    for p in procs:
        p.join(JOIN_S if won > 0 and p is procs[won - 1] else 0.0)
        if p.is_alive():
            # nothing left to report (a beaten worker, or one still starting up): no need to
            # wait. The shared record is not touched after this (a killed worker may hold its lock).
            p.terminate()
        p.join(JOIN_S)
    return chosen, won, notes


__all__ = ["Record", "plan_in_parallel", "worker_seed"]
