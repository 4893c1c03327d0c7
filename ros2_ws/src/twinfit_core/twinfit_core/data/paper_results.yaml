# The published numbers of the two-arm placement-search paper, reported beside this code's own by
# `twinfit experiment` (twinfit_core.experiment, twinfit_core.experiment_report).

# the assemblies of the published tables (registry names, config/assemblies.yaml)
assemblies: ["az", "abc", "16505", "06397"]

# success rate (valid placements / trials) per algorithm and assembly
success_rate:
  single_cpw: {"az": 0.021, "abc": 0.124, "16505": 0.194, "06397": 0.033}
  dual_cpw: {"az": 0.225, "abc": 0.253, "16505": 0.286, "06397": 0.235}
  gpw: {"az": 0.156, "abc": 0.128, "16505": 0.245, "06397": 0.150}

# reductions (%) against single-arm CPW-IK, averaged over the four assemblies
reduction_pct:
  makespan_mean: {dual_cpw: 15.9, gpw: 50.2}
  makespan_best: {dual_cpw: 14.4, gpw: 39.5}
  path_error_mean: {dual_cpw: 30.2}

# the published reference code run on this code's development machine (it found no valid
# placement with the other algorithms)
reference_code:
  - assembly: "16505"
    algorithm: dual_cpw
    success_rate: 0.122
    seconds_per_valid: 36.7
    makespan_best_deg: 92.8
    makespan_median_deg: 129.3
    waypoints: 1501
