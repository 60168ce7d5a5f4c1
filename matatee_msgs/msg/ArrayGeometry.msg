# The magnetometer array's geometry and sensor characteristics. Latched (transient local) on
# /array/geometry, so that a bag alone carries what offline localization needs.

std_msgs/Header header       # frame_id: the array frame ("array" = {W})
float64[] positions          # m, {W}; 3*N sensor centres [x1 y1 z1 x2 ...]
string[] sensor_ids          # N labels, e.g. "b3s2" = board 3, sensor 2 (wire order of the boards)
float64 lsb                  # T per LSB of the raw samples (IIS2MDC: 1.5 mG = 1.5e-7 T)
float64 full_scale           # T, saturation level per axis (IIS2MDC: 50 G = 5e-3 T)
float64 noise_std            # T, per-axis RMS noise of one sample (configured/datasheet value)
float64 rate                 # Hz, nominal output rate
