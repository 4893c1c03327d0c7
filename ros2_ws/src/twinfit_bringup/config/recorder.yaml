# Parameters of the twinfit recorder (twinfit_ros.recorder): what goes into the bag.
# Each topic is "topic|type" (rclpy needs the type to subscribe); latched_topics are subscribed
# transient-local and recorded with that QoS (ros2 bag play republishes them latched).
twinfit_recorder:
  ros__parameters:
    output: ""              # bag directory; "" = <output_parent>/rec-<UTC time>
    output_parent: bags
    topics:
      - "/twinfit/plan|twinfit_interfaces/msg/Plan"
      - "/twinfit/plan_request|std_msgs/msg/String"
      - "/twinfit/markers|visualization_msgs/msg/MarkerArray"
      - "/twinfit/frames|geometry_msgs/msg/TransformStamped"
      - "/tf_static|tf2_msgs/msg/TFMessage"
      - "/twinfit/relative_path|geometry_msgs/msg/PoseArray"
      - "/joint_states|sensor_msgs/msg/JointState"
      - "/left/scaled_joint_trajectory_controller/joint_trajectory|trajectory_msgs/msg/JointTrajectory"
      - "/right/scaled_joint_trajectory_controller/joint_trajectory|trajectory_msgs/msg/JointTrajectory"
      - "/left/robotiq_gripper/command|std_msgs/msg/Float64"
      - "/right/robotiq_gripper/command|std_msgs/msg/Float64"
      # add "/<arm>/speed_scaling_state_broadcaster/speed_scaling|std_msgs/msg/Float64" on a real cell
      # (about 100 Hz each; constant on the stubs)
    latched_topics:
      - /twinfit/plan
      - /twinfit/plan_request
      - /twinfit/markers
      - /twinfit/frames
      - /tf_static
      - /twinfit/relative_path
