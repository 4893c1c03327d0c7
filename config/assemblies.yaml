# The assembly registry of the twinfit planner (twinfit_core.registry): the one list of the
# assemblies, of the dataset folders and of their scales (twinfit_core.datasets reads the dataset
# entries for the experiments and the benchmarks).
#
# Each entry is one of:
#   builtin: true                      the built-in assembly (no files needed)
#   dataset: puzzle/az                 a folder of the tight-assemblies dataset (0.obj, 1.obj, properties.json)
#                                      below $TWINFIT_DATASETS (default <repo>/../shared/datasets/tight-assemblies)
#   static_mesh: PATH / moving_mesh: PATH   two mesh files inside allowed_mesh_dirs
# and may give:
#   scale: mesh units -> metres (dataset parts are about 2 units large; the published scales are used)
#   static_pose / assembled_pose / goal_pose: [x, y, z, a, b, c] (metres, R = Rx(c) Ry(b) Rz(a)),
#       [x, y, z, qx, qy, qz, qw] or {xyz: [...], quat: [...]}
#   left_grasp (B1 in the left TCP frame) / right_grasp (B2 in the right TCP frame): same forms
#   relative_path: a path file (csv/npz/json/npy, twinfit_core.freeflying.read_path) of B2 in B1's frame,
#       disassembled goal -> assembled; planning then skips the free-flying planner
#   densify: true                      re-interpolate relative_path in SE(3) to the path-wise IK's step bounds
#       (without it, a step beyond them is refused with its size and pose index)
# Entries whose files are missing are listed but refused with a clear message.
#
# Requests (AssemblySpec) may give mesh paths; they are accepted only inside these directories
# (symlinks resolved, no '..' escapes). Relative entries are relative to this file's directory.
allowed_mesh_dirs:
  - "${TWINFIT_DATASETS}"
  - "~/.local/share/twinfit/meshes"

assemblies:
  builtin:
    builtin: true
    # checked disassembly path (scripts/make_builtin_path.py): planning skips the free-flying planner
    relative_path: paths/builtin.csv
    description: the built-in bayonet (keyed shaft through a keyhole plate; no files needed)
  az:
    dataset: puzzle/az
    relative_path: paths/az.npy
    scale: 0.07
    description: tight puzzle 'az' of the published two-arm results
  abc:
    dataset: puzzle/abc_light
    relative_path: paths/abc.npy
    scale: 0.1
    description: tight puzzle 'abc' of the published two-arm results
  "16505":
    dataset: general/16505
    relative_path: paths/16505.npy
    scale: 0.09
    description: Fusion 360 assembly 16505 of the published two-arm results
  "06397":
    dataset: general/06397
    relative_path: paths/06397.npy
    scale: 0.25
    description: Fusion 360 assembly 06397 of the published two-arm results (touching)
  alpha:
    dataset: puzzle/alpha
    scale: 0.1
    description: the alpha puzzle
  "09301":
    dataset: general/09301
    scale: 0.1
    description: Fusion 360 assembly 09301 (touching in about 2,000 places)
