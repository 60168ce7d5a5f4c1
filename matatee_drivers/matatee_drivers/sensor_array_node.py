"""sensor_array_node: the 6x6 IIS2MDC array hub over a serial port -> /array/field.

Reads array frames (docs/protocol.md) on a background thread, converts LSB to tesla, applies
the per-sensor calibration (config/array_calibration.yaml), reorders board order to geometry
order, flags saturated / invalid / stale sensors, and publishes one SensorArrayField per frame
as it arrives, plus the latched ArrayGeometry. The port may vanish and come back: the node
reopens it with capped exponential backoff and reports everything on /diagnostics.
"""

from __future__ import annotations

from matatee_common import conversions, qos, topics
from matatee_common.params import ParameterError, Parameters, config_file, run_node
from matatee_core import config as core_config
from matatee_msgs.msg import ArrayGeometry, SensorArrayField

from . import serial_driver, wire_array

_RO = {'read_only': True}


def _stuck_check(v):
    if v == 1:
        raise ParameterError(
            "parameter 'stuck_frames' = 1 would flag every sensor: use 0 (off) or >= 2"
        )


def declare_array(p: Parameters):
    """The rig and calibration files and the per-sensor fault thresholds."""
    p.declare(
        'rig_file',
        '',
        'rig description (geometry, lsb, full scale); empty = config/rig.yaml',
        **_RO,
    )
    p.declare(
        'calibration_file',
        '',
        'per-sensor offset and gain; empty = config/array_calibration.yaml',
        **_RO,
    )
    p.declare(
        'full_scale',
        0.0,
        'T, per-axis |B| above which a calibrated sensor is SATURATED; '
        '0 = the rig array.full_scale',
        lo=0.0,
        hi=0.1,
        **_RO,
    )
    p.declare(
        'stuck_frames',
        50,
        'consecutive fresh frames with an identical raw triple that mark a '
        'sensor stuck (INVALID); 0 = off',
        lo=0,
        hi=1_000_000,
        check=_stuck_check,
        **_RO,
    )


def load_converter(p: Parameters, array):
    """(the ArrayConverter of the rig's array with the per-sensor calibration, its file)."""
    full_scale = p.full_scale or array.full_scale
    cal_path = config_file(p.calibration_file, 'array_calibration.yaml')
    offsets, gains = wire_array.load_calibration(cal_path, array.sensor_ids, full_scale)
    converter = wire_array.ArrayConverter(
        array.sensor_ids,
        array.lsb,
        full_scale,
        offsets,
        gains,
        stuck_frames=p.stuck_frames,
    )
    return converter, cal_path


class SensorArrayNode(serial_driver.SerialDriverNode):
    SUMMARY_NAME = 'sensors'

    def __init__(self):
        super().__init__('sensor_array_node')
        self.p = p = self._declare()
        rig = core_config.load_rig(config_file(p.rig_file, 'rig.yaml'))
        self.array = rig.array
        self.converter, cal_path = load_converter(p, rig.array)

        self.pub = self.create_publisher(SensorArrayField, topics.ARRAY_FIELD, qos.SENSOR)
        self.geometry_pub = self.create_publisher(ArrayGeometry, topics.ARRAY_GEOMETRY, qos.LATCHED)
        self.geometry_pub.publish(conversions.geometry_msg(rig.array, self._now()))
        self.rejected = 0
        # self.last: the sensor status of the last published frame
        self.start_reading(wire_array.make_decoder(self.converter.n_boards, self.converter.slots))
        self.get_logger().info(
            f'reading {p.port} at {p.baud} baud: {self.converter.count} sensors on '
            f'{self.converter.n_boards} '
            f'boards, calibration {cal_path}, stamps from {p.stamp_source}'
        )

    def _declare(self) -> Parameters:
        p = Parameters(self)
        serial_driver.declare_port(
            p, 'array hub', '/dev/ttyACM0', 921600, baud_note='; USB CDC hubs ignore it'
        )
        declare_array(p)
        serial_driver.declare_stamping(p, clock_note=' (stamp_source device)')
        serial_driver.declare_reader(p)
        serial_driver.declare_reporting(p)
        return p

    def frame_message(self, t_host, frame):
        af = wire_array.decode_array(frame, self.converter.n_boards, self.converter.slots)
        field, status = self.converter.convert(af)
        t = self.stamp(t_host, af.device_time)
        return conversions.numpy_to_array_field(t, field, status, af.sequence), status

    def frame_rejected(self, frame, exc):
        self.rejected += 1
        if self._throttle('reject'):
            self.get_logger().error(f'frame {frame.sequence} not published: {exc}')

    def expected_rate(self):
        return self.array.rate

    def device_summary(self):
        st = self.converter.stats.as_dict()
        values = {'published': self.published, 'rejected': self.rejected, **st}
        if self.last is None:
            return 1, 'no frame yet', values
        ids = self.converter.sensor_ids
        groups = {
            name: [ids[k] for k in range(len(ids)) if self.last[k] == code]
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


def main(args=None):
    return run_node(SensorArrayNode, args)
