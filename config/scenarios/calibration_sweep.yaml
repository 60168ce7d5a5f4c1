# Actuator-field calibration sweep (no capsule): the actuator visits a grid of poses over the
# array, so its field model and the array's gains can be checked. Frames: {W}, z up.
name: calibration_sweep
description: actuator through a 3 x 3 x 2 grid with 2 axes, no capsule   # free text
duration: 108.0            # s, sim time (36 poses x dwell)
seed: 8                    # numpy seed of all sensor errors (int >= 0)
probe:
  contact: absent          # held | plates | tube | free | absent (no capsule in the world)
actuator:
  drive: script            # controller | script | parked | absent
  axis: [0.0, 0.0, -1.0]   # {W}, unused by a grid (each pose has its axis)
  script:
    type: grid             # s_path | waypoints | grid
    xs: [-0.20, 0.0, 0.20] # m, {W}: actuator centre x values
    ys: [-0.20, 0.0, 0.20] # m, {W}: actuator centre y values
    zs: [0.25, 0.40]       # m, {W}: actuator centre heights
    axes:                  # {W}: magnet axes at each position (normalized)
      - [0.0, 0.0, -1.0]
      - [0.5, 0.0, -0.866]
    dwell: 3.0             # s at each pose (the arm moves there first)
trajectory:
  type: none               # line | esophagus | rotation | none
