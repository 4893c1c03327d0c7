# The published table (twinfit experiment --sweep config/sweep_paper.yaml --workers 2): the four
# assemblies x the three algorithms x three seeds, in our cell and the published one, each with the
# full collision model and the published arms-only one (twinfit_core.sweep). The relative paths are
# config/paths/<assembly>.npy. Every cell stops at `valid` valid placements or its own budget.
assemblies: [az, abc, "16505", "06397"]
algorithms: [single_cpw, dual_cpw, gpw]
seeds: [0, 1, 2]
options:
  - {}                                            # two UR5e + 2F-85, full model
  - {collision_model: arms_only}                  # the same cell, arm links only
  - {cell: paper, collision_model: full}          # the published simulated UR5, part on the tool axis
  - {cell: paper, collision_model: arms_only}     # the published setup
valid: 100
time_budget_s: 22
