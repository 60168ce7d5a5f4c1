# Closed-loop control on a straight line between two acrylic plates (paper Sec. V-C, Fig. 9):
# probe at 100 mm height, 100 mm initial offset in y from the target line y = 0, m_d = -z.
# The controller drives the actuator (SimWorld.command_actuator). Frames: {W}, z up.
name: line
description: line y = 0 at 100 mm between plates, 100 mm initial y offset   # free text
duration: 20.0             # s, sim time (the paper measures after 9 s of travel)
seed: 3                    # numpy seed of all sensor errors (int >= 0)
probe:
  contact: plates          # held | plates | tube | free | absent
  position: [-0.15, 0.10, 0.100]   # m, {W}: initial capsule centre
  rpy_deg: [180.0, 0.0, 0.0]       # deg, R_c = Rz Ry Rx: heading +x, magnet axis -z
  plates:
    z_low: 0.0915          # m, {W}: floor surface (probe 15 mm tall + 1 mm play below)
    z_high: 0.1085         # m, {W}: ceiling surface (1 mm play above)
  tether:
    enabled: true          # tether pull and drag on/off
    insertion_point: [-0.35, 0.0, 0.100]   # m, {W}: where the tether leaves the setup
    stiffness: 2.0         # N/m beyond the slack
    slack: 0.5             # m of free tether
    tension: 0.0           # N, constant pull towards the insertion point
    drag: 0.1              # N s/m, viscous drag at the attachment point
actuator:
  drive: controller        # controller | script | parked | absent
  position: [-0.15, 0.10, 0.30]    # m, {W}: initial actuator centre (200 mm above the probe)
  axis: [0.0, 0.0, -1.0]           # {W}: initial actuator magnet axis
trajectory:
  type: line               # line | esophagus | rotation | none
  start: [-0.15, 0.0, 0.100]       # m, {W}: target line start
  end: [0.15, 0.0, 0.100]          # m, {W}: target line end
  speed: 0.020             # m/s along the line
  moment: [0.0, 0.0, -1.0] # {W}: desired capsule magnet axis m_d (paper: -z)
