"""Framing and the resynchronizing decoder (docs/protocol.md sections 1, 4, 5), ROS-free.

Oracles: a bitwise CRC written here from the catalogue parameters, frames packed by hand with
struct from the protocol tables, and the hex test vectors parsed out of protocol.md itself."""

import re
import struct
from pathlib import Path

import numpy as np
import pytest

from matatee_drivers import wire_array, wire_common, wire_imu
from matatee_drivers.wire_common import FrameDecoder

PROTOCOL_MD = Path(__file__).resolve().parents[1] / 'docs' / 'protocol.md'


def crc_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE from its definition: poly 0x1021, init 0xFFFF, MSB first, no xorout."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def array_frame(seq, rng, status=None):
    raw = rng.integers(-30000, 30000, size=(9, 4, 3))
    st = np.full(9, wire_array.BOARD_DATA_READY) if status is None else status
    return wire_array.encode_array(seq, int(rng.integers(0, 2**32)), raw, st)


def frames_of(decoder, stream, chunks=None):
    out = []
    if chunks is None:
        out += decoder.feed(stream)
    else:
        pos = 0
        for n in chunks:
            out += decoder.feed(stream[pos : pos + n])
            pos += n
        out += decoder.feed(stream[pos:])
    return out


def test_crc_check_value_and_independent_bitwise_crc():
    assert wire_common.crc16(b'123456789') == 0x29B1 == wire_common.CRC_CHECK
    assert crc_bitwise(b'123456789') == 0x29B1
    rng = np.random.default_rng(1)
    for n in [0, 1, 2, 9, 31, 229, 1000]:
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert wire_common.crc16(data) == crc_bitwise(data)


def _hex_block_after(text, marker):
    block = text[text.index(marker) :]
    line = next(
        ln for ln in block.splitlines() if re.fullmatch(r'\s+(?:[0-9a-f]{2}\s?|\.\.\.\s?)+', ln)
    )
    return line.split()


def test_protocol_md_test_vectors_match_the_encoder():
    text = PROTOCOL_MD.read_text()
    imu_hex = _hex_block_after(text, '- IMU frame: sequence 7')
    expected = bytes.fromhex(''.join(imu_hex))
    got = wire_imu.encode_imu(
        7, 1_000_000, (100, -200, 8192), (-65, 0, 131), 1234, -567, 3150, 0x05, 0x05
    )
    assert got == expected and len(got) == 35
    # The decoder reads back the values the document states.
    f = wire_imu.decode_imu(wire_imu.make_decoder().feed(expected)[0])
    s = wire_imu.to_si(f)
    assert s.accel[2] == pytest.approx(9.80665, rel=1e-12)
    assert s.gyro[0] == pytest.approx(np.radians(-65 / 65.5), rel=1e-12)
    assert s.roll == pytest.approx(0.21537, abs=1e-5) and s.temperature == pytest.approx(31.5)

    arr_hex = _hex_block_after(text, '- Array frame: sequence 42')
    cut = arr_hex.index('...')
    head, tail = bytes.fromhex(''.join(arr_hex[:cut])), bytes.fromhex(''.join(arr_hex[cut + 1 :]))
    raw = np.zeros((9, 4, 3), dtype=np.int16)
    raw[0, 0] = (1, 2, 3)
    raw[8, 3] = (-1, -2, 32767)
    st = np.full(9, 0x01)
    st[4] = 0x03
    frame = wire_array.encode_array(42, 0x01020304, raw, st)
    assert len(frame) == 240 and frame.startswith(head) and frame.endswith(tail)
    assert struct.unpack('<H', frame[-2:])[0] == 0xBC19
    assert f'`{0x29B1:#06X}`'.replace('0X', '0x') in text


def test_array_frame_bytes_as_the_protocol_table_lays_them_out():
    rng = np.random.default_rng(2)
    raw = rng.integers(-32768, 32768, size=(9, 4, 3))
    status = rng.integers(0, 8, size=9)
    seq, dev = 0xDEADBEEF, 0x12345678
    payload = struct.pack('<I', dev) + bytes(status.tolist())
    for b in range(9):
        for s in range(4):
            payload += struct.pack('<3h', *raw[b, s])
    body = struct.pack('<HBI', 229, 0x01, seq) + payload
    expected = b'\xa5\x5a' + body + struct.pack('<H', crc_bitwise(body))
    assert wire_array.encode_array(seq, dev, raw, status) == expected
    # Offset of board b slot s axis a as stated in the document.
    b, s, a = 5, 2, 1
    assert struct.unpack_from('<h', payload, 13 + 2 * (12 * b + 3 * s + a))[0] == raw[b, s, a]


def test_imu_frame_bytes_as_the_protocol_table_lays_them_out():
    body = struct.pack('<HBI', 24, 0x02, 3) + struct.pack(
        '<I3h3hhhhBB', 99, 1, -2, 3, -4, 5, -6, 700, -800, 2500, 0x07, 0x09
    )
    expected = b'\xa5\x5a' + body + struct.pack('<H', crc_bitwise(body))
    assert (
        wire_imu.encode_imu(3, 99, (1, -2, 3), (-4, 5, -6), 700, -800, 2500, 0x07, 0x09) == expected
    )


def test_round_trip_array_and_imu():
    rng = np.random.default_rng(3)
    dec = wire_array.make_decoder()
    for seq in range(20):
        raw = rng.integers(-32768, 32768, size=(9, 4, 3))
        st = rng.integers(0, 256, size=9)
        (f,) = dec.feed(wire_array.encode_array(seq, seq * 10_000, raw, st))
        af = wire_array.decode_array(f)
        assert af.sequence == seq and af.device_time == seq * 10_000
        np.testing.assert_array_equal(af.raw, raw)
        np.testing.assert_array_equal(af.board_status, st)
    idec = wire_imu.make_decoder()
    for seq in range(20):
        v = [int(x) for x in rng.integers(-32768, 32768, size=9)]
        (f,) = idec.feed(
            wire_imu.encode_imu(seq, 2**32 - 1, v[:3], v[3:6], v[6], v[7], v[8], seq, 0x0F)
        )
        x = wire_imu.decode_imu(f)
        assert (list(x.accel) + list(x.gyro) + [x.roll, x.pitch, x.temperature]) == v
        assert x.device_time == 2**32 - 1 and x.status == seq and x.accel_fs == 3 and x.gyro_fs == 3


def test_encoders_reject_out_of_range_input():
    with pytest.raises(ValueError, match='raw'):
        wire_array.encode_array(0, 0, np.full((9, 4, 3), 40000), np.zeros(9, int))
    with pytest.raises(ValueError, match='board_status'):
        wire_array.encode_array(0, 0, np.zeros((9, 4, 3), int), np.zeros(8, int))
    with pytest.raises(ValueError, match='int16'):
        wire_imu.encode_imu(0, 0, (0, 0, 0), (0, 0, 0), 0, 0, 1.5, 0, 0)
    with pytest.raises(ValueError, match='frame_types'):
        FrameDecoder({})


def test_resync_after_garbage_counts_every_discarded_byte():
    rng = np.random.default_rng(4)
    garbage = rng.integers(0, 256, 5000, dtype=np.uint8).tobytes()
    frames = [array_frame(i, rng) for i in range(10)]
    dec = wire_array.make_decoder()
    out = dec.feed(garbage + b''.join(frames))
    assert [f.sequence for f in out] == list(range(10))
    assert dec.stats.garbage_bytes == len(garbage)
    assert dec.stats.resyncs == 1 and dec.stats.frames_ok == 10 and dec.stats.crc_errors == 0
    # Garbage between frames: one resync per burst.
    dec = wire_array.make_decoder()
    out = dec.feed(frames[0] + b'\x00\xa5\xa5' + frames[1] + garbage[:77] + frames[2])
    assert [f.sequence for f in out] == [0, 1, 2]
    assert dec.stats.garbage_bytes == 3 + 77 and dec.stats.resyncs == 2


def test_random_noise_never_yields_a_frame():
    rng = np.random.default_rng(5)
    noise = rng.integers(0, 256, 300_000, dtype=np.uint8).tobytes()
    for dec in (wire_array.make_decoder(), wire_imu.make_decoder()):
        assert frames_of(dec, noise, chunks=rng.integers(1, 5000, 200)) == []
        assert dec.stats.garbage_bytes + dec.pending() == len(noise)


@pytest.mark.parametrize('where', ['sync', 'length', 'type', 'sequence', 'payload', 'crc'])
def test_a_flipped_bit_anywhere_never_reaches_the_output(where):
    rng = np.random.default_rng(6)
    good0, bad, good2 = (array_frame(i, rng) for i in range(3))
    span = {
        'sync': (0, 2),
        'length': (2, 4),
        'type': (4, 5),
        'sequence': (5, 9),
        'payload': (9, 238),
        'crc': (238, 240),
    }[where]
    for pos in range(*span):
        for bit in (0, 7):
            corrupted = bytearray(bad)
            corrupted[pos] ^= 1 << bit
            dec = wire_array.make_decoder()
            out = dec.feed(good0 + bytes(corrupted) + good2)
            assert out == [
                wire_common.Frame(1, 0, good0[9:-2]),
                wire_common.Frame(1, 2, good2[9:-2]),
            ]
            st = dec.stats
            assert st.frames_ok == 2 and st.garbage_bytes == 240
            if where in ('sequence', 'payload', 'crc'):
                assert st.crc_errors == 1 and st.bad_headers == 0
            elif where in ('length', 'type'):
                assert st.bad_headers == 1 and st.crc_errors == 0
            else:
                assert st.crc_errors == 0


def test_truncated_frame_is_counted_and_the_next_frame_survives():
    rng = np.random.default_rng(7)
    f0, f1, f2 = (array_frame(i, rng) for i in range(3))
    for cut in (1, 10, 100, 229):
        dec = wire_array.make_decoder()
        out = dec.feed(f0 + f1[:-cut] + f2)
        assert [f.sequence for f in out] == [0, 2]
        assert dec.stats.truncated == 1 and dec.stats.crc_errors == 0
        assert dec.stats.sequence_gaps == 1 and dec.stats.frames_lost == 1
    # The port closes part-way through a frame.
    dec = wire_array.make_decoder()
    assert [f.sequence for f in dec.feed(f0 + f1[:150])] == [0]
    assert dec.pending() == 150
    dec.reset()
    assert dec.stats.truncated == 1 and dec.stats.garbage_bytes == 150 and dec.pending() == 0
    assert [f.sequence for f in dec.feed(f2)] == [2]


def test_output_and_counters_do_not_depend_on_chunking():
    rng = np.random.default_rng(8)
    parts = []
    for i in range(40):
        f = bytearray(array_frame(i, rng))
        kind = i % 5
        if kind == 1:
            f[int(rng.integers(9, 240))] ^= 0x10  # corrupted
        elif kind == 2:
            f = f[: int(rng.integers(20, 230))]  # truncated
        elif kind == 3:
            parts.append(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
        parts.append(bytes(f))
    stream = b''.join(parts)
    whole = wire_array.make_decoder()
    ref = whole.feed(stream)
    assert [f.sequence for f in ref] == [i for i in range(40) if i % 5 not in (1, 2)]
    for chunks in (np.ones(len(stream), int), rng.integers(1, 700, 400)):
        dec = wire_array.make_decoder()
        assert frames_of(dec, stream, chunks) == ref
        assert dec.stats == whole.stats


def test_sequence_gaps_wraps_and_resets():
    rng = np.random.default_rng(9)

    def run(seqs):
        dec = wire_array.make_decoder()
        out = dec.feed(b''.join(array_frame(s, rng) for s in seqs))
        assert [f.sequence for f in out] == seqs
        return dec.stats

    st = run([0, 1, 2, 5, 6, 10])
    assert (st.sequence_gaps, st.frames_lost, st.sequence_resets) == (2, 5, 0)
    st = run([2**32 - 2, 2**32 - 1, 0, 1])
    assert (st.sequence_gaps, st.frames_lost, st.sequence_resets) == (0, 0, 0)
    st = run([2**32 - 1, 2])
    assert (st.sequence_gaps, st.frames_lost) == (1, 2)
    st = run([5, 6, 6, 0, 1])
    assert (st.sequence_gaps, st.sequence_resets) == (0, 2)


def test_decoder_accepts_only_the_ports_frame_type():
    rng = np.random.default_rng(10)
    imu = wire_imu.encode_imu(0, 0, (0, 0, 1), (0, 0, 0), 0, 0, 0, 5, 5)
    dec = wire_array.make_decoder()
    out = dec.feed(imu + array_frame(0, rng) + imu)
    assert [f.type for f in out] == [wire_common.TYPE_ARRAY]
    assert dec.stats.bad_headers == 2 and dec.stats.garbage_bytes == 2 * len(imu)
