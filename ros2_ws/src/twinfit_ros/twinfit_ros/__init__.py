"""twinfit rclpy nodes: thin translators between ROS messages and twinfit_core."""
