# trajectory_node: /probe/target along a path at a configured speed (paper Sec. V-C, V-D).
# Positions and directions in the array frame {W}. Waits for the probe to be TRACKING and for a
# subscriber on /probe/target (so no target is lost), publishes the start target for start_delay,
# runs the path (progress in ProbeTarget.progress, logged every 10 %),
# holds the final target for hold_at_end, then stops publishing (and exits 0 with exit_on_end).
# The path must lie inside rig.yaml probe_workspace (checked at start). Every parameter is read at start.
trajectory_node:
  ros__parameters:
    path: line                    # line | centreline | rotation. Default line
    line_start: [-0.12, 0.0, 0.10]  # m, {W}: start of the line (the paper's line at 100 mm height).
                                  # Default [-0.12, 0, 0.10]
    line_end: [0.08, 0.0, 0.10]   # m, {W}: end of the line (200 mm: 20 s at 10 mm/s). Default [0.08, 0, 0.10]
    magnet_axis: [0.0, 0.0, -1.0] # unit, {W}: target magnet axis m_d of the line (the paper's -z).
                                  # Default [0, 0, -1]
    speed: 0.01                   # m/s along the line or the centreline (arc length). Default 0.01
    centreline_file: esophagus_centreline.csv  # CSV of x, y, z rows in order along the esophagus (header
                                  # lines skipped); relative = against the config directory.
                                  # Default esophagus_centreline.csv
    centreline_s_start: 0.0       # m of arc length where the path starts on the centreline. Default 0.0
    centreline_s_end: -1.0        # m of arc length where it ends; -1 = the end of the centreline. Default -1.0
    centreline_scale: 1.0         # factor from the file's unit to m (1e-3 for a file in mm). Default 1.0
    centreline_smoothing: 0.0     # m^2, B-spline smoothing s (scipy splprep); 0 = through every point. Default 0.0
    rotation_axis: x              # x: turn about the probe x axis (heading); y: ante/retroflex about the
                                  # probe y axis. Starts from the probe's estimated pose. Default x
    rotation_angle: 0.2617993877991494  # rad, signed, right hand about the axis (15 deg). Default 0.2618
    rotation_rate: 0.2617993877991494   # rad/s (15 deg/s). Default 0.2618
    start_delay: 1.0              # s from the start (the probe first TRACKING) to the path's motion; the
                                  # start target is published meanwhile. Default 1.0
    wait_for_tracking: true       # start when the probe is first TRACKING; false = at once (a rotation
                                  # still waits for a usable state: it starts from the probe pose). Default true
    rate: 50.0                    # Hz, target publishing rate. Default 50.0
    hold_at_end: 2.0              # s the final target is kept published after the path ends. Default 2.0
    exit_on_end: false            # exit with status 0 when done (for a bringup script). Default false
    rig_file: ""                  # rig description (probe workspace); "" = config/rig.yaml. Default ""
    diagnostics_period: 1.0       # s between /diagnostics reports. Default 1.0
