# Source me: the environment every MA-TEE command runs in (build, tests, demo, ros2-run-style use).
# Loopback-only DDS on a domain id of the run's own (override ROS_DOMAIN_ID to share a graph).
_matatee_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
_matatee_venv=${MATATEE_VENV:-$_matatee_root/.venv}
if [ -f /opt/ros/jazzy/setup.bash ] && [ "${ROS_DISTRO:-}" = jazzy ]; then
  . /opt/ros/jazzy/setup.bash
fi
. "$_matatee_venv/bin/activate"
if [ -z "${ROS_DISTRO:-}" ]; then
  # PyPI ROS: ament's resource index lives in the venv (docs/ros2-on-pypi.md#trap-2).
  export AMENT_PREFIX_PATH=$_matatee_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}
  export CMAKE_PREFIX_PATH=$_matatee_venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}
  export RMW_IMPLEMENTATION=${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}
fi
if [ -f "$_matatee_root/install/setup.bash" ]; then
  # colcon's setup.bash needs COLCON_CURRENT_PREFIX unset to find itself.
  . "$_matatee_root/install/setup.bash"
fi
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( ($$ % 90) + 10 ))}
unset _matatee_root _matatee_venv
