"""device_emulator's encoding side, ROS-free: the synthetic source, fault injection as the host
decoder sees it, and the pty endpoint (real pseudo-terminal, read back from its slave)."""

import itertools
import math
import os

import numpy as np
import pytest

from matatee_core import config as core_config
from matatee_core import rotation
from matatee_core.magnetics import field_dipole
from matatee_drivers import device_emulator, wire_array, wire_imu

RIG = core_config.load_rig(core_config.default_config_dir() / 'rig.yaml')


class Capture:
    def __init__(self):
        self.data = bytearray()

    def write(self, frame):
        self.data += frame

    def flush(self):
        pass


def converter():
    return wire_array.ArrayConverter(
        RIG.array.sensor_ids, RIG.array.lsb, RIG.array.full_scale, stuck_frames=0
    )


def test_synthetic_events_are_time_ordered_at_their_rates_and_carry_the_field():
    capsule = (0.02, -0.03, 0.12, 0.3, -0.2, 1.0)
    events = list(
        itertools.islice(
            device_emulator.synthetic_events(
                RIG,
                rate=100.0,
                imu_rate=50.0,
                noise=0.0,
                capsule=capsule,
                roll=0.1,
                pitch=-0.2,
                imu_noise=(0, 0, 0),
            ),
            300,
        )
    )
    t = [e.t for e in events]
    assert t == sorted(t)
    arr = [e for e in events if e.kind == 'array']
    imu = [e for e in events if e.kind == 'imu']
    assert len(arr) == 2 * len(imu)
    np.testing.assert_allclose(np.diff([e.t for e in arr]), 0.01)
    m = RIG.capsule.moment * rotation.magnet_axis(*capsule[3:])
    expected = RIG.earth_field + field_dipole.dipole_field(
        RIG.array.positions, np.array(capsule[:3]), m
    )
    np.testing.assert_allclose(arr[0].sample.field, expected, rtol=1e-12)
    s = imu[0].sample
    assert (s.roll, s.pitch) == (0.1, -0.2)
    # Specific force at rest: the accelerometer's roll/pitch agree with the attitude.
    assert math.atan2(s.accel[1], s.accel[2]) == pytest.approx(0.1)
    assert math.atan2(-s.accel[0], math.hypot(s.accel[1], s.accel[2])) == pytest.approx(-0.2)
    assert np.linalg.norm(s.accel) == pytest.approx(wire_imu.STANDARD_GRAVITY)


def test_emitted_frames_decode_to_the_samples():
    out, imu_out = Capture(), Capture()
    em = device_emulator.Emitter(converter(), out, imu_out)
    events = device_emulator.synthetic_events(RIG, noise=3e-7, seed=5)
    sent = [next(events) for _ in range(40)]
    for ev in sent:
        em.emit(ev)
    conv = converter()
    frames = wire_array.make_decoder().feed(bytes(out.data))
    fields = [e.sample.field for e in sent if e.kind == 'array']
    assert [f.sequence for f in frames] == list(range(len(fields)))
    for f, field in zip(frames, fields):
        got, status = conv.convert(wire_array.decode_array(f))
        assert np.all(status == wire_array.STATUS_OK)
        assert np.max(np.abs(got - field)) <= RIG.array.lsb / 2 + 1e-18
    imus = wire_imu.make_decoder().feed(bytes(imu_out.data))
    assert len(imus) == len(sent) - len(fields)
    with pytest.raises(ValueError, match='event kind'):
        em.emit(device_emulator.Event(0.0, 'gps', None))


def test_fault_injection_is_what_the_decoder_counts():
    n = 200
    sample = device_emulator.ArraySample(np.zeros((36, 3)), np.zeros(36, np.uint8))
    out = Capture()
    em = device_emulator.Emitter(
        converter(), out, None, device_emulator.Faults(corrupt=1.0), seed=1
    )
    for _ in range(n):
        em.emit_array(sample)
    dec = wire_array.make_decoder()
    assert dec.feed(bytes(out.data)) == []
    dec.reset()  # the last one is held for its verdict until then
    assert dec.stats.crc_errors == n and dec.stats.truncated == 0
    out = Capture()
    em = device_emulator.Emitter(converter(), out, None, device_emulator.Faults(drop=0.3), seed=2)
    for _ in range(n):
        em.emit_array(sample)
    dec = wire_array.make_decoder()
    got = dec.feed(bytes(out.data))
    first, last = got[0].sequence, got[-1].sequence
    assert 100 < len(got) < 180 and dec.stats.frames_lost == (last - first + 1) - len(got)
    out = Capture()
    em = device_emulator.Emitter(
        converter(), out, None, device_emulator.Faults(saturate=('b2s3',), board_error=(7,))
    )
    em.emit_array(sample)
    field, status = converter().convert(
        wire_array.decode_array(wire_array.make_decoder().feed(bytes(out.data))[0])
    )
    ids = list(RIG.array.sensor_ids)
    board = np.array([wire_array.parse_sensor_id(s)[0] for s in ids])
    assert status[ids.index('b2s3')] == wire_array.STATUS_SATURATED
    assert np.all(status[board == 7] == wire_array.STATUS_INVALID)
    assert np.count_nonzero(status) == 5
    with pytest.raises(ValueError, match='b9s9'):
        device_emulator.Emitter(converter(), out, None, device_emulator.Faults(saturate=('b9s9',)))


def test_pty_endpoint_delivers_bytes_raw_and_drops_whole_frames_when_nobody_reads(tmp_path):
    link = tmp_path / 'dev'
    ep = device_emulator.PtyEndpoint(str(link), backlog=10_000)
    try:
        assert os.readlink(link) == ep.path and os.path.exists(ep.path)
        fd = os.open(str(link), os.O_RDONLY | os.O_NOCTTY)
        frame = bytes(range(256)) * 4  # every byte value, CR and LF included: raw mode
        ep.write(frame)
        got = b''
        while len(got) < len(frame):
            got += os.read(fd, 4096)
        assert got == frame
        os.close(fd)
        # Nobody reading: the tty fills, then the backlog, then whole frames are dropped.
        for _ in range(400):
            ep.write(frame)
        assert ep.dropped > 0 and len(ep._pending) <= ep.backlog
        assert ep.written + len(ep._pending) == (401 - ep.dropped) * len(frame)
    finally:
        ep.close()
    assert not os.path.lexists(link)
