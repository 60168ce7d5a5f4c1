"""Topic and service names: the graph's contract (docs/design.md#topics).
One place, never literals in nodes."""

ARRAY_FIELD = '/array/field'  # matatee_msgs/SensorArrayField
ARRAY_GEOMETRY = '/array/geometry'  # matatee_msgs/ArrayGeometry, latched
ARRAY_BACKGROUND = '/array/background'  # matatee_msgs/BackgroundField, latched
RIG_MAGNETS = '/rig/magnets'  # matatee_msgs/MagnetParameters, latched
RIG_CALIBRATION = '/rig/calibration'  # std_msgs/String (latched): the calibration file in force
IMU = '/imu/data'  # sensor_msgs/Imu
ACTUATOR_POSE = '/actuator/pose'  # geometry_msgs/PoseStamped
ACTUATOR_COMMAND = '/actuator/command'  # matatee_msgs/ActuatorCommand
PROBE_STATE = '/probe/state'  # matatee_msgs/ProbeState
PROBE_POSE = '/probe/pose'  # geometry_msgs/PoseWithCovarianceStamped
PROBE_TARGET = '/probe/target'  # matatee_msgs/ProbeTarget
GROUND_TRUTH = '/sim/ground_truth'  # geometry_msgs/PoseStamped
SIM_SCENARIO = '/sim/scenario'  # std_msgs/String (latched): scenario name + state
JOY = '/joy'  # sensor_msgs/Joy
ESTOP = '/emergency_stop'  # std_msgs/Bool: true latches the stop
DIAGNOSTICS = '/diagnostics'  # diagnostic_msgs/DiagnosticArray
CLOCK = '/clock'  # rosgraph_msgs/Clock

CALIBRATE_BACKGROUND = '/localization/calibrate_background'  # matatee_msgs/srv/CalibrateBackground
RESET_LOCALIZATION = '/localization/reset'  # std_srvs/Trigger
SET_ESTOP = '/controller/set_emergency_stop'  # matatee_msgs/srv/SetEmergencyStop

WORLD_FRAME = 'array'  # {W}
PROBE_FRAME = 'probe'  # {C}
ACTUATOR_FRAME = 'actuator'  # {A}
