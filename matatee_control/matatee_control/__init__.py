"""MA-TEE control nodes: PD actuator-pose controller, joystick/keyboard teleop, trajectories."""
