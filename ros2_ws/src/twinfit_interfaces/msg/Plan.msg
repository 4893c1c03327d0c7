# A complete dual-arm plan of a tight assembly.
string ALGORITHM_SINGLE_CPW="single_cpw"
string ALGORITHM_DUAL_CPW="dual_cpw"
string ALGORITHM_GPW="gpw"

string plan_id
string assembly
string algorithm
string objective          # "minmax" (path error) or "makespan"
# Joint paths of the assembly motion, one point per relative-path pose, joint
# names with the UR driver's prefixes (left_shoulder_pan_joint, ...).
# time_from_start is that of constant-speed motion at the velocity limit.
trajectory_msgs/JointTrajectory left_trajectory
trajectory_msgs/JointTrajectory right_trajectory
geometry_msgs/Pose static_part_pose    # B1's world pose at the start (placement)
geometry_msgs/Pose moving_part_pose    # B2's world pose at the start
geometry_msgs/Pose left_grasp          # B1 in the left TCP frame (R1 holds B1)
geometry_msgs/Pose right_grasp         # B2 in the right TCP frame (R2 holds B2)
geometry_msgs/PoseArray relative_path  # q_i = p1^-1 p2, in B1's frame
GripperEvent[] gripper_events
PlanMetrics metrics
