# Parameters of the twinfit planner node (twinfit_ros.planner_node):
#   ros2 run twinfit_ros planner_node --ros-args --params-file config/planner.yaml
# Relative paths are relative to the working directory (make up and make demo run in the
# repository root). Units: seconds, hertz, counts.
twinfit_planner:
  ros__parameters:
    # Assembly registry file (twinfit_core.registry); "" = the built-in assembly only.
    registry_path: config/assemblies.yaml
    # Extra directories that request mesh paths may come from, besides the registry's own
    # allowed_mesh_dirs (paths are resolved, symlinks included, before the check).
    allowed_mesh_dirs: [""]
    # Cell description file (twinfit_core.cell.config.load_cell_config); "" = the built-in cell.
    cell_config: ""
    # The trajectory streamer's parameter file. Plans are checked against the operation it runs
    # (its home, pick step and approach/retreat distances) and only executable plans are returned;
    # "" = the default operation. An unreadable file stops the node at start. The launch files
    # pass the streamer's own file here.
    execution_params: config/execution.yaml
    # Directory of the plan store (<plan_id>.npz); "" = $TWINFIT_PLAN_DIR or ~/.cache/twinfit/plans.
    plan_dir: ""
    # Placement-search worker processes (1 = in the planner's worker thread).
    workers: 1
    # Free-flying searches run at once, each with its own seed (plan_free_flying, and
    # plan_assembly / search_placement for an assembly without a stored relative path): of the
    # paths that pass the exact check, the one found in the fewest iterations wins
    # (twinfit_core.freeflying.search.parallel). Each extra search is a fresh process that rebuilds
    # the engine from the disk cache: worth it only with that many free cores.
    free_flying_workers: 1
    # How the free-flying planner's final exact check measures a colliding pose's depth:
    # "points" (exact point-mesh distances at the dense surface samples; poses still too deep are
    # repaired on exact values) or "field" (the distance fields at the same samples: faster, but
    # only accurate to about the field resolution, which can exceed the tolerance). A bad value
    # stops the node at start. See docs/freeflying.md.
    free_flying_depth: points
    # Largest time_budget_s a request may ask for (s).
    max_time_budget_s: 600.0
    # Time budget of the free-flying planner when an assembly's relative path is neither stored
    # nor cached yet (s).
    free_flying_budget_s: 120.0
    # SearchPlacement feedback rate (Hz; at least 2 is used).
    feedback_rate_hz: 4.0
    # Triangles per part in /twinfit/markers (faces are thinned beyond this).
    marker_max_triangles: 4000
    # false: path-wise IK without collision checks (kinematics, limits and joint steps only); for
    # debugging a cell model that is too conservative -- never for a real cell.
    check_collisions: true
    # Frame of the published plan, markers and frames (the cell's world frame).
    frame_id: world
    # Publish /twinfit/markers for each plan (the parts, B2's path and the cell).
    publish_markers: true
    # Plan requests (plan_free_flying, plan_assembly, search_placement) that may wait behind the
    # running one; past them a request is refused at once with "busy ..." (as is one identical to
    # a request already waiting or running), so clients that retry do not pile up work.
    max_queued_requests: 2
