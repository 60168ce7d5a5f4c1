# MA-TEE rig calibration: the NOMINAL (identity) calibration, schema version 1.
#
# One file read by the localization node (actuator field model, sensor correction, capsule
# moment), the controller and the UR5 driver (base transform, flange-to-magnet transform,
# actuator moment) and the sim (its nominal geometry); recorded into every bag on
# /rig/calibration. Schema and loader: src/matatee_core/matatee_core/calibration/file.py; how to
# make a real one: docs/calibration.md (`matatee calibrate BAG --out config/calibration.yaml`).
#
# "nominal" = take the design values of config/rig.yaml:
#   actuator  Br = actuator.remanence, magnet axis = tool z, centre flange_to_magnet along tool z
#   base      UR5 base in {W} = arm_base.xyz / arm_base.rpy
#   sensors   gain = I, offset = 0 for every sensor (on /array/field, i.e. after
#             config/array_calibration.yaml)
#   capsule   |m_c| = capsule.moment (or Br V / mu0), magnet axis = probe z (the IMU's z)
# A fitted file replaces a section by values, each {value, std (1-sigma), determined}.
schema_version: 1              # integer; the loader rejects any other version
date: "2026-12-13T00:00:00+00:00"   # ISO 8601: when this calibration was made
source_bag: ""                 # the bag it was fitted from; "" = none (design values)
actuator: nominal              # remanence (T), axis_tilt (rad, tx ty), magnet_offset (m, flange frame)
base: nominal                  # xyz (m, {W}), rpy (rad, R = Rz Ry Rx)
sensors: nominal               # entries: [{id, gain 3x3, offset (T), ...}] in /array/field order
capsule: nominal               # moment (A m^2), axis_tilt (rad, tx ty; axis in {C} = Ry(ty) Rx(tx) z)
