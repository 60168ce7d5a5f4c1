"""MCAP bags: message types without ROS (rosbags typestore), reading, repair of a cut recording,
and synthetic bags for tests and benches."""
