"""MA-TEE localization node: least-squares initialization and EKF tracking of the probe."""
