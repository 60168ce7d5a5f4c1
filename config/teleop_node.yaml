# teleop_node: sensor_msgs/Joy on /joy -> /probe/target in the probe-centric DOFs of the paper
# (Sec. IV-A): advance / withdraw along the heading (probe x), turn about the probe x axis,
# retroflex / anteflex about the probe y axis. teleop_twist_joy-style mapping; nothing moves
# without the deadman. The target starts at the probe's estimated pose ({W}) when the deadman is
# first pressed. Defaults: a common gamepad (LB deadman, RB turbo, left stick advance / turn,
# right stick flex). Every parameter is read at start. keyboard_teleop declares the same five
# mapping parameters with the same defaults (pass them with -p there when you change them here).
teleop_node:
  ros__parameters:
    enable_button: 4              # Joy button index of the deadman: held = enabled. Default 4
    enable_turbo_button: 5        # Joy button index selecting the turbo scales; -1 = none. Default 5
    axis_advance: 1               # Joy axis index: + advance / - withdraw along the heading; -1 = off. Default 1
    axis_turn: 0                  # Joy axis index: + turn left / - right about the probe x axis; -1 = off.
                                  # Default 0
    axis_flex: 4                  # Joy axis index: + retroflex / - anteflex about the probe y axis; -1 = off.
                                  # Default 4
    scale_advance: 0.01           # m/s at full axis (the paper's 10 mm/s); negative flips the axis. Default 0.01
    scale_turn: 0.2617993877991494    # rad/s at full axis (15 deg/s). Default 0.2618
    scale_flex: 0.2617993877991494    # rad/s at full axis (15 deg/s). Default 0.2618
    scale_advance_turbo: 0.02     # m/s at full axis with turbo held. Default 0.02
    scale_turn_turbo: 0.5235987755982988  # rad/s with turbo (30 deg/s). Default 0.5236
    scale_flex_turbo: 0.5235987755982988  # rad/s with turbo (30 deg/s). Default 0.5236
    deadzone: 0.1                 # |axis| below this reads 0; above, rescaled to start from 0. Default 0.1
    joy_timeout: 0.5              # s, a Joy message older than this holds the target (stops publishing).
                                  # Default 0.5
    max_dt: 0.1                   # s, longest step integrated at once (a stalled node must not jump). Default 0.1
    rate: 50.0                    # Hz, integration and publishing rate of /probe/target while enabled. Default 50.0
    publish_when_disabled: false  # true: keep publishing the held target with the deadman released or Joy
                                  # stale (the controller keeps regulating); false: publish only while enabled,
                                  # so the controller's target goes stale and the actuator holds. Default false
    state_timeout: 0.5            # s, the probe state used for the initial target must be younger. Default 0.5
    clamp_to_workspace: true      # keep the target position inside rig.yaml probe_workspace ({W}), so the
                                  # controller never refuses it. Default true
    rig_file: ""                  # rig description (probe workspace); "" = config/rig.yaml. Default ""
    diagnostics_period: 1.0       # s between /diagnostics reports. Default 1.0
