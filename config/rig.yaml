# MA-TEE rig: the paper's hardware (Sec. V-A), read by every node and by the offline tools.
# SI units. Positions and directions in the array frame {W}: origin at the array centre, z up.

array:                       # 6 x 6 IIS2MDC on 9 boards of 2 x 2 sensors, 120 mm pitch
  xs: [-0.300, -0.180, -0.060, 0.060, 0.180, 0.300]   # m, sensor x coordinates
  ys: [-0.300, -0.180, -0.060, 0.060, 0.180, 0.300]   # m, sensor y coordinates
  z: 0.0                     # m, height of the sensing elements
  boards: 2                  # sensors per board edge (2 -> 2 x 2 = 4 sensors per board)
  lsb: 1.5e-7                # T per LSB: IIS2MDC sensitivity 1.5 mG/LSB (datasheet DS12150)
  full_scale: 5.0e-3         # T: +-50 G full scale (datasheet)
  noise_std: 3.0e-7          # T: RMS noise 3 mG, high-resolution mode (datasheet)
  rate: 100.0                # Hz, output data rate used by the paper

capsule:                     # magnet in the probe tip, axis = probe z
  shape: cuboid
  dimensions: [0.020, 0.015, 0.011]   # m; x (heading) y z (magnetization)
  remanence: 1.45            # T, N52 (1.43-1.48 T)
  moment: 0.0                # A m^2; 0 = Br V / mu0 (about 3.8 A m^2)

actuator:                    # magnet on the UR5, axis = actuator z
  shape: cylinder
  dimensions: [0.090, 0.090]  # m; diameter, length
  remanence: 1.35            # T, N45 (1.32-1.38 T)
  moment: 0.0                # A m^2; 0 = Br V / mu0 (about 615 A m^2)

flange_to_magnet: 0.100      # m, magnet centre from the UR5 flange along tool z (paper)

arm_base:                    # UR5 controller's DH base frame in {W} (measured by hand on a real rig)
  # A pedestal beside the array, leaning 30 deg toward it: a floor mount cannot reach the
  # whole workspace with 45 deg magnet tilts (see matatee_core/arm/actuator_arm.py).
  xyz: [0.0, -0.41, 0.75]    # m
  rpy: [-0.5235987755982988, 0.0, 0.0]   # rad, R = Rz(yaw) Ry(pitch) Rx(roll): Rx(-30 deg)

earth_field: [0.0, 2.2e-5, -4.3e-5]   # T, {W}: a mid-latitude geomagnetic field (approx.)

probe_workspace:             # the paper's 0.5 x 0.5 x 0.2 m workspace above the array
  lo: [-0.25, -0.25, 0.030]  # m
  hi: [0.25, 0.25, 0.230]    # m

actuator_workspace:          # the safe box W of eq. 20, for the actuator magnet centre
  lo: [-0.28, -0.28, 0.200]  # m (reachable with the mount above, tilts up to 45 deg)
  hi: [0.28, 0.28, 0.450]    # m

actuator_command_limit:      # every consumer of /actuator/command (sim_node, ur5_node) refuses a command
                             # whose magnet centre is farther than this from the current (actual) one, or
                             # whose axis is turned more, and holds the arm where it is. The controller
                             # steps at most 10 mm per axis and cycle; 50 mm and 18 deg are 0.2 s at
                             # ur5_node's speed limits (0.25 m/s, 90 deg/s)
  max_distance: 0.05         # m, {W}
  max_angle: 0.3142          # rad (18 deg)

probe_mass: 0.032            # kg, probe tip with magnet, IMU and shell
gravity: [0.0, 0.0, -9.81]   # m/s^2, {W}
