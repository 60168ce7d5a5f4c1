# controller_node: closed-loop magnetic control (paper Sec. IV-D, Algorithm 2).
# /probe/state + /probe/target + /actuator/pose -> PD wrench (eq. 19) -> actuator pose (eq. 20)
# -> /actuator/command, one per probe state. Magnets, the safe box W, the probe workspace, the
# probe mass and gravity come from config/rig.yaml. Every parameter is read at start. Positions
# and directions in the array frame {W}. Each value is the node's default (test_config_defaults);
# the units, ranges and meanings are on the core dataclasses (matatee_core.param_spec), how the
# values were tuned is in docs/tuning.md.
controller_node:
  ros__parameters:
    rig_file: ""                  # rig description; "" = config/rig.yaml
    calibration_file: ""          # rig calibration (relative: under config/); "" = rig.yaml design values
    # ---- safety (always on) ----
    state_timeout: 0.1            # s, a /probe/state older than this holds the actuator
    target_timeout: 1.0           # s, a /probe/target older than this holds; 0 = valid until replaced
    future_tolerance: 0.05        # s, a state stamped further ahead of the node clock holds
    healthy_statuses: [TRACKING, DEGRADED]  # localization statuses that allow motion
    state_age_from: header        # a state's age from its stamp ("header") or its arrival ("receipt")
    actuator_pose_timeout: 0.5    # s, a measured /actuator/pose older than this holds; 0 = any pose
    actuator_max_speed: 1.0       # m/s, a faster change between measured poses (magnet centre) is a jump
    actuator_max_angular_speed: 3.141592653589793  # rad/s, the same for the magnet axis (pi)
    actuator_jump_tolerance: 0.005  # m, pose noise allowed on top of actuator_max_speed
    actuator_jump_angle_tolerance: 0.05235987755982989  # rad, axis noise allowed likewise (3 deg)
    actuator_settle_time: 0.1     # s, after a jump the poses must agree this long before the loop resumes
    hold_on_refused_target: true  # a target outside the probe workspace holds until a valid one arrives
    # ---- PD law, eq. 19 (per axis x, y, z of {W}), and an integral term (not in the paper) ----
    kp: [5.0, 8.0, 2.0]           # N/m, position gain Kp
    kd: [0.5, 0.5, 0.1]           # N s/m, velocity gain Kd
    ki: [0.0, 2.0, 20.0]          # N/(m s), integral gain on e_p
    integral_limit: [0.005, 0.005, 0.05]  # N, bound of the integral force (anti-windup)
    integral_zone: 0.005          # m, an axis integrates only while its |e_p| is below this; 0 = always
    kpo: 0.02                     # N m, orientation gain Kpo on e_o = m_c x m_d (unitless)
    kdo: 0.001                    # N m s, orientation rate gain Kdo
    velocity_deadband: 0.01       # m/s, below this probe speed the friction compensation ramps to 0
    friction: 0.0                 # N, constant friction resistance f_res compensated (eq. 17)
    force_limit: 0.15             # N, cap of |f_d + f_g| (direction kept); 0 = none (the paper)
    torque_limit: 0.001           # N m, cap of |tau_d| (direction kept); 0 = none (the paper)
    velocity_window: 5            # probe states in the moving average of the velocity (Sec. IV-D-2)
    velocity_max_gap: 0.5         # s, a longer gap between states restarts the average
    target_feedforward: true      # de_p = p_d dot - p_c dot; false = the paper's de_p = -p_c dot
    max_target_speed: 0.1         # m/s, a faster target change is a jump: no feed-forward for it
    wrench_filter_tau: 0.0        # s, time constant of a low-pass of the desired wrench; 0 = none
    # ---- actuator pose solver, eq. 20 (W = rig.yaml actuator_workspace) ----
    max_translation_step: 0.01    # m, per-cycle actuator translation limit, per axis of {W}
    max_rotation_step: 0.17453292519943295  # rad, per-cycle actuator rotation limit (10 deg)
    max_speed: 0.05               # m/s, actuator speed limit per axis of {W}, times the time between states
    max_angular_speed: 0.3        # rad/s, actuator rotation speed limit (17 deg/s)
    min_distance: 0.18            # m, least actuator-to-probe distance (caps the coaxial force near 1.3 N)
    force_scale: 0.1              # N, force residuals are divided by this
    torque_scale: 0.002           # N m, torque residuals are divided by this
    magnitude_weight: 1.0         # weight of (|m_a| / M - 1), picks |m_a| = M; 0 = the paper's free m_a
    motion_weight: 0.0            # weight of the motion from the previous pose; 0 = none
    ok_tolerance: 0.02            # relative weighted wrench error reported as STATUS_OK
    max_iterations: 30            # Levenberg-Marquardt iterations per cycle
    nominal_dt: 0.01              # s, time step assumed for the first cycle after a hold
    max_dt: 0.05                  # s, cap of the time between states used for the speed limits
    # ---- node ----
    safety_rate: 100.0            # Hz, steady timer re-checking the safety rules between inputs
    graph_check_period: 0.2       # s between checks for a second publisher on /actuator/pose or /command
    transition_log_period: 5.0    # s, mode transitions after a logged one are summarized once per period
    diagnostics_period: 1.0       # s between /diagnostics reports (also at once on every transition)
