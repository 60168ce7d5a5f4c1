# The environmental (mostly Earth) field at every sensor, averaged before the magnets were
# present (paper Sec. IV-C-1). Latched on /array/background.

std_msgs/Header header       # stamp: when the calibration finished; frame_id: "array" = {W}
float64[] field              # T, {W}; 3*N per-sensor mean
float64[] std                # T, {W}; 3*N per-sensor standard deviation of the samples
uint32 samples               # number of array samples averaged
string source                # where it came from: "service", a file path, or "sim"
