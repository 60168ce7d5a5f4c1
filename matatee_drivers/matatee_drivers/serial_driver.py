"""The ROS side the serial driver nodes (imu_node, sensor_array_node) share: their common
parameters, the frame stream (serial_port.FrameStream: the port opened, reopened with capped
exponential backoff when it vanishes, read and decoded on a background thread), a guard
condition that hands the frames to the executor, the stamp of each frame, and /diagnostics
(the stream's link and frame summaries, then the node's own).

A driver subclasses SerialDriverNode: it declares its parameters (the shared blocks below among
them) into `self.p`, creates its publisher `self.pub`, calls start_reading(decoder), and
implements frame_message, frame_rejected, expected_rate and device_summary.
"""

from __future__ import annotations

from rclpy.node import Node

from matatee_common import diagnostics
from matatee_common.params import Parameters

from .driver_params import check_reconnect_order, declare_diagnostics_period, declare_reconnect
from .serial_port import FrameStream
from .wire_common import DeviceClock

_RO = {'read_only': True}
# reconnect_min, reconnect_max (s) of a lost port's reopening, and their descriptions
PORT_REOPEN = (
    0.1,
    2.0,
    's, first delay before reopening a lost port',
    's, cap of the doubling reopen delay',
)


def declare_port(p: Parameters, device: str, port: str, baud: int, baud_note: str = ''):
    """port and baud of the serial device (`device` names it in the description)."""
    p.declare('port', port, f'serial device of the {device} (a stable udev symlink is best)', **_RO)
    p.declare('baud', baud, 'baud rate, 8N1' + baud_note, lo=1200, hi=12_000_000, **_RO)


def declare_stamping(p: Parameters, clock_note: str = ''):
    """stamp_source and clock_window: host receive time, or the device clock mapped to it."""
    p.declare(
        'stamp_source',
        'host',
        "header.stamp: 'host' = receive time of the frame's last byte, "
        "'device' = device clock mapped to host time",
        choices=['host', 'device'],
        **_RO,
    )
    p.declare(
        'clock_window',
        5.0,
        's, window of the device-to-host clock mapping' + clock_note,
        lo=0.1,
        hi=600.0,
        **_RO,
    )


def declare_reader(p: Parameters):
    """The reader thread's: reopen delays, read timeout, port lock, queue to the publisher."""
    declare_reconnect(p, *PORT_REOPEN)
    p.declare(
        'read_timeout',
        0.1,
        's, longest blocking read (bounds stop latency)',
        lo=0.01,
        hi=5.0,
        **_RO,
    )
    p.declare('exclusive', True, 'lock the port so no second reader steals bytes', **_RO)
    p.declare(
        'queue_size',
        200,
        'frames held between the reader thread and the publisher',
        lo=1,
        hi=100_000,
        **_RO,
    )


def declare_reporting(p: Parameters):
    """stale_timeout and diagnostics_period; then the reconnect delays checked together."""
    p.declare(
        'stale_timeout',
        0.5,
        's without bytes after which the link is reported in ERROR',
        lo=0.01,
        hi=60.0,
        **_RO,
    )
    declare_diagnostics_period(p)
    check_reconnect_order(p)


class SerialDriverNode(Node):
    """A node that publishes one message per good frame read from a serial device."""

    #: the name of the node's own /diagnostics status, after the stream's
    SUMMARY_NAME = ''

    def __init__(self, name: str):
        super().__init__(name)
        self.published = 0
        self.last = None  # what frame_message returned beside the last published message

    # -------------------------------------------------------------- for the driver

    def frame_message(self, t_host: float, frame):
        """(message, what to keep as self.last) for one decoded frame received at t_host, or
        None for a frame counted and not published; a ValueError rejects the frame."""
        raise NotImplementedError

    def frame_rejected(self, frame, exc: ValueError):
        """Count and log a frame frame_message rejected."""
        raise NotImplementedError

    def expected_rate(self) -> float:
        """Hz, nominal frame rate for /diagnostics (0 = not checked)."""
        raise NotImplementedError

    def device_summary(self):
        """(level, message, {key: value}) of the node's own /diagnostics status."""
        raise NotImplementedError

    # -------------------------------------------------------------- shared

    def start_reading(self, decoder):
        """Open the stream on self.p.port (reopened whenever lost) and start reporting."""
        p = self.p
        self.device_clock = DeviceClock(p.clock_window) if p.stamp_source == 'device' else None
        self._throttle = diagnostics.Throttle(5.0)
        self._diag_log = diagnostics.ChangeLog(self, hardware_id=p.port)
        self._guard = self.create_guard_condition(self._on_frames)
        self.stream = FrameStream(
            p.port,
            p.baud,
            decoder,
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

    def stamp(self, t_host: float, device_time) -> float:
        """header.stamp of a frame: its host receive time, or (stamp_source 'device') its
        device time mapped to host time."""
        if self.device_clock is None:
            return t_host
        return self.device_clock.update(device_time, t_host)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_frames(self):
        for t_host, frame in self.stream.drain():
            try:
                out = self.frame_message(t_host, frame)
            except ValueError as exc:  # MessageError is a ValueError
                self.frame_rejected(frame, exc)
                continue
            if out is None:
                continue
            msg, last = out
            self.pub.publish(msg)
            self.published += 1
            self.last = last

    def _collect(self):
        out = list(self.stream.summaries(self.p.stale_timeout, self.expected_rate()))
        out.append((self.SUMMARY_NAME, *self.device_summary()))
        return self._diag_log(out)

    def close(self):
        self.stream.stop()
