# sensor_array_node: the IIS2MDC array hub over serial -> /array/field (SensorArrayField, {W})
# and the latched /array/geometry. Wire protocol: matatee_drivers/docs/protocol.md.
# Every parameter is read at start (read-only afterwards).
sensor_array_node:
  ros__parameters:
    port: /dev/ttyACM0        # serial device of the array hub; prefer a stable udev symlink
                              # (e.g. /dev/serial/by-id/...). Default /dev/ttyACM0
    baud: 921600              # baud, 8N1 (a 240-byte frame at 100 Hz needs > 240 kbaud; USB CDC
                              # ignores it). Default 921600
    rig_file: ""              # rig description (geometry, lsb, full_scale, rate); "" = config/rig.yaml
    calibration_file: ""      # per-sensor offset (T) and 3x3 gain into {W}; "" = config/array_calibration.yaml
    full_scale: 0.0           # T, per-axis |B| of the calibrated field above which a sensor is
                              # STATUS_SATURATED (raw at the int16 limits always is); 0 = rig
                              # array.full_scale (5e-3 T). Default 0.0
    stuck_frames: 50          # frames (at 100 Hz: 0.5 s) of an identical raw x,y,z triple on fresh data
                              # that mark a sensor stuck -> STATUS_INVALID; 0 = off. Default 50
    stamp_source: host        # header.stamp: "host" = host receive time of the frame's last byte,
                              # "device" = device microsecond clock mapped to host time. Default host
    clock_window: 5.0         # s, sliding window of the device-to-host clock mapping. Default 5.0
    reconnect_min: 0.1        # s, first delay before reopening a vanished port (doubles). Default 0.1
    reconnect_max: 2.0        # s, cap of the reopen delay. Default 2.0
    read_timeout: 0.1         # s, longest blocking read of the reader thread. Default 0.1
    exclusive: true           # lock the port against a second reader. Default true
    queue_size: 200           # frames buffered between reader thread and publisher (oldest dropped
                              # and counted when full). Default 200
    stale_timeout: 0.5        # s without bytes before /diagnostics reports the link in ERROR. Default 0.5
    diagnostics_period: 1.0   # s between /diagnostics reports. Default 1.0
