# localization_node: least-squares initialization + EKF tracking of the probe (paper Sec. IV-C).
# ros2 run matatee_localization localization_node --ros-args --params-file config/localization_node.yaml
localization_node:
  ros__parameters:
    filter: team               # "team" (ours; default), "paper" (the paper's EKF as written), "ls" (LS each frame)
    rig_file: ""               # rig description (array geometry, magnets, workspace); "" = config/rig.yaml
    background_source: topic   # "topic": latched /array/background (sim, bag, or a calibration);
                               # "file": background_file; "collect": average frames at start, no magnets present
    background_file: ""        # background written by the calibration service (.npz); for "file"
    background_samples: 200    # frames averaged by "collect" and by the calibration service (2 s at 100 Hz)
    background_save_path: bags/background.npz   # where the calibration service saves (relative to the cwd)
    subtract_actuator: true    # subtract the actuator's field (Derby-Olbert cylinder, measured /actuator/pose)
    lost_timeout: 0.3          # s of consecutive bad updates before LOST (then automatic global re-init)
    min_sensors: 8             # fewer usable sensors (OK, unsaturated, not gated out) is a bad update
    imu_timeout: 0.1           # s; an older IMU sample marks the state DEGRADED (yaw prediction stops)
    actuator_timeout: 0.2      # s; an older actuator pose marks the state DEGRADED (its field is extrapolated)
    actuator_wait: 0.02        # s (array time); an array sample newer than the newest /actuator/pose waits up to
                               # this for a pose at or after its stamp, so the actuator's field is interpolated
                               # rather than extrapolated (a bag relocalized with the poses 5 / 10 ms late:
                               # esophagus error 0.54 -> 0.76 / 1.28 mm mean). 0 = never wait. Default 0.02
    max_relative_residual: 0.7 # |z - h(x)| / |z| above this is a bad update (probe gone: about 0.85 or more)
    reinit_interval: 0.1       # s between global LS attempts while INITIALIZING or LOST
    frame_id: array            # frame of /probe/state and /probe/pose: {W}
    calibration_file: ""       # rig calibration (matatee calibrate; e.g. calibration_sim.yaml for the sim rig):
                               # sensor gains/misalignment, actuator Br, capsule moment; "" = rig.yaml values
    # The team filter's noise model (filter "team" only; loc_filter_team.TeamFilter). Defaults are
    # the filter's own; bench/bench_localization_accuracy.py and a relocalized bag (matatee evaluate
    # --relocalize team --params config/localization_node.yaml) measure a change.
    team:
      accel_noise: 5.0             # m^2/s^3, white-acceleration spectral density of the constant-velocity
                                   # model: larger follows faster motion with less lag and more noise. Default
                                   # 0.05 (the filter's). 5: a probe floating between plates moves at 3-6 Hz;
                                   # at 0.05 the estimate lagged it by ~18 ms (z error 0.41 mm std, 0.25 at 5)
                                   # and the closed-loop line error was 1.14 mm (0.96 at 5, same gains)
      velocity_time_constant: 1.0  # s, decay of the velocity state toward zero. Default 1.0
      imu_tilt_noise: 0.017453292519943295  # rad, std of the IMU roll/pitch used as a measurement (1 deg). Default 1 deg
      capsule_model_error: 0.012   # relative error of the capsule's dipole field at a sensor (gain, misalignment,
                                   # IMU tilt error), in each sensor's covariance. Default 0.012
      actuator_model_error: 0.01   # relative error of the subtracted actuator field at a sensor (its model,
                                   # remanence, the interpolated /actuator/pose). Default 0.01
