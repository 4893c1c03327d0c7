"""Execution of plans: timed trajectories, limits and ruckig profiles (:mod:`.timing`), time
parameterization of paths (:mod:`.path_timing`), the controller's interpolation (:mod:`.interpolation`),
the operation's phases (:mod:`.operation`) and its transfer routes (:mod:`.routes`), pre-flight checks
(:mod:`.preflight`), monitoring (:mod:`.monitor`), controlled stops along the planned path (:mod:`.stop`)
and the relative-pose deviation (:mod:`.deviation`).
Pure numpy/scipy/ruckig; no rclpy."""
