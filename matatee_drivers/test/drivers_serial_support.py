"""Shared by the test_drivers_serial_*.py tests: real pseudo-terminals the test writes into,
and a listener node in the test process (its own rclpy context on the test's domain)."""

from __future__ import annotations

import os
import time
import tty
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from matatee_common import topics

CONFIG = Path(__file__).resolve().parents[2] / 'config'

#: The subscription of a test that must see every message a driver publishes (as the recorder
#: does: a deep history). qos.SENSOR keeps 20, for consumers that want fresh data: a burst of
#: more than 20 frames (a driver catching up after its process or the device waited) while the
#: test process is descheduled replaces the oldest in the reader's history before the test
#: takes them -- frames the driver did publish, lost by the listener.
EVERY_MESSAGE = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


class Pty:
    """A pty pair: the test writes the master (blocking, whole buffers); the driver opens the
    slave path. The slave is raw and held open so early bytes are buffered, not echoed."""

    def __init__(self, link: Path | None = None):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.open = True
        self.link = link
        if link is not None:
            point_link(link, self.path)

    def write(self, data: bytes):
        view = memoryview(data)
        while view:
            n = os.write(self.master, view)
            view = view[n:]

    def close(self):
        if self.open:
            # The device vanishes with its stable path (as udev drops /dev/serial/by-id links):
            # a link left on /dev/pts/N would reach whoever opens that number next.
            ours = self.link is not None and os.path.islink(self.link)
            if ours and os.readlink(self.link) == self.path:
                point_link(self.link, f'{self.link}.gone')
            os.close(self.master)
            os.close(self.slave)
            self.open = False


def point_link(link: Path, target: str):
    tmp = Path(f'{link}.tmp')
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    os.symlink(target, tmp)
    os.replace(tmp, link)


class Listener:
    """Subscriptions in the test process; messages kept in arrival order with receive times."""

    def __init__(self, domain_id: int, subscriptions):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('drivers_test_listener', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.msgs = {}
        self.diagnostics = {}  # status name -> (level, message, {key: value}) latest
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, 50)
        for name, (msg_type, topic, profile) in subscriptions.items():
            self.msgs[name] = []
            self.node.create_subscription(msg_type, topic, self._store(name), profile)

    def _store(self, name):
        def callback(msg):
            self.msgs[name].append((time.time(), msg))

        return callback

    def _on_diag(self, msg):
        for st in msg.status:
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            self.diagnostics[st.name] = (level, st.message, {kv.key: kv.value for kv in st.values})

    def spin_until(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return bool(predicate())

    def diag(self, name: str):
        """{key: value} of the latest status called `name` ({} before one arrived)."""
        return self.diagnostics.get(name, (None, '', {}))[2]

    def diag_int(self, name: str, key: str, default=-1) -> int:
        v = self.diag(name).get(key)
        return default if v is None else int(float(v))

    def close(self):
        if not self.context.ok():
            return
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
