"""Shared by the test_control_*.py node tests: a harness node in the test process (its own rclpy
context on the test's domain) that plays localization, the target source, the arm driver and
the operator, and records what the node under test publishes."""
from __future__ import annotations

import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor

from matatee_common import conversions, topics
from matatee_msgs.msg import ProbeState

CONFIG = Path(__file__).resolve().parents[2] / 'config'


def probe_state_msg(p, R, stamp=None, status=ProbeState.STATUS_TRACKING):
    """A /probe/state as localization publishes it: pose (p, R) in {W}, stamped now or at stamp."""
    msg = ProbeState()
    msg.header.stamp = conversions.sec_to_stamp(time.time() if stamp is None else stamp)
    msg.header.frame_id = topics.WORLD_FRAME
    msg.pose = conversions.numpy_to_pose(p, R)
    msg.heading = conversions.to_vector3(R[:, 0])
    msg.magnet_axis = conversions.to_vector3(R[:, 2])
    msg.status = status
    return msg


class Harness:
    """Publishers and subscriptions in the test process; received messages are kept in arrival
    order as (receive time, message)."""

    def __init__(self, domain_id: int, publishers=None, subscriptions=None, name='control_test'):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.pubs = {}
        self.msgs = {}
        self.diagnostics = {}
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, 50)
        for key, (msg_type, topic, profile) in (publishers or {}).items():
            self.pubs[key] = self.node.create_publisher(msg_type, topic, profile)
        for key, (msg_type, topic, profile) in (subscriptions or {}).items():
            self.msgs[key] = []
            self.node.create_subscription(msg_type, topic, self._store(key), profile)

    def _store(self, key):
        def callback(msg):
            self.msgs[key].append((time.time(), msg))
        return callback

    def _on_diag(self, msg):
        for st in msg.status:
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            self.diagnostics[st.name] = (level, st.message, {kv.key: kv.value for kv in st.values})

    def diag(self, name):
        return self.diagnostics.get(name, (None, '', {}))[2]

    def spin_once(self, timeout=0.0):
        self.executor.spin_once(timeout_sec=timeout)

    def spin_until(self, predicate, timeout: float, period=0.005) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=period)
        return bool(predicate())

    def wait_for_peers(self, timeout=20.0) -> bool:
        """Every publisher has a subscriber and every subscription a publisher."""
        def ready():
            pubs = all(p.get_subscription_count() > 0 for p in self.pubs.values())
            subs = all(self.node.count_publishers(s.topic_name) > 0
                       for s in self.node.subscriptions if s.topic_name != topics.DIAGNOSTICS)
            return pubs and subs
        return self.spin_until(ready, timeout, period=0.05)

    def publish(self, key, msg):
        self.pubs[key].publish(msg)

    def now(self) -> float:
        return time.time()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
