"""sensor_array_node: the 6x6 IIS2MDC array hub over a serial port -> /array/field.

Reads array frames (docs/protocol.md) on a background thread, converts LSB to tesla, applies
the per-sensor calibration (config/array_calibration.yaml), reorders board order to geometry
order, flags saturated / invalid / stale sensors, and publishes one SensorArrayField per frame
as it arrives, plus the latched ArrayGeometry. The port may vanish and come back: the node
reopens it with capped exponential backoff and reports everything on /diagnostics.
"""

from __future__ import annotations

from rclpy.node import Node

from matatee_common import conversions, diagnostics, qos, topics
from matatee_common.params import ParameterError, Parameters, config_file, run_node
from matatee_core import config as core_config
from matatee_msgs.msg import ArrayGeometry, SensorArrayField

from . import wire_array
from .serial_port import FrameStream
from .wire_common import DeviceClock


def _stuck_check(v):
    if v == 1:
        raise ParameterError(
            "parameter 'stuck_frames' = 1 would flag every sensor: use 0 (off) or >= 2"
        )


class SensorArrayNode(Node):
    def __init__(self):
        super().__init__('sensor_array_node')
        p = Parameters(self)
        ro = {'read_only': True}
        p.declare(
            'port',
            '/dev/ttyACM0',
            'serial device of the array hub (a stable udev symlink is best)',
            **ro,
        )
        p.declare(
            'baud', 921600, 'baud rate, 8N1; USB CDC hubs ignore it', lo=1200, hi=12_000_000, **ro
        )
        p.declare(
            'rig_file',
            '',
            'rig description (geometry, lsb, full scale); empty = config/rig.yaml',
            **ro,
        )
        p.declare(
            'calibration_file',
            '',
            'per-sensor offset and gain; empty = config/array_calibration.yaml',
            **ro,
        )
        p.declare(
            'full_scale',
            0.0,
            'T, per-axis |B| above which a calibrated sensor is SATURATED; '
            '0 = the rig array.full_scale',
            lo=0.0,
            hi=0.1,
            **ro,
        )
        p.declare(
            'stuck_frames',
            50,
            'consecutive fresh frames with an identical raw triple that mark a '
            'sensor stuck (INVALID); 0 = off',
            lo=0,
            hi=1_000_000,
            check=_stuck_check,
            **ro,
        )
        p.declare(
            'stamp_source',
            'host',
            "header.stamp: 'host' = receive time of the frame's last byte, "
            "'device' = device clock mapped to host time",
            choices=['host', 'device'],
            **ro,
        )
        p.declare(
            'clock_window',
            5.0,
            's, window of the device-to-host clock mapping (stamp_source device)',
            lo=0.1,
            hi=600.0,
            **ro,
        )
        p.declare(
            'reconnect_min',
            0.1,
            's, first delay before reopening a lost port',
            lo=0.01,
            hi=60.0,
            **ro,
        )
        p.declare(
            'reconnect_max', 2.0, 's, cap of the doubling reopen delay', lo=0.01, hi=600.0, **ro
        )
        p.declare(
            'read_timeout',
            0.1,
            's, longest blocking read (bounds stop latency)',
            lo=0.01,
            hi=5.0,
            **ro,
        )
        p.declare('exclusive', True, 'lock the port so no second reader steals bytes', **ro)
        p.declare(
            'queue_size',
            200,
            'frames held between the reader thread and the publisher',
            lo=1,
            hi=100_000,
            **ro,
        )
        p.declare(
            'stale_timeout',
            0.5,
            's without bytes after which the link is reported in ERROR',
            lo=0.01,
            hi=60.0,
            **ro,
        )
        p.declare(
            'diagnostics_period', 1.0, 's between /diagnostics reports', lo=0.05, hi=60.0, **ro
        )
        if p.reconnect_max < p.reconnect_min:
            raise ParameterError(
                f'reconnect_max = {p.reconnect_max} s is below reconnect_min = {p.reconnect_min} s'
            )
        self.p = p

        rig = core_config.load_rig(config_file(p.rig_file, 'rig.yaml'))
        self.array = rig.array
        full_scale = p.full_scale or rig.array.full_scale
        cal_path = config_file(p.calibration_file, 'array_calibration.yaml')
        offsets, gains = wire_array.load_calibration(cal_path, rig.array.sensor_ids, full_scale)
        self.converter = wire_array.ArrayConverter(
            rig.array.sensor_ids,
            rig.array.lsb,
            full_scale,
            offsets,
            gains,
            stuck_frames=p.stuck_frames,
        )
        self.device_clock = DeviceClock(p.clock_window) if p.stamp_source == 'device' else None

        self.field_pub = self.create_publisher(SensorArrayField, topics.ARRAY_FIELD, qos.SENSOR)
        self.geometry_pub = self.create_publisher(ArrayGeometry, topics.ARRAY_GEOMETRY, qos.LATCHED)
        self.geometry_pub.publish(conversions.geometry_msg(rig.array, self._now()))

        self.published = 0
        self.rejected = 0
        self.last_status = None
        self._throttle = diagnostics.Throttle(5.0)
        self._diag_log = diagnostics.ChangeLog(self, hardware_id=self.p.port)
        self._guard = self.create_guard_condition(self._on_frames)
        self.stream = FrameStream(
            p.port,
            p.baud,
            wire_array.make_decoder(self.converter.n_boards, self.converter.slots),
            wakeup=self._guard.trigger,
            queue_size=p.queue_size,
            clock=self._now,
            reconnect_min=p.reconnect_min,
            reconnect_max=p.reconnect_max,
            read_timeout=p.read_timeout,
            exclusive=p.exclusive,
        )
        self.diagnostics = diagnostics.DiagnosticsPublisher(
            self, self._collect, p.diagnostics_period
        )
        self.stream.start()
        self.get_logger().info(
            f'reading {p.port} at {p.baud} baud: {self.converter.count} sensors on '
            f'{self.converter.n_boards} '
            f'boards, calibration {cal_path}, stamps from {p.stamp_source}'
        )

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_frames(self):
        for t_host, frame in self.stream.drain():
            try:
                af = wire_array.decode_array(frame, self.converter.n_boards, self.converter.slots)
                field, status = self.converter.convert(af)
                t = (
                    t_host
                    if self.device_clock is None
                    else self.device_clock.update(af.device_time, t_host)
                )
                msg = conversions.numpy_to_array_field(t, field, status, af.sequence)
            except ValueError as exc:  # MessageError is a ValueError
                self.rejected += 1
                if self._throttle('reject'):
                    self.get_logger().error(f'frame {frame.sequence} not published: {exc}')
                continue
            self.field_pub.publish(msg)
            self.published += 1
            self.last_status = status

    def _sensor_summary(self):
        st = self.converter.stats.as_dict()
        values = {'published': self.published, 'rejected': self.rejected, **st}
        if self.last_status is None:
            return 1, 'no frame yet', values
        ids = self.converter.sensor_ids
        groups = {
            name: [ids[k] for k in range(len(ids)) if self.last_status[k] == code]
            for name, code in (
                ('saturated', wire_array.STATUS_SATURATED),
                ('invalid', wire_array.STATUS_INVALID),
                ('stale', wire_array.STATUS_STALE),
            )
        }
        for name, members in groups.items():
            values[f'{name}_now'] = ' '.join(members) or '-'
        bad = {k: v for k, v in groups.items() if v}
        if not bad:
            return 0, f'all {len(ids)} sensors OK', values
        return 1, ', '.join(f'{len(v)} {k}' for k, v in bad.items()), values

    def _collect(self):
        out = list(self.stream.summaries(self.p.stale_timeout, self.array.rate))
        out.append(('sensors', *self._sensor_summary()))
        return self._diag_log(out)

    def close(self):
        self.stream.stop()


def main(args=None):
    return run_node(SensorArrayNode, args)
