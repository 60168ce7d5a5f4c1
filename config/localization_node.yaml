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
    max_relative_residual: 0.7 # |z - h(x)| / |z| above this is a bad update (probe gone: about 0.85 or more)
    reinit_interval: 0.1       # s between global LS attempts while INITIALIZING or LOST
    frame_id: array            # frame of /probe/state and /probe/pose: {W}
    calibration_file: ""       # rig calibration (matatee calibrate; e.g. calibration_sim.yaml for the sim rig):
                               # sensor gains/misalignment, actuator Br, capsule moment; "" = rig.yaml values
