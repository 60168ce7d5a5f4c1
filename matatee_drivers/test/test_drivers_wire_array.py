"""Array conversion (docs/protocol.md sections 2 and 4), ROS-free: board order -> geometry
order, LSB -> tesla, calibration, saturation / invalid / stale / stuck flags, calibration file
validation. Oracles: the sensor positions of the rig (which board/slot sits where, stated in
the document), explicit per-sensor loops, the int16 limits."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from matatee_core import config as core_config
from matatee_drivers import wire_array
from matatee_drivers.wire_array import (
    BOARD_DATA_READY,
    BOARD_I2C_ERROR,
    BOARD_OVERFLOW,
    STATUS_INVALID,
    STATUS_OK,
    STATUS_SATURATED,
    STATUS_STALE,
)

CONFIG = core_config.default_config_dir()
RIG = core_config.load_rig(CONFIG / 'rig.yaml')
IDS = RIG.array.sensor_ids
LSB = RIG.array.lsb
FS = RIG.array.full_scale


def frame(raw, status=None, seq=0):
    st = (
        np.full(9, BOARD_DATA_READY, dtype=np.uint8)
        if status is None
        else np.asarray(status, np.uint8)
    )
    return wire_array.ArrayFrame(seq, 0, st, np.asarray(raw, dtype=np.int16))


def test_board_and_slot_places_are_the_documented_ones():
    """Board b is a 2x2 block, slot 0 at its -x,-y corner, slot 1 +x, slot 2 +y, slot 3 +x+y;
    boards numbered 0..8 row-major from -x,-y (protocol.md section 2)."""
    pos = {sid: RIG.array.positions[k] for k, sid in enumerate(IDS)}
    pitch = 0.120
    for b in range(9):
        p0 = pos[f'b{b}s0']
        np.testing.assert_allclose(pos[f'b{b}s1'] - p0, [pitch, 0, 0], atol=1e-12)
        np.testing.assert_allclose(pos[f'b{b}s2'] - p0, [0, pitch, 0], atol=1e-12)
        np.testing.assert_allclose(pos[f'b{b}s3'] - p0, [pitch, pitch, 0], atol=1e-12)
        col, row = b % 3, b // 3
        np.testing.assert_allclose(p0[:2], [-0.300 + 0.240 * col, -0.300 + 0.240 * row], atol=1e-12)


def test_wire_order_reorders_board_order_to_geometry_order():
    idx = wire_array.wire_order(IDS)
    raw = np.arange(36 * 3).reshape(9, 4, 3)  # sample value = 3 * (4b + s) + axis
    geo = raw.reshape(-1, 3)[idx]
    for k, sid in enumerate(IDS):
        b, s = wire_array.parse_sensor_id(sid)
        assert geo[k].tolist() == [3 * (4 * b + s) + a for a in range(3)]
    with pytest.raises(ValueError, match='b9s0'):
        wire_array.wire_order(list(IDS[:-1]) + ['b9s0'])
    with pytest.raises(ValueError, match='once'):
        wire_array.wire_order(list(IDS[:-1]) + [IDS[0]])
    with pytest.raises(ValueError, match='form'):
        wire_array.wire_order(['board1'])


def test_field_is_gain_times_lsb_raw_minus_offset_per_sensor():
    rng = np.random.default_rng(11)
    offsets = rng.normal(0, 2e-5, (36, 3))
    gains = np.eye(3) + rng.normal(0, 0.05, (36, 3, 3))
    conv = wire_array.ArrayConverter(IDS, LSB, FS, offsets, gains, stuck_frames=0)
    raw = rng.integers(-5000, 5000, (9, 4, 3))
    field, status = conv.convert(frame(raw))
    assert np.all(status == STATUS_OK)
    for k, sid in enumerate(IDS):
        b, s = wire_array.parse_sensor_id(sid)
        expected = gains[k] @ (LSB * raw[b, s] - offsets[k])
        np.testing.assert_allclose(field[k], expected, rtol=1e-13, atol=1e-20)


def test_inverse_calibration_round_trips_within_quantization():
    rng = np.random.default_rng(12)
    offsets = rng.normal(0, 2e-5, (36, 3))
    gains = np.linalg.qr(rng.normal(size=(36, 3, 3)))[0] * rng.uniform(0.9, 1.1, (36, 1, 1))
    conv = wire_array.ArrayConverter(IDS, LSB, FS, offsets, gains, stuck_frames=0)
    field = rng.normal(0, 5e-4, (36, 3))
    back, status = conv.convert(frame(conv.to_raw(field)))
    assert np.all(status == STATUS_OK)
    # |G| <= 1.1 times a half-LSB rounding error per axis.
    assert np.max(np.linalg.norm(back - field, axis=1)) <= 1.1 * np.sqrt(3) * LSB / 2


def test_saturation_at_int16_limits_and_beyond_full_scale():
    conv = wire_array.ArrayConverter(IDS, LSB, FS, stuck_frames=0)
    raw = np.zeros((9, 4, 3), int)
    raw[2, 1, 0] = 32767
    raw[3, 0, 2] = -32768
    raw[4, 2, 1] = 32766  # one LSB below: 4.9e-3 T < 5e-3 T, not saturated
    field, status = conv.convert(frame(raw))
    sat = {IDS[k] for k in np.flatnonzero(status == STATUS_SATURATED)}
    assert sat == {'b2s1', 'b3s0'}
    assert status[IDS.index('b4s2')] == STATUS_OK
    # A calibrated axis beyond full scale (gain 2 doubles 3e-3 T to 6e-3 T).
    gains = np.tile(np.eye(3), (36, 1, 1))
    gains[IDS.index('b0s3')] *= 2.0
    conv = wire_array.ArrayConverter(IDS, LSB, FS, None, gains, stuck_frames=0)
    raw = np.zeros((9, 4, 3), int)
    raw[0, 3, 1] = raw[0, 2, 1] = int(3e-3 / LSB)
    _, status = conv.convert(frame(raw))
    assert status[IDS.index('b0s3')] == STATUS_SATURATED and status[IDS.index('b0s2')] == STATUS_OK
    assert conv.stats.saturated == 1


def test_board_flags_map_to_invalid_stale_and_overflow_counts():
    conv = wire_array.ArrayConverter(IDS, LSB, FS, stuck_frames=0)
    st = np.full(9, BOARD_DATA_READY)
    st[3] |= BOARD_I2C_ERROR
    st[5] = 0  # no new data
    st[6] |= BOARD_OVERFLOW
    raw = np.ones((9, 4, 3), int)
    raw[3] = 32767  # an errored board's bytes are not trusted, not even as saturated
    field, status = conv.convert(frame(raw, st))
    board = np.array([wire_array.parse_sensor_id(s)[0] for s in IDS])
    assert np.all(status[board == 3] == STATUS_INVALID) and np.all(np.isnan(field[board == 3]))
    assert np.all(status[board == 5] == STATUS_STALE) and np.all(np.isfinite(field[board == 5]))
    assert np.all(status[(board != 3) & (board != 5)] == STATUS_OK)
    s = conv.stats
    assert (s.invalid, s.stale, s.board_errors, s.overflows, s.saturated) == (4, 4, 1, 1, 0)


def test_stuck_sensor_is_invalid_after_exactly_stuck_frames():
    rng = np.random.default_rng(13)
    conv = wire_array.ArrayConverter(IDS, LSB, FS, stuck_frames=5)
    k = IDS.index('b7s2')
    seen = []
    for i in range(8):
        raw = rng.integers(-100, 100, (9, 4, 3))
        raw[7, 2] = (10, 20, 30)
        st = np.full(9, BOARD_DATA_READY)
        if i == 2:
            st[7] = 0  # a stale repeat neither extends nor breaks the run
        _, status = conv.convert(frame(raw, st))
        seen.append(int(status[k]))
        assert np.all(np.delete(status, k) != STATUS_INVALID)
    assert seen == [0, 0, STATUS_STALE, 0, 0, STATUS_INVALID, STATUS_INVALID, STATUS_INVALID]
    raw[7, 2] = (11, 20, 30)  # it moves again
    _, status = conv.convert(frame(raw))
    assert status[k] == STATUS_OK and conv.stats.stuck == 3
    with pytest.raises(ValueError, match='stuck_frames'):
        wire_array.ArrayConverter(IDS, LSB, FS, stuck_frames=1)


def test_a_sensor_stuck_at_full_scale_is_saturated_not_stuck():
    conv = wire_array.ArrayConverter(IDS, LSB, FS, stuck_frames=3)
    raw = np.zeros((9, 4, 3), int)
    raw[1, 1] = 32767
    for _ in range(5):
        raw[raw < 32767] += 1
        _, status = conv.convert(frame(raw))
        assert status[IDS.index('b1s1')] == STATUS_SATURATED
    assert conv.stats.stuck == 0 and conv.stats.saturated == 5


def test_default_calibration_file_is_identity():
    offsets, gains = wire_array.load_calibration(CONFIG / 'array_calibration.yaml', IDS, FS)
    np.testing.assert_array_equal(offsets, np.zeros((36, 3)))
    np.testing.assert_array_equal(gains, np.tile(np.eye(3), (36, 1, 1)))


def _default_table():
    return yaml.safe_load((CONFIG / 'array_calibration.yaml').read_text())


@pytest.mark.parametrize(
    'edit, match',
    [
        (lambda d: d['sensors']['b2s1'].update(offset=[0.0, 0.0]), r'b2s1\.offset'),
        (
            lambda d: d['sensors']['b2s1'].update(offset=[0.0, float('nan'), 0.0]),
            r'b2s1\.offset\[1\].*finite',
        ),
        (
            lambda d: d['sensors']['b2s1'].update(offset=[0.0, 0.0, 0.01]),
            r'b2s1\.offset.*full scale',
        ),
        (lambda d: d['sensors']['b2s1'].update(gain=[[1, 0, 0], [0, 1, 0]]), r'b2s1\.gain'),
        (
            lambda d: d['sensors']['b2s1'].update(gain=[[1, 0, 0], [0, 1], [0, 0, 1]]),
            r'b2s1\.gain\[1\]',
        ),
        (
            lambda d: d['sensors']['b2s1'].update(gain=[[1, 0, 0], [1, 0, 0], [0, 0, 1]]),
            r'b2s1\.gain.*condition',
        ),
        (lambda d: d['sensors'].pop('b8s3'), r"missing id\(s\) \['b8s3'\]"),
        (lambda d: d['sensors'].update(b9s0=d['sensors']['b0s0']), r"unknown id\(s\) \['b9s0'\]"),
        (lambda d: d['sensors']['b0s0'].update(scale=1.0), r'b0s0: expected keys'),
        (lambda d: d.update(extra=1), 'single key'),
    ],
)
def test_bad_calibration_is_a_config_error_naming_the_key(edit, match, tmp_path: Path):
    data = _default_table()
    edit(data)
    path = tmp_path / 'cal.yaml'
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(core_config.ConfigError, match=match):
        wire_array.load_calibration(path, IDS, FS)
