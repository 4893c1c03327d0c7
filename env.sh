# Source me: `source ./env.sh` gives a shell where the twinfit nodes, the `twinfit` CLI and
# twinfit_interfaces are usable (ROS 2 Jazzy from the .venv wheels). Run `make setup` first.
# On a real cell with apt ROS instead: `source /opt/ros/jazzy/setup.bash; source ros2_ws/install/setup.bash`.
_twinfit_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")" && pwd)"
_twinfit_venv="${TWINFIT_VENV:-$_twinfit_root/.venv}"
if [ ! -f "$_twinfit_root/ros2_ws/install/local_setup.bash" ]; then
  echo "twinfit: not built yet — run 'make setup' in $_twinfit_root" >&2
  return 1 2>/dev/null || exit 1
fi
# shellcheck disable=SC1091
. "$_twinfit_venv/bin/activate"
export AMENT_PREFIX_PATH="$_twinfit_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$_twinfit_venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
# shellcheck disable=SC1091
. "$_twinfit_root/ros2_ws/install/local_setup.bash"
export TWINFIT_ROOT="$_twinfit_root"
# console scripts live in lib/<pkg> (where `ros2 run` finds them); put the CLI on PATH too
export PATH="$_twinfit_root/ros2_ws/install/twinfit_core/lib/twinfit_core:$PATH"
: "${RMW_IMPLEMENTATION:=rmw_fastrtps_cpp}"; export RMW_IMPLEMENTATION
: "${ROS_AUTOMATIC_DISCOVERY_RANGE:=LOCALHOST}"; export ROS_AUTOMATIC_DISCOVERY_RANGE
unset _twinfit_root _twinfit_venv
