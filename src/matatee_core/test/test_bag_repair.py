"""bag_repair: a bag cut anywhere (a writer killed mid-write) is recovered up to its last
complete chunk; the mcap library's own stream reader is the oracle for what survives."""

import io
import shutil

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from matatee_core.bags import read as bag_read
from matatee_core.bags import repair as bag_repair
from matatee_core.bags import synthetic as bag_synthetic
from matatee_core.bags import types as bag_types
from matatee_core.bags.read import BagError


def _field_messages(n=2600, seed=1):
    """Enough array samples (~0.95 kB each) for three 1 MiB chunks, plus a latched message."""
    store = bag_types.typestore()
    T = store.types
    rng = np.random.default_rng(seed)
    out = []
    run = bag_synthetic.synthetic_run(0.01)
    out += [
        m
        for m in bag_synthetic.messages(run, targets=False, truth=False)
        if m[0] == '/array/geometry'
    ]
    Field = T['matatee_msgs/msg/SensorArrayField']
    for k in range(n):
        t = 1_700_000_000.0 + 0.01 * k
        out.append(
            (
                '/array/field',
                'matatee_msgs/msg/SensorArrayField',
                int(t * 1e9),
                Field(
                    header=bag_synthetic._header(T, t),
                    sequence=k,
                    field=rng.normal(0, 1e-5, 108),
                    status=np.zeros(36, np.uint8),
                ),
            )
        )
    return out


@pytest.fixture(scope='module')
def good(tmp_path_factory):
    return bag_synthetic.write_bag(tmp_path_factory.mktemp('r') / 'good', _field_messages())


def _stream_oracle(data):
    """(topic, log_time, bytes) of every message the mcap library streams from data before
    the stream breaks."""
    channels, out = {}, []
    try:
        for rec in StreamReader(io.BytesIO(data), skip_magic=False).records:
            if isinstance(rec, Channel):
                channels[rec.id] = rec.topic
            elif isinstance(rec, Message):
                out.append((channels[rec.channel_id], rec.log_time, rec.data))
    except (McapError, EOFError, ValueError, Exception):  # the cut: anything past is lost
        pass
    return out


def _bag_messages(path):
    from rosbags.rosbag2 import Reader

    with Reader(path) as r:
        return [(c.topic, t, bytes(d)) for c, t, d in r.messages()]


def _chunk_ends(path):
    with open(next(path.glob('*.mcap')), 'rb') as f:
        s = make_reader(f).get_summary()
    return sorted(c.chunk_start_offset + c.chunk_length for c in s.chunk_indexes)


@pytest.mark.parametrize(
    'where', ['mid_first_chunk', 'mid_second_chunk', 'after_second_chunk', 'in_summary']
)
def test_cut_bag_recovers_every_complete_chunk(good, tmp_path, where):
    ends = _chunk_ends(good)
    assert len(ends) >= 3
    size = next(good.glob('*.mcap')).stat().st_size
    cut_at = {
        'mid_first_chunk': ends[0] // 2,
        'mid_second_chunk': (ends[0] + ends[1]) // 2,
        'after_second_chunk': ends[1] + 3,
        'in_summary': size - 40,
    }[where]
    bag = tmp_path / 'killed'
    shutil.copytree(good, bag)
    (bag / 'metadata.yaml').unlink()  # the writer never got to write it
    mcap = next(bag.glob('*.mcap'))
    data = mcap.read_bytes()[:cut_at]
    mcap.write_bytes(data)
    with pytest.raises(BagError, match='repair'):
        bag_read.read_bag(bag)
    expected = _stream_oracle(data)
    if where == 'mid_first_chunk':
        # Schemas and channels live in the first chunk: nothing to recover, said clearly.
        assert expected == []
        with pytest.raises(BagError, match='nothing recoverable'):
            bag_repair.repair_bag(bag)
        return
    report = bag_repair.repair_bag(bag)
    assert report.action == 'recovered' and report.backup.exists()
    got = _bag_messages(bag)
    assert got == sorted(expected, key=lambda m: m[1])
    assert report.messages == len(expected)
    if where == 'in_summary':
        assert len(got) == len(_bag_messages(good))  # all data was there
    # The repaired bag is a valid MCAP for the mcap library too (summary, index, CRC).
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        n = sum(1 for _ in make_reader(f).iter_messages())
    assert n == len(got)
    info = bag_read.bag_info(bag)
    assert info.version == 9
    assert info.topics['/array/geometry'].latched  # offered QoS recovered from the channel
    # Reading continues as for any bag: the sequence is a gap-free prefix.
    seq = bag_read.read_bag(bag, ['/array/field'])['/array/field']['sequence']
    np.testing.assert_array_equal(seq, np.arange(len(seq)))


def test_missing_metadata_only_is_rebuilt_without_loss(good, tmp_path):
    bag = tmp_path / 'nometa'
    shutil.copytree(good, bag)
    (bag / 'metadata.yaml').unlink()
    report = bag_repair.repair_bag(bag)
    assert report.note == 'storage was complete'
    assert _bag_messages(bag) == _bag_messages(good)


def test_healthy_bag_is_left_alone_and_out_dir_leaves_input(good, tmp_path):
    before = next(good.glob('*.mcap')).read_bytes()
    assert bag_repair.repair_bag(good).action == 'none'
    out = tmp_path / 'copy'
    r = bag_repair.repair_bag(good, out)
    assert r.action == 'recovered' and r.output == out
    assert next(good.glob('*.mcap')).read_bytes() == before
    assert _bag_messages(out) == _bag_messages(good)
    with pytest.raises(BagError, match='exists already'):
        bag_repair.repair_bag(good, out)


def test_not_an_mcap_is_a_bag_error(tmp_path):
    bag = tmp_path / 'junk'
    bag.mkdir()
    (bag / 'junk.mcap').write_bytes(b'hello, not an mcap file')
    with pytest.raises(BagError, match='not an MCAP file'):
        bag_repair.repair_bag(bag)
    with pytest.raises(BagError, match='no .mcap file'):
        bag_repair.repair_bag(tmp_path)
