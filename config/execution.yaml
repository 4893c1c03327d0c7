# Execution: the trajectory streamer and the driver stubs (ROS 2 parameter file).
#   ros2 run twinfit_ros trajectory_streamer --ros-args --params-file config/execution.yaml
# "{arm}" in a topic or prefix is replaced by "left" / "right". SI units (rad, m, s).
trajectory_streamer:
  ros__parameters:
    # --- controllers (UR driver defaults; a setup that prefixes controller names, e.g.
    # "/alice_scaled_joint_trajectory_controller/joint_trajectory", sets the template here)
    controller_topic: "/{arm}/scaled_joint_trajectory_controller/joint_trajectory"
    speed_scaling_topic: "/{arm}/speed_scaling_state_broadcaster/speed_scaling"
    # units of speed_scaling_topic: "percent" as the UR driver's speed_scaling_state_broadcaster
    # publishes it (100.0 = full speed, 0.0 = paused or stopped), or "fraction" (0..1). Each arm's
    # trajectory clock follows its factor (the scaled controller slows its own clock by it).
    speed_scaling_units: "percent"
    joint_prefix: "{arm}_"            # joint names: left_shoulder_pan_joint, ...
    # --- grippers: gripper_command_type "float64" sends a std_msgs/Float64 knuckle angle (rad,
    # 0 open .. 0.7929 closed) on gripper_topic; "joint_trajectory" a trajectory_msgs/JointTrajectory
    # of <prefix>robotiq_85_left_knuckle_joint. On a real cell (ros2_robotiq_gripper) a small relay
    # node forwards the angle to /robotiq_gripper_controller/gripper_cmd (control_msgs
    # ParallelGripperCommand: command.position = knuckle angle), as control_msgs is not a wheel here.
    gripper_topic: "/{arm}/robotiq_gripper/command"
    gripper_command_type: "float64"
    gripper_wait_s: 1.0               # s both arms stand still while the grippers move
    # after the close, each gripper must reach the knuckle angle where its fingers touch its part
    # (from the part's width at the plan's grasp) within gripper_timeout_s (s) of the command, to
    # +- gripper_tolerance_rad; else the operation ends before the assembly motion (part missing,
    # slipped or blocked). gripper_closes_on_part: false expects the commanded angle instead (driver
    # stubs without parts close fully). gripper_timeout_s: 0 = not checked.
    gripper_closes_on_part: true
    gripper_timeout_s: 3.0
    gripper_tolerance_rad: 0.05
    # --- limits: the cell's, per joint (cell_config's joint_limits: position range, velocity,
    # acceleration, jerk). These optional caps (rad/s, rad/s^2, rad/s^3) may only lower them
    # (0 = no cap; a cap above the cell's limit stops the node at start).
    velocity_limit: 0.0
    acceleration_limit: 0.0
    jerk_limit: 0.0
    speed_scale: 1.0                  # for goals with speed_scale 0 (0..1): v x s, a x s^2, j x s^3
    output_dt: 0.01                   # s between trajectory points sent to the controllers
    # a phase goes out in overlapping messages of at most max_points_per_message points of the plan,
    # each but the phase's last followed by a stop tail (the plan slowed down to rest along its
    # path, within the limits), so what a controller holds always ends at rest on the plan, even if
    # this node dies. The next message replaces it chunk_refresh_s (s of trajectory time) before
    # its tail begins.
    max_points_per_message: 500
    chunk_refresh_s: 1.0
    lead_s: 0.1                       # s: common start stamp this far in the future (both arms)
    # --- monitoring and aborts (each ends in a controlled stop along the plan)
    monitor_rate_hz: 100.0            # Hz of the monitoring loop
    tracking_error_rad: 0.05          # largest joint error (rad) before a controlled stop
    stale_s: 0.2                      # joint states older than this (s): controlled stop
    scaling_mismatch: 0.05            # |factor_left - factor_right| (fractions: 0.05 = 5 percentage
                                      # points) above this: controlled stop; closer factors are equal
    pause_timeout_s: 5.0              # both factors 0 (paused, protective stop) this long (s): the goal
                                      # is aborted, a stop along the plan replaces what the controllers
                                      # hold (played if they resume)
    future_stamp_tolerance_s: 0.1     # joint states stamped further ahead of this node's clock (s): stop
    # NaN or infinite joint states or speed scalings are faults too (controlled stop; refused before start)
    # the parts' relative pose during the assembly motion: B2 in B1's frame by FK of the measured
    # states against the plan at the same trajectory time (largest displacement of B2's bounding-box
    # corners); above relative_pose_clearance_fraction x the assembly's clearance (when the assembly
    # declares one), else above relative_pose_tolerance_m (m): controlled stop
    relative_pose_check: true
    relative_pose_clearance_fraction: 0.5
    relative_pose_tolerance_m: 0.0005
    # ... compared with the plan at the same time and at times shifted alike for both arms by up to
    # this much (s): a lag common to both arms keeps the parts on their planned relative path
    # (0 = the same time only)
    relative_pose_time_window_s: 0.1
    # controlled stops stay on the planned path (the phase slowed down to rest, both arms on one
    # time base); the stop message repeats the plan up to this far (s, wall time) ahead of the
    # decision and only then decelerates, so it may arrive this late and still continue the motion
    stop_lead_s: 0.2
    start_tolerance_rad: 0.02         # rad: measured vs planned start of every phase
    settle_tolerance_rad: 0.01        # rad: a phase is done when both arms rest this close to its end
    settle_timeout_s: 2.0             # s after a phase's end to settle, else the goal is aborted
    state_wait_s: 3.0                 # s to wait for joint states before refusing a goal
    # --- the operation: home -> open -> transfer [-> approach] -> close -> assembly -> release
    # (R2 opens as far as its part needs) -> retreat (R2 along the first free direction of its
    # fingers: back along its tool z, else in the plane of its pads) -> put_down (R1 carries the
    # assembled pair to a pose chosen for its size: above the table, reachable, collision-free; its
    # home where the pair hangs clear of the table there) -> return (R2 home). R1 ends at the
    # put-down pose holding the pair: take it from the gripper before the next operation.
    # home (rad, [left 6 | right 6]): both arms folded back and up on their own side, tool down, clear
    # of each other and of the table; = OperationConfig().home (twinfit_core/execution/operation.py).
    # The planner reads home, pick and the approach/retreat distances from this file too (its
    # execution_params) and returns only plans this operation can execute.
    home: [0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0, 0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0]
    pick: "handover"                  # "handover": parts handed over at the start of the assembly
                                      # motion; "approach": both TCPs come in along tool z, open
    approach_distance_m: 0.05         # m of the "approach" pick step along tool z
    retreat_distance_m: 0.05          # m R2 retreats at least after the release (further where its
                                      # fingers need it to clear the part)
    put_down_clearance_m: 0.05        # m the assembled pair's lowest point above the table at R1's
                                      # put-down pose
    use_cell_config: true             # the cell (IK for approach/retreat, collision world)
    cell_config: ""                   # "" = built-in default cell; else e.g. config/cell.yaml
    check_collisions: true            # transfers, approach, retreat against CellCollisionWorld
    plan_dir: ""                      # "" = $TWINFIT_PLAN_DIR or ~/.cache/twinfit/plans (the planner's)
    # registry_path (not set here): the assembly registry the plans' parts are loaded from for the
    # checks after the release; "" = the planner's default (config/assemblies.yaml of the repository)

# Driver stubs (tests, CI, make demo): one fake_ur_driver and one fake_robotiq per arm, e.g.
#   ros2 run twinfit_ros fake_ur_driver --ros-args -r __node:=fake_ur_left -p arm:=left
# Fault parameters (off by default): latency_s, drop_every, stall_joint + stall_after_s, lag_tau_s,
# speed_scaling / speed_scaling_after + speed_scaling_change_s (+ speed_scaling_ramp_s),
# stop_publishing_after_s, nan_joint + nan_after_s (NaN positions), offset_joint + offset_rad
# (a calibration error), stamp_offset_s (stamps off, e.g. a driver clock ahead).
# speed_scaling_units: what they publish, "percent" (as the UR driver) or "fraction"; the
# speed_scaling* fault parameters are fractions either way.
# fake_robotiq: object_knuckle_rad (a part between the fingers stops a close there; -1 = none),
# stuck (the fingers do not move).
fake_ur_left:
  ros__parameters:
    arm: "left"
    initial_positions: [0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0]   # rad, = home
    publish_rate_hz: 100.0            # Hz of /joint_states and the speed scaling
    speed_scaling_units: "percent"
fake_ur_right:
  ros__parameters:
    arm: "right"
    initial_positions: [0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0]   # rad, = home
    publish_rate_hz: 100.0            # Hz of /joint_states and the speed scaling
    speed_scaling_units: "percent"
fake_robotiq_left:
  ros__parameters:
    arm: "left"
    speed_rad_s: 1.6                  # knuckle speed (rad/s)
fake_robotiq_right:
  ros__parameters:
    arm: "right"
    speed_rad_s: 1.6                  # knuckle speed (rad/s)
