"""Research prototype: linked wire loops ridden apart like hoops (az, alpha); not a planner of the product yet.

Status (issue 4, fourteenth session): on az the first ride (the moving loop along the static
wire, off its end 0) completes in ~25 s; the second (the static loop along the moving wire)
does not: towards the moving wire's end 0 it threads the static wire back through the moving
loop, towards its tail end it stops where the moving loop's end crosses over its body (M index
~352-362, the class of pose changes there). ``bench/az_passage.py`` has the way out found step
by step. Run: ``python bench/hoop_rides.py ../shared/datasets/tight-assemblies/puzzle/az
--budget 200 --verbose``.

Eighteenth session: where the first ride keeps the other link (the hoop part's wire through the
rail part's loop, :meth:`Ride.other_linked`) to its end, :meth:`_Rider.ride_back` rides back
from the goal in the goal's class and joins the two rides. On az the ride back gets from past
the static wire's end to index 30 in ~8 s, on alpha from past the end 374 to 335 (the forward
ride reached 365: they overlap, in different classes); no join of the two was found (RRT-Connect,
0 of 35 tries of 1,500-8,000 iterations, nearest pairs, whole rides seeding the trees). Why:
the first ride leaves the other link where it was, and the two links must come undone together:
the coupled ride of :mod:`twinfit_core.freeflying.linked` (the planner's ``linked`` search; this
script's rides are its :class:`~twinfit_core.freeflying.linked.Rider`'s) takes az apart that way,
and alpha with its other crossed pair of rides (nineteenth session; ``linked.ride_pairs``).

Two wire parts whose loops are linked (``bench/wire_loops.py``; the dataset's az and
alpha) come apart in two *rides*: one part's loop (the *hoop*) slides along the other part's wire
(the *rail*) to a free end of the rail and off it, then the other way round (or in the other
order). A random search does not find that (RRT-Connect: nothing in 600 s): along the rail the
hoop has to keep a tilt narrow in orientation (az: where the rail's end crosses over its own body
0.30 apart, centre to centre, the hoop passes with 0.08 of clearance), and off the end the hoop's
strand passes between the rail's end and its body. This planner searches the family of poses a
ride goes through:

- A *section* at rail index ``k`` holds the poses whose hoop plane contains the rail's centre
  point ``k``, the rail passing through the hoop there and nowhere else. (Their class, whether
  the hoop part's centre line also pierces the rail part's loop, is not held: on az's second ride
  it has to change twice.)
- The ride goes from section to section towards the rail's end and a few radii past it. To each
  next section it first *carries* its pose: the rail's rotation-minimizing frames move the hoop
  one index at a time, each step pushed out by the clearance LP held in the section
  (:func:`~twinfit_core.freeflying.postprocess.maximize_clearance` with one fixed row). Where the
  carried pose collides or loses the rail, poses are sampled in the section (hoop tilt against the
  rail's tangent, spin, offset in the hoop's plane), the best pushed out by the same LP. A short RRT-Connect (:func:`~twinfit_core.freeflying.connect.plan_connect`, an
  iteration cap, exact collision checks) joins the ride's last pose to the new one; a section
  nothing joins is skipped.
- After the rides the path joins the goal (RRT-Connect again).

Which part is the rail, which of its ends and which order: the rides from the assembled pose's
piercings, tried in turn within the budget. Deterministic for a seed (iteration caps, not time
slices; the overall budget can end it early).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from twinfit_core.freeflying.linked import Ride, RideConfig, Rider, linked_rides
from twinfit_core.freeflying.sliding import TwistFrame, pose_distance

FloatArray = NDArray[np.float64]


@dataclass
class HoopResult:
    success: bool
    message: str
    path: FloatArray  # (N, 4, 4) relative poses from the start (to the goal when successful)
    stats: dict[str, Any] = field(default_factory=dict)


HoopConfig = RideConfig  # the rides' settings (twinfit_core.freeflying.linked), with a budget below


class _Rider(Rider):
    """:class:`~twinfit_core.freeflying.linked.Rider` with the ride back in the goal's class."""

    def ride_back(self, ride: Ride, forward: list[tuple[int, FloatArray, FloatArray]],
                  q_goal: FloatArray) -> FloatArray | None:
        """The way where the forward ride keeps the other link (the hoop part's wire through
        the rail part's loop) to its end: a ride *back* from the goal, in the other class
        (:meth:`back_chain`), then joins of the two rides where they come nearest: the class
        changes on such a join (az: the moving wire's tail end leaves the static loop while the
        hoop is off the static wire's end and threads back on). The whole path or None."""
        chain = self.back_chain(ride, forward[0][0], q_goal)
        self.back = chain
        return self.meet(chain, forward)

    def back_chain(self, ride: Ride, k_first: int, q_goal: FloatArray) -> list[tuple[int, FloatArray, FloatArray]]:
        """Section by section from past the rail's end towards ``k_first``, only poses where
        the hoop part's wire is out of the rail part's loops (the goal's class): the first
        joined to the goal, each next one carried (or sampled) and joined to the last; ends
        after ``max_misses`` sections in a row nothing joins. Entries (index, pose, path from
        the pose to the goal)."""
        cfg = self.config
        spacing = max(1, int(round(cfg.section_spacing * float(self.engine.scale) / ride.rail.step)))
        targets = ride.sections(k_first, spacing)[::-1]  # from past the end back towards the start
        chain: list[tuple[int, FloatArray, FloatArray]] = []
        misses = 0
        for target in targets:
            if self.stopped() or misses >= cfg.max_misses:
                break
            self.report("back " + ride.describe(), target - ride.pad)
            piece, pose = None, None
            if chain:
                k, q, _ = chain[-1]
                carried, sd = self.carry_to(ride, q, k, target)
                if (sd >= -self.tolerance and ride.on_section(carried, target)
                        and not ride.other_linked(carried)):
                    piece, pose = self.join(carried, q, cfg.hop_iterations), carried
                if piece is None:
                    for pose in self.sampled_poses(ride, target, unlinked=True):
                        piece = self.join(pose, q, cfg.hop_iterations)
                        if piece is not None:
                            break
                if piece is not None:
                    chain.append((target, pose, np.concatenate([piece, chain[-1][2][1:]])))
            else:
                for pose in self.sampled_poses(ride, target, unlinked=True):
                    piece = self.join(pose, q_goal, cfg.hop_iterations)
                    if piece is not None:
                        chain.append((target, pose, piece))
                        break
            if cfg.verbose:
                print("back", ride.rail_part, "target", target - ride.pad, "joined", piece is not None,
                      "%.1f" % (time.perf_counter() - self.t0), flush=True)
            misses = 0 if piece is not None else misses + (1 if chain else 0)
        return chain

    def meet(self, back: list[tuple[int, FloatArray, FloatArray]],
             forward: list[tuple[int, FloatArray, FloatArray]]) -> FloatArray | None:
        """Joins of the backward ride's poses (the furthest first) to the forward ride's
        nearest one: a short join each, then longer ones (``bridges``)."""
        cfg = self.config
        pairs = []
        for _, pose, path in back[::-1][:3]:
            near = min(forward[1:], key=lambda f: float(pose_distance(f[1], pose, self.frame)))
            pairs.append(((near[1], near[2]), (pose, path)))
        for iterations in (cfg.hop_iterations, cfg.bridge_iterations):
            for n, (f, b) in enumerate(pairs):
                if self.stopped() or (iterations == cfg.bridge_iterations and n >= cfg.bridges):
                    break
                met = self._meet(f, b, iterations)
                if met is not None:
                    return met
        return None

    def _meet(self, forward: tuple[FloatArray, FloatArray], back: tuple[FloatArray, FloatArray],
              iterations: int) -> FloatArray | None:
        fpose, fpath = forward
        bpose, bpath = back
        piece = self.join(fpose, bpose, iterations)
        if piece is None:
            return None
        return np.concatenate([fpath, piece[1:], bpath[1:]])


def plan_hoop(engine: Any, q_start: ArrayLike, q_goal: ArrayLike, frame: TwistFrame,
              config: HoopConfig | None = None, search: Any = None, tolerance: float | None = None,
              should_stop: Callable[[], bool] | None = None,
              progress: Callable[[dict[str, Any]], None] | None = None, time_budget_s: float = 60.0) -> HoopResult:
    """Rides the loops apart (module doc). ``engine`` gives the exact checks and the clearance
    LP, ``search`` (default ``engine``) the sampled signed distances."""
    config = config or HoopConfig()
    t0 = time.perf_counter()
    q_start = np.asarray(q_start, dtype=float)
    q_goal = np.asarray(q_goal, dtype=float)
    search = engine if search is None else search
    L = float(engine.scale)
    tol = float(tolerance) if tolerance is not None else 0.001 * L
    stats: dict[str, Any] = {"algorithm": "hoop"}
    rides, why = linked_rides(engine, q_start, config.past_end)
    stats["geometry_s"] = time.perf_counter() - t0
    if not rides:
        return HoopResult(False, f"no linked loops: {why}", q_start[None].copy(), stats)
    rider = _Rider(engine, search, frame, config, tol, t0 + time_budget_s, should_stop, progress, t0)
    tried: list[str] = []
    best = q_start[None].copy()
    for first, k_first in rides:
        if rider.stopped():
            break
        done = rider.ride(first, q_start, k_first)
        tried.append(first.describe())
        forward = rider.history
        if done is None or first.other_linked(done[0][-1]):
            # the hoop part's wire still through the rail part's loop: ride back in the goal's class
            met = rider.ride_back(first, forward, q_goal) if forward else None
            tried.append(f"back {first.describe()}")
            if met is not None:
                met[0], met[-1] = q_start, q_goal
                stats.update(_stats(rider, t0, tried))
                return HoopResult(True, f"rode the loops apart ({'; '.join(tried[-2:])}; {len(met)} poses)",
                                  met, stats)
        if done is None:
            continue
        path, _ = done
        best = path
        # the second ride: the other part's loop, on the wire it is still threaded on
        seconds = [(r, k) for r, k in linked_rides(engine, path[-1], config.past_end)[0]
                   if r.rail_part != first.rail_part][::-1]
        ends = []
        for second, k_second in seconds:
            if rider.stopped():
                break
            more = rider.ride(second, path[-1], k_second)
            tried.append(f"then {second.describe()}")
            if more is not None:
                ends.append(np.concatenate([path, more[0][1:]]))
        for end_path in [*ends, path]:  # the first ride's end too: the goal's RRT-Connect may do the rest
            rider.report("to the goal", -1)
            tail = rider.join(end_path[-1], q_goal, config.goal_iterations)
            if tail is not None:
                full = np.concatenate([end_path, tail[1:]])
                full[0], full[-1] = q_start, q_goal
                stats.update(_stats(rider, t0, tried))
                return HoopResult(True, f"rode the loops apart ({'; '.join(tried[-2:])}; {len(full)} poses)",
                                  full, stats)
    stats.update(_stats(rider, t0, tried))
    return HoopResult(False, f"no ride took the loops apart (tried: {'; '.join(tried) or 'none, no time'})",
                      best, stats)


def _stats(rider: _Rider, t0: float, tried: list[str]) -> dict[str, Any]:
    return {"seconds": time.perf_counter() - t0, "joins": rider.joins, "joined": rider.joined,
            "connect_iterations": rider.iterations, "sampled": rider.sampled, "carried": rider.carried,
            "rides": list(tried)}


def main(argv: list[str]) -> int:
    import argparse

    from twinfit_core.freeflying.assembly import load_dataset_assembly
    from twinfit_core.freeflying.engine import TightFitEngine
    from twinfit_core.freeflying.planner import PlannerConfig, moving_twist_frame, search_engine

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("directory", help="a dataset assembly folder (0.obj, 1.obj, properties.json)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--budget", type=float, default=120.0, help="seconds")
    parser.add_argument("--verbose", action="store_true", help="a line per section")
    args = parser.parse_args(argv)
    a = load_dataset_assembly(args.directory)
    engine = TightFitEngine(a.static, a.moving)
    found = plan_hoop(engine, a.q_start, a.q_goal, moving_twist_frame(engine),
                      HoopConfig(seed=args.seed, verbose=args.verbose), time_budget_s=args.budget,
                      search=search_engine(engine, PlannerConfig().search_samples))
    print(found.success, found.message)
    print(found.stats)
    return 0 if found.success else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
