# Parameters of the twinfit planner node (twinfit_ros.planner_node):
#   ros2 run twinfit_ros planner_node --ros-args --params-file config/planner.yaml
twinfit_planner:
  ros__parameters:
    # Assembly registry (twinfit_core.registry); "" = built-in assembly only.
    # Relative paths are relative to the working directory (make up / demo run in the repository root).
    registry_path: config/assemblies.yaml
    # Extra directories request mesh paths may come from (besides the registry's allowed_mesh_dirs).
    allowed_mesh_dirs: [""]
    # Cell description (twinfit_core.cell.config.load_cell_config); "" = the built-in cell.
    cell_config: ""
    # Where plans are stored as <plan_id>.npz; "" = $TWINFIT_PLAN_DIR or ~/.cache/twinfit/plans.
    plan_dir: ""
    # Placement-search worker processes (1 = in the planner's worker thread).
    workers: 1
    # Largest accepted time_budget_s of a request (s).
    max_time_budget_s: 600.0
    # Budget of the free-flying planner when a relative path is not cached yet (s).
    free_flying_budget_s: 120.0
    # SearchPlacement feedback rate (Hz, at least 2).
    feedback_rate_hz: 4.0
    # Triangles per part in /twinfit/markers (faces are thinned beyond this).
    marker_max_triangles: 4000
    # false: path-wise IK without collision checks (kinematics, limits and joint steps only); for
    # debugging a cell model that is too conservative -- never for a real cell.
    check_collisions: true
    frame_id: world
    publish_markers: true
