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

from rclpy.node import Node
from sensor_msgs.msg import Imu

from matatee_common import conversions, diagnostics, qos, topics
from matatee_common.params import ParameterError, Parameters, finite_vector, run_node
from matatee_core import rotation

from . import wire_imu
from .serial_port import FrameStream
from .wire_common import DeviceClock


class ImuNode(Node):
    def __init__(self):
        super().__init__('imu_node')
        p = Parameters(self)
        ro = {'read_only': True}
        p.declare(
            'port',
            '/dev/ttyUSB0',
            'serial device of the probe IMU (a stable udev symlink is best)',
            **ro,
        )
        p.declare('baud', 115200, 'baud rate, 8N1', lo=1200, hi=12_000_000, **ro)
        p.declare(
            'frame_id',
            topics.PROBE_FRAME,
            'header.frame_id: the data are expressed in the probe frame {C}',
            **ro,
        )
        p.declare(
            'mount_rpy',
            [0.0, 0.0, 0.0],
            'rad, orientation of the chip axes in {C} (R_CI = Rz Ry Rx); '
            'vectors map as v_C = R_CI v_chip',
            check=finite_vector('mount_rpy', 3, what='angles in rad'),
            **ro,
        )
        p.declare(
            'accel_noise',
            0.016,
            'm/s^2, per-axis accelerometer std (covariance = its square)',
            lo=1e-6,
            hi=100.0,
            **ro,
        )
        p.declare('gyro_noise', 0.0019, 'rad/s, per-axis gyro std', lo=1e-7, hi=10.0, **ro)
        p.declare(
            'tilt_noise',
            0.0087,
            'rad, roll/pitch std of the IMU attitude estimate',
            lo=1e-6,
            hi=1.0,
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
            's, window of the device-to-host clock mapping',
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
            'expected_rate',
            100.0,
            'Hz, nominal IMU frame rate; /diagnostics warns below half of it; 0 = not checked',
            lo=0.0,
            hi=10_000.0,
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
        self.R_CI = rotation.rpy_to_matrix(*[float(a) for a in p.mount_rpy])
        self.device_clock = DeviceClock(p.clock_window) if p.stamp_source == 'device' else None
        self.variances = dict(
            accel_var=p.accel_noise**2, gyro_var=p.gyro_noise**2, tilt_var=p.tilt_noise**2
        )

        self.pub = self.create_publisher(Imu, topics.IMU, qos.SENSOR)
        self.published = 0
        self.dropped = collections.Counter()
        self.overflows = 0
        self.last = None  # (ImuFrame, ImuSample in {C})
        self._throttle = diagnostics.Throttle(5.0)
        self._diag_log = diagnostics.ChangeLog(self, hardware_id=self.p.port)
        self._guard = self.create_guard_condition(self._on_frames)
        self.stream = FrameStream(
            p.port,
            p.baud,
            wire_imu.make_decoder(),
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
            f'reading {p.port} at {p.baud} baud, frame {p.frame_id}, stamps from {p.stamp_source}'
        )

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_frames(self):
        for t_host, frame in self.stream.drain():
            try:
                f = wire_imu.decode_imu(frame)
                if f.status & wire_imu.IMU_FIFO_OVERFLOW:
                    self.overflows += 1
                reason = wire_imu.fault(f)
                if reason is not None:
                    self.dropped[reason] += 1
                    if self._throttle(reason):
                        self.get_logger().warning(f'IMU frame {f.sequence} not published: {reason}')
                    continue
                s = wire_imu.to_probe_frame(wire_imu.to_si(f), self.R_CI)
                t = (
                    t_host
                    if self.device_clock is None
                    else self.device_clock.update(f.device_time, t_host)
                )
                msg = conversions.numpy_to_imu(
                    t, s.accel, s.gyro, s.roll, s.pitch, frame_id=self.p.frame_id, **self.variances
                )
            except ValueError as exc:  # MessageError is a ValueError
                self.dropped['rejected'] += 1
                if self._throttle('rejected'):
                    self.get_logger().error(f'IMU frame {frame.sequence} not published: {exc}')
                continue
            self.pub.publish(msg)
            self.published += 1
            self.last = (f, s)

    def _imu_summary(self):
        values = {'published': self.published, 'fifo_overflows': self.overflows}
        for reason in (
            'bus_error',
            'bad_config',
            'stale',
            'attitude_invalid',
            'attitude_out_of_range',
            'saturated',
            'rejected',
        ):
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

    def _collect(self):
        out = list(self.stream.summaries(self.p.stale_timeout, self.p.expected_rate))
        out.append(('imu', *self._imu_summary()))
        return self._diag_log(out)

    def close(self):
        self.stream.stop()


def main(args=None):
    return run_node(ImuNode, args)
