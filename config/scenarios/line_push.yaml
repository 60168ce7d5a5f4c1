# Line tracking with two manual disturbances (paper Sec. V-C, Fig. 10): started on the line,
# the probe is pushed ~100 mm sideways after 120 mm and 240 mm of travel. The sim applies the
# pushes as a finger spring whose anchor moves 100 mm in 1 s. Frames: {W}, z up.
name: line_push
description: line y = 0 at 100 mm between plates, two 100 mm lateral pushes   # free text
duration: 25.0             # s, sim time
seed: 4                    # numpy seed of all sensor errors (int >= 0)
probe:
  contact: plates          # held | plates | tube | free | absent
  position: [-0.15, 0.0, 0.100]    # m, {W}: initial capsule centre (on the line)
  rpy_deg: [180.0, 0.0, 0.0]       # deg, R_c = Rz Ry Rx: heading +x, magnet axis -z
  plates:
    z_low: 0.0915          # m, {W}: floor surface
    z_high: 0.1085         # m, {W}: ceiling surface
  tether:
    enabled: true          # tether pull and drag on/off
    insertion_point: [-0.35, 0.0, 0.100]   # m, {W}
    stiffness: 2.0         # N/m beyond the slack
    slack: 0.5             # m
    tension: 0.0           # N
    drag: 0.1              # N s/m
actuator:
  drive: controller        # controller | script | parked | absent
  position: [-0.15, 0.0, 0.30]     # m, {W}: initial actuator centre
  axis: [0.0, 0.0, -1.0]           # {W}: initial actuator magnet axis
trajectory:
  type: line               # line | esophagus | rotation | none
  start: [-0.15, 0.0, 0.100]       # m, {W}
  end: [0.15, 0.0, 0.100]          # m, {W}
  speed: 0.020             # m/s
  moment: [0.0, 0.0, -1.0] # {W}: desired capsule magnet axis m_d
disturbances:
  - kind: push             # push (finger spring) | impulse (constant force)
    at_travel: 0.12        # m of capsule travel along travel_axis from its start
    travel_axis: [1.0, 0.0, 0.0]   # {W}
    direction: [0.0, 1.0, 0.0]     # {W}: push direction
    distance: 0.10         # m the finger moves
    duration: 1.0          # s the push lasts
    stiffness: 60.0        # N/m of the finger spring
  - kind: push
    at_travel: 0.24        # m
    travel_axis: [1.0, 0.0, 0.0]   # {W}
    direction: [0.0, -1.0, 0.0]    # {W}
    distance: 0.10         # m
    duration: 1.0          # s
    stiffness: 60.0        # N/m
