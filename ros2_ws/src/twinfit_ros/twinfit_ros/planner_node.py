"""twinfit planner node: IK, free-flying and whole-assembly planning as ROS 2 services and an action.

One module because every service and the action share the node's worker thread, its bounded queue
and its caches; the message conversions and the markers are modules of their own.

Services: ``/twinfit/get_info`` (GetInfo), ``/twinfit/compute_ik`` (ComputeIK),
``/twinfit/plan_free_flying`` (PlanFreeFlying), ``/twinfit/plan_assembly`` (PlanAssembly).
Action: ``/twinfit/search_placement`` (SearchPlacement) -- one goal at a time: a goal sent while
another runs is REJECTED (not queued); cancel stops the search and returns the best plan found so far.
Latched (transient-local) topics: ``/twinfit/plan`` (Plan), ``/twinfit/markers`` (MarkerArray),
``/tf_static`` (TFMessage: the plan's frames, all in one message, replaced by the next plan's) and
``/twinfit/frames`` (the same frames, one TransformStamped each; see :mod:`twinfit_ros.markers`).

Heavy work (mesh loading, planning) runs on one worker thread; the services and the action wait for
it in a reentrant callback group on a multi-threaded executor, so get_info, parameter requests and
cancel requests are answered while a plan is computed. The queue is bounded: past one running and
``max_queued_requests`` waiting plan requests (plan_free_flying, plan_assembly, search_placement),
a request is refused at once with a message that starts with "busy", as is a request identical to
one already waiting or running (a client that retries does not pile up duplicates). The executor
has enough threads that the waiting requests never take the last ones get_info, compute_ik,
parameters and cancels need. ``free_flying_workers`` > 1 adds search
processes to free-flying planning (plan_free_flying, and planning an assembly without a stored
path), started afresh, not forked, as this process runs threads
(:mod:`twinfit_core.freeflying.search.parallel`). Bad requests never raise: the response says
``success: false`` with a one-line message. Plans are stored as ``<plan_dir>/<plan_id>.npz``
(:class:`twinfit_core.plan_store.PlanStore`: ids checked before any file access; damaged files
skipped with a warning), which the trajectory streamer reads by id. The name of a request with
custom meshes must be a plain id as well (:func:`twinfit_core.plan_store.check_name`).

Parameters (``--ros-args --params-file config/planner.yaml``): see ``config/planner.yaml``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseArray, TransformStamped
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, ShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage
from twinfit_core import __version__, se3
from twinfit_core.algorithms import ALGORITHMS, OBJECTIVES
from twinfit_core.datasets import default_registry_path
from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.exact_depth import DEFAULT_EXACT_DEPTH, check_exact_depth
from twinfit_core.plan import AssemblyPlan
from twinfit_core.plan_store import PlanStore, check_name
from twinfit_core.registry import (
    POSE_FIELDS,
    AssemblyEntry,
    AssemblyRegistry,
    build_assembly,
    builtin_registry,
    load_registry,
    load_relative_path,
)
from twinfit_interfaces.action import SearchPlacement
from twinfit_interfaces.msg import IKSolution, Plan
from twinfit_interfaces.srv import ComputeIK, GetInfo, PlanAssembly, PlanFreeFlying
from visualization_msgs.msg import MarkerArray

from twinfit_ros.markers import plan_frames, plan_markers
from twinfit_ros.plan_msgs import metrics_to_msg, plan_to_msg, pose_from_msg, pose_to_msg

ASSEMBLY_CACHE_SIZE = 8
SERVICE_REQUEST_DEPTH = 200  # requests a service keeps before they are taken (a burst of clients)


def searches_note(stats: dict[str, Any]) -> str:
    """Which of several parallel searches gave the result (its seed reproduces it alone)."""
    if int(stats.get("workers", 1)) <= 1:
        return ""
    return (f" [{stats['workers']} searches: worker {stats.get('worker', 0)}'s, seed {stats.get('worker_seed')}; "
            f"workers started by {stats.get('worker_start', '?')}]")


def default_plan_dir() -> Path:
    env = os.environ.get("TWINFIT_PLAN_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "twinfit" / "plans"


def _resolved(path: str) -> str:
    """A config path as compared between nodes ('' = the built-in default)."""
    return str(Path(path).expanduser().resolve()) if path else ""


def request_json(request: PlanAssembly.Request, plan_id: str, check_collisions: bool = True) -> str:
    """The request that produced ``plan_id`` as JSON (published on /twinfit/plan_request, so a bag
    holds what is needed to plan again: the regression test re-sends it), with the planner's
    ``check_collisions`` parameter."""
    spec = request.assembly

    def pose(p: Any) -> list[float]:
        return [p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
                p.orientation.z, p.orientation.w]

    return json.dumps({
        "plan_id": plan_id,
        "assembly": {"name": spec.name, "static_mesh": spec.static_mesh, "moving_mesh": spec.moving_mesh,
                     "scale": spec.scale, "use_poses": bool(spec.use_poses),
                     **{k: pose(getattr(spec, k)) for k in POSE_FIELDS}},
        "algorithm": request.algorithm, "objective": request.objective,
        "time_budget_s": request.time_budget_s, "valid_placements": int(request.valid_placements),
        "seed": int(request.seed), "check_collisions": bool(check_collisions),
    })


def request_from_json(text: str) -> PlanAssembly.Request:
    """The inverse of :func:`request_json` (the plan id is dropped)."""
    d = json.loads(text)
    req = PlanAssembly.Request()
    a = d["assembly"]
    req.assembly.name, req.assembly.static_mesh, req.assembly.moving_mesh = a["name"], a["static_mesh"], a["moving_mesh"]
    req.assembly.scale, req.assembly.use_poses = float(a["scale"]), bool(a["use_poses"])
    for k in POSE_FIELDS:
        p = getattr(req.assembly, k)
        v = a[k]
        p.position.x, p.position.y, p.position.z = v[:3]
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = v[3:]
    req.algorithm, req.objective = d["algorithm"], d["objective"]
    req.time_budget_s, req.valid_placements, req.seed = float(d["time_budget_s"]), d["valid_placements"], d["seed"]
    return req


class BusyError(TwinfitError):
    """The planner's queue is full (or the same request is already queued): try again later."""


def latched(depth: int = 1) -> QoSProfile:
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def check_budget(value: float, maximum: float, field_name: str = "time_budget_s") -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise InputError(f"{field_name} must be > 0 seconds, got {value}")
    if v > maximum:
        raise InputError(f"{field_name} {v:g} s exceeds the planner's max_time_budget_s {maximum:g} s")
    return v


def check_algorithm(algorithm: str, objective: str) -> tuple[str, str | None]:
    if algorithm not in ALGORITHMS:
        raise InputError(f"unknown algorithm {algorithm!r}; expected one of {', '.join(ALGORITHMS)}")
    if objective and objective not in OBJECTIVES:
        raise InputError(f"unknown objective {objective!r}; expected one of {', '.join(OBJECTIVES)} or ''")
    return algorithm, (objective or None)


class PlannerNode(Node):
    def __init__(self) -> None:
        super().__init__("twinfit_planner")
        default_registry = default_registry_path()
        self.declare_parameter("registry_path", str(default_registry) if default_registry else "")
        self.declare_parameter("allowed_mesh_dirs", [""])
        self.declare_parameter("cell_config", "")
        self.declare_parameter("execution_params", "")
        self.declare_parameter("plan_dir", "")
        self.declare_parameter("workers", 1)
        self.declare_parameter("free_flying_workers", 1)
        self.declare_parameter("free_flying_depth", DEFAULT_EXACT_DEPTH)
        self.declare_parameter("max_time_budget_s", 600.0)
        self.declare_parameter("free_flying_budget_s", 120.0)
        self.declare_parameter("feedback_rate_hz", 4.0)
        self.declare_parameter("marker_max_triangles", 4000)
        self.declare_parameter("frame_id", "world")
        self.declare_parameter("publish_markers", True)
        self.declare_parameter("check_collisions", True)
        self.declare_parameter("max_queued_requests", 2)

        self._free_flying_depth()  # a bad value stops the node at start, not at the first request
        self.max_queued = int(self.get_parameter("max_queued_requests").value)
        if not 0 <= self.max_queued <= 100:
            raise InputError(f"max_queued_requests must be in 0..100, got {self.max_queued}")
        self.registry = self._load_registry()
        self.cell = self._load_cell()
        self.operation = self._load_operation()
        plan_dir = str(self.get_parameter("plan_dir").value)
        self.plans = PlanStore(Path(plan_dir).expanduser() if plan_dir else default_plan_dir())
        self._assemblies: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
        self._engines: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
        self._cache_lock = threading.Lock()
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="twinfit-planner")
        self._stopping = threading.Event()
        self._goal_lock = threading.Lock()
        self._goal_active = False
        self._queue_lock = threading.Lock()
        self._jobs = 0  # plan requests running or waiting for the worker
        self._job_keys: set[bytes] = set()  # requests running or waiting, by their serialized bytes

        self.plan_pub = self.create_publisher(Plan, "/twinfit/plan", latched())
        self.marker_pub = self.create_publisher(MarkerArray, "/twinfit/markers", latched())
        self.frames_pub = self.create_publisher(TransformStamped, "/twinfit/frames", latched(depth=16))
        self.tf_static_pub = self.create_publisher(TFMessage, "/tf_static", latched())
        self.path_pub = self.create_publisher(PoseArray, "/twinfit/relative_path", latched())
        self.request_pub = self.create_publisher(String, "/twinfit/plan_request", latched(depth=10))

        quick = MutuallyExclusiveCallbackGroup()
        heavy = ReentrantCallbackGroup()
        # the services' default request history (depth 10) drops requests of a burst of clients
        # before they are taken, and those clients wait for ever: keep more, refuse them as busy
        requests = QoSProfile(depth=SERVICE_REQUEST_DEPTH, history=HistoryPolicy.KEEP_LAST,
                              reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
        self.create_service(GetInfo, "/twinfit/get_info", self.on_get_info, qos_profile=requests,
                            callback_group=quick)
        self.create_service(ComputeIK, "/twinfit/compute_ik", self.on_compute_ik, qos_profile=requests,
                            callback_group=quick)
        self.create_service(PlanFreeFlying, "/twinfit/plan_free_flying", self.on_plan_free_flying,
                            qos_profile=requests, callback_group=heavy)
        self.create_service(PlanAssembly, "/twinfit/plan_assembly", self.on_plan_assembly, qos_profile=requests,
                            callback_group=heavy)
        self._action = ActionServer(
            self, SearchPlacement, "/twinfit/search_placement", execute_callback=self.on_search_execute,
            goal_callback=self.on_search_goal, cancel_callback=lambda _goal: CancelResponse.ACCEPT,
            callback_group=heavy,
        )
        self.get_logger().info(
            f"twinfit planner ready: assemblies {self.registry.names(available_only=True)}, "
            f"plans in {self.plans.directory}"
        )

    # ------------------------------------------------------------------------------ configuration
    def _load_registry(self) -> AssemblyRegistry:
        path = str(self.get_parameter("registry_path").value)
        extra = [d for d in self.get_parameter("allowed_mesh_dirs").value if d]
        if not path:
            self.get_logger().warning("no registry_path: serving only the built-in assembly")
            return builtin_registry()
        registry = load_registry(path, extra_mesh_dirs=extra)
        if "builtin" not in registry.entries:
            entries = {"builtin": builtin_registry().entries["builtin"], **registry.entries}
            registry = AssemblyRegistry(entries, registry.allowed_mesh_dirs, registry.datasets_root)
        return registry

    def _load_cell(self) -> Any:
        from twinfit_core.cell.config import default_cell_config, load_cell_config

        path = str(self.get_parameter("cell_config").value)
        return load_cell_config(path) if path else default_cell_config()

    def _load_operation(self) -> Any:
        """The operation the streamer runs (its parameter file, ``execution_params``), which
        plan_assembly checks each plan against; "" = the default operation (built-in home).
        Warns when the streamer's file names another cell than this node plans in."""
        from twinfit_core.execution.operation import (
            OperationConfig,
            load_node_parameters,
            operation_config_from_parameters,
        )

        path = str(self.get_parameter("execution_params").value)
        if not path:
            return OperationConfig()
        params = load_node_parameters(path)
        ours = str(self.get_parameter("cell_config").value)
        theirs = str(params.get("cell_config", "")) if params.get("use_cell_config", True) else ours
        if _resolved(theirs) != _resolved(ours):
            self.get_logger().warning(
                f"the trajectory streamer's cell_config ({theirs or 'the built-in cell'}, in {path}) is not this "
                f"planner's ({ours or 'the built-in cell'}): plans are checked in another cell than they run in")
        return operation_config_from_parameters(params)

    @property
    def velocity_limit(self) -> float:
        return float(min(self.cell.limits.velocity))

    # ------------------------------------------------------------------------------ helpers
    @property
    def executor_threads(self) -> int:
        """Threads the executor needs: one per running or waiting plan request, one for a
        search_placement goal, and four for get_info, compute_ik, parameters, cancels and refusals."""
        return self.max_queued + 6

    def _run(self, fn: Callable[[], Any], key: bytes | None = None) -> Any:
        """Run ``fn`` on the worker thread and wait (this executor thread only). Refused at once
        (BusyError) when one job runs and ``max_queued_requests`` wait, or ``key`` (the request's
        bytes) is already running or waiting."""
        if self._stopping.is_set():
            raise TwinfitError("the planner is shutting down")
        with self._queue_lock:
            if key is not None and key in self._job_keys:
                raise BusyError("busy: the same request is already being planned; its plan is stored and "
                                "published on /twinfit/plan when done (get_info lists its id)")
            if self._jobs >= 1 + self.max_queued:
                raise BusyError(f"busy: {self._jobs} plan requests are running or waiting "
                                f"(max_queued_requests {self.max_queued}); try again later")
            self._jobs += 1
            if key is not None:
                self._job_keys.add(key)
        try:
            future: Future[Any] = self._worker.submit(fn)
            return future.result()
        finally:
            with self._queue_lock:
                self._jobs -= 1
                if key is not None:
                    self._job_keys.discard(key)

    def queue_full(self) -> bool:
        with self._queue_lock:
            return self._jobs >= 1 + self.max_queued

    def _entry(self, spec: Any) -> AssemblyEntry:
        name = (spec.name or "").strip()
        if (spec.static_mesh or spec.moving_mesh) and name and name not in self.registry.entries:
            check_name(name, "assembly.name")  # a new name for custom meshes: a plain id, never a path
        poses = None
        if spec.use_poses:
            poses = {k: pose_from_msg(getattr(spec, k), f"assembly.{k}") for k in POSE_FIELDS}
        return self.registry.request(spec.name, spec.static_mesh, spec.moving_mesh, float(spec.scale), poses)

    def _assembly(self, entry: AssemblyEntry) -> Any:
        """The loaded (preprocessed) assembly of an entry, cached by its files, scale and poses."""
        key = entry.cache_key()
        with self._cache_lock:
            if key in self._assemblies:
                self._assemblies.move_to_end(key)
                return self._assemblies[key]
        assembly = build_assembly(entry)
        with self._cache_lock:
            self._assemblies[key] = assembly
            while len(self._assemblies) > ASSEMBLY_CACHE_SIZE:
                self._assemblies.popitem(last=False)
        return assembly

    def _relative_path(self, entry: AssemblyEntry, assembly: Any) -> tuple[np.ndarray | None, str]:
        """The registry's stored path of the entry, checked (densified with the entry's ``densify``;
        :func:`~twinfit_core.path_import.check_imported_path`) and cached, with its report line;
        else ``(None, "")`` (the pipeline plans one)."""
        from twinfit_core.path_import import check_imported_path

        if entry.relative_path_file is None:
            return None, ""
        key = ("path", str(entry.relative_path_file), entry.densify, *entry.cache_key())
        with self._cache_lock:
            if key in self._assemblies:
                return self._assemblies[key]
        path, check = check_imported_path(
            load_relative_path(entry), assembly, cell=self.cell, densify_path=entry.densify,
            where=f"assembly {entry.name!r}: relative_path {entry.relative_path_file}",
            hint="densify: true in its registry entry", engine=self._engine(entry, assembly))
        with self._cache_lock:
            self._assemblies[key] = (path, check.summary())
        return path, check.summary()

    def _free_flying_depth(self) -> str:
        """How the free-flying planner's exact check measures depth (``free_flying_depth``)."""
        return check_exact_depth(self.get_parameter("free_flying_depth").value, "parameter free_flying_depth")

    def _engine(self, entry: AssemblyEntry, assembly: Any) -> Any:
        from twinfit_core.freeflying.geometry.engine import TightFitEngine

        depth = self._free_flying_depth()
        key = (*entry.cache_key(), depth)
        with self._cache_lock:
            if key in self._engines:
                return self._engines[key]
        engine = TightFitEngine(assembly.static, assembly.moving, exact_depth=depth)
        with self._cache_lock:
            self._engines[key] = engine
            while len(self._engines) > ASSEMBLY_CACHE_SIZE:
                self._engines.popitem(last=False)
        return engine

    def _should_stop(self, extra: Callable[[], bool] | None = None) -> Callable[[], bool]:
        return lambda: self._stopping.is_set() or (extra is not None and extra())

    def _plan(self, spec: Any, algorithm: str, objective: str, valid: int, budget: float, seed: int,
              progress: Callable[[Any], None] | None = None,
              should_stop: Callable[[], bool] | None = None,
              key: bytes | None = None) -> tuple[AssemblyPlan | None, Any, Any, str]:
        """Validate the request, plan on the worker thread; (plan, search result, assembly, the
        report line of the imported path's checks or '')."""
        from twinfit_core.pathwise.problem import PathwiseConfig
        from twinfit_core.pipeline import plan_assembly

        algorithm, objective_or_none = check_algorithm(algorithm, objective)
        budget = check_budget(budget, float(self.get_parameter("max_time_budget_s").value))
        if valid < 1:
            raise InputError("valid_placements must be >= 1")
        entry = self._entry(spec)

        def work() -> tuple[AssemblyPlan | None, Any, Any, str]:
            assembly = self._assembly(entry)
            relative_path, path_note = self._relative_path(entry, assembly)
            pathwise = PathwiseConfig(check_collisions=bool(self.get_parameter("check_collisions").value))
            plan, search = plan_assembly(
                assembly, algorithm, objective=objective_or_none, valid_target=int(valid),
                time_budget_s=budget, seed=int(seed), workers=int(self.get_parameter("workers").value),
                cell=self.cell, progress=progress, should_stop=self._should_stop(should_stop),
                left_grasp=entry.left_grasp, right_grasp=entry.right_grasp, relative_path=relative_path,
                pathwise=pathwise, operation=self.operation,
                freeflying_budget_s=float(self.get_parameter("free_flying_budget_s").value),
                freeflying_workers=self.get_parameter("free_flying_workers").value,
                freeflying_depth=self._free_flying_depth(),
            )
            if plan is not None:
                self.plans.save(plan)
                self._publish(plan, assembly)
            return plan, search, assembly, path_note

        return self._run(work, key)

    def _publish(self, plan: AssemblyPlan, assembly: Any) -> None:
        msg = plan_to_msg(plan, self.velocity_limit, str(self.get_parameter("frame_id").value))
        self.plan_pub.publish(msg)
        stamp = self.get_clock().now().to_msg()
        rel = msg.relative_path
        rel.header.stamp = stamp
        self.path_pub.publish(rel)
        frames = plan_frames(plan, self.cell, stamp, str(self.get_parameter("frame_id").value))
        self.tf_static_pub.publish(TFMessage(transforms=frames))
        for frame in frames:
            self.frames_pub.publish(frame)
        if self.get_parameter("publish_markers").value:
            self.marker_pub.publish(plan_markers(plan, assembly, self.cell, stamp,
                                                 str(self.get_parameter("frame_id").value),
                                                 int(self.get_parameter("marker_max_triangles").value)))

    def _fail(self, response: Any, exc: BaseException, what: str) -> Any:
        response.success = False
        if isinstance(exc, TwinfitError):
            response.message = str(exc)
        else:  # a bug or an unexpected library error: keep serving, say what happened
            response.message = f"internal error during {what}: {type(exc).__name__}: {exc}"
            self.get_logger().error(f"{what} failed: {exc!r}")
        self.get_logger().warning(f"{what}: {response.message}")
        return response

    # ------------------------------------------------------------------------------ services
    def on_get_info(self, _request: GetInfo.Request, response: GetInfo.Response) -> GetInfo.Response:
        response.version = __version__
        response.assemblies = self.registry.names(available_only=True)
        response.algorithms = list(ALGORITHMS)
        try:
            response.plan_ids = self.plans.ids(warn=self.get_logger().warning)
        except Exception as exc:  # noqa: BLE001 - get_info must answer whatever the store holds
            self.get_logger().error(f"get_info: cannot list the plan store: {exc!r}")
            response.plan_ids = []
        return response

    def on_compute_ik(self, request: ComputeIK.Request, response: ComputeIK.Response) -> ComputeIK.Response:
        from twinfit_core.kinematics.ur5e import T_BASE_LINK_BASE, ik

        try:
            if request.arm not in ("left", "right"):
                raise InputError(f"arm must be 'left' or 'right', got {request.arm!r}")
            T_link = pose_from_msg(request.pose, "pose")
            T_base = T_BASE_LINK_BASE @ T_link  # base_link -> base is a rotation by pi about z (self-inverse)
            tool = None if request.flange else self.cell.tool.tool0_tcp
            sol, valid = ik(T_base[None], self.cell.kinematics.params, tool=tool)
            response.solutions = [
                IKSolution(branch=k, positions=[float(v) for v in sol[0, k]]) for k in range(8) if valid[0, k]
            ]
            response.success = bool(response.solutions)
            response.message = (f"{len(response.solutions)} solutions" if response.solutions
                                else f"pose is out of reach of the {request.arm} arm")
        except Exception as exc:  # noqa: BLE001 - the node must keep serving
            return self._fail(response, exc, "compute_ik")
        return response

    def on_plan_free_flying(self, request: PlanFreeFlying.Request,
                            response: PlanFreeFlying.Response) -> PlanFreeFlying.Response:
        from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying
        from twinfit_core.pipeline import relative_poses

        try:
            budget = check_budget(request.time_budget_s, float(self.get_parameter("max_time_budget_s").value))
            entry = self._entry(request.assembly)

            def work() -> Any:
                assembly = self._assembly(entry)
                engine = self._engine(entry, assembly)
                q_start, q_goal = relative_poses(assembly)
                config = PlannerConfig(seed=int(request.seed), time_budget_s=budget,
                                       workers=self.get_parameter("free_flying_workers").value,
                                       max_iterations=int(request.max_iterations) or None)
                result = plan_free_flying(engine, q_start, q_goal, config, should_stop=self._should_stop())
                return result, part_warnings(assembly)

            result, warnings = self._run(work, b"plan_free_flying\0" + bytes(serialize_message(request)))
            path = np.asarray(result.path, dtype=float)
            response.success = bool(result.success)
            stats = dict(result.stats or {})
            response.message = str(result.message) + searches_note(stats) + warnings_note(warnings)
            response.relative_path.header.frame_id = "twinfit_static_part"
            response.relative_path.poses = [pose_to_msg(T) for T in path]
            response.iterations = int(result.iterations)
            response.searches = int(stats.get("workers", 1))
            response.result_seed = int(stats.get("worker_seed", request.seed))
            response.tree_size = int(result.tree_size)
            response.planning_s = float(result.planning_s)
            # None where the exact check did not run (the budget ended first): not a number
            response.max_penetration_m = _stat(stats, "max_penetration", "max_penetration_m")
            response.min_clearance_m = _stat(stats, "min_clearance", "min_clearance_m")
            if len(path) > 1:
                dt, dr = se3.distance(path[:-1], path[1:])
                response.length_translation_m = float(np.sum(dt))
                response.length_rotation_rad = float(np.sum(dr))
        except Exception as exc:  # noqa: BLE001 - the node must keep serving
            return self._fail(response, exc, "plan_free_flying")
        return response

    def on_plan_assembly(self, request: PlanAssembly.Request,
                         response: PlanAssembly.Response) -> PlanAssembly.Response:
        try:
            plan, search, assembly, path_note = self._plan(
                request.assembly, request.algorithm, request.objective, int(request.valid_placements),
                request.time_budget_s, request.seed, key=b"plan_assembly\0" + bytes(serialize_message(request)))
            note = warnings_note(part_warnings(assembly)) + (f"; {path_note}" if path_note else "")
            if plan is None:
                response.success = False
                response.message = (f"no valid placement in {search.trials} trials "
                                    f"({search.stopped_reason}; failures: {dict(search.failures)})") + note
                return response
            self.request_pub.publish(String(data=request_json(
                request, plan.plan_id, bool(self.get_parameter("check_collisions").value))))
            response.success = True
            response.message = (f"plan {plan.plan_id}: {search.valid} valid of {search.trials} trials, "
                                f"makespan {plan.metrics.get('makespan_deg', math.nan):.1f} deg") + note
            response.plan = plan_to_msg(plan, self.velocity_limit, str(self.get_parameter("frame_id").value))
        except Exception as exc:  # noqa: BLE001 - the node must keep serving
            return self._fail(response, exc, "plan_assembly")
        return response

    # ------------------------------------------------------------------------------ action
    def on_search_goal(self, _goal: SearchPlacement.Goal) -> GoalResponse:
        with self._goal_lock:
            if self._goal_active or self._stopping.is_set():
                self.get_logger().warning("search_placement: rejected, another goal is running")
                return GoalResponse.REJECT
            if self.queue_full():
                self.get_logger().warning("search_placement: rejected, busy (the plan queue is full)")
                return GoalResponse.REJECT
            self._goal_active = True
        return GoalResponse.ACCEPT

    def on_search_execute(self, goal_handle: Any) -> SearchPlacement.Result:
        try:
            return self._search(goal_handle)
        finally:
            with self._goal_lock:
                self._goal_active = False

    def _search(self, goal_handle: Any) -> SearchPlacement.Result:
        goal = goal_handle.request
        result = SearchPlacement.Result()
        t0 = time.monotonic()
        state: dict[str, Any] = {"trials": 0, "valid": 0, "best_makespan_deg": math.nan}
        state_lock = threading.Lock()

        def progress(info: Any) -> None:
            if info.get("stage") == "free_flying":
                return
            with state_lock:
                for key in state:
                    if info.get(key) is not None:
                        state[key] = info[key]

        cancelled = lambda: bool(goal_handle.is_cancel_requested)  # noqa: E731
        try:
            future = _submit_async(lambda: self._plan(goal.assembly, goal.algorithm, goal.objective,
                                                      int(goal.valid_placements), goal.time_budget_s,
                                                      goal.seed, progress, cancelled))
            period = 1.0 / max(float(self.get_parameter("feedback_rate_hz").value), 2.0)
            while True:
                try:
                    future.result(timeout=period)
                    break
                except TimeoutError:
                    pass
                feedback = SearchPlacement.Feedback()
                with state_lock:
                    feedback.trials = int(state["trials"])
                    feedback.valid = int(state["valid"])
                    feedback.best_makespan_deg = float(state["best_makespan_deg"])
                feedback.elapsed_s = time.monotonic() - t0
                self._goal_call(goal_handle.publish_feedback, feedback)
            plan, search, _, path_note = future.result()
        except Exception as exc:  # noqa: BLE001 - the node must keep serving
            result.success = False
            result.message = str(exc) if isinstance(exc, TwinfitError) else f"internal error: {exc!r}"
            result.elapsed_s = time.monotonic() - t0
            self.get_logger().warning(f"search_placement: {result.message}")
            self._goal_call(goal_handle.canceled if goal_handle.is_cancel_requested else goal_handle.abort)
            return result
        result.trials = int(search.trials)
        result.valid = int(search.valid)
        result.elapsed_s = time.monotonic() - t0
        result.makespans_deg = [float(v.metrics.get("makespan_deg", math.nan)) for v in search.placements]
        if plan is not None:
            result.success = True
            result.best_plan_id = plan.plan_id
            result.best_metrics = metrics_to_msg(plan.metrics, plan.cell_bounds)
            result.message = f"best plan {plan.plan_id} of {search.valid} valid placements ({search.stopped_reason})"
        else:
            result.success = False
            result.message = f"no valid placement in {search.trials} trials ({search.stopped_reason})"
        if path_note:
            result.message += f"; {path_note}"
        if goal_handle.is_cancel_requested:
            result.message = "cancelled: " + result.message
            self._goal_call(goal_handle.canceled)
        else:
            self._goal_call(goal_handle.succeed if plan is not None else goal_handle.abort)
        return result

    def _goal_call(self, method: Callable[..., Any], *args: Any) -> None:
        """A goal-handle call; while the node shuts down its publishers may be gone: then skip it."""
        try:
            method(*args)
        except Exception as exc:  # noqa: BLE001 - rclpy raises RCLError once the context is shut down
            if not self._stopping.is_set():
                raise
            self.get_logger().debug(f"goal update skipped during shutdown: {exc}")

    # ------------------------------------------------------------------------------ shutdown
    @property
    def goal_active(self) -> bool:
        with self._goal_lock:
            return self._goal_active

    def shutdown(self) -> None:
        self._stopping.set()
        self._worker.shutdown(wait=True, cancel_futures=True)


def _submit_async(fn: Callable[[], Any]) -> Future[Any]:
    """Run ``fn`` (which itself waits for the worker) on a helper thread; a future of its result."""
    future: Future[Any] = Future()

    def run() -> None:
        try:
            future.set_result(fn())
        except BaseException as exc:  # noqa: BLE001 - handed to the waiting thread
            future.set_exception(exc)

    threading.Thread(target=run, name="twinfit-search", daemon=True).start()
    return future


def _spin(executor: MultiThreadedExecutor, stopped: threading.Event, errors: list[BaseException]) -> None:
    """Spins until the executor or the context shuts down, then tells the main thread (an error
    a callback raised goes to ``errors``: the main thread raises it after the wind-down)."""
    try:
        executor.spin()
    except (ExternalShutdownException, ShutdownException):
        pass
    except BaseException as exc:  # noqa: BLE001 - handed to the main thread
        errors.append(exc)
    finally:
        stopped.set()


def part_warnings(assembly: Any) -> list[str]:
    """What loading the assembly's parts warned about (an open mesh), in part order."""
    return [w for part in (getattr(assembly, "static", None), getattr(assembly, "moving", None))
            if part is not None for w in getattr(getattr(part, "report", None), "warnings", ())]


def warnings_note(warnings: list[str]) -> str:
    """The parts' warnings for a response's message ('' when there are none)."""
    return "".join(f"; warning: {w}" for w in warnings)


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        node = PlannerNode()
    except TwinfitError as exc:
        print(f"twinfit planner: error: {exc}", flush=True)
        rclpy.try_shutdown()
        raise SystemExit(2) from None
    executor = MultiThreadedExecutor(num_threads=node.executor_threads)
    executor.add_node(node)
    # The executor blocks in its wait set on its own thread and the main thread sleeps until a
    # signal: a main loop of spin_once with a timeout would wake up all the time and take CPU
    # from the searches on a machine with few cores.
    errors: list[BaseException] = []
    spinner = threading.Thread(target=_spin, args=(executor, stop, errors), name="twinfit-executor", daemon=True)
    spinner.start()
    try:
        while not stop.is_set():  # is_set takes no lock: safe against the signal handler's set()
            time.sleep(0.5)
        # wind down while the context is valid: running work sees should_stop, a running goal
        # ends (aborted or cancelled) and its status is still published by the executor
        node._stopping.set()
        deadline = time.monotonic() + 5.0
        while node.goal_active and spinner.is_alive() and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        node.shutdown()
        executor.shutdown(timeout_sec=5.0)
        spinner.join(timeout=5.0)
        node.destroy_node()
        rclpy.try_shutdown()
    if errors:
        raise errors[0]


def _stat(stats: dict, *keys: str) -> float:
    """The first of ``keys`` in ``stats`` that holds a number, else NaN."""
    for key in keys:
        value = stats.get(key)
        if isinstance(value, (int, float)):
            return float(value)
    return math.nan


if __name__ == "__main__":
    main()

