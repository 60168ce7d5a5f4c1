"""MA-TEE drivers: magnetometer array and IMU over serial, UR5 over RTDE, bag recorder."""
