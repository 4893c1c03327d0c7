"""twinfit core: algorithms and models of the two-arm tight-assembly planner (no rclpy)."""

__version__ = "0.1.0"
