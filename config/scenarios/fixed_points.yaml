# Localization at 20 fixed points with a moving actuator (paper Sec. V-B, Fig. 8, Table I):
# the probe is mounted at (+-180, +-180) and (0, 0) mm on 4 planes at 50-200 mm; at each point
# the actuator sweeps an "S" 250 mm above it. Frames: {W} = array frame, z up.
name: fixed_points
description: probe held at 20 points, actuator on an S path 250 mm above each   # free text
duration: 280.0            # s, sim time (20 points x dwell)
seed: 2                    # numpy seed of all sensor errors (int >= 0)
probe:
  contact: held            # held | plates | tube | free | absent
  rpy_deg: [0.0, 0.0, 0.0] # deg, probe orientation R_c = Rz Ry Rx in {W}
  script:
    type: points           # spiral | points
    dwell: 14.0            # s at each point (transit + S sweep)
    points:                # m, {W}: capsule centre at each point, in order
      - [-0.18, -0.18, 0.05]
      - [-0.18, 0.18, 0.05]
      - [0.0, 0.0, 0.05]
      - [0.18, -0.18, 0.05]
      - [0.18, 0.18, 0.05]
      - [-0.18, -0.18, 0.10]
      - [-0.18, 0.18, 0.10]
      - [0.0, 0.0, 0.10]
      - [0.18, -0.18, 0.10]
      - [0.18, 0.18, 0.10]
      - [-0.18, -0.18, 0.15]
      - [-0.18, 0.18, 0.15]
      - [0.0, 0.0, 0.15]
      - [0.18, -0.18, 0.15]
      - [0.18, 0.18, 0.15]
      - [-0.18, -0.18, 0.20]
      - [-0.18, 0.18, 0.20]
      - [0.0, 0.0, 0.20]
      - [0.18, -0.18, 0.20]
      - [0.18, 0.18, 0.20]
actuator:
  drive: script            # controller | script | parked | absent
  axis: [0.0, 0.0, -1.0]   # {W}, actuator magnet axis during the sweep (unit after normalizing)
  script:
    type: s_path           # s_path | waypoints | grid
    height: 0.25           # m, sweep plane above each probe point (paper: 250 mm)
    half_width: 0.07       # m, the S spans +-half_width in x and y about the point
    rows: 3                # lines of the S (along x)
    speed: 0.05            # m/s along the S
    transit: 2.0           # s at each point before the sweep starts (arm moves to the S start)
trajectory:
  type: none               # line | esophagus | rotation | none
