# In-esophagus rotation (paper Sec. V-D, Fig. 12): rotate +15 deg about the probe x axis (turn left/right),
# under closed-loop control, at the middle of the esophagus. Frames: {W}, z up; {C} = probe.
name: rotation_roll
description: rotate +15 deg about the probe x axis (turn left/right)   # free text
duration: 8.0              # s, sim time
seed: 6                    # numpy seed of all sensor errors (int >= 0)
probe:
  contact: tube            # held | plates | tube | free | absent
  position: [-0.0002, 0.0003, 0.1267]   # m, {W}: initial capsule centre (centreline at s = 120 mm)
  rpy_deg: [180.0, 8.78, 3.26]          # deg, R_c = Rz Ry Rx: heading along the tangent, axis down
  tube:
    centreline: ../esophagus_centreline.csv   # CSV x,y,z in m, {W}
    radius: 0.010          # m
  tether:
    enabled: true          # tether pull and drag on/off
    insertion_point: [-0.2196, -0.0131, 0.1362]   # m, {W}
    stiffness: 2.0         # N/m beyond the slack
    slack: 0.30            # m
    tension: 0.02          # N
    drag: 0.1              # N s/m
actuator:
  drive: controller        # controller | script | parked | absent
  position: [-0.0002, 0.0003, 0.3267]   # m, {W}: initial actuator centre, 200 mm above the probe
  axis: [0.0, 0.0, -1.0]                # {W}: initial actuator magnet axis
trajectory:
  type: rotation           # line | esophagus | rotation | none
  axis: x                  # x | y: probe-frame rotation axis
  angle_deg: 15.0            # deg, commanded rotation (right-handed about the axis)
  duration: 3.0            # s over which the target turns
  start_time: 2.0          # s of sim time when the turn starts
