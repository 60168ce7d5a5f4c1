"""Control: the PD law from probe pose error to desired wrench (paper Sec. IV-D), the actuator
pose solver (paper eqs. 14-17), the safety supervisor, teleoperation and trajectories, and the
control loop controller_node runs (no ROS in it)."""
