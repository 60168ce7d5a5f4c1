# ur5_node: the UR5 carrying the actuator magnet, over RTDE (ur_rtde).
# /actuator/command ({W}) -> servoL TCP targets in the robot base frame; actual TCP pose ->
# /actuator/pose ({W}, actuator magnet frame {A}); /diagnostics. Every parameter is read at start.
# The arm's base pose in {W} and the magnet offset from the flange come from config/rig.yaml
# (arm_base, flange_to_magnet) or, when calibration_file is set, from that calibration (base,
# actuator.magnet_offset / axis_tilt); the workspace W from rig.yaml (actuator_workspace), and so
# does the distance limit of a command from the ACTUAL pose (actuator_command_limit, shared with
# sim_node: 50 mm, 18 deg; a command beyond it is refused and the arm holds).
ur5_node:
  ros__parameters:
    robot_ip: 192.168.1.10    # address of the UR controller (pendant: Setup Robot > Network); ur_rtde's
                              # ports are fixed: RTDE 30004, dashboard 29999, script 30003. Default 192.168.1.10
    rig_file: ""              # rig description; "" = config/rig.yaml. Default ""
    calibration_file: ""      # rig calibration YAML (docs/calibration.md; a name under config/ or a path).
                              # Its base.xyz (m, {W}) / base.rpy (rad, R = Rz Ry Rx) give T_WB, its
                              # actuator.magnet_offset (m, flange frame) / axis_tilt (rad; axis in the
                              # flange frame = Ry(ty) Rx(tx) z) give T_FA: every command is converted to a
                              # TCP pose, and /actuator/pose computed from the actual TCP, through them.
                              # Give the same file as the localization node and the controller.
                              # Default "" = nominal (rig.yaml arm_base, flange_to_magnet along tool z)
    control_rate: 125.0       # Hz, RTDE receive/control rate and servoL period: 125 for a CB3, 500 for an
                              # e-Series. /actuator/pose is published at this rate. Default 125.0
    servo_lookahead_time: 0.1 # s, servoL lookahead_time (UR range 0.03-0.2): larger smooths the path and
                              # adds lag. Default 0.1
    servo_gain: 300.0         # servoL proportional gain (UR range 100-2000): larger tracks harder. Default 300.0
    servo_speed: 0.25         # m/s, servoL speed argument: ignored by current URScript servoj/servol, sent
                              # for completeness. Default 0.25
    servo_acceleration: 1.2   # m/s^2, servoL acceleration argument: ignored likewise. Default 1.2
    stop_deceleration: 10.0   # m/s^2, servoStop deceleration (ur_rtde's default). Default 10.0
    max_linear_speed: 0.25    # m/s, speed limit of the actuator magnet centre: every servo step moves it at
                              # most this x 1/control_rate (the controller's own limit is 0.25 m/s too).
                              # Default 0.25
    max_angular_speed: 1.5708 # rad/s, rotation speed limit of the actuator frame (90 deg/s), per servo step
                              # likewise. Default 1.5708
    command_timeout: 0.2      # s without an /actuator/command before the arm is stopped (servoStop).
                              # Default 0.2
    tool_offset: [0.0, 0.0, 0.1, 0.0, 0.0, 0.0]
                              # m, rad: the controller's TCP in the flange frame [x y z rx ry rz] (UR pose,
                              # axis-angle). Default [0, 0, 0.1, 0, 0, 0] = the magnet centre
                              # (rig flange_to_magnet), so the controller's TCP limits act on the magnet
    set_tcp_on_connect: true  # setTcp(tool_offset) on every connect; false = the TCP configured on the
                              # pendant must equal tool_offset. Default true
    joint_weights: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
                              # weights (>= 0) of the squared joint motion minimized when choosing the free
                              # rotation about the magnet axis and the IK branch. Default all 1
    reconnect_min: 0.5        # s, first delay before reconnecting a lost robot (doubles each failure).
                              # Default 0.5
    reconnect_max: 5.0        # s, cap of the reconnect delay. Default 5.0
    connect_timeout: 10.0     # s a connect or control-script upload may take before the robot link
                              # process is killed and restarted (ur_rtde waits up to 5 s for the script).
                              # Default 10.0
    stall_timeout: 1.0        # s without a cycle of the robot link (outside connects) before it is killed
                              # and restarted. Default 1.0
    diagnostics_period: 1.0   # s between /diagnostics reports (also sent at once on a connection or safety
                              # change). Default 1.0
