# Propulsion through the esophagus (paper Sec. V-D, Fig. 11): the probe in a 20 mm tube around
# the centreline (config/esophagus_centreline.csv, B-spline fit), advanced ~200 mm in 20 s by the
# controller, m_d normal to the tangent in the vertical plane. Frames: {W}, z up.
name: esophagus
description: advance 200 mm along the esophagus centreline in 20 s   # free text
duration: 22.0             # s, sim time
seed: 5                    # numpy seed of all sensor errors (int >= 0)
probe:
  contact: tube            # held | plates | tube | free | absent
  position: [-0.0994, -0.0049, 0.1376]  # m, {W}: initial capsule centre (centreline at s = 20 mm)
  rpy_deg: [180.0, 1.86, 3.41]          # deg, R_c = Rz Ry Rx: heading along the tangent, axis down
  tube:
    centreline: ../esophagus_centreline.csv   # CSV x,y,z in m, {W}; path relative to this file
    radius: 0.010          # m (esophagus ~20 mm diameter, paper Sec. IV-D-1)
  tether:
    enabled: true          # tether pull and drag on/off
    insertion_point: [-0.2196, -0.0131, 0.1362]   # m, {W}: 100 mm behind the centreline start
    stiffness: 2.0         # N/m beyond the slack
    slack: 0.30            # m of free tether
    tension: 0.02          # N, constant pull (tether drag along the esophagus)
    drag: 0.1              # N s/m
actuator:
  drive: controller        # controller | script | parked | absent
  position: [-0.0994, -0.0049, 0.3376]  # m, {W}: initial actuator centre, 200 mm above the probe
  axis: [0.0, 0.0, -1.0]                # {W}: initial actuator magnet axis
trajectory:
  type: esophagus          # line | esophagus | rotation | none
  centreline: ../esophagus_centreline.csv  # CSV, m, {W}
  normal: down             # up | down: m_d normal to the tangent in the vertical plane
  s_start: 0.02            # m along the centreline: start of the target path
  s_end: 0.22              # m along the centreline: end (200 mm of travel)
  duration: 20.0           # s to traverse it (paper: 20 s)
