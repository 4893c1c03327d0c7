"""Several seeds searched at once, one process each: the path found in the fewest iterations wins.

How long a search takes depends a lot on its seed, so ``N`` searches with different seeds on
``N`` free cores find a path sooner than one. Worker 0 is the calling process with
``config.seed``; worker ``k >= 1`` runs the same planning function ``plan`` (module-level, so a
fresh interpreter can unpickle it) with :func:`worker_seed` ``(config.seed, k)`` and one worker.

The winner is the worker whose path passes the exact check and was found in the fewest
iterations (ties: the lower worker), not the first in time: the result is exactly ``plan`` with
that worker's seed (``stats["worker"]``, ``stats["worker_seed"]``), whichever process ran faster.
A shared :class:`Record` holds the best ``(iterations, worker)`` that passed; every search stops as
soon as it can no longer beat it (``iteration_limit``), and a path that fails the exact check does
not stop the others. When no path passes, the failed one found in the fewest iterations is
returned; when none is found, worker 0's partial best. All workers share the call's deadline; a
worker's ``planning_s`` counts from the call (its start-up included); progress is worker 0's.

Forking is only safe while the calling process runs no other thread; otherwise (the planner
node), or without ``fork``, workers start from a fresh interpreter (``forkserver``, else
``spawn``) and rebuild the engine from its
:attr:`~twinfit_core.freeflying.geometry.engine.TightFitEngine.recipe` (fields from the disk cache,
the same seeded samples: the same search bit for bit; ``stats["worker_start"]`` says which). Such
a start re-imports the caller's main module: a script must guard its code with
``if __name__ == "__main__":``.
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

from twinfit_core.freeflying.geometry.engine import EngineRecipe

# plan(engine, q_start, q_goal, config, progress=, should_stop=, on_found=, iteration_limit=, on_checked=):
# one search with one worker (``auto.plan_free_flying``), module-level so that it pickles by name
PlanFunction = Callable[..., Any]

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
    """The fewest iterations a path that passed the exact check was found in, and by whom, and
    the paths being post-processed (shared memory)."""

    def __init__(self, ctx: Any, workers: int) -> None:
        self._best = ctx.Array("q", [0, NOBODY])  # (iterations, worker) of the best passing path
        self._pending = ctx.Array("q", [NOBODY] * workers)  # iterations of a path being checked
        self._searching = ctx.Array("b", [1] * workers)  # whose search has not ended yet
        self._cancel = ctx.Value("b", 0)

    def _beats(self, worker: int, iterations: int) -> bool:  # with the lock held
        best_n, best_w = int(self._best[0]), int(self._best[1])
        return best_w == NOBODY or (iterations, worker) < (best_n, best_w)

    def _pending_beats(self, worker: int) -> bool:  # with the lock held
        pending = int(self._pending[worker])
        return pending != NOBODY and self._beats(worker, pending)

    def claim(self, worker: int, iterations: int) -> bool:
        """A path found after ``iterations``, which ends ``worker``'s search: True when it may
        still beat the record (then it is post-processed; :meth:`checked` tells how that went).
        One step under the lock, so that :meth:`still_searching` never sees the search ended
        before the path is pending (it would return with another worker's record)."""
        with self._best.get_lock():
            worth = self._beats(worker, iterations)
            if worth:
                self._pending[worker] = iterations
            self._searching[worker] = 0
            return worth

    def checked(self, worker: int, iterations: int, ok: bool) -> None:
        """``worker``'s path (found after ``iterations``) passed the exact check (``ok``) or not."""
        with self._best.get_lock():
            self._pending[worker] = NOBODY
            if ok and self._beats(worker, iterations):
                self._best[0], self._best[1] = iterations, worker

    def may_win(self, worker: int) -> bool:
        """Whether ``worker`` holds the record or is post-processing a path that may take it."""
        with self._best.get_lock():
            return int(self._best[1]) == worker or self._pending_beats(worker)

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
        """Whether a worker's search, or the post-processing of a path it found, may still beat
        the record (a dead worker's has ended)."""
        with self._best.get_lock():
            for k in range(1, len(self._searching)):
                if not procs[k - 1].is_alive():
                    continue
                if self._searching[k] or self._pending_beats(k):
                    return True
        return False

    def cancel(self) -> None:
        self._cancel.value = 1

    @property
    def cancelled(self) -> bool:
        return bool(self._cancel.value)


def _worker(plan: PlanFunction, engine: Any, q_start: Any, q_goal: Any, config: Any, worker: int, t0: float,
            record: Record, results: Any) -> None:
    """A worker: ``plan``'s search until ``t0 + config.time_budget_s`` (``time.monotonic``), a
    cancel or the record out of its reach, post-processing when it set the record; the result
    (or the error) goes to ``results``. ``engine``: the caller's (forked) or its
    :class:`~twinfit_core.freeflying.geometry.engine.EngineRecipe` (a fresh interpreter builds it first)."""
    try:
        if isinstance(engine, EngineRecipe):
            engine = engine.build()
        start = time.monotonic()
        budget = t0 + float(config.time_budget_s) - start
        if budget <= 0 or record.cancelled:
            record.ended(worker)
            results.put((worker, None, "no time left"))
            return

        def found(iterations: int) -> bool:
            # the search is over; post-processing follows if it may still win
            return record.claim(worker, iterations)

        result = plan(engine, q_start, q_goal, dataclasses.replace(config, time_budget_s=budget),
                                  should_stop=lambda: record.cancelled, on_found=found,
                                  iteration_limit=lambda: record.limit(worker),
                                  on_checked=lambda iterations, ok: record.checked(worker, iterations, ok))
        record.ended(worker)
        result.stats["worker_start_s"] = start - t0  # from the call to this worker's search
        results.put((worker, result if result.stats.get("found") or result.success else None, result.message))
    except BaseException as exc:  # reported to the caller, which goes on with its own search
        record.ended(worker)
        results.put((worker, None, f"worker {worker} failed: {type(exc).__name__}: {exc}"))


def start_method() -> str:
    """How workers start here: ``fork`` (sharing the engine) while this process runs no other
    thread, else ``forkserver`` or ``spawn`` (each worker builds the engine again)."""
    methods = mp.get_all_start_methods()
    if threading.active_count() == 1 and "fork" in methods:
        return "fork"
    return "forkserver" if "forkserver" in methods else "spawn"


def plan_in_parallel(plan: PlanFunction, engine: Any, q_start: ArrayLike, q_goal: ArrayLike, config: Any,
                     progress: Callable[[dict[str, Any]], None] | None = None,
                     should_stop: Callable[[], bool] | None = None, clock: Any = None) -> Any:
    """``plan`` (:func:`~twinfit_core.freeflying.auto.plan_free_flying`) with ``config.workers``
    searches at once (module docstring); ``config`` is a dataclass with ``seed``, ``workers`` and
    ``time_budget_s``. ``clock`` (a :class:`~twinfit_core.freeflying.budget.RunClock`) goes to
    this process's own search, and books the wait for the other workers' results."""
    n = int(config.workers)
    single = dataclasses.replace(config, workers=1)
    t0 = time.monotonic()
    method = start_method()
    ctx = mp.get_context(method)
    record = Record(ctx, n)
    results = ctx.Queue()
    procs = []
    # a forked worker shares the engine; a fresh interpreter gets its recipe (fields and meshes
    # are not picklable, and the disk cache makes the rebuild cheap)
    shared = engine if method == "fork" else engine.recipe
    for k in range(1, n):
        cfg = dataclasses.replace(single, seed=worker_seed(config.seed, k))
        proc = ctx.Process(target=_worker, name=f"twinfit-plan-worker-{k}", daemon=True,
                           args=(plan, shared, np.asarray(q_start), np.asarray(q_goal), cfg, k, t0, record, results))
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

    own = plan(engine, q_start, q_goal, single, progress=with_worker, should_stop=cancelled,
               on_found=found, iteration_limit=lambda: record.limit(0),
               on_checked=lambda iterations, ok: record.checked(0, iterations, ok),
               **({} if clock is None else {"clock": clock}))
    record.ended(0)
    if clock is not None:
        clock.enter("waiting for workers")
    chosen, won, notes = _collect(own, procs, record, results, t0 + float(config.time_budget_s),
                                  lambda: should_stop is not None and bool(should_stop()))
    chosen.stats.update({"workers": n, "worker": max(won, 0), "worker_seed": worker_seed(config.seed, max(won, 0)),
                         "worker_start": method})
    if notes:
        chosen.stats["worker_notes"] = "; ".join(notes)
    if won > 0:
        chosen.planning_s = float(chosen.planning_s) + float(chosen.stats.get("worker_start_s", 0.0))
    return chosen


def _collect(own: Any, procs: list[Any], record: Record, results: Any, deadline: float,
             asked_to_stop: Callable[[], bool]) -> tuple[Any, int, list[str]]:
    """Once no search nor post-processing can beat the record any more: the record holder's
    result (waiting for a worker's to arrive); when no path passed the exact check, the one
    found in the fewest iterations; when none was found, worker 0's. Every worker stopped and
    joined, failures noted."""
    while record.still_searching(procs):
        if asked_to_stop():  # the caller cancelled: stop every worker, wait no more
            record.cancel()
            break
        if time.monotonic() > deadline + JOIN_S and not record.cancelled:
            # a search past the deadline is stuck: stop the searches (post-processing, which
            # the deadline does not bound, goes on)
            record.cancel()
        time.sleep(POLL_S)
    won = record.holder()
    chosen, notes, messages = own, [], {}

    def receive(worker: int) -> None:
        """Waits for ``worker``'s one message: while it is alive if its path holds or may still
        take the record, else at most ``JOIN_S`` (its work is over: the message is on its way)."""
        proc, give_up = procs[worker - 1], time.monotonic() + JOIN_S
        while worker not in messages:
            try:
                k, result, message = results.get(timeout=0.5)
            except queue_module.Empty:
                if not proc.is_alive() or (time.monotonic() > give_up and not record.may_win(worker)):
                    break
                continue
            messages[k] = (result, message)

    if won > 0:
        receive(won)
        result, message = messages.get(won, (None, "it exited"))
        if result is not None:
            chosen = result
        else:
            own.success = False
            own.message = f"worker {won} found a path but returned none ({message})"
    elif won == NOBODY:  # no path passed: the one found in the fewest iterations, if any
        for k in range(1, len(procs) + 1):
            receive(k)
        found = [(int(own.iterations), 0, own)] if own.stats.get("found") else []
        found += [(int(r.iterations), k, r) for k, (r, _) in messages.items()
                  if r is not None and r.stats.get("found")]
        if found:
            _, won, chosen = min(found, key=lambda f: (f[0], f[1]))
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


__all__ = ["Record", "plan_in_parallel", "start_method", "worker_seed"]
