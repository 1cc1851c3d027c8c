# Source this file for an interactive shell: `source env.sh` (bash). After it, `nanopos`, the node
# executables and python with rclpy and nanopos_msgs are on the path.
_nanopos_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")" && pwd)"
export AMENT_PREFIX_PATH="$_nanopos_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$_nanopos_root/.venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
# shellcheck disable=SC1091
source "$_nanopos_root/.venv/bin/activate"
if [ -f "$_nanopos_root/install/setup.bash" ]; then
  # shellcheck disable=SC1091
  source "$_nanopos_root/install/setup.bash"
fi
# Keep DDS discovery on this host unless the user opens it (README: "Opening to a lab network").
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export NANOPOS_ENV_SOURCED=1
export MPLBACKEND="${MPLBACKEND:-Agg}"
unset _nanopos_root
