"""replay_node as a separate process over DDS: a bag back onto the graph with its content
byte for byte, its timing scaled by the rate factor, /clock, a topic filter, latched topics
for late joiners, looping, and a clear stop on a bad bag."""

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from replay_support import replay_node
from rosbags.rosbag2 import Reader

from matatee_common import conversions, qos, testing, topics
from matatee_core.bags import read as bag_read
from matatee_core.bags import synthetic as bag_synthetic
from matatee_msgs.msg import ArrayGeometry, SensorArrayField

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)


@pytest.fixture
def graph():
    with testing.probe_graph('replay_test_probe') as g:
        yield g


@pytest.fixture(scope='module')
def source(tmp_path_factory):
    run = bag_synthetic.synthetic_run(1.0, seed=2)
    return bag_synthetic.write_bag(
        tmp_path_factory.mktemp('src') / 'src', bag_synthetic.messages(run)
    )


def _raw(path):
    out = {}
    with Reader(path) as reader:
        for conn, t, data in reader.messages():
            out.setdefault(conn.topic, []).append((t, bytes(data)))
    return out


def _same_cdr(a, b):
    """Equal serialized messages: DDS pads a payload to a multiple of 4 bytes with zeros."""
    short, long_ = sorted((a, b), key=len)
    return (
        long_[: len(short)] == short
        and len(long_) - len(short) < 4
        and not any(long_[len(short) :])
    )


def test_replays_content_timing_clock_and_filter(graph, source, tmp_path):
    domain, node = graph
    out = tmp_path / 'again'
    rate = 2.0
    written = testing.RecorderReports(node)
    with testing.NodeProcess(
        'matatee_drivers',
        'recorder_node',
        domain,
        params={
            'bag_path': str(out),
            'discovery_period': 0.2,
            'diagnostics_period': 0.2,
            'exclude': ['/rosout', '/parameter_events', topics.DIAGNOSTICS],
        },
    ) as rec:
        with replay_node(
            domain,
            source,
            rate=rate,
            wait_for_node='recorder_node',
            wait_timeout=20.0,
            exclude=[topics.CLOCK, topics.PROBE_TARGET],
        ) as rep:
            assert testing.wait_exit(rep, 40.0), rep.output()
            assert rep.proc.returncode == 0, rep.output()
        mark = written.mark()  # the replay is over: all it sent is on its way
        assert testing.spin_until(node, lambda: written.settled(mark), 20.0), rec.output()
        assert rec.stop() == 0, rec.output()
    src, got = _raw(source), _raw(out)
    assert topics.PROBE_TARGET not in got  # filtered out
    for topic, msgs in src.items():
        if topic == topics.PROBE_TARGET:
            continue
        assert len(got[topic]) == len(msgs), topic
        assert all(_same_cdr(a, b) for (_, a), (_, b) in zip(got[topic], msgs)), topic  # in order
    # Timing scaled by 1/rate: the receive times against the bag's, as the slope between the
    # medians of the first and the last quarter (late messages on a loaded machine shift single
    # receive times, not those medians). Rate 2 gives 0.5, an ignored rate 1; the bounds are
    # generous on purpose: how closely the replay keeps its schedule is a real-time property
    # (milliseconds of DDS and scheduling), not this test's.
    ts = np.array([t for t, _ in src[topics.ARRAY_FIELD]]) * 1e-9
    tr = np.array([t for t, _ in got[topics.ARRAY_FIELD]]) * 1e-9
    q = len(ts) // 4
    slope = (np.median(tr[-q:]) - np.median(tr[:q])) / (np.median(ts[-q:]) - np.median(ts[:q]))
    assert 0.4 < slope < 0.7, slope
    # Latched topics went out first.
    assert got[topics.ARRAY_GEOMETRY][0][0] <= got[topics.ARRAY_FIELD][0][0]
    # /clock: the bag's time, non-decreasing, inside the bag's span, ~100 Hz of wall time.
    clock = bag_read.read_bag(out, [topics.CLOCK])[topics.CLOCK]['clock']
    info = bag_read.bag_info(source)
    assert len(clock) > 20 and np.all(np.diff(clock) >= 0)
    assert clock[0] >= info.start - 1e-6 and clock[-1] <= info.end + 1e-6


def test_latched_for_late_joiners_and_loop(graph, source):
    domain, node = graph
    fields = []
    node.create_subscription(SensorArrayField, topics.ARRAY_FIELD, fields.append, qos.SENSOR)
    with replay_node(
        domain, source, loop=True, rate=4.0, topics=[topics.ARRAY_FIELD, topics.ARRAY_GEOMETRY]
    ) as rep:
        assert testing.spin_until(node, lambda: len(fields) > 150, 30.0), rep.output()
        seq = [m.sequence for m in fields]
        assert any(b < a for a, b in zip(seq, seq[1:])), 'looped back to the start'
        geos = []
        node.create_subscription(ArrayGeometry, topics.ARRAY_GEOMETRY, geos.append, qos.LATCHED)
        assert testing.spin_until(node, lambda: geos, 20.0), rep.output()
        assert len(geos[0].positions) == 108
        assert rep.alive()
        assert rep.stop() == 0


def test_bad_bag_stops_the_node_with_a_message(graph, tmp_path):
    domain, _ = graph
    with replay_node(domain, tmp_path / 'missing') as rep:
        assert testing.wait_exit(rep, 20.0)
        assert rep.proc.returncode == 2
        assert 'no such bag' in rep.output()


def test_waits_for_a_named_consumer_so_it_gets_the_first_sample(graph, source):
    domain, node = graph
    first = bag_read.read_bag(source, [topics.ARRAY_FIELD])[topics.ARRAY_FIELD]
    with replay_node(
        domain,
        source,
        rate=4.0,
        wait_timeout=60.0,
        topics=[topics.ARRAY_FIELD, topics.ARRAY_GEOMETRY],
        wait_for_consumers=['replay_test_probe'],
    ) as rep:
        # The whole bag would be over in 0.25 s: subscribe only once the replay reports that it
        # waits, having published nothing.
        waiting = []
        node.create_subscription(
            DiagnosticArray,
            topics.DIAGNOSTICS,
            lambda m: waiting.extend(
                {kv.key: kv.value for kv in st.values}['published']
                for st in m.status
                if st.name == 'replay_node: playback' and st.message == 'waiting for subscribers'
            ),
            50,
        )
        assert testing.spin_until(node, lambda: waiting, 30.0), rep.output()
        assert waiting[0] == '0' and rep.alive(), rep.output()
        fields = []
        node.create_subscription(
            SensorArrayField, topics.ARRAY_FIELD, fields.append, qos.sensor(1000)
        )
        assert testing.spin_until(
            node, lambda: not rep.alive() and len(fields) >= len(first), 30.0
        ), (len(fields), rep.output())
    got = [conversions.stamp_to_sec(m.header.stamp) for m in fields]
    np.testing.assert_allclose(got, first.stamp, atol=1e-6)  # from the first, in order


def test_a_consumer_that_never_comes_is_named_when_the_wait_times_out(graph, source):
    domain, _ = graph
    with replay_node(
        domain, source, rate=4.0, wait_timeout=1.0, wait_for_consumers=['nobody_node']
    ) as rep:
        assert testing.wait_exit(rep, 30.0)
        assert rep.proc.returncode == 0
        assert 'nobody_node: no subscription yet' in rep.output()
