"""Placement search: where in the cell can the assembly happen?

A *trial* samples the world pose of one part at step 0 inside a placement region
(:mod:`twinfit_core.pathwise.region`) and runs one path-wise IK algorithm
(:func:`twinfit_core.pathwise.solve`) there; the trial is *valid* when the algorithm returns a
complete joint path.

Determinism: trial ``i`` draws its sample from ``np.random.default_rng([seed, i])`` and the
algorithms are deterministic, so a trial's outcome depends only on ``(seed, i)``. Trials run in
index-ordered chunks (in-process for ``workers=1``, else in a process pool whose workers each
build their collision world once); the search stops at the first index ``i`` for which trials
``0..i`` hold ``valid_target`` valid ones and reports exactly those, so ``trials``, ``valid`` and the
list of valid placements are the same for any number of workers; ``max_trials`` stops after exactly
trials ``0..max_trials-1`` (also deterministic). A time budget or a cancel (``should_stop``) ends the
search early with every trial completed so far (then the set depends on timing). A search may
start at trial ``first_trial`` instead of 0 to continue an earlier one: joined by
:meth:`SearchResult.followed_by`, the two give what one longer search would have. Valid placements
are returned best first by the objective: ``makespan`` -> ``makespan_deg``, ``minmax`` ->
``path_error_m`` (ties: the other metric, then the trial index).

A trial that has started is not interrupted: the budget and a cancel take effect between trials, so
either may be exceeded by at most one trial's duration (workers finish their current trial in the
background and exit).

Executability: with a ``check_factory`` (:data:`CheckFactory`), the process that found a valid
placement checks it at once (``check(joint_path) -> ''`` or why it cannot be executed), beside the
other workers' trials, and the placement carries the verdict (:attr:`ValidPlacement.verdict`). The
checks share the search's budget: none starts after the deadline or once the search has stopped
(the main process tells the workers through an event), and one under way then is abandoned (in a
process's main thread, a timer looks every :data:`CHECK_POLL_S`), so such a placement is returned
unchecked (verdict ``None``). The budget is then exceeded by at most one trial and a poll period.

One module because the in-process and pool loops, the workers' runner, its checks and the search
state share one set of stop rules (target, budget, cancel, max_trials) and one deadline: split,
each part would restate when the search is over.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any

from twinfit_core.algorithms import ALGORITHMS, OBJECTIVES
from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.pathwise import make_world, solve
from twinfit_core.pathwise.problem import PathwiseConfig, PathwiseProblem, PathwiseResult, Placement
from twinfit_core.pathwise.region import PlacementRegion, default_region, sample_placement
from twinfit_core.progress import ProgressCallback

STOP_REASONS = ("target", "budget", "cancelled", "max_trials")

TrialFunction = Callable[[str, PathwiseProblem, Placement, PathwiseConfig, Any], PathwiseResult]
"""``trial(algorithm, problem, placement, config, world) -> PathwiseResult`` (default: ``solve``)."""
WorldFactory = Callable[[PathwiseProblem], Any]
"""Builds the per-process collision world of a problem (default: ``make_world``)."""
ExecutionCheck = Callable[[Any], str]
"""``check(joint_path) -> ''`` when the valid placement's joint path can be executed, else why not."""
CheckFactory = Callable[[PathwiseProblem], ExecutionCheck]
"""Builds the per-process :data:`ExecutionCheck` of a problem (picklable: pool workers build their own)."""

PROGRESS_PERIOD_S = 0.2
"""Progress is reported at most every this many seconds (and at the end): ~5 Hz while working."""
CHUNK_TARGET_S = 0.25
"""A chunk of trials sent to a worker aims at this duration (1 trial at first, then measured)."""
MAX_CHUNK = 64
CHECK_POLL_S = 0.1
"""How often a running executability check looks whether the deadline passed or the search stopped."""


class CheckInterrupted(Exception):
    """An executability check abandoned at the deadline or at the search's stop."""


@contextlib.contextmanager
def _interrupt_when(stopped: Callable[[], bool]) -> Iterator[None]:
    """Inside the block, :class:`CheckInterrupted` is raised soon after ``stopped()`` becomes true
    (a SIGALRM timer every :data:`CHECK_POLL_S`), where that is possible: in the main thread of a
    process with SIGALRM whose timer is unused; elsewhere the block just runs to its end."""
    usable = (hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()
              and signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0))
    if not usable:
        yield
        return

    def on_alarm(signum: int, frame: Any) -> None:
        if stopped():
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            raise CheckInterrupted()

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, CHECK_POLL_S, CHECK_POLL_S)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


@dataclass(frozen=True)
class SearchConfig:
    """What to search: the algorithm and its settings, when to stop, how many processes."""

    algorithm: str
    pathwise: PathwiseConfig
    valid_target: int = 1
    time_budget_s: float = 60.0
    seed: int = 0
    workers: int = 1
    max_trials: int | None = None
    region: PlacementRegion | None = None
    objective: str | None = None
    """Ranking of valid placements; None = ``pathwise.objective`` (or ``minmax``)."""
    first_trial: int = 0
    """Index of the first trial: a search from trial ``n`` continues one that ended after ``n``
    trials (:meth:`SearchResult.followed_by` joins the two; trial ``i`` is the same in both)."""

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise InputError(f"unknown algorithm {self.algorithm!r}; expected one of {', '.join(ALGORITHMS)}")
        if int(self.valid_target) < 1:
            raise InputError("valid_target (number of valid placements) must be >= 1")
        if not (math.isfinite(self.time_budget_s) and self.time_budget_s > 0):
            raise InputError("time budget must be a positive number of seconds")
        if int(self.workers) < 1:
            raise InputError("workers must be >= 1")
        if self.max_trials is not None and int(self.max_trials) < 1:
            raise InputError("max_trials must be >= 1 (or None)")
        if int(self.seed) < 0:
            raise InputError("seed must be >= 0")
        if int(self.first_trial) < 0:
            raise InputError("first_trial must be >= 0")
        if self.max_trials is not None and int(self.max_trials) <= int(self.first_trial):
            raise InputError(f"max_trials ({self.max_trials}) must exceed first_trial ({self.first_trial})")
        if self.ranking not in OBJECTIVES:
            raise InputError(f"unknown objective {self.ranking!r}; expected one of {', '.join(OBJECTIVES)}")

    @property
    def ranking(self) -> str:
        if self.objective:
            return self.objective
        return str(getattr(self.pathwise, "objective", None) or "minmax")


@dataclass
class ValidPlacement:
    """One valid trial: its index, where it was, and the algorithm's result."""

    trial: int
    placement: Placement
    result: PathwiseResult
    seconds: float = 0.0
    verdict: str | None = None
    """The executability check's: '' executable, else why not; None = not checked."""
    check_seconds: float = 0.0

    @property
    def metrics(self) -> dict[str, float]:
        return dict(self.result.metrics)

    @property
    def executable(self) -> bool | None:
        """True / False by the check, None when it was not checked."""
        return None if self.verdict is None else not self.verdict


@dataclass
class SearchResult:
    trials: int
    valid: int
    success_rate: float
    seconds: float
    placements: list[ValidPlacement] = field(default_factory=list)
    stopped_reason: str = "target"
    trial_seconds: float = 0.0
    """Sum of the trials' own durations (CPU-ish work; ``seconds`` is wall time incl. pool start)."""
    failures: dict[str, int] = field(default_factory=dict)
    """How many trials failed, per kind of reason (:func:`failure_kind`)."""
    workers: int = 1
    collision_pairs: dict[str, int] = field(default_factory=dict)
    """Trials that failed by a collision, per pair of bodies (``"a|b"``) of the last collision seen."""

    @property
    def best(self) -> ValidPlacement | None:
        return self.placements[0] if self.placements else None

    @property
    def checked(self) -> int:
        """Reported valid placements with a verdict of the executability check."""
        return sum(v.verdict is not None for v in self.placements)

    @property
    def executable(self) -> int:
        return sum(v.verdict == "" for v in self.placements)

    @property
    def not_checked(self) -> int:
        return sum(v.verdict is None for v in self.placements)

    @property
    def check_seconds(self) -> float:
        """Sum of the reported placements' check durations (in whichever process ran them)."""
        return float(sum(v.check_seconds for v in self.placements))

    @property
    def seconds_per_valid(self) -> float:
        return self.seconds / self.valid if self.valid else math.inf

    @property
    def trials_per_s(self) -> float:
        return self.trials / self.seconds if self.seconds > 0 else math.nan

    def followed_by(self, later: SearchResult, ranking: str) -> SearchResult:
        """This search and ``later``, which continued it from its next trial
        (``SearchConfig.first_trial = self.trials``), as one search; valid placements best first
        by ``ranking`` and the stop reason the later one's."""
        failures = _add_counts(self.failures, later.failures)
        trials = self.trials + later.trials
        placements = sorted(self.placements + later.placements, key=lambda v: _rank_key(v, ranking))
        return SearchResult(trials=trials, valid=len(placements),
                            success_rate=len(placements) / trials if trials else 0.0,
                            seconds=self.seconds + later.seconds, placements=placements,
                            stopped_reason=later.stopped_reason,
                            trial_seconds=self.trial_seconds + later.trial_seconds, failures=failures,
                            workers=later.workers,
                            collision_pairs=_add_counts(self.collision_pairs, later.collision_pairs))

    def summary(self) -> dict[str, Any]:
        best = self.best.metrics if self.best else {}
        return {"trials": self.trials, "valid": self.valid, "success_rate": self.success_rate,
                "seconds": self.seconds, "seconds_per_valid": self.seconds_per_valid,
                "trials_per_s": self.trials_per_s, "stopped_reason": self.stopped_reason,
                "best_makespan_deg": best.get("makespan_deg", math.nan),
                "best_path_error_m": best.get("path_error_m", math.nan)}


# ------------------------------------------------------------------------------------------- trials


@dataclass
class TrialOutcome:
    index: int
    placement: Placement
    result: PathwiseResult
    seconds: float
    verdict: str | None = None
    check_seconds: float = 0.0


def _default_trial(algorithm: str, problem: PathwiseProblem, placement: Placement, config: PathwiseConfig,
                   world: Any) -> PathwiseResult:
    return solve(algorithm, problem, placement, config, world=world)


def _default_world(problem: PathwiseProblem) -> Any:
    return make_world(problem)


class _TrialRunner:
    """Runs trials of one problem; one per process (the pool initializer builds it)."""

    def __init__(self, problem: PathwiseProblem, algorithm: str, pathwise: PathwiseConfig,
                 region: PlacementRegion, seed: int, trial_fn: TrialFunction | None,
                 world_factory: WorldFactory | None, check_factory: CheckFactory | None = None,
                 stop_event: Any = None) -> None:
        self.problem = problem
        self.check = check_factory(problem) if check_factory is not None else None
        self.stop_event = stop_event
        self.algorithm = algorithm
        self.pathwise = pathwise
        self.region = region
        self.seed = seed
        self.trial_fn = trial_fn or _default_trial
        if world_factory is None and not getattr(pathwise, "check_collisions", True):
            self.world = None  # kinematics only: no collision world to build
        else:
            self.world = (world_factory or _default_world)(problem)

    def run(self, index: int) -> TrialOutcome:
        placement = sample_placement(self.problem, self.algorithm, self.region, self.seed, index)
        t0 = time.perf_counter()
        try:
            result = self.trial_fn(self.algorithm, self.problem, placement, self.pathwise, self.world)
        except TwinfitError as exc:  # an infeasible request for this placement, not a bug
            result = PathwiseResult(success=False, reason=f"error: {exc}", failed_layer=-1, joint_path=None,
                                    static_poses=None, moving_poses=None, metrics={})
        return TrialOutcome(index, placement, result, time.perf_counter() - t0)

    def stopped(self, deadline_unix: float) -> bool:
        """The deadline has passed or the main process has stopped the search."""
        return time.time() >= deadline_unix or (self.stop_event is not None and self.stop_event.is_set())

    def run_checked(self, index: int, deadline_unix: float) -> TrialOutcome:
        """One trial and, when it is valid and the search goes on, its executability check."""
        o = self.run(index)
        if self.check is not None and o.result.success and not self.stopped(deadline_unix):
            t0 = time.perf_counter()
            try:
                with _interrupt_when(lambda: self.stopped(deadline_unix)):
                    o.verdict = str(self.check(o.result.joint_path))
            except CheckInterrupted:  # the budget ran out (or the search stopped) during the check
                o.verdict = None
            except TwinfitError as exc:  # a refusal the check raised instead of returning
                o.verdict = str(exc) or type(exc).__name__
            o.check_seconds = time.perf_counter() - t0
        return o

    def run_chunk(self, indices: Sequence[int], deadline_unix: float) -> list[TrialOutcome]:
        out: list[TrialOutcome] = []
        for i in indices:
            if out and self.stopped(deadline_unix):
                break
            out.append(self.run_checked(i, deadline_unix))
        return out


_WORKER_RUNNER: _TrialRunner | None = None
"""The per-process trial runner of a pool worker (set by the pool initializer only)."""


def _init_worker(*args: Any) -> None:
    global _WORKER_RUNNER
    _WORKER_RUNNER = _TrialRunner(*args)


def _worker_chunk(indices: Sequence[int], deadline_unix: float) -> list[TrialOutcome]:
    assert _WORKER_RUNNER is not None, "pool worker not initialized"
    return _WORKER_RUNNER.run_chunk(indices, deadline_unix)


def _pool_context() -> multiprocessing.context.BaseContext:
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


# ------------------------------------------------------------------------------------------- search


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


class PlacementSearch:
    """Sample placements until ``valid_target`` valid ones, the budget, ``max_trials`` or a cancel."""

    def __init__(self, problem: PathwiseProblem, config: SearchConfig, *, trial_fn: TrialFunction | None = None,
                 world_factory: WorldFactory | None = None, check_factory: CheckFactory | None = None) -> None:
        self.problem = problem
        self.config = config
        self.region = config.region if config.region is not None else default_region(problem)
        self.trial_fn = trial_fn
        self.world_factory = world_factory
        self.check_factory = check_factory

    def _runner_args(self, stop_event: Any = None) -> tuple[Any, ...]:
        c = self.config
        return (self.problem, c.algorithm, c.pathwise, self.region, int(c.seed), self.trial_fn,
                self.world_factory, self.check_factory, stop_event)

    def run(self, progress: ProgressCallback | None = None,
            should_stop: Callable[[], bool] | None = None, continuing: SearchResult | None = None) -> SearchResult:
        """``continuing``: the search this one continues (``config.first_trial`` its trials), so
        that progress counts over both."""
        t0 = time.monotonic()
        state = _SearchState(self.config, t0, progress, should_stop)
        if continuing is not None:
            state.count_before(continuing)
        if self.config.workers == 1:
            self._run_inline(state)
        else:
            self._run_pool(state)
        return state.finish()

    def _run_inline(self, state: _SearchState) -> None:
        runner = _TrialRunner(*self._runner_args())
        index = int(self.config.first_trial)
        while not state.check_stop():
            state.add([runner.run_checked(index, state.deadline_unix)])
            index += 1
            state.report()

    def _run_pool(self, state: _SearchState) -> None:
        c = self.config
        context = _pool_context()
        stop_event = context.Event()  # set when the search stops: no worker starts another trial or check
        executor = ProcessPoolExecutor(max_workers=c.workers, mp_context=context,
                                       initializer=_init_worker, initargs=self._runner_args(stop_event))
        pending: dict[Future[list[TrialOutcome]], range] = {}
        next_index = int(c.first_trial)
        try:
            while not state.check_stop():
                while len(pending) < 2 * c.workers and (c.max_trials is None or next_index < c.max_trials):
                    n = state.chunk_size()
                    if c.max_trials is not None:
                        n = min(n, c.max_trials - next_index)
                    chunk = range(next_index, next_index + n)
                    pending[executor.submit(_worker_chunk, list(chunk), state.deadline_unix)] = chunk
                    next_index += n
                done, _ = wait(list(pending), timeout=PROGRESS_PERIOD_S, return_when=FIRST_COMPLETED)
                for fut in done:
                    chunk = pending.pop(fut)
                    try:
                        outcomes = fut.result()  # a worker's bug surfaces here
                    except BrokenProcessPool as exc:
                        raise TwinfitError(f"a placement-search worker process failed ({exc}); run with "
                                           f"workers=1 to see the error") from None
                    state.add(outcomes)
                    if len(outcomes) < len(chunk):  # cut by the deadline: never fill the gap
                        state.truncated = True
                state.report()
        finally:
            stop_event.set()
            executor.shutdown(wait=False, cancel_futures=True)


class _SearchState:
    """Completed trials by index and the stop rules (shared by the in-process and pool loops)."""

    def __init__(self, config: SearchConfig, t0: float, progress: ProgressCallback | None,
                 should_stop: Callable[[], bool] | None) -> None:
        self.config = config
        self.t0 = t0
        self.deadline_unix = time.time() + config.time_budget_s
        self.progress = progress
        self.should_stop = should_stop
        self.outcomes: dict[int, TrialOutcome] = {}
        self.prefix = int(config.first_trial)  # trials first_trial..prefix-1 are all complete
        self.prefix_valid: list[int] = []
        self.valid_count = 0
        self.best_makespan = math.nan
        self.best_error = math.nan
        self.stopped_reason = ""
        self.truncated = False
        self._last_report = -math.inf
        self._trial_time = 0.0
        self._work_time = 0.0  # trials and checks: what a chunk's duration is made of
        self._trials_before = 0
        self.checked = 0
        self.executable = 0

    def count_before(self, before: SearchResult) -> None:
        """Progress counts the trials, valid placements and bests of ``before`` too."""
        self._trials_before = before.trials
        self.valid_count += before.valid
        self.checked += before.checked
        self.executable += before.executable
        for v in before.placements:
            self.best_makespan = _nanmin(self.best_makespan, v.result.metrics.get("makespan_deg", math.nan))
            self.best_error = _nanmin(self.best_error, v.result.metrics.get("path_error_m", math.nan))

    def add(self, outcomes: Sequence[TrialOutcome]) -> None:
        for o in outcomes:
            self.outcomes[o.index] = o
            self._trial_time += o.seconds
            self._work_time += o.seconds + o.check_seconds
            if o.result.success:
                self.valid_count += 1
                if o.verdict is not None:
                    self.checked += 1
                    self.executable += o.verdict == ""
                m = o.result.metrics
                self.best_makespan = _nanmin(self.best_makespan, m.get("makespan_deg", math.nan))
                self.best_error = _nanmin(self.best_error, m.get("path_error_m", math.nan))
        while self.prefix in self.outcomes:
            if self.outcomes[self.prefix].result.success:
                self.prefix_valid.append(self.prefix)
            self.prefix += 1

    def chunk_size(self) -> int:
        if not self.outcomes:
            return 1
        mean = self._work_time / len(self.outcomes)
        return int(min(MAX_CHUNK, max(1, CHUNK_TARGET_S / max(mean, 1e-6))))

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def check_stop(self) -> bool:
        c = self.config
        if len(self.prefix_valid) >= c.valid_target:
            self.stopped_reason = "target"
        elif c.max_trials is not None and self.prefix >= c.max_trials:
            self.stopped_reason = "max_trials"
        elif self.should_stop is not None and self.should_stop():
            self.stopped_reason = "cancelled"
        elif self.elapsed() >= c.time_budget_s or self.truncated:
            self.stopped_reason = "budget"
        return bool(self.stopped_reason)

    def report(self, force: bool = False) -> None:
        if self.progress is None:
            return
        now = time.monotonic()
        if not force and now - self._last_report < PROGRESS_PERIOD_S:
            return
        self._last_report = now
        info = {"trials": self._trials_before + len(self.outcomes), "valid": self.valid_count,
                "best_makespan_deg": self.best_makespan, "best_path_error_m": self.best_error,
                "elapsed_s": now - self.t0}
        if self.checked:
            info.update(checked=self.checked, executable=self.executable)
        self.progress(info)

    def finish(self) -> SearchResult:
        c = self.config
        first = int(c.first_trial)
        if self.stopped_reason == "target":
            last = self.prefix_valid[c.valid_target - 1]
            used = [self.outcomes[i] for i in range(first, last + 1)]
        elif self.stopped_reason == "max_trials":
            used = [self.outcomes[i] for i in range(first, c.max_trials or 0)]
        else:  # budget / cancel: everything completed (may have gaps)
            used = [self.outcomes[i] for i in sorted(self.outcomes)]
        valid = [ValidPlacement(o.index, o.placement, o.result, o.seconds, o.verdict, o.check_seconds)
                 for o in used if o.result.success]
        valid.sort(key=lambda v: _rank_key(v, c.ranking))
        failures: dict[str, int] = {}
        pairs: dict[str, int] = {}
        for o in used:
            if not o.result.success:
                key = failure_kind(o.result.reason)
                failures[key] = failures.get(key, 0) + 1
                pair = o.result.metrics.get("collision_pair") if key == "collision" else None
                if pair:
                    pairs[str(pair)] = pairs.get(str(pair), 0) + 1
        seconds = self.elapsed()
        result = SearchResult(trials=len(used), valid=len(valid),
                              success_rate=len(valid) / len(used) if used else 0.0, seconds=seconds,
                              placements=valid, stopped_reason=self.stopped_reason,
                              trial_seconds=sum(o.seconds for o in used), failures=failures,
                              workers=c.workers, collision_pairs=pairs)
        if self.progress is not None:
            self.report(force=True)
        return result


FAILURE_KINDS = (("unreachable", "unreachable"), ("jump", "joint_jump"), ("collision", "collision"),
                 ("limit", "joint_limit"), ("error", "error"))


def _add_counts(a: dict[str, int], b: dict[str, int]) -> dict[str, int]:
    """The sum of two count tables."""
    out = dict(a)
    for k, n in b.items():
        out[k] = out.get(k, 0) + n
    return out


def failure_kind(reason: str | None) -> str:
    """``unreachable``, ``joint_jump``, ``collision``, ``joint_limit``, ``error`` or ``other``."""
    text = str(reason or "").lower()
    for word, kind in FAILURE_KINDS:
        if word in text:
            return kind
    return "other"


def _nanmin(a: float, b: Any) -> float:
    b = float(b) if b is not None else math.nan
    if math.isnan(a):
        return b
    return a if math.isnan(b) else min(a, b)


def _rank_key(v: ValidPlacement, objective: str) -> tuple[float, float, int]:
    m = v.result.metrics
    mk = float(m.get("makespan_deg", math.inf) or math.inf)
    err = float(m.get("path_error_m", math.inf) or math.inf)
    mk = math.inf if math.isnan(mk) else mk
    err = math.inf if math.isnan(err) else err
    return (mk, err, v.trial) if objective == "makespan" else (err, mk, v.trial)
