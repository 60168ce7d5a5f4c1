# The 5-DOF pose the probe should reach (paper Sec. IV-A): position and magnet axis. The
# heading is advisory (the actuator cannot set rotation about the magnet axis). /probe/target.

std_msgs/Header header             # frame_id: "array" = {W}
geometry_msgs/Point position       # m, {W}; desired capsule centre p_d
geometry_msgs/Vector3 magnet_axis  # unit, {W}; desired capsule moment direction m_d (probe z)
geometry_msgs/Vector3 heading      # unit, {W}; desired probe x axis (for teleop's probe-centric DOFs)
string source                      # "teleop", "trajectory", ...
float64 progress                   # 0..1 along a trajectory; -1 when not a trajectory
