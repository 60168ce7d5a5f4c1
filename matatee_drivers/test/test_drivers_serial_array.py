"""sensor_array_node as a separate process, reading real pseudo-terminals the test writes
array frames into, publishing over loopback DDS to this process.

What is checked: values (LSB -> T, calibration, board -> geometry order via the received
ArrayGeometry), stamps, and that *only* the good frames are published; truncated, corrupted,
random and bursty streams, a sensor stuck at full scale, a board in error, sequence gaps, each
counted exactly on /diagnostics; the port absent at start, closing mid-stream and coming back
at a symlinked stable path, with capped backoff; the node running throughout."""

import time

import numpy as np
import pytest
import yaml
from drivers_serial_support import CONFIG, EVERY_MESSAGE, Listener, Pty, point_link

from matatee_common import qos, testing, topics
from matatee_core import config as core_config
from matatee_drivers import wire_array
from matatee_msgs.msg import ArrayGeometry, SensorArrayField

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

RIG = core_config.load_rig(CONFIG / 'rig.yaml')
LSB = RIG.array.lsb
NODE = 'sensor_array_node'
SERIAL, FRAMES, SENSORS = f'{NODE}: serial', f'{NODE}: frames', f'{NODE}: sensors'
READY = np.full(9, wire_array.BOARD_DATA_READY, dtype=np.uint8)


def raw_pattern(seq):
    """Board b, slot s, axis a carries 100 (4b + s) + 10 a + seq % 7: each value names its place."""
    b, s, a = np.meshgrid(np.arange(9), np.arange(4), np.arange(3), indexing='ij')
    return 100 * (4 * b + s) + 10 * a + seq % 7


class Rig:
    """One node process, its listener, and the bookkeeping of what was written."""

    def __init__(self, tmp_path, port, **params):
        self.domain = testing.fresh_domain_id()
        self.listener = Listener(
            self.domain,
            {
                'field': (SensorArrayField, topics.ARRAY_FIELD, EVERY_MESSAGE),
                'geometry': (ArrayGeometry, topics.ARRAY_GEOMETRY, qos.LATCHED),
            },
        )
        base = dict(port=str(port), diagnostics_period=0.2, reconnect_min=0.05, reconnect_max=0.4)
        base.update(params)
        self.node = testing.NodeProcess(
            'matatee_drivers',
            NODE,
            self.domain,
            params_file=CONFIG / f'{NODE}.yaml',
            params=base,
            log_dir=tmp_path,
        )
        self.seq = 0
        self.good = {}  # sequence -> (raw, board status) of every good frame written
        self.unseen = 0  # warm-up frames decoded by the node before discovery finished

    def frame(self, raw=None, status=READY, seq=None, record=True):
        seq = self.seq if seq is None else seq
        self.seq = seq + 1
        raw = raw_pattern(seq) if raw is None else raw
        if record:
            self.good[seq] = (raw, status)
        return wire_array.encode_array(seq, seq * 10_000, raw, status)

    def received(self):
        return [m for _, m in self.listener.msgs['field']]

    def wait_published(self, seqs, timeout=10.0):
        want = set(seqs)
        ok = self.listener.spin_until(
            lambda: want <= {m.sequence for m in self.received()}, timeout
        )
        assert ok, (
            'never published '
            f'{sorted(want - {m.sequence for m in self.received()})}:\n{self.node.output()[-3000:]}'
        )

    def warm_up(self, pty):
        """Good frames until one arrives: discovery is complete both ways after that. Frames
        published before it may be missed; they are counted apart (they were decoded)."""
        # pyserial flushes the input when it opens the port: write only once it is open.
        self.wait_diag(lambda: self.listener.diag(SERIAL).get('state') == 'open', 20.0)
        deadline = time.monotonic() + 20.0
        start = self.seq
        while not self.received():
            assert time.monotonic() < deadline, (
                f'no message from the node:\n{self.node.output()[-3000:]}'
            )
            pty.write(self.frame())
            self.listener.spin_until(lambda: bool(self.received()), 0.3)
        # Reliable, in-order delivery: frames before the first one received are lost for good,
        # every later one arrives.
        first = min(m.sequence for m in self.received())
        for seq in range(start, first):
            del self.good[seq]
            self.unseen += 1

    def decoded(self):
        """Good frames the node decoded (and published) so far."""
        return len(self.good) + self.unseen

    def wait_diag(self, predicate, timeout=10.0):
        ok = self.listener.spin_until(predicate, timeout)
        assert ok, (
            f'decoded {self.decoded()} seq {self.seq}, diagnostics: '
            f'{self.listener.diagnostics}\n{self.node.output()[-3000:]}'
        )

    def close(self):
        """Stop the node; True if it was still running (it must survive every fault)."""
        if self.node.proc.returncode is None:
            self.alive_at_close = self.node.alive()
            self.node.stop()
            self.listener.close()
        return self.alive_at_close


@pytest.fixture
def make_rig(tmp_path):
    rigs = []

    def make(port, **params):
        rigs.append(Rig(tmp_path, port, **params))
        return rigs[-1]

    yield make
    for r in rigs:
        r.close()


def expected_field(raw, offsets, gains, ids):
    out = np.zeros((len(ids), 3))
    for k, sid in enumerate(ids):
        b, s = wire_array.parse_sensor_id(sid)
        out[k] = gains[k] @ (LSB * raw[b, s] - offsets[k])
    return out


def test_good_stream_values_order_geometry_and_stamps(make_rig, tmp_path):
    # A non-identity calibration on two sensors proves the file is applied end to end.
    cal = yaml.safe_load((CONFIG / 'array_calibration.yaml').read_text())
    cal['sensors']['b3s2']['offset'] = [1e-6, -2e-6, 3e-6]
    cal['sensors']['b8s1']['gain'] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.1]]
    (tmp_path / 'cal.yaml').write_text(yaml.safe_dump(cal))
    pty = Pty()
    rig = make_rig(pty.path, calibration_file=str(tmp_path / 'cal.yaml'))
    rig.warm_up(pty)
    lst = rig.listener
    assert lst.spin_until(lambda: bool(lst.msgs['geometry']), 10.0)
    geometry = lst.msgs['geometry'][0][1]
    ids = list(geometry.sensor_ids)
    assert ids == list(RIG.array.sensor_ids)
    np.testing.assert_allclose(np.reshape(geometry.positions, (-1, 3)), RIG.array.positions)
    assert geometry.lsb == LSB and geometry.full_scale == RIG.array.full_scale
    offsets, gains = wire_array.load_calibration(tmp_path / 'cal.yaml', ids, RIG.array.full_scale)

    before = time.time()
    first = rig.seq
    for _ in range(20):
        pty.write(rig.frame())
    rig.wait_published(range(first, rig.seq))
    after = time.time()
    msgs = [m for m in rig.received() if m.sequence >= first]
    assert [m.sequence for m in msgs] == list(range(first, rig.seq))  # in order, each once
    for m in msgs:
        raw, _ = rig.good[m.sequence]
        np.testing.assert_allclose(
            np.reshape(m.field, (-1, 3)),
            expected_field(raw, offsets, gains, ids),
            rtol=1e-12,
            atol=1e-18,
        )
        assert list(m.status) == [SensorArrayField.STATUS_OK] * 36
        assert m.header.frame_id == topics.WORLD_FRAME
        stamp = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        assert before - 0.01 <= stamp <= after
    # The module's status constants are the message's.
    assert (
        wire_array.STATUS_OK,
        wire_array.STATUS_SATURATED,
        wire_array.STATUS_INVALID,
        wire_array.STATUS_STALE,
    ) == (
        SensorArrayField.STATUS_OK,
        SensorArrayField.STATUS_SATURATED,
        SensorArrayField.STATUS_INVALID,
        SensorArrayField.STATUS_STALE,
    )
    rig.wait_diag(lambda: lst.diag_int(FRAMES, 'frames_ok') == rig.decoded())
    d = lst.diag(FRAMES)
    assert all(
        int(d[k]) == 0 for k in ('crc_errors', 'truncated', 'garbage_bytes', 'sequence_gaps')
    )
    assert lst.diag(SERIAL)['state'] == 'open'
    assert lst.diagnostics[SENSORS][0] == 0
    assert rig.close()


def test_faulty_streams_publish_only_good_frames_and_count_every_fault(make_rig):
    rng = np.random.default_rng(30)
    pty = Pty()
    rig = make_rig(pty.path, stuck_frames=0)
    rig.warm_up(pty)
    lst = rig.listener
    garbage = 0

    # Truncated: the frame loses its last 90 bytes, the next frame follows at once.
    f = rig.frame(record=False)
    pty.write(f[:-90] + rig.frame())
    garbage += 150
    # Corrupted: one payload bit flipped.
    f = bytearray(rig.frame(record=False))
    f[100] ^= 0x08
    pty.write(bytes(f) + rig.frame())
    garbage += 240
    # Random bytes (a line noise burst), then a good frame.
    noise = rng.integers(0, 256, 2000, dtype=np.uint8).tobytes()
    pty.write(noise + rig.frame())
    garbage += len(noise)
    rig.wait_published(rig.good)
    # Bursty: 10 frames in one write, then one frame a byte at a time.
    pty.write(b''.join(rig.frame() for _ in range(10)))
    one = rig.frame()
    for i in range(len(one)):
        pty.write(one[i : i + 1])
    rig.wait_published(rig.good)
    # A sensor stuck at full scale (b4s1), a board in I2C error (6), a board without new data (2).
    sat_seqs, err_seqs, stale_seqs = [], [], []
    for i in range(9):
        raw = raw_pattern(rig.seq)
        st = READY.copy()
        raw[4, 1] = 32767
        sat_seqs.append(rig.seq)
        if i < 3:
            st[6] |= wire_array.BOARD_I2C_ERROR
            err_seqs.append(rig.seq)
        elif i < 5:
            st[2] = 0
            stale_seqs.append(rig.seq)
        pty.write(rig.frame(raw, st))
    # A sequence gap of 3 frames the device never sent.
    rig.seq += 3
    pty.write(rig.frame())
    rig.wait_published(rig.good)

    # Nothing but the good frames was published, each exactly once.
    rig.wait_published(
        rig.good
    )  # the fields are a topic of their own: they may trail the diagnostics
    published = [m.sequence for m in rig.received()]
    assert sorted(published) == sorted(rig.good) and len(published) == len(set(published))
    ids = list(RIG.array.sensor_ids)
    board = np.array([wire_array.parse_sensor_id(s)[0] for s in ids])
    k_sat = ids.index('b4s1')
    for m in rig.received():
        status = np.array(list(m.status))
        field = np.reshape(m.field, (-1, 3))
        raw, _ = rig.good[m.sequence]
        ok = status == SensorArrayField.STATUS_OK
        np.testing.assert_allclose(
            field[ok], expected_field(raw, *wire_array.identity_calibration(36), ids)[ok]
        )
        expect = np.zeros(36, int)
        if m.sequence in sat_seqs:
            expect[k_sat] = SensorArrayField.STATUS_SATURATED
        if m.sequence in err_seqs:
            expect[board == 6] = SensorArrayField.STATUS_INVALID
            assert np.all(np.isnan(field[board == 6]))
        if m.sequence in stale_seqs:
            expect[board == 2] = SensorArrayField.STATUS_STALE
        assert status.tolist() == expect.tolist(), m.sequence

    total = rig.decoded()
    rig.wait_diag(
        lambda: (
            lst.diag_int(FRAMES, 'frames_ok') == total and lst.diag_int(SENSORS, 'frames') == total
        )
    )
    d = lst.diag(FRAMES)
    assert int(d['crc_errors']) == 1
    assert int(d['truncated']) == 1
    assert int(d['garbage_bytes']) == garbage
    assert int(d['resyncs']) == 3
    assert int(d['sequence_gaps']) == 3 and int(d['frames_lost']) == 1 + 1 + 3
    assert int(d['queue_dropped']) == 0
    s = lst.diag(SENSORS)
    assert int(s['saturated']) == 9 and int(s['invalid']) == 12 and int(s['stale']) == 8
    assert int(s['board_errors']) == 3 and int(s['published']) == total and int(s['rejected']) == 0
    assert s['saturated_now'] == '-' and s['invalid_now'] == '-'  # the last frame was clean
    assert rig.close(), 'the node died'


def test_port_absent_then_lost_mid_stream_then_back_at_the_stable_path(make_rig, tmp_path):
    link = tmp_path / 'matatee_array'
    point_link(link, str(tmp_path / 'no_such_device'))
    rig = make_rig(link)
    lst = rig.listener
    # Absent at start: retries with a doubling delay capped at reconnect_max.
    rig.wait_diag(
        lambda: (
            lst.diag_int(SERIAL, 'open_failures') >= 5
            and lst.diag(SERIAL).get('retry_delay') == '0.4'
        )
    )
    d = lst.diag(SERIAL)
    assert d['state'] == 'waiting' and 'open' in d['last_error'] and int(d['opens']) == 0
    assert lst.diagnostics[SERIAL][0] == 2  # ERROR while the port is missing

    pty1 = Pty(link)
    rig.warm_up(pty1)
    first = rig.seq
    pty1.write(b''.join(rig.frame() for _ in range(5)))
    rig.wait_published(range(first, rig.seq))
    # Half a frame, seen by the node, then the device vanishes.
    half = rig.frame(record=False)[:120]
    bytes_before = lst.diag_int(SERIAL, 'bytes_read')
    pty1.write(half)
    rig.wait_diag(lambda: lst.diag_int(SERIAL, 'bytes_read') >= bytes_before + 120)
    pty1.close()
    rig.wait_diag(
        lambda: lst.diag_int(SERIAL, 'disconnects') == 1 and lst.diag(SERIAL)['state'] == 'waiting'
    )
    assert lst.diag_int(FRAMES, 'truncated') == 1
    assert rig.node.alive()

    # A new device node appears behind the same stable path.
    pty2 = Pty(link)
    rig.wait_diag(
        lambda: lst.diag_int(SERIAL, 'opens') == 2 and lst.diag(SERIAL)['state'] == 'open'
    )
    first = rig.seq
    pty2.write(b''.join(rig.frame() for _ in range(5)))
    rig.wait_published(range(first, rig.seq))
    rig.wait_published(
        rig.good
    )  # the fields are a topic of their own: they may trail the diagnostics
    published = [m.sequence for m in rig.received()]
    assert sorted(published) == sorted(rig.good)
    rig.wait_diag(lambda: lst.diag_int(FRAMES, 'frames_ok') == rig.decoded())
    assert lst.diag_int(FRAMES, 'crc_errors') == 0
    assert lst.diag_int(FRAMES, 'sequence_gaps') == 1 and lst.diag_int(FRAMES, 'frames_lost') == 1
    assert rig.close(), 'the node died'
    pty2.close()
