# Localization on a 3D spiral (paper Sec. V-B, Fig. 7): the probe rigidly mounted on the
# arm's flange moves at 10 mm/s through the 0.5 x 0.5 x 0.2 m workspace; no actuator magnet
# (the arm carries the probe). Ground truth = the script. Frames: {W} = array frame, z up.
name: spiral
description: probe held on a conical 3D spiral at 10 mm/s, no actuator   # free text
duration: 165.0            # s, sim time (the spiral is ~1.6 m long)
seed: 1                    # numpy seed of all sensor errors (int >= 0)
probe:
  contact: held            # held | plates | tube | free | absent
  rpy_deg: [0.0, 0.0, 0.0] # deg, probe orientation R_c = Rz(yaw) Ry(pitch) Rx(roll) in {W}, fixed
  script:
    type: spiral           # spiral | points
    centre: [0.0, 0.0]     # m, {W}: x, y of the spiral axis
    radius_start: 0.03     # m, radius at the start
    radius_end: 0.22       # m, radius at the end (workspace is +-0.25 m)
    z_start: 0.05          # m, {W}: height at the start
    z_end: 0.20            # m, {W}: height at the end
    turns: 2.0             # turns about the axis
    speed: 0.010           # m/s along the path (paper: 10 mm/s)
actuator:
  drive: absent            # controller | script | parked | absent
trajectory:
  type: none               # line | esophagus | rotation | none (no target for the controller)
