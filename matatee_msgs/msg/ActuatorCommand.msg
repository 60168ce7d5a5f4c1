# The 5-DOF actuator pose the controller asks for (paper eq. 20), with the wrench it expects.
# /actuator/command, at the localization rate. The driver (ur5_node or sim_node) chooses the
# free rotation about the magnet axis.

uint8 STATUS_OK = 0          # solved: predicted wrench matches the desired one
uint8 STATUS_LIMITED = 1     # per-cycle step or speed limit clipped the solution
uint8 STATUS_INFEASIBLE = 2  # desired wrench not reachable inside W: best feasible pose
uint8 STATUS_HOLD = 3        # safety hold: the pose is the last safe one; do not move
uint8 STATUS_ESTOP = 4       # emergency stop latched: do not move

std_msgs/Header header               # stamp: when it was computed (node clock); frame_id: "array" = {W}
builtin_interfaces/Time state_stamp  # header stamp of the /probe/state this command answers; zero for a
                                     # hold sent on the safety timer or on another input
geometry_msgs/Point position         # m, {W}; actuator magnet centre p_a
geometry_msgs/Vector3 magnet_axis    # unit, {W}; actuator moment direction m_a (actuator z)
geometry_msgs/Wrench desired_wrench  # N, N m, {W}; f_d, tau_d on the capsule (PD, eq. 19)
geometry_msgs/Wrench predicted_wrench  # N, N m, {W}; dipole model's f, tau at this pose
uint8 status                         # STATUS_*
string status_message                # why, in words
float64 solver_cost                  # weighted squared wrench residual at the solution
uint16 solver_iterations
float64 solve_time                   # s, wall clock of the solve
float64 solve_cpu_time               # s, CPU time of the solve on the controller's thread (its own
                                     # cost: solve_time minus what a loaded scheduler took)
