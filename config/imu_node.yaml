# imu_node: the probe's ICM-20948 over serial -> /imu/data (sensor_msgs/Imu in the probe frame {C}).
# Wire protocol: matatee_drivers/docs/protocol.md. Every parameter is read at start.
imu_node:
  ros__parameters:
    port: /dev/ttyUSB0        # serial device of the probe IMU; prefer a stable udev symlink. Default /dev/ttyUSB0
    baud: 115200              # baud, 8N1 (a 35-byte frame at 100 Hz needs > 35 kbaud). Default 115200
    frame_id: probe           # header.frame_id; data are rotated into {C} by mount_rpy. Default "probe"
    mount_rpy: [0.0, 0.0, 0.0]  # rad, orientation of the chip axes in {C}, R_CI = Rz(y) Ry(p) Rx(r):
                              # v_C = R_CI v_chip. Default [0, 0, 0] (chip axes = probe axes)
    accel_noise: 0.016        # m/s^2, per-axis accelerometer std -> linear_acceleration_covariance
                              # diagonal (its square); ICM-20948: 230 ug/sqrt(Hz) over ~50 Hz. Default 0.016
    gyro_noise: 0.0019        # rad/s, per-axis gyro std -> angular_velocity_covariance diagonal;
                              # ICM-20948: 0.015 dps/sqrt(Hz) over ~50 Hz. Default 0.0019
    tilt_noise: 0.0087        # rad, roll/pitch std of the IMU attitude (0.5 deg) -> orientation_covariance
                              # [0] and [4]; yaw is not measured ([8] = 1e6). Default 0.0087
    stamp_source: host        # "host" receive time or "device" clock mapped to host time. Default host
    clock_window: 5.0         # s, window of the device-to-host clock mapping. Default 5.0
    reconnect_min: 0.1        # s, first delay before reopening a vanished port (doubles). Default 0.1
    reconnect_max: 2.0        # s, cap of the reopen delay. Default 2.0
    read_timeout: 0.1         # s, longest blocking read of the reader thread. Default 0.1
    exclusive: true           # lock the port against a second reader. Default true
    queue_size: 200           # frames buffered between reader thread and publisher. Default 200
    expected_rate: 100.0      # Hz, nominal frame rate; /diagnostics warns below half of it while
                              # frames flow; 0 = not checked. Default 100.0
    stale_timeout: 0.5        # s without bytes before /diagnostics reports the link in ERROR. Default 0.5
    diagnostics_period: 1.0   # s between /diagnostics reports. Default 1.0
