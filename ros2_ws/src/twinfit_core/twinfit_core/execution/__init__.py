"""Execution of plans: time parameterization (:mod:`.timing`), the controller's interpolation
(:mod:`.interpolation`), the operation's phases (:mod:`.operation`), pre-flight checks
(:mod:`.preflight`), monitoring (:mod:`.monitor`), controlled stops along the planned path (:mod:`.stop`)
and the relative-pose deviation (:mod:`.deviation`).
Pure numpy/scipy/ruckig; no rclpy."""
