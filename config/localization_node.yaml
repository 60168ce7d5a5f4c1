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
    # Validity (docs/validity.md): /probe/state's valid is true only when every rule passes.
    lost_timeout: 0.3          # s an estimate may stay not valid (failing, or recovering from a failure) before LOST
                               # (then automatic global re-init). Default 0.3
    recovery_time: 0.1         # s of passing updates after a failure before the estimate is valid again; a shorter
                               # good run does not end the failure run, so an estimate failing on and off still
                               # reaches LOST. Default 0.1 (10 updates at 100 Hz)
    max_position_std: 0.02     # m, largest position std of the covariance for a valid estimate. The filters report
                               # up to ~7 mm in the workspace (paper EKF at 200 mm, its N is 30x the real noise);
                               # a filter that lost the probe grows it by its process noise. Default 0.02
    min_sensors: 8             # fewer usable sensors (OK, unsaturated, not gated out) is a failed update
    max_nis_per_dof: 0.0       # NIS / dof above this is a failed update (the global LS fix: its residual over the
                               # filter's noise). 0 = the filter's own: team 10 (its noise model is the real one),
                               # paper 1 (its N = (1e-5 T)^2 is 1100x the real noise variance). Default 0
    imu_timeout: 0.1           # s; an older IMU sample marks the state DEGRADED (yaw prediction stops); valid stays
                               # true while every rule passes (they measure what the stale input does to the fit)
    actuator_timeout: 0.2      # s; an older actuator pose marks the state DEGRADED (its field is extrapolated);
                               # valid as for imu_timeout
    actuator_wait: 0.02        # s (array time); an array sample newer than the newest /actuator/pose waits up to
                               # this for a pose at or after its stamp, so the actuator's field is interpolated
                               # rather than extrapolated (a bag relocalized with the poses 5 / 10 ms late:
                               # esophagus error 0.54 -> 0.76 / 1.28 mm mean). 0 = never wait. Default 0.02
    max_relative_residual: 0.7 # |z - h(x)| / |z| above this is a failed update (probe gone: about 0.85 or more)
    reinit_interval: 0.1       # s between global LS attempts while INITIALIZING or LOST
    time_jump_tolerance: 0.1   # s; an /array/field, /imu/data or /actuator/pose stamp more than this before its
                               # stream's previous one, or the node's clock jumping back as much (a restarted sim
                               # /clock, a bag replayed again), resets the filter, the queues and all time state
                               # and localization carries on with the new timeline (counted on /diagnostics:
                               # time_resets); a smaller step back is an out-of-order sample, refused. Default 0.1
    # calibrate_background refuses (nothing changes) a field that is not a plausible background:
    background_max_change: 1.0e-5  # T, a sensor farther than this from the previous background. Drift between
                               # calibrations is a few uT; a capsule 0.2 m away adds ~100 uT, 0.4 m ~12 uT. Default 1e-5
    background_max_earth_deviation: 2.5e-5  # T, a sensor farther than this from rig.yaml earth_field: offsets of twice the
                               # IIS2MDC's typical +-60 mG on every axis (21 uT as a vector) plus a 5 % gain error of
                               # the 48 uT field; a steel-rich room may need more. Default 2.5e-5
    background_max_std: 1.5e-6 # T, a sensor whose per-axis std over the window exceeds this (5x the 3e-7 T sensor
                               # noise: something moved during the calibration). Default 1.5e-6
    frame_id: array            # frame of /probe/state and /probe/pose: {W}
    queue_size: 20             # samples each input subscription queues while the node is busy (a first global
                               # LS takes 0.1-1 s); a full queue drops its oldest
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
