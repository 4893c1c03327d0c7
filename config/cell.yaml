# twinfit cell: two UR5e + Robotiq 2F-85 across a table. SI units (m, rad).
# Frames: world z up at the table-top centre; arms.<arm>.base_* = pose of the arm's 'base'
# frame (DH frame 0; base_link = base turned by pi about z); rpy = URDF Rz(y) Ry(p) Rx(r);
# tool.tcp_* = TCP in tool0 (flange).
# Loaded by twinfit_core.cell.config.load_cell_config; config/cell.urdf is generated from it
# (twinfit_core.cell.urdf.write_cell_urdf) and must be regenerated after a change.
# the arms' model (both arms): standard DH lengths (m) of kinematics.ur5e's fk/ik
# (Universal_Robots_ROS2_Description config/ur5e/default_kinematics.yaml) and the capsule model's
# upper-arm / forearm tube planes along the joint axes (physical_parameters.yaml)
kinematics: {model: ur5e, d1: 0.1625, a2: -0.425, a3: -0.3922, d4: 0.1333, d5: 0.0997, d6: 0.0996,
  shoulder_offset: 0.138, elbow_offset: 0.007}
# full: arms, grippers, parts, table and obstacles; arms_only: the arm links only (config/cell_paper.yaml)
collision_model: full
arms:
  left:                               # R1, holds the static part B1
    base_xyz: [-0.45, 0.0, 0.0]       # m
    base_rpy: [0.0, 0.0, 3.141592653589793]   # rad: faces the right arm across the table
  right:                              # R2, holds the moving part B2
    base_xyz: [0.45, 0.0, 0.0]        # m
    base_rpy: [0.0, 0.0, 0.0]         # rad
# solid table block centred on the world origin, top at z = 0: edge lengths along x and y and
# its height below the top (m)
table: {size_x: 1.6, size_y: 1.0, height: 0.75}
tool:                                 # TCP in tool0: between the 2F-85 fingertips
  tcp_xyz: [0.0, 0.0, 0.16]           # m
  tcp_rpy: [0.0, 0.0, 0.0]            # rad
# Robotiq 2F-85: stroke = largest opening between the finger pads (m), default_opening = the
# opening of an open gripper (m), knuckle_closed_rad = robotiq_85_left_knuckle_joint at opening 0
gripper: {stroke: 0.085, default_opening: 0.085, knuckle_closed_rad: 0.7929}
# per joint of one UR5e (both arms), order shoulder_pan ... wrist_3: position range (rad),
# velocity (rad/s), acceleration (rad/s^2), jerk (rad/s^3); execution and the planner use these
joint_limits:
  lower: [-6.283185307179586, -6.283185307179586, -3.141592653589793, -6.283185307179586,
    -6.283185307179586, -6.283185307179586]
  upper: [6.283185307179586, 6.283185307179586, 3.141592653589793, 6.283185307179586,
    6.283185307179586, 6.283185307179586]
  velocity: [3.141592653589793, 3.141592653589793, 3.141592653589793, 3.141592653589793,
    3.141592653589793, 3.141592653589793]
  acceleration: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0]
  jerk: [50.0, 50.0, 50.0, 50.0, 50.0, 50.0]
safety_margin: 0.01                   # m: least clearance required between bodies of the cell
# boxes in the cell: {name, size: [x, y, z] edge lengths (m), xyz: centre (m), rpy (rad)}
obstacles: []
