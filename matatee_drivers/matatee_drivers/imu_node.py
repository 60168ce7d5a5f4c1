"""imu_node: the probe's ICM-20948 over a serial port -> sensor_msgs/Imu on /imu/data.

Reads IMU frames (docs/protocol.md) on a background thread, converts to SI in the probe frame
{C} (through the configured chip mounting), and publishes one Imu per good frame with the
covariances sensor_msgs/Imu asks for (yaw not measured: a huge variance; see
conversions.numpy_to_imu). Frames the IMU itself marks bad (bus error, no attitude, no new
data), out-of-range attitudes and saturated readings are not published, only counted. Same
reconnect and /diagnostics behaviour as sensor_array_node.
"""

from __future__ import annotations

import collections

from sensor_msgs.msg import Imu

from matatee_common import conversions, qos, topics
from matatee_common.params import Parameters, finite_vector, run_node
from matatee_core import rotation

from . import serial_driver, wire_imu

_RO = {'read_only': True}
# The reasons a frame is counted and not published (wire_imu.fault, then rejected by the checks).
DROP_REASONS = (
    'bus_error',
    'bad_config',
    'stale',
    'attitude_invalid',
    'attitude_out_of_range',
    'saturated',
    'rejected',
)


def declare_probe_imu(p: Parameters):
    """The frame, chip mounting and noise model of the probe's IMU."""
    p.declare(
        'frame_id',
        topics.PROBE_FRAME,
        'header.frame_id: the data are expressed in the probe frame {C}',
        **_RO,
    )
    p.declare(
        'mount_rpy',
        [0.0, 0.0, 0.0],
        'rad, orientation of the chip axes in {C} (R_CI = Rz Ry Rx); '
        'vectors map as v_C = R_CI v_chip',
        check=finite_vector('mount_rpy', 3, what='angles in rad'),
        **_RO,
    )
    p.declare(
        'accel_noise',
        0.016,
        'm/s^2, per-axis accelerometer std (covariance = its square)',
        lo=1e-6,
        hi=100.0,
        **_RO,
    )
    p.declare('gyro_noise', 0.0019, 'rad/s, per-axis gyro std', lo=1e-7, hi=10.0, **_RO)
    p.declare(
        'tilt_noise',
        0.0087,
        'rad, roll/pitch std of the IMU attitude estimate',
        lo=1e-6,
        hi=1.0,
        **_RO,
    )


class ImuNode(serial_driver.SerialDriverNode):
    SUMMARY_NAME = 'imu'

    def __init__(self):
        super().__init__('imu_node')
        self.p = p = self._declare()
        self.R_CI = rotation.rpy_to_matrix(*[float(a) for a in p.mount_rpy])
        self.variances = dict(
            accel_var=p.accel_noise**2, gyro_var=p.gyro_noise**2, tilt_var=p.tilt_noise**2
        )
        self.pub = self.create_publisher(Imu, topics.IMU, qos.SENSOR)
        self.dropped = collections.Counter()
        self.overflows = 0
        # self.last: (ImuFrame, ImuSample in {C}) of the last published frame
        self.start_reading(wire_imu.make_decoder())
        self.get_logger().info(
            f'reading {p.port} at {p.baud} baud, frame {p.frame_id}, stamps from {p.stamp_source}'
        )

    def _declare(self) -> Parameters:
        p = Parameters(self)
        serial_driver.declare_port(p, 'probe IMU', '/dev/ttyUSB0', 115200)
        declare_probe_imu(p)
        serial_driver.declare_stamping(p)
        serial_driver.declare_reader(p)
        p.declare(
            'expected_rate',
            100.0,
            'Hz, nominal IMU frame rate; /diagnostics warns below half of it; 0 = not checked',
            lo=0.0,
            hi=10_000.0,
            **_RO,
        )
        serial_driver.declare_reporting(p)
        return p

    def frame_message(self, t_host, frame):
        f = wire_imu.decode_imu(frame)
        if f.status & wire_imu.IMU_FIFO_OVERFLOW:
            self.overflows += 1
        reason = wire_imu.fault(f)
        if reason is not None:
            self.dropped[reason] += 1
            if self._throttle(reason):
                self.get_logger().warning(f'IMU frame {f.sequence} not published: {reason}')
            return None
        s = wire_imu.to_probe_frame(wire_imu.to_si(f), self.R_CI)
        msg = conversions.numpy_to_imu(
            self.stamp(t_host, f.device_time),
            s.accel,
            s.gyro,
            s.roll,
            s.pitch,
            frame_id=self.p.frame_id,
            **self.variances,
        )
        return msg, (f, s)

    def frame_rejected(self, frame, exc):
        self.dropped['rejected'] += 1
        if self._throttle('rejected'):
            self.get_logger().error(f'IMU frame {frame.sequence} not published: {exc}')

    def expected_rate(self):
        return self.p.expected_rate

    def device_summary(self):
        values = {'published': self.published, 'fifo_overflows': self.overflows}
        for reason in DROP_REASONS:
            values[f'dropped_{reason}'] = self.dropped[reason]
        if self.last is None:
            return 1, 'no IMU sample published yet', values
        f, s = self.last
        values.update(
            temperature=s.temperature,
            accel_fs=f.accel_fs,
            gyro_fs=f.gyro_fs,
            roll=s.roll,
            pitch=s.pitch,
        )
        return 0, f'{self.published} published, {sum(self.dropped.values())} dropped', values


def main(args=None):
    return run_node(ImuNode, args)
