# Metrics of one plan (SI units; makespan also in degrees as published).
float64 makespan_deg      # sum over segments of the largest joint rotation of either arm
float64 makespan_s        # the same at the configured joint velocity limit
float64 path_error_m      # one-sided Hausdorff distance of B2's realized relative path
float64 path_error_bound_m  # the joint-space bound on that error
uint32 trials             # placements tried
uint32 valid              # valid placements found
float64 success_rate      # valid / trials
float64 planning_s        # wall time of the planning
uint32 waypoints          # number of poses of the relative path
CellBounds cell_bounds
