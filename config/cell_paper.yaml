# twinfit cell of the published numbers: two simulated UR5 (CB series) across a table, each holding
# its part on the tool axis with no gripper bodies, arm links only in the collision model.
# `twinfit plan|experiment --cell paper` (twinfit_core.cell.choice). SI units (m, rad); the keys and
# frames are those of config/cell.yaml (twinfit_core.cell.config).
#
# Where the numbers come from: the reference implementation's public configuration files give the
# UR5 DH lengths below and, per assembly, the DH d6 of the simulated arm = the distance along the tool
# axis from the wrist-3 joint's DH frame 5 to the held part (part_d6; their lab cell's UR5e used
# 0.2746 = UR5e d6 0.0996 + 0.175 of gripper). Here the arm keeps the UR5's own d6 (its flange,
# 0.0823, Universal_Robots_ROS2_Description config/ur5/default_kinematics.yaml) and the TCP sits
# part_d6 - d6 beyond the flange, which gives the same forward kinematics as the reference's chain.
# The bases, table and limits are those of config/cell.yaml, so that a difference from the default
# cell comes from the arm, the tool or the collision model.
kinematics:
  model: ur5_cb
  d1: 0.074
  a2: -0.4251
  a3: -0.39215
  d4: 0.10915
  d5: 0.09465
  d6: 0.0823
  # the capsule model's upper-arm / forearm tube planes along the joint axes (ur5.urdf.xacro of
  # ur_description: shoulder_offset 0.13585, elbow 0.13585 - 0.1197)
  shoulder_offset: 0.13585
  elbow_offset: 0.01615
# arms_only: self- and arm-arm contacts of the arm links only (the published simulation's model);
# --collision-model full adds the parts and the table
collision_model: arms_only
placement_rotations: euler                # the placement search turns the part by three uniform Euler angles, as the reference code
arms:
  left:                               # R1, holds the static part B1
    base_xyz: [-0.45, 0.0, 0.0]
    base_rpy: [0.0, 0.0, 3.141592653589793]
  right:                              # R2, holds the moving part B2
    base_xyz: [0.45, 0.0, 0.0]
    base_rpy: [0.0, 0.0, 0.0]
table: {size_x: 1.6, size_y: 1.0, height: 0.75}
tool:
  gripper: none                       # no gripper bodies: the part is held at the TCP
  tcp_xyz: [0.0, 0.0, 0.1254]         # without an assembly (twinfit ik --cell): az's and 16505's TCP
  tcp_rpy: [0.0, 0.0, 0.0]
  # per assembly (registry names): the reference's d6 (m); TCP = (0, 0, part_d6 - kinematics.d6)
  part_d6: {az: 0.2077, abc: 0.2480, "16505": 0.2077, "06397": 0.2577}
  # other assemblies: d6 + this + the larger part's radius (half its diameter): the published TCPs of
  # az, abc and 16505 lie 0.035-0.065 m (mean 0.05) beyond that radius (06397's long thin base is the outlier)
  part_d6_clearance: 0.05
# no gripper bodies; the block stays for the openings the planner computes (they move nothing here)
gripper: {stroke: 0.085, default_opening: 0.085, knuckle_closed_rad: 0.7929}
joint_limits:
  lower: [-6.283185307179586, -6.283185307179586, -3.141592653589793, -6.283185307179586,
    -6.283185307179586, -6.283185307179586]
  upper: [6.283185307179586, 6.283185307179586, 3.141592653589793, 6.283185307179586,
    6.283185307179586, 6.283185307179586]
  velocity: [3.141592653589793, 3.141592653589793, 3.141592653589793, 3.141592653589793,
    3.141592653589793, 3.141592653589793]
  acceleration: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0]
  jerk: [50.0, 50.0, 50.0, 50.0, 50.0, 50.0]
safety_margin: 0.01
obstacles: []
