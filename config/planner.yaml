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
    # The trajectory streamer's parameter file: plans are checked against the operation it runs
    # (its home, pick step, approach/retreat distances: what every plan passes through) and only
    # executable ones are returned; "" = the default operation. The cell launch file sets it to
    # the file it gives the streamer.
    execution_params: config/execution.yaml
    # Where plans are stored as <plan_id>.npz; "" = $TWINFIT_PLAN_DIR or ~/.cache/twinfit/plans.
    plan_dir: ""
    # Placement-search worker processes (1 = in the planner's worker thread).
    workers: 1
    # Free-flying searches at once (/twinfit/plan_free_flying, and plan_assembly / search_placement
    # when the assembly has no stored relative path), each with its own seed; the path found in the
    # fewest iterations that passes the exact check wins (twinfit_core.freeflying.parallel). The
    # extra searches are processes that build the engine again from the disk cache (~1.5 s start-up
    # on the built-in); worth it only with that many free cores (the registry's abc, seeds 0-4,
    # 60 s: 4 of 5 found with 1, 5 of 5 with 2 on 2 cores; bench/service_workers.py; measured before
    # the goal fade of the sliding search, which makes the slow seeds rarer: PlannerConfig).
    free_flying_workers: 1
    # How the free-flying planner's final exact check measures a colliding pose's depth (the same
    # for plan_assembly / search_placement when they plan the path): "points" (exact point-mesh
    # distances at the dense surface samples; poses still too deep are repaired on exact values)
    # or "field" (the distance fields at the same samples: faster, but only accurate to about their
    # resolution, which on the dataset's parts is several times the tolerance). Registry entries
    # by points, seeds 0-4, one search (bench/records/freeflying-registry-scales-points-1worker.json):
    # abc 4/5 in 21.8-47.2 s (3/5 with the goal fade: other seeds are slow now; over 25 seeds it makes
    # searches above 6,000 iterations rarer, 4 -> 1), 06397 5/5 in 17.8-20.3 s, 09301 5/5 in 32.4-39.9 s (search and
    # post-processing); 16505 0/5 (its bend needs ~0.00007 m, the tolerance allows 0.000045 m).
    free_flying_depth: points
    # Placement region (documentation; not a node parameter -- twinfit_core.pathwise.placement):
    #   default (region_from_cell): the sampled part's centroid in a world box centred between the
    #   two bases 0.35 m up, half extents 0.1 m along the base line and 0.15 m across/up, rotations
    #   uniform on SO(3). The published reference code samples a 1 x 1 x 0.7 m box (0.2-0.9 m above
    #   the moving arm's base) with three uniform Euler angles; mapped onto this cell
    #   (PlacementRegion((0, 0, 0.55), (0.5, 0.5, 0.35), rotations="euler")) it gives 9.0% success
    #   for dual CPW-IK on 16505 (7.3% with uniform rotations) against 13-15% for the default.
    #   Orientation matters most (dual CPW-IK on 16505: 0% success with B1's z axis -- 55 deg from
    #   B2's approach -- pointing away from the moving arm, 23-28% pointing at it; position within
    #   these boxes matters less): toward_moving_arm_region(problem, algorithm,
    #   90 deg) keeps the box and turns the parts so that B2 arrives from the moving arm's half-space.
    #   Success (same seed, 150-200 trials): 16505 single 16.0 -> 27.3%, dual 13.0 -> 29.5%,
    #   GPW 18.7 -> 35.3% (published 19.4 / 28.6 / 24.5%); builtin single 60.7 -> 73.3%,
    #   dual 47.3 -> 65.3%, GPW 50.0 -> 65.3%. Cap 60 / 75 / 120 deg: 23.5 / 30.0 / 18.5% (16505 dual).
    #   It stays opt-in (PlacementSearch(region=...), pipeline.plan_assembly(region=...)) because
    #   switching the default changes every seeded plan (bags/reference would have to be re-recorded).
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
    # Plan requests (plan_free_flying, plan_assembly, search_placement) waiting behind the running
    # one; past them a request is refused at once with "busy ..." (as is one identical to a request
    # already waiting or running), so clients that retry do not pile up work.
    max_queued_requests: 2
