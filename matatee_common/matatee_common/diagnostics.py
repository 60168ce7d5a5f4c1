"""/diagnostics in the robot_localization / diagnostic_updater style, without diagnostic_updater
(not on PyPI): each node reports one status per concern, with key/value details that say what
is wrong, at a fixed rate and on every change of level."""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

OK = DiagnosticStatus.OK  # bytes b'\x00'
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE


def level_value(level) -> int:
    """A DiagnosticStatus level as an int, for comparisons (max of several statuses)."""
    return level[0] if isinstance(level, bytes) else int(level)


def make_status(name, level, message, values=None, hardware_id='') -> DiagnosticStatus:
    st = DiagnosticStatus()
    st.name = name
    # DiagnosticStatus.OK etc. are bytes in rclpy; accept them or plain ints.
    st.level = level if isinstance(level, bytes) else bytes([int(level)])
    st.message = message
    st.hardware_id = hardware_id
    st.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in (values or {}).items()]
    return st


def _fmt(v) -> str:
    if isinstance(v, float):
        return f'{v:.6g}'
    return str(v)


class DiagnosticsPublisher:
    """Publishes DiagnosticArray for one node; `report()` collects from a callback."""

    def __init__(self, node, collect, period=1.0):
        from .topics import DIAGNOSTICS

        self._node = node
        self._collect = collect
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self._timer = node.create_timer(period, self.report)

    def report(self):
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = list(self._collect())
        self._pub.publish(msg)


class Throttle:
    """At most one log line per key per period (rclpy's throttle needs a ROS clock per call
    site; this works the same for every message that shares a key)."""

    def __init__(self, period=2.0):
        self._period = period
        self._last = {}
        self.suppressed = {}

    def __call__(self, key) -> bool:
        now = time.monotonic()
        last = self._last.get(key)
        if last is None or now - last >= self._period:
            self._last[key] = now
            return True
        self.suppressed[key] = self.suppressed.get(key, 0) + 1
        return False


class ChangeLog:
    """A node's DiagnosticStatus list from (concern, level, message, values) summaries, with one
    log line per concern whenever its level changes (not at every report)."""

    def __init__(self, node, hardware_id=''):
        self._node = node
        self._hardware_id = hardware_id
        self._levels = {}

    def __call__(self, summaries):
        name = self._node.get_name()
        statuses = []
        for concern, level, message, values in summaries:
            value = level_value(level)
            if self._levels.get(concern) != value:
                # One call site per severity: rclpy refuses a severity change at one site.
                if value == 0:
                    self._node.get_logger().info(f'{concern}: {message}')
                else:
                    self._node.get_logger().warning(f'{concern}: {message}')
                self._levels[concern] = value
            statuses.append(
                make_status(
                    f'{name}: {concern}', level, message, values, hardware_id=self._hardware_id
                )
            )
        return statuses
