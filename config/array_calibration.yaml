# Per-sensor calibration of the 6x6 IIS2MDC array, read by sensor_array_node (parameter
# calibration_file) and by device_emulator (which inverts it).
#
# Model, per sensor:  b = gain @ (lsb * raw - offset)
#   raw     the sensor's 3 int16 outputs, in its own x y z axes (matatee_drivers/docs/protocol.md)
#   lsb     T per LSB, from config/rig.yaml array.lsb (1.5e-7 T = 1.5 mG)
#   offset  T, 3 values, sensor axes: hard-iron / zero-field offset (|each| <= full scale)
#   gain    3x3, dimensionless: sensitivity, soft-iron and misalignment, and the rotation of the
#           sensor axes into the array frame {W} (rows: {W} x y z); must be well conditioned
#   b       T, 3 values in {W}, published on /array/field
# Keys are the sensor ids "b<board>s<slot>" of ArrayGeometry.sensor_ids (wire order of the
# boards); every sensor must be listed exactly once. Default: identity (offset 0, gain I), i.e.
# the boards are mounted with the sensor axes along {W} and uncalibrated.
# Listed in geometry order (row-major over y then x, as /array/field), positions in mm.
sensors:
  b0s0: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -300, y -300
  b0s1: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -180, y -300
  b1s0: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -60, y -300
  b1s1: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +60, y -300
  b2s0: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +180, y -300
  b2s1: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +300, y -300
  b0s2: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -300, y -180
  b0s3: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -180, y -180
  b1s2: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -60, y -180
  b1s3: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +60, y -180
  b2s2: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +180, y -180
  b2s3: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +300, y -180
  b3s0: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -300, y -60
  b3s1: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -180, y -60
  b4s0: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -60, y -60
  b4s1: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +60, y -60
  b5s0: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +180, y -60
  b5s1: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +300, y -60
  b3s2: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -300, y +60
  b3s3: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -180, y +60
  b4s2: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -60, y +60
  b4s3: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +60, y +60
  b5s2: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +180, y +60
  b5s3: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +300, y +60
  b6s0: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -300, y +180
  b6s1: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -180, y +180
  b7s0: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -60, y +180
  b7s1: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +60, y +180
  b8s0: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +180, y +180
  b8s1: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +300, y +180
  b6s2: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -300, y +300
  b6s3: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -180, y +300
  b7s2: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x -60, y +300
  b7s3: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +60, y +300
  b8s2: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +180, y +300
  b8s3: {offset: [0.0, 0.0, 0.0], gain: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}   # x +300, y +300
