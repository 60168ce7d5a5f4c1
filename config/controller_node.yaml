# controller_node: closed-loop magnetic control (paper Sec. IV-D, Algorithm 2).
# /probe/state + /probe/target + /actuator/pose -> PD wrench (eq. 19) -> actuator pose (eq. 20)
# -> /actuator/command, one per probe state. Magnets, the safe box W, the probe workspace, the
# probe mass and gravity come from config/rig.yaml, not from here. Every parameter is read at start.
# All positions and directions in the array frame {W}.
controller_node:
  ros__parameters:
    rig_file: ""                  # rig description; "" = config/rig.yaml. Default ""
    calibration_file: ""          # rig calibration (matatee calibrate; relative = under config/): the actuator
                                  # remanence (|m_a| = Br V / mu0) and capsule moment the eq. 20 solver uses;
                                  # "" = rig.yaml design values. Give it the file localization_node reads. Default ""
    # ---- safety (always on) ----
    state_timeout: 0.1            # s, a /probe/state older than this holds the actuator (10 EKF periods at
                                  # 100 Hz); the safety timer notices within one safety period. Default 0.1
    target_timeout: 1.0           # s, a /probe/target older than this holds the actuator; 0 = a target
                                  # stays valid until replaced. Default 1.0
    future_tolerance: 0.05        # s, a state stamped further ahead of the node clock holds. Default 0.05
    healthy_statuses: [TRACKING, DEGRADED]  # localization statuses that allow motion (LOST and INITIALIZING
                                  # always hold; [TRACKING] also holds on DEGRADED). Default [TRACKING, DEGRADED]
    state_age_from: header        # "header": a state's age from its stamp (the array sample's time);
                                  # "receipt": from when it arrived. Default header
    actuator_pose_timeout: 0.5    # s, a measured /actuator/pose older than this (by its stamp) holds (the per-cycle
                                  # limits start from where the arm is); 0 = one pose ever received will do. Default 0.5
    actuator_max_speed: 1.0       # m/s, the fastest the magnet centre can move: two measured poses farther apart
                                  # than this x their time difference (+ the tolerance) are a jump. Default 1.0
    actuator_max_angular_speed: 3.141592653589793  # rad/s, the same for the magnet axis. Default pi
    actuator_jump_tolerance: 0.005  # m, pose noise allowed on top of actuator_max_speed. Default 0.005
    actuator_jump_angle_tolerance: 0.05235987755982988  # rad, axis noise allowed likewise (3 deg). Default 0.0524
    actuator_settle_time: 0.1     # s, after a jump the poses must agree this long before the loop resumes; the
                                  # farthest a pose may be from the last command or the held pose is rig.yaml's
                                  # actuator_command_limit (shared with sim_node and ur5_node). Default 0.1
    hold_on_refused_target: true  # a target outside the probe workspace (rig.yaml probe_workspace) holds until
                                  # a valid one arrives; false = the previous target stays until stale. Default true
    # ---- PD law, eq. 19 (gains per axis of {W}), and an integral term (not in the paper) ----
    kp: [5.0, 8.0, 2.0]           # N/m, position gain Kp per axis (x, y, z in {W}; 10 mm -> 50 mN). Default
                                  # [15, 15, 15] in the node. The actuator gives a floating probe ~1 N per m of
                                  # offset without a torque: a stiffer law saturates and limit-cycles (line,
                                  # live: 40 N/m 8.7 mm). z soft: between the line's plates the probe rocked
                                  # on its ends at 3-6 Hz (0.5 mm rms) with z at 5 N/m; the integral holds
                                  # the weight. Line, live, 3-5 seeds: [5, 5, 5] 1.14 mm, [5, 5, 2] 0.89 mm,
                                  # this 0.82 mm (localization_node team.accel_noise 5); with its
                                  # actuator_wait too, 5 trials: 0.87 mm (bench_closed_loop)
    kd: [0.5, 0.5, 0.1]           # N s/m, velocity gain Kd per axis (x, y, z in {W}; x, y about critical for
                                  # 5 N/m and the 35 g probe; z: the velocity estimate's noise, ~15 mm/s rms,
                                  # is 1.5 mN here). Default [1.5, 1.5, 1.5] in the node
    ki: [0.0, 2.0, 20.0]          # N/(m s), integral gain on e_p per axis (x, y, z in {W}; not in the paper).
                                  # Default [0, 0, 0] in the node. z: what gravity compensation misses (sim
                                  # probe 35.6 g, rig.yaml 32 g: 35 mN, 7 mm at Kp 5 N/m, on the floor plate);
                                  # y: the mN by which the dipole model's lateral force is off
    integral_limit: [0.005, 0.005, 0.05]  # N, bound of the integral force per axis (x, y, z in {W}; anti-
                                  # windup): lateral a few mN, vertical the weight error. Default 0.05 each
    integral_zone: 0.005          # m, an axis integrates only while its |e_p| is below this (the line's 100 mm
                                  # approach winds nothing up); 0 = always. Default 0
    kpo: 0.02                     # N m, orientation gain Kpo on e_o = m_c x m_d (unitless). Default 0.02
    kdo: 0.001                    # N m s, orientation rate gain Kdo. Default 0.001
    velocity_deadband: 0.01       # m/s, below this probe speed the friction compensation ramps to 0
                                  # (eq. 17 is undefined at rest). Default 0.01
    friction: 0.0                 # N, constant friction resistance f_res compensated (eq. 17; the paper's
                                  # 0.05-0.2 N). A probe held floating carries ~0.02 N of normal load, and
                                  # f_res along the measured velocity is negative damping: 0.1 N took the
                                  # line from 1.3 mm to 13 mm offline. Default 0.1 in the node
    force_limit: 0.15             # N, cap of |f_d + f_g|, the request beyond gravity compensation (direction
                                  # kept); 0 = none (the paper). Kp e_p alone asks 4 N at the line's 100 mm
                                  # offset: eq. 20 then chases an unreachable wrench, the actuator dives and the
                                  # vertical pull pins the probe (offline 4.2 mm -> 1.5 mm). Default 0 in the node
    torque_limit: 0.001           # N m, cap of |tau_d| (direction kept); 0 = none (the paper). Default 0 in the
                                  # node. An orientation the probe cannot take (a -15 deg pitch in the 20 mm
                                  # tube: its 58 mm length allows ~5 deg) kept asking 3.5 mN m, and eq. 20 bought
                                  # it with an axial pull that slid the probe 60-70 mm down the tube (live)
    velocity_window: 5            # probe states in the simple moving average of the velocity (Sec. IV-D-2).
                                  # Default 5
    velocity_max_gap: 0.5         # s, a longer gap between states restarts the average. Default 0.5
    target_feedforward: true      # de_p = p_d dot - p_c dot, p_d dot = moving average of the target stream
                                  # (velocity_window samples, header stamps); false = the paper's de_p =
                                  # -p_c dot, which brakes a probe following a moving target (with Kd 0.5,
                                  # 10 mN at the line's 20 mm/s: a lag of 2 mm). Default false
    max_target_speed: 0.1         # m/s, a target changing faster than this jumped (a new path, a teleop step):
                                  # no feed-forward for it. Default 0.1
    wrench_filter_tau: 0.0        # s, time constant of a first-order low-pass of the desired wrench; 0 = none.
                                  # (Offline, 0.02-0.1 s did not take the noisy loop out of LIMITED and 10
                                  # samples + a filter destabilized it; see the report.) Default 0.0
    # ---- actuator pose solver, eq. 20 (W = rig.yaml actuator_workspace) ----
    max_translation_step: 0.01    # m, per-cycle actuator translation limit, per axis. Default 0.01
    max_rotation_step: 0.17453292519943295  # rad, per-cycle actuator rotation limit (10 deg). Default 0.1745
    max_speed: 0.05               # m/s, actuator speed limit per axis, times the time between states.
                                  # Default 0.25 in the node (ur5_node's limit). The solver is at it on most
                                  # cycles, so it sets the loop's gain: 0.08 m/s and 0.5 rad/s took the line
                                  # from 1.3 to 6 mm offline
    max_angular_speed: 0.3        # rad/s, actuator rotation speed limit (17 deg/s; see max_speed).
                                  # Default 1.5708 in the node
    min_distance: 0.18            # m, least actuator-to-probe distance: caps the coaxial force near 1.3 N.
                                  # Default 0.18
    force_scale: 0.1              # N, force residuals are divided by this. Default 0.1
    torque_scale: 0.002           # N m, torque residuals are divided by this. 0.005 let the solver buy
                                  # lateral force with 0.035 N m of torque that rolled the probe 14 deg and
                                  # wedged it between the plates; 0.001 keeps the axis but starves the
                                  # lateral force (line 1.6 vs 1.3 mm offline). Default 0.005 in the node
    magnitude_weight: 1.0         # weight of (|m_a| / M - 1), picks |m_a| = M; 0 = the paper's free m_a.
                                  # Default 1.0
    motion_weight: 0.0            # weight of the motion from the previous pose (biases the solution);
                                  # 0 = none. Default 0.0
    ok_tolerance: 0.02            # relative weighted wrench error reported as STATUS_OK. Default 0.02
    max_iterations: 30            # Levenberg-Marquardt iterations per cycle. Default 30
    nominal_dt: 0.01              # s, time step assumed for the first cycle after a hold (speed limits).
                                  # Default 0.01
    max_dt: 0.05                  # s, cap of the time between states used for the speed limits. Default 0.05
    # ---- node ----
    safety_rate: 100.0            # Hz, steady timer re-checking the safety rules between inputs (every input is
                                  # checked on arrival too): a stale state holds within 10 ms of its limit. Default 100
    graph_check_period: 0.2       # s between checks for a second publisher on /actuator/pose or /actuator/command
                                  # (a replay, a second driver or controller): the loop holds while there is one.
                                  # Default 0.2
    transition_log_period: 5.0    # s: mode transitions after a logged one are summarized at most once per period
                                  # (every one is counted on /diagnostics: transitions_to_*, holds_*). Default 5.0
    diagnostics_period: 1.0       # s between /diagnostics reports (also at once on every transition).
                                  # Default 1.0
