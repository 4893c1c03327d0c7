# Execution: the trajectory streamer and the driver stubs (ROS 2 parameter file).
#   ros2 run twinfit_ros trajectory_streamer --ros-args --params-file config/execution.yaml
# "{arm}" in a topic or prefix is replaced by "left" / "right". SI units (rad, s).
trajectory_streamer:
  ros__parameters:
    # --- controllers (UR driver defaults; the official dual-arm setup prefixes controller names,
    # e.g. "/alice_scaled_joint_trajectory_controller/joint_trajectory": set the template here)
    controller_topic: "/{arm}/scaled_joint_trajectory_controller/joint_trajectory"
    speed_scaling_topic: "/{arm}/speed_scaling_state_broadcaster/speed_scaling"
    joint_prefix: "{arm}_"            # left_shoulder_pan_joint, ...
    # --- grippers: std_msgs/Float64 knuckle angle (0 open .. 0.7929 closed) on gripper_topic, or
    # "joint_trajectory": trajectory_msgs/JointTrajectory of <prefix>robotiq_85_left_knuckle_joint.
    # Real cell (ros2_robotiq_gripper): the same position goes to the action
    # /robotiq_gripper_controller/gripper_cmd (control_msgs/GripperCommand on Humble,
    # ParallelGripperCommand on Jazzy: command.position = knuckle angle, max_effort) through a small
    # relay node, because control_msgs is not available as a wheel here.
    gripper_topic: "/{arm}/robotiq_gripper/command"
    gripper_command_type: "float64"
    gripper_wait_s: 1.0               # standing still while the grippers move
    # --- limits (UR5e: pi rad/s; 5 rad/s^2 as the UR MoveIt config; jerk not published)
    velocity_limit: 3.141592653589793
    acceleration_limit: 5.0
    jerk_limit: 50.0
    speed_scale: 1.0                  # default for goals with speed_scale 0; v x s, a x s^2, j x s^3
    output_dt: 0.01                   # s between trajectory points sent to the controllers
    max_points_per_message: 500       # longer phases are sent in overlapping chunks
    lead_s: 0.1                       # common start stamp this far in the future (both arms)
    # --- monitoring and aborts
    monitor_rate_hz: 100.0
    tracking_error_rad: 0.05          # largest joint error before a controlled stop
    stale_s: 0.2                      # joint states older than this: controlled stop
    scaling_mismatch: 0.05            # |scaling_left - scaling_right| above this: controlled stop
    # controlled stops stay on the planned path (the phase slowed down to rest, both arms on one
    # time base); the stop message repeats the plan up to this far (wall time) ahead of the decision
    # and only then decelerates, so it may arrive this late and still continue the motion seamlessly
    stop_lead_s: 0.2
    start_tolerance_rad: 0.02         # measured vs planned start of every phase
    settle_tolerance_rad: 0.01
    settle_timeout_s: 2.0
    state_wait_s: 3.0                 # wait this long for joint states before refusing a goal
    # --- the operation: home -> open -> transfer [-> approach] -> close -> assembly -> release
    # (R2 opens) -> retreat (R2 back along its tool z) -> return (home)
    # home: both arms folded back and up on their own side, tool down (>= 0.43 m between the arms,
    # >= 0.10 m above the table); = OperationConfig().home (twinfit_core/execution/operation.py).
    # The planner reads home, pick and the approach/retreat distances from this file too (its
    # execution_params) and returns only plans this operation can execute.
    home: [0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0, 0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0]
    pick: "handover"                  # "handover": parts handed over at the start of the assembly
                                      # motion; "approach": both TCPs come in along tool z, open
    approach_distance_m: 0.05
    retreat_distance_m: 0.05
    use_cell_config: true             # the cell (IK for approach/retreat, collision world)
    cell_config: ""                   # "" = built-in default cell; else e.g. config/cell.yaml
    check_collisions: true            # transfers, approach, retreat against CellCollisionWorld
    plan_dir: ""                      # "" = $TWINFIT_PLAN_DIR or ~/.cache/twinfit/plans (the planner's)

# Driver stubs (tests, CI, make demo): one fake_ur_driver and one fake_robotiq per arm, e.g.
#   ros2 run twinfit_ros fake_ur_driver --ros-args -r __node:=fake_ur_left -p arm:=left
# Faults: latency_s, drop_every, stall_joint + stall_after_s, lag_tau_s,
# speed_scaling / speed_scaling_after + speed_scaling_change_s (+ speed_scaling_ramp_s),
# stop_publishing_after_s.
fake_ur_left:
  ros__parameters:
    arm: "left"
    initial_positions: [0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0]   # = home
    publish_rate_hz: 100.0
fake_ur_right:
  ros__parameters:
    arm: "right"
    initial_positions: [0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0]   # = home
    publish_rate_hz: 100.0
fake_robotiq_left:
  ros__parameters:
    arm: "left"
    speed_rad_s: 1.6
fake_robotiq_right:
  ros__parameters:
    arm: "right"
    speed_rad_s: 1.6
