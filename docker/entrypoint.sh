#!/usr/bin/env bash
set -e
source /opt/ros/jazzy/setup.bash
source /opt/robotiq_ws/install/setup.bash
source /opt/twinfit/ros2_ws/install/setup.bash
export PATH="/opt/twinfit/ros2_ws/install/twinfit_core/lib/twinfit_core:$PATH"
exec "$@"
