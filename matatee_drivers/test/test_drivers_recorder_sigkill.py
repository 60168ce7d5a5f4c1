"""recorder_node killed with SIGKILL mid-run: the bag is unreadable until repaired (and says
so), `matatee bag repair` recovers everything up to the last written chunk (the mcap
library's stream reader is the oracle), and that is all but the last flush period."""

import io
import os
import signal
import time

import drivers_recorder_support as support
import numpy as np
import pytest
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from matatee_common import conversions as cv
from matatee_common import qos, testing, topics
from matatee_core.bags import read as bag_read
from matatee_core.bags import repair as bag_repair
from matatee_msgs.msg import SensorArrayField

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

graph = support.graph  # the fixture


def _streamed_sequences(data):
    channels, seqs = {}, []
    try:
        for rec in StreamReader(io.BytesIO(data), skip_magic=False).records:
            if isinstance(rec, Channel):
                channels[rec.id] = rec.topic
            elif isinstance(rec, Message) and channels[rec.channel_id] == topics.ARRAY_FIELD:
                from rclpy.serialization import deserialize_message

                seqs.append(deserialize_message(rec.data, SensorArrayField).sequence)
    except Exception:  # the cut
        pass
    return seqs


def test_sigkill_leaves_a_repairable_bag(graph, tmp_path):
    domain, node = graph
    pub = node.create_publisher(SensorArrayField, topics.ARRAY_FIELD, qos.SENSOR)
    bag = tmp_path / 'killed'
    flush = 0.2
    rec = support.recorder_process(domain, bag, flush_period=flush, chunk_size=65536)
    try:
        assert testing.spin_until(node, lambda: pub.get_subscription_count() > 0, 20.0), (
            rec.output()
        )
        rng = np.random.default_rng(1)
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 2.0:  # 200 Hz for 2 s, then kill mid-stream
            pub.publish(
                cv.numpy_to_array_field(
                    1.0 + 0.005 * k, rng.normal(0, 1e-5, (36, 3)), np.zeros(36), k
                )
            )
            k += 1
            time.sleep(max(t0 + 0.005 * k - time.monotonic(), 0.0))
        os.killpg(rec.proc.pid, signal.SIGKILL)
        rec.proc.wait(10)
        sent = k
    finally:
        rec.stop()
    assert rec.proc.returncode == -signal.SIGKILL
    assert not (bag / 'metadata.yaml').exists()
    with pytest.raises(bag_read.BagError, match='matatee bag repair'):
        bag_read.read_bag(bag)
    damaged = next(bag.glob('*.mcap')).read_bytes()
    expected = _streamed_sequences(damaged)
    report = bag_repair.repair_bag(bag)
    assert report.action == 'recovered'
    seq = bag_read.read_bag(bag, [topics.ARRAY_FIELD])[topics.ARRAY_FIELD]['sequence']
    assert list(seq) == expected  # exactly what the complete chunks held
    assert list(seq) == list(range(len(seq)))  # a gap-free prefix of what was sent
    # Lost: the open chunk, at most one flush period (plus delivery), here 200 Hz x 0.2 s;
    # a generous bound for a loaded machine.
    assert len(seq) >= sent - 200 * (flush + 0.5), (len(seq), sent)
