# localization_node: least-squares initialization + EKF tracking of the probe (paper Sec. IV-C).
# ros2 run matatee_localization localization_node --ros-args --params-file config/localization_node.yaml
# Each value is the node's default (test_config_defaults); the validity rules are in
# docs/validity.md, how the values were tuned in docs/tuning.md. Positions in the array frame {W}.
localization_node:
  ros__parameters:
    filter: team               # tracker: "team" (ours), "paper" (the paper's EKF), "ls" (LS each frame)
    rig_file: ""               # rig description (array geometry, magnets, workspace); "" = config/rig.yaml
    background_source: topic   # "topic": latched /array/background; "file": background_file;
                               # "collect": average frames at start, no magnets present
    background_file: ""        # background .npz written by the calibration service; for "file"
    background_samples: 200    # frames averaged by "collect" and by the calibration service (2 s at 100 Hz)
    background_save_path: bags/background.npz   # where the calibration service saves (relative to the cwd)
    subtract_actuator: true    # subtract the actuator's field (cylinder model at the measured /actuator/pose)
    # ---- validity (docs/validity.md): /probe/state's valid is true only when every rule passes ----
    lost_timeout: 0.3          # s an estimate may stay not valid before LOST (then a global re-init)
    recovery_time: 0.1         # s of passing updates after a failure before the estimate is valid again
    max_position_std: 0.02     # m, largest position std of the covariance for a valid estimate
    min_sensors: 8             # fewer usable sensors (OK, unsaturated, not gated out) is a failed update
    max_nis_per_dof: 0.0       # NIS / dof above this fails an update; 0 = the filter's own (team 10, paper 1)
    max_protection_level: 0.0  # m, a larger protection level (99 % error bound) fails an update; 0 = no limit
    protection_tau: 1.0        # s, time constant of the variance factor E[NIS/dof] scaling the protection level
    protection_floor: 0.0      # m, added to the protection level (a bias the covariance cannot show)
    systematic_field_error: 0.01     # relative field error at a sensor that does not average out (a calibrated
                                     # rig; 0.02 uncalibrated): added to the covariance and the protection level
    systematic_actuator_error: 0.005 # the same for the subtracted actuator field (0.02 uncalibrated)
    systematic_tilt_error: 0.005     # rad, a roll/pitch error that does not average out (IMU bias, magnet axis in
                                     # the probe; 0.3 deg after the capsule calibration, 0.026 uncalibrated)
    imu_timeout: 0.1           # s, an older IMU sample marks the state DEGRADED
    actuator_timeout: 0.2      # s, an older actuator pose marks the state DEGRADED
    actuator_wait: 0.02        # s (array time), an array sample waits up to this for an actuator pose at or
                               # after its stamp; 0 = extrapolate at once
    max_relative_residual: 0.7 # |z - h(x)| / |z| above this is a failed update
    reinit_interval: 0.1       # s between global LS attempts while INITIALIZING or LOST
    time_jump_tolerance: 0.1   # s, an input stamp or the clock jumping back more than this restarts
                               # localization on the new timeline; less: the sample is refused
    # ---- calibrate_background refuses (nothing changes) a field that is not a plausible background ----
    background_max_change: 1.0e-5  # T, a sensor farther than this from the previous background
    background_max_earth_deviation: 2.5e-5  # T, a sensor farther than this from rig.yaml earth_field
    background_max_std: 1.5e-6 # T, a sensor whose per-axis std over the window exceeds this
    frame_id: array            # frame of /probe/state and /probe/pose: {W}
    queue_size: 20             # samples each input subscription queues while the node is busy
    calibration_file: ""       # rig calibration (calibration_sim.yaml for the sim rig); "" = rig.yaml values
    # ---- the team filter's noise model (filter "team" only; loc_filter_team.TeamFilter) ----
    team:
      accel_noise: 5.0             # m^2/s^3, white-acceleration spectral density (constant velocity)
      velocity_time_constant: 1.0  # s, decay of the velocity state toward zero
      imu_tilt_noise: 0.017453292519943295  # rad, std of the IMU roll/pitch measurement (1 deg)
      capsule_model_error: 0.012   # relative error of the capsule's dipole field at a sensor
      actuator_model_error: 0.01   # relative error of the subtracted actuator field at a sensor
      robust: student_t            # per-sensor robust weights: "none", "huber", "student_t" (docs/tuning.md)
      robust_threshold: 2.0        # sigmas, threshold c on a sensor's normalized 3-axis residual
      capsule_moment_std: 0.0      # relative, prior std of the capsule moment-scale state; 0 = not estimated
      actuator_moment_std: 0.0     # relative, prior std of the actuator moment-scale state; 0 = not estimated
      moment_time_constant: 600.0  # s, correlation time of the moment-scale states (temperature drift)
      background_offset_std: 0.0   # T, prior std of a uniform background offset (3 states, {W}); 0 = not estimated
      background_time_constant: 600.0  # s, correlation time of the background-offset states
