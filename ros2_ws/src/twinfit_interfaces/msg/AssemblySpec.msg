# Which two-part assembly to plan. Either `name` (a key of config/assemblies.yaml,
# e.g. "builtin") or both mesh paths (accepted only inside the planner's
# `allowed_mesh_dirs`). Poses are in metres / unit quaternions, in the frame of
# the static part's mesh (REP 103).
string name
string static_mesh       # path of the static part B1 (OBJ/STL/PLY/GLB)
string moving_mesh       # path of the moving part B2
float64 scale            # mesh units -> metres; 0 = registry default (or 1.0)
bool use_poses           # true: the three poses below replace the registry's
geometry_msgs/Pose static_pose     # pose of B1's mesh
geometry_msgs/Pose assembled_pose  # pose of B2's mesh when assembled
geometry_msgs/Pose goal_pose       # a disassembled pose of B2
