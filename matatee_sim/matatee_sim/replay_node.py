"""replay_node: a recorded bag back onto the graph at its original timing, so localization
and control can run on recorded data.

Messages go out as recorded (serialized CDR, never decoded) with the gaps between their
receive times scaled by 1/rate; /clock carries the bag's time (use_sim_time:=true elsewhere).
Latched topics (all publishers TRANSIENT_LOCAL in the bag) are published first, latched
again, so a node started on the replay gets the rig description before the first sample.
A topic filter (fnmatch patterns) picks what is replayed: leave out /probe/state, say, to
compare a new localization node with the recorded one.
"""

from __future__ import annotations

import fnmatch
import importlib
import threading
import time
from pathlib import Path

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from matatee_common import diagnostics, publishers, topics
from matatee_common.params import Parameters, run_node
from matatee_common.processes import subscriber_matched
from matatee_core.bags import read as bag_read
from matatee_core.bags import types as bag_types

# diagnostic_msgs levels as ints (make_status wants an int; DiagnosticStatus.OK is bytes).
_OK, _WARN, _ERROR = 0, 1, 2


def message_class(msgtype: str):
    """The generated Python class of 'pkg/msg/Type' (rosidl_runtime_py is not on PyPI)."""
    pkg, kind, name = bag_types.normalize_type(msgtype).split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def publisher_qos(info: bag_read.TopicInfo, depth) -> QoSProfile:
    """The recorded publishers' QoS: best effort if any was, latched if all were."""
    from rosbags.interfaces import QosReliability

    best_effort = any(q.reliability == QosReliability.BEST_EFFORT for q in info.qos)
    if info.latched:
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=max(1, min(info.count, 100)),
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


#: The node's parameters, all read-only: (name, default, description, (lo, hi) or None).
_PARAMETERS = (
    ('bag', '', 'bag folder to replay (required)', None),
    ('rate', 1.0, 'playback speed: bag seconds per wall second', (0.01, 100.0)),
    ('loop', False, 'start again from the beginning at the end', None),
    ('publish_clock', True, 'publish /clock with the bag time', None),
    ('clock_rate', 100.0, 'Hz, /clock messages per wall second', (1.0, 1000.0)),
    ('topics', ['*'], 'topics to replay: names or fnmatch patterns', None),
    (
        'exclude',
        [topics.CLOCK, '/rosout', '/parameter_events'],
        'topics (or patterns) never replayed',
        None,
    ),
    ('start_offset', 0.0, 's into the bag where playback starts', (0.0, 1e7)),
    ('delay', 0.0, 's between the latched messages and the first timed one', (0.0, 600.0)),
    (
        'wait_for_subscribers',
        False,
        'hold playback until every replayed topic has a subscriber (or wait_timeout passes)',
        None,
    ),
    (
        'wait_for_node',
        '',
        'node name (e.g. recorder_node) that must subscribe to '
        'every replayed topic before playback; empty = none',
        None,
    ),
    (
        'wait_for_consumers',
        [''],
        'nodes (e.g. localization_node) that must be subscribed and '
        'matched on the replayed topics they take before playback; [""] = none',
        None,
    ),
    ('wait_timeout', 10.0, 's, longest wait for subscribers', (0.0, 600.0)),
    ('queue_depth', 100, 'messages, KEEP_LAST depth of the (volatile) publishers', (1, 100000)),
    ('exit_on_end', True, 'shut the node down when playback ends (not when looping)', None),
)


class ReplayNode(Node):
    def __init__(self):
        super().__init__('replay_node')
        p = Parameters(self)
        for name, default, description, bounds in _PARAMETERS:
            lo, hi = bounds or (None, None)
            p.declare(name, default, description, lo=lo, hi=hi, read_only=True)
        self.params = p
        if not p.bag:
            raise ValueError('parameter bag is empty: give the bag folder to replay')
        self.bag_path = Path(p.bag)
        self.info = bag_read.bag_info(self.bag_path)  # BagError (a ValueError) stops the node
        self._pubs = self._create_publishers()
        self._latched = [t for t in self._pubs if self.info.topics[t].latched]
        self._clock_pub = (
            self.create_publisher(Clock, topics.CLOCK, 10) if p.publish_clock else None
        )
        self.published = 0
        self.loops = 0
        self.bag_time = None
        self.state = 'starting'
        self.error = ''
        self._stop = threading.Event()
        self._diag = diagnostics.DiagnosticsPublisher(self, self._status, 1.0)
        self.get_logger().info(
            f'replaying {len(self._pubs)} topics of {self.bag_path} '
            f'({self.info.duration:.1f} s, {self.info.message_count} messages) at rate {p.rate}'
        )
        self._thread = threading.Thread(target=self._run, name='replay', daemon=True)
        self._thread.start()

    def _create_publishers(self):
        """{topic: publisher} of the bag's non-empty topics the filter picks, with the recorded
        QoS; a topic whose type is not installed is left out (logged). ValueError: none left."""
        p, info = self.params, self.info
        chosen = [
            t
            for t in sorted(info.topics)
            if self._wanted(t, p.topics, p.exclude) and info.topics[t].count > 0
        ]
        pubs = {}
        for t in chosen:
            ti = info.topics[t]
            try:
                cls = message_class(ti.msgtype)
            except (ImportError, AttributeError, ValueError) as exc:
                self.get_logger().warning(
                    f'not replaying {t}: type {ti.msgtype} unavailable ({exc})'
                )
                continue
            pubs[t] = self.create_publisher(cls, t, publisher_qos(ti, p.queue_depth))
        if not pubs:
            raise ValueError(
                f'{self.bag_path}: no topic to replay (topics {p.topics}, '
                f'exclude {p.exclude}; the bag has {sorted(info.topics)})'
            )
        return pubs

    @staticmethod
    def _wanted(topic, patterns, exclude):
        if any(fnmatch.fnmatchcase(topic, x) for x in exclude):
            return False
        return any(fnmatch.fnmatchcase(topic, x) for x in patterns)

    # ------------------------------------------------------------ playback thread

    def _run(self):
        try:
            self._wait_subscribers()
            while not self._stop.is_set():
                self._play_once(first=self.loops == 0)
                self.loops += 1
                if not self.params.loop:
                    break
            self.state = 'finished'
            self.get_logger().info(f'playback finished: {self.published} messages')
        except Exception as exc:  # a damaged bag: say so on the log and /diagnostics
            self.state = 'failed'
            self.error = f'{type(exc).__name__}: {exc}'
            self.get_logger().error(f'playback failed: {self.error}')
        if self.params.exit_on_end and not self._stop.is_set():
            self._diag.report()
            publishers.wait_delivered(self.get_logger(), self._pubs)
            rclpy.try_shutdown(context=self.context)

    def _consumers(self):
        return [n for n in self.params.wait_for_consumers if n]

    def _waiting_for(self):
        """Replayed topics still missing a subscriber (or the wait_for_node's), and consumers
        not yet seen on any replayed topic or not yet matched on one they take. A consumer's
        subscription the graph shows before the writer matches it would miss the first messages
        (a volatile topic gets nothing sent before the match)."""
        name = self.params.wait_for_node
        out = []
        seen = set()
        for t, pub in self._pubs.items():
            matched = pub.get_subscription_count()
            if self.params.wait_for_subscribers and matched == 0:
                out.append(t)
            elif name and not subscriber_matched(self, pub, name):
                out.append(t)
            taking = {i.node_name for i in self.get_subscriptions_info_by_topic(t)} & set(
                self._consumers()
            )
            seen |= taking
            if (
                taking
                and t not in out
                and not all(subscriber_matched(self, pub, c) for c in taking)
            ):
                out.append(t)
        out += [f'{c}: no subscription yet' for c in self._consumers() if c not in seen]
        return out

    def _wait_subscribers(self):
        if not (self.params.wait_for_subscribers or self.params.wait_for_node or self._consumers()):
            return
        self.state = 'waiting for subscribers'
        deadline = time.monotonic() + self.params.wait_timeout
        while not self._stop.is_set() and time.monotonic() < deadline:
            if not self._waiting_for():
                return
            time.sleep(0.02)
        lonely = self._waiting_for()
        if lonely:
            self.get_logger().warning(f'starting without the awaited subscribers on {lonely}')

    def _messages(self, reader, conns, start=None):
        for conn, t, raw in reader.messages(connections=conns, start=start):
            yield conn.topic, t, raw

    def _play_once(self, first=True):
        from rosbags.rosbag2 import Reader

        rate = self.params.rate
        with Reader(self.bag_path) as reader:
            latched = [c for c in reader.connections if c.topic in self._latched]
            timed = [
                c
                for c in reader.connections
                if c.topic in self._pubs and c.topic not in self._latched
            ]
            if latched:
                for topic, t, raw in self._messages(reader, latched):
                    self._pubs[topic].publish(bytes(raw))
                    self.published += 1
            # The delay comes after the latched messages: late subscribers get them first.
            if first and self.params.delay > 0.0 and self._stop.wait(self.params.delay):
                return
            start = reader.start_time + int(self.params.start_offset * 1e9)
            self.state = 'playing'
            t0_bag = None
            t0_wall = 0.0
            period = 1.0 / self.params.clock_rate
            next_clock = 0.0
            if not timed:
                return
            for topic, t, raw in self._messages(reader, timed, start):
                if t0_bag is None:
                    t0_bag, t0_wall = t, time.monotonic()
                    next_clock = t0_wall
                target = t0_wall + (t - t0_bag) * 1e-9 / rate
                while True:
                    now = time.monotonic()
                    if self._clock_pub is not None and now >= next_clock:
                        self._publish_clock(t0_bag + int((now - t0_wall) * rate * 1e9), t)
                        next_clock += period
                        if next_clock < now:
                            next_clock = now + period
                    if now >= target:
                        break
                    wake = min(target, next_clock) if self._clock_pub is not None else target
                    if self._stop.wait(max(wake - now, 0.0)):
                        return
                self.bag_time = t
                self._pubs[topic].publish(bytes(raw))
                self.published += 1

    def _publish_clock(self, t_ns, t_next_msg):
        # Never ahead of the next message: a subscriber must not see time pass its stamp.
        t_ns = min(t_ns, t_next_msg)
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
        self._clock_pub.publish(msg)

    # ------------------------------------------------------------ diagnostics, shutdown

    def _status(self):
        level = _ERROR if self.error else _OK
        values = {
            'bag': str(self.bag_path),
            'state': self.state,
            'published': self.published,
            'loops': self.loops,
            'topics': len(self._pubs),
        }
        if self.bag_time is not None and self.info.message_count:
            values['bag_time'] = self.bag_time * 1e-9
            values['progress'] = (self.bag_time * 1e-9 - self.info.start) / max(
                self.info.duration, 1e-9
            )
        return [
            diagnostics.make_status(
                'replay_node: playback', level, self.error or self.state, values
            )
        ]

    def close(self):
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(5.0)


def main(args=None):
    return run_node(ReplayNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
