# The two permanent magnets of the rig and how the actuator sits on the arm. Latched on
# /rig/magnets, so a bag carries the models offline localization needs.

uint8 SHAPE_CUBOID = 0
uint8 SHAPE_CYLINDER = 1

std_msgs/Header header
# Capsule (probe) magnet, frame {C}; magnetized along {C} z.
uint8 capsule_shape          # SHAPE_*
float64[3] capsule_dimensions  # m; cuboid: x y z edge lengths; cylinder: diameter, length, 0
float64 capsule_remanence    # T, Br
float64 capsule_moment       # A m^2, |m_c| used by the estimator (Br V / mu0, or calibrated)
# Actuator magnet, frame {A}; magnetized along {A} z.
uint8 actuator_shape         # SHAPE_*
float64[3] actuator_dimensions # m; as above
float64 actuator_remanence   # T, Br
float64 actuator_moment      # A m^2, |m_a|
float64 flange_to_magnet     # m, magnet centre from the UR5 flange along tool z
