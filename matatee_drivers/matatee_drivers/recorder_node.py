"""recorder_node: every topic of a run (or a configured set) into one rosbag2 MCAP bag under
bags/<YYYYmmdd-HHMMSS>_<scenario>/.

The graph's own topics (matatee_common.topics.TYPES) are subscribed at start, with their
contract type and QoS, before anything publishes them: a run started after the recorder (bringup
waits for these subscriptions) loses none of its first messages to discovery time. Other topics
are found on a timer (get_topic_names_and_types). Every subscription is raw, so the callback
gets CDR bytes and only queues them; recorder_bag.BagWriter writes on its own thread. A topic
enters the bag when its first publisher is seen (or its first message arrives), with the
publishers' offered QoS profiles in the metadata. The subscription's QoS matches every
publisher (TRANSIENT_LOCAL when all of them are latched, BEST_EFFORT when any is); a publisher
the current subscription cannot match (a best-effort one on a contract topic) makes the
recorder subscribe again with a QoS that does.
SIGINT / SIGTERM close the bag cleanly; after a SIGKILL run `matatee bag repair BAG`.
"""
from __future__ import annotations

import fnmatch
import importlib
import socket
import time
from datetime import datetime
from pathlib import Path

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from matatee_common import diagnostics, qos, topics
from matatee_common.params import Parameters, run_node
from matatee_core import bag_types
from matatee_core import config as core_config

from .recorder_bag import BagWriter

# diagnostic_msgs levels as ints (make_status wants an int; DiagnosticStatus.OK is bytes).
_OK, _WARN, _ERROR = 0, 1, 2


def bag_directory(root, scenario, now=None) -> Path:
    """root/<YYYYmmdd-HHMMSS>_<scenario>, with _2, _3 ... if that exists already."""
    stamp = (now or datetime.now()).strftime('%Y%m%d-%H%M%S')
    safe = ''.join(c if c.isalnum() or c in '-_.' else '_' for c in scenario) or 'run'
    base = Path(root) / f'{stamp}_{safe}'
    path, k = base, 1
    while path.exists():
        k += 1
        path = base.with_name(f'{base.name}_{k}')
    return path


def default_bag_root() -> Path:
    try:
        return core_config.default_config_dir().parent / 'bags'
    except core_config.ConfigError:
        return Path.cwd() / 'bags'


def message_class(msgtype: str):
    """The generated Python class of 'pkg/msg/Type' (rosidl_runtime_py is not on PyPI)."""
    pkg, kind, name = bag_types.normalize_type(msgtype).split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def _policies(profile):
    """What decides whether a subscription matches a publisher (of what subscription_qos sets)."""
    return profile.reliability, profile.durability


def subscription_qos(publisher_qos, depth) -> QoSProfile:
    """A QoS that matches every publisher: reliable only if all are, latched only if all are."""
    reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in publisher_qos)
    latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in publisher_qos)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class RecorderNode(Node):

    def __init__(self):
        super().__init__('recorder_node')
        p = Parameters(self)
        p.declare('bag_root', '', 'directory the bag folder is created in; empty = <repo>/bags',
                  read_only=True)
        p.declare('scenario', 'run', 'scenario name, the bag folder suffix', read_only=True)
        p.declare('bag_path', '', 'full bag folder path (must not exist); overrides bag_root and '
                  'scenario when set', read_only=True)
        p.declare('topics', ['*'], 'topics to record: names or fnmatch patterns; ["*"] = all',
                  read_only=True)
        p.declare('exclude', ['/rosout', '/parameter_events'],
                  'topics (or patterns) never recorded', read_only=True)
        p.declare('subscribe_at_start', True, 'subscribe at once to the graph\'s own topics that '
                  'topics/exclude select (contract type and QoS), before they are published', read_only=True)
        p.declare('discovery_period', 0.5, 's, how often new topics are looked for',
                  lo=0.05, hi=10.0, read_only=True)
        p.declare('queue_depth', 1000, 'messages, KEEP_LAST depth of every subscription',
                  lo=1, hi=100000, read_only=True)
        p.declare('chunk_size', 262144, 'bytes of messages per MCAP chunk (a SIGKILL loses at '
                  'most the open chunk)', lo=1024, hi=1048576, read_only=True)
        p.declare('flush_period', 1.0, 's, a chunk older than this is written even if not full; '
                  '0 = by size only', lo=0.0, hi=60.0, read_only=True)
        p.declare('compression', 'none', 'MCAP chunk compression', choices=('none', 'zstd'),
                  read_only=True)
        p.declare('max_duration', 0.0, 's of recording after which the node stops; 0 = until '
                  'stopped', lo=0.0, hi=1e6, read_only=True)
        p.declare('diagnostics_period', 1.0, 's between /diagnostics reports', lo=0.1, hi=60.0,
                  read_only=True)
        self.params = p
        self._patterns = list(p.topics)
        self._exclude = list(p.exclude)
        self._depth = int(p.queue_depth)
        self._burst = int(p.queue_depth)
        use_sim_time = self.get_parameter('use_sim_time').value
        clock = self.get_clock()
        self._now_ns = (lambda: clock.now().nanoseconds) if use_sim_time else time.time_ns

        path = Path(p.bag_path) if p.bag_path else bag_directory(
            Path(p.bag_root) if p.bag_root else default_bag_root(), p.scenario)
        if path.exists():
            raise ValueError(f'bag_path {str(path)!r} exists already; a bag is never overwritten')
        path.parent.mkdir(parents=True, exist_ok=True)
        self.bag_path = path
        self._writer = BagWriter(
            path, chunk_size=p.chunk_size, flush_period=p.flush_period,
            compression=p.compression,
            custom_data={'scenario': p.scenario, 'recorder': 'matatee_drivers/recorder_node',
                         'host': socket.gethostname(),
                         'started': datetime.now().isoformat(timespec='seconds')})
        self._subs = {}       # topic -> raw subscription
        self._types = {}      # topic -> 'pkg/msg/Type' subscribed with
        self._handles = {}    # topic -> bag handle, once the topic is in the bag
        self._skipped = {}
        self._t_start = time.monotonic()
        self._closed = False
        try:
            self.get_logger().info(f'recording into {path}')
            self._diag = diagnostics.DiagnosticsPublisher(self, self._status, p.diagnostics_period)
            self.create_timer(p.discovery_period, self._discover)
            if p.subscribe_at_start:
                self._subscribe_contract()
            self._discover()   # last: once subscribed, the node is fully up
        except BaseException:  # Ctrl-C while starting: still leave a closed, valid bag
            self.close()
            raise

    # ------------------------------------------------------------ discovery

    def _wanted(self, topic) -> bool:
        if any(fnmatch.fnmatchcase(topic, pat) for pat in self._exclude):
            return False
        return any(fnmatch.fnmatchcase(topic, pat) for pat in self._patterns)

    def _subscribe_contract(self):
        """Subscribe to every topic of the graph's contract that topics/exclude select, with
        the QoS its publishers offer (qos.LATCHED for the latched ones, else reliable volatile)."""
        for topic, msgtype in topics.TYPES.items():
            if self._wanted(topic):
                offered = qos.LATCHED if topic in topics.LATCHED_TOPICS else qos.SENSOR
                self._subscribe(topic, msgtype, subscription_qos([offered], self._depth))
        self.get_logger().info(f'recording the graph\'s topics from their first message: {sorted(self._subs)}')

    def _discover(self):
        if self.params.max_duration > 0.0 and time.monotonic() - self._t_start > self.params.max_duration:
            self.get_logger().info(f'max_duration {self.params.max_duration} s reached, stopping')
            rclpy.try_shutdown(context=self.context)  # spin returns; run_node closes the bag
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self._skipped or not self._wanted(topic):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue  # QoS unknown until something publishes; nothing to record yet
            if len(types) != 1:
                self._skip(topic, f'has several types {types}')
                continue
            msgtype = types[0]
            if topic in self._types and bag_types.normalize_type(msgtype) != self._types[topic]:
                self._skip(topic, f'has the type {msgtype}, not {self._types[topic]} (matatee_common.topics)')
                continue
            if topic not in self._handles:
                try:
                    message_class(msgtype)
                    self._add_to_bag(topic, msgtype, infos)
                except (ImportError, AttributeError, ValueError) as exc:
                    self._skip(topic, f'type {msgtype} cannot be recorded: {exc}')
                    continue
            qos_wanted = subscription_qos([i.qos_profile for i in infos], self._depth)
            sub = self._subs.get(topic)
            if sub is None or _policies(sub.qos_profile) != _policies(qos_wanted):
                again = self._subscribe(topic, msgtype, qos_wanted)
                self.get_logger().info(
                    f'{"subscribed again to" if again else "recording"} {topic} [{msgtype}] '
                    f'{"latched" if qos_wanted.durability == DurabilityPolicy.TRANSIENT_LOCAL else ""}'.rstrip())

    def _subscribe(self, topic, msgtype, qos_profile):
        """(Re)subscribe to a topic, raw, with this QoS; True when it replaced a subscription."""
        cls = message_class(msgtype)
        old = self._subs.pop(topic, None)
        if old is not None:
            self.destroy_subscription(old)
        self._types[topic] = bag_types.normalize_type(msgtype)
        self._subs[topic] = self.create_subscription(cls, topic, self._callback(topic), qos_profile, raw=True)
        return old is not None

    def _add_to_bag(self, topic, msgtype, infos):
        """The topic's bag handle, created with its publishers' offered QoS (when a message
        comes before the graph shows a publisher: the QoS subscribed with, which matches it)."""
        offered = [i.qos_profile for i in infos] or [self._subs[topic].qos_profile]
        handle = self._writer.add_topic(topic, msgtype, [bag_types.qos_from_profile(q) for q in offered])
        self._handles[topic] = handle
        return handle

    def _skip(self, topic, why):
        self._skipped[topic] = why
        self.get_logger().warning(f'not recording {topic}: {why}')

    def _callback(self, topic):
        """The raw callback: queue this message, then drain what else the reader holds.

        The default executor costs tens of microseconds per callback in Python; taking the
        backlog here (rclpy's own take, under the handle's lock) costs a few, so a burst is
        recorded at the writer's speed instead of the executor's."""
        put = self._writer.put
        now = self._now_ns
        subs = self._subs
        burst = self._burst
        handles = self._handles

        def on_message(data):
            handle = handles.get(topic)
            if handle is None:   # a first message before discovery saw its publisher
                handle = self._add_to_bag(topic, self._types[topic],
                                          self.get_publishers_info_by_topic(topic))
            put(handle, now(), data)
            sub = subs.get(topic)
            if sub is None:
                return
            with sub.handle:
                for _ in range(burst):
                    taken = sub.handle.take_message(sub.msg_type, True)
                    if taken is None:
                        break
                    put(handle, now(), taken[0])
        return on_message

    # ------------------------------------------------------------ diagnostics, shutdown

    def _status(self):
        st = self._writer.stats
        level, msg = _OK, 'recording'
        if st.error:
            level, msg = _ERROR, f'bag writer failed: {st.error}'
        elif st.dropped:
            level, msg = _WARN, f'{st.dropped} messages dropped (writer queue full)'
        values = {'bag': str(self.bag_path), 'topics': len(self._subs), 'messages': st.messages,
                  'megabytes': st.bytes / 1e6, 'dropped': st.dropped, 'chunks': st.chunks,
                  'queue': self._writer.queue_length, 'skipped_topics': len(self._skipped)}
        return [diagnostics.make_status('recorder_node: bag', level, msg, values)]

    def close(self):
        if getattr(self, '_closed', True):
            return
        self._closed = True
        self._writer.close()
        st = self._writer.stats
        self.get_logger().info(
            f'closed {self.bag_path}: {st.messages} messages, {st.bytes / 1e6:.2f} MB, '
            f'{len(self._subs)} topics, {st.dropped} dropped'
            + (f', writer error: {st.error}' if st.error else ''))


def main(args=None):
    return run_node(RecorderNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
