"""MA-TEE shared ROS glue: message/numpy conversions, QoS profiles, parameter loading,
diagnostics."""
