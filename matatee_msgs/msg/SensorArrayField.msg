# One sample of the magnetometer array: every sensor's 3-axis field at one instant.
# Published on /array/field by sensor_array_node (real rig) or sim_node, 100 Hz.
# The sensor order is the order of ArrayGeometry.positions (never the boards' wire order).

uint8 STATUS_OK = 0
uint8 STATUS_SATURATED = 1   # some axis at the IIS2MDC's full scale (+-50 G): field unusable
uint8 STATUS_INVALID = 2     # no data, stuck, or failed a plausibility check
uint8 STATUS_STALE = 3       # value repeated from an earlier frame (board missed this one)

std_msgs/Header header       # stamp: sample instant; frame_id: the array frame ("array" = {W})
uint32 sequence              # frame counter from the array (wraps at 2^32); gaps = lost frames
float64[] field              # T, {W}; 3*N values [bx1 by1 bz1 bx2 ...] after per-sensor calibration
uint8[] status               # N values, STATUS_* per sensor
