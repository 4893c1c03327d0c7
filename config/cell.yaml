# twinfit cell: two UR5e + Robotiq 2F-85 across a table. SI units (m, rad).
# Frames: world z up at the table-top centre; arms.<arm>.base_* = pose of the arm's 'base'
# frame (DH frame 0; base_link = base turned by pi about z); rpy = URDF Rz(y) Ry(p) Rx(r);
# tool.tcp_* = TCP in tool0 (flange).
arms:
  left:
    base_xyz: [-0.45, 0.0, 0.0]
    base_rpy: [0.0, 0.0, 3.141592653589793]
  right:
    base_xyz: [0.45, 0.0, 0.0]
    base_rpy: [0.0, 0.0, 0.0]
table: {size_x: 1.6, size_y: 1.0, height: 0.75}
tool:
  tcp_xyz: [0.0, 0.0, 0.16]
  tcp_rpy: [0.0, 0.0, 0.0]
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
