"""IMU frame conversion and plausibility (docs/protocol.md section 3) and the device-to-host
clock mapping (section 4), ROS-free. Oracles: the ICM-20948 data-sheet sensitivities, gravity
in the probe frame for roll/pitch, a simulated device clock with drift, delay and wrap."""

import math

import numpy as np
import pytest

from matatee_core import rotation
from matatee_drivers import wire_imu
from matatee_drivers.wire_common import DeviceClock

OK = wire_imu.IMU_DATA_READY | wire_imu.IMU_ATTITUDE_VALID


def imu(
    accel=(0, 0, 8192), gyro=(0, 0, 0), roll=0, pitch=0, temp=2500, status=OK, config=0x05, seq=0
):
    dec = wire_imu.make_decoder()
    (f,) = dec.feed(wire_imu.encode_imu(seq, 0, accel, gyro, roll, pitch, temp, status, config))
    return wire_imu.decode_imu(f)


@pytest.mark.parametrize(
    'fs, lsb_per_g, range_g', [(0, 16384, 2), (1, 8192, 4), (2, 4096, 8), (3, 2048, 16)]
)
def test_accel_scale_per_full_scale_select(fs, lsb_per_g, range_g):
    s = wire_imu.to_si(imu(accel=(lsb_per_g, -lsb_per_g // 2, 0), config=fs | (1 << 2)))
    np.testing.assert_allclose(s.accel, [9.80665, -9.80665 / 2, 0.0], rtol=1e-12)
    assert 32767 / lsb_per_g == pytest.approx(range_g, rel=1e-3)


@pytest.mark.parametrize(
    'fs, lsb_per_dps, range_dps',
    [(0, 131.0, 250), (1, 65.5, 500), (2, 32.75, 1000), (3, 16.375, 2000)],
)
def test_gyro_scale_per_full_scale_select(fs, lsb_per_dps, range_dps):
    s = wire_imu.to_si(imu(gyro=(1310, 0, -131), config=1 | (fs << 2)))
    np.testing.assert_allclose(
        s.gyro, np.radians([1310 / lsb_per_dps, 0.0, -131 / lsb_per_dps]), rtol=1e-12
    )
    assert 32767 / lsb_per_dps == pytest.approx(range_dps, rel=2e-3)


def test_attitude_and_temperature_units():
    s = wire_imu.to_si(imu(roll=-17999, pitch=4500, temp=-1234))
    assert s.roll == pytest.approx(math.radians(-179.99)) and s.pitch == pytest.approx(math.pi / 4)
    assert s.temperature == pytest.approx(-12.34)


@pytest.mark.parametrize(
    'kwargs, reason',
    [
        (dict(status=OK | wire_imu.IMU_BUS_ERROR), 'bus_error'),
        (dict(status=wire_imu.IMU_ATTITUDE_VALID), 'stale'),
        (dict(status=wire_imu.IMU_DATA_READY), 'attitude_invalid'),
        (dict(status=OK | 0x10), 'bad_config'),
        (dict(config=0x15), 'bad_config'),
        (dict(roll=18001), 'attitude_out_of_range'),
        (dict(pitch=-9001), 'attitude_out_of_range'),
        (dict(accel=(0, 0, 32767)), 'saturated'),
        (dict(gyro=(-32768, 0, 0)), 'saturated'),
        (
            dict(
                status=OK | wire_imu.IMU_FIFO_OVERFLOW, roll=18000, pitch=-9000, accel=(32766, 0, 0)
            ),
            None,
        ),
    ],
)
def test_fault_reasons(kwargs, reason):
    assert wire_imu.fault(imu(**kwargs)) == reason


def test_mounting_rotation_gives_probe_frame_roll_pitch_from_gravity():
    """Chip mounted with R_CI; probe at a random attitude (any yaw). The probe's roll/pitch must
    be those the specific force in {C} implies: f_C = R_WC^T [0 0 g]."""
    rng = np.random.default_rng(20)
    for _ in range(50):
        R_CI = rotation.rpy_to_matrix(*rng.uniform(-math.pi, math.pi, 3))
        roll_c, pitch_c, yaw_c = rng.uniform(-3, 3), rng.uniform(-1.4, 1.4), rng.uniform(-3, 3)
        R_WC = rotation.rpy_to_matrix(roll_c, pitch_c, yaw_c)
        R_WI = R_WC @ R_CI
        r_i, p_i, _ = rotation.matrix_to_rpy(R_WI)
        f_I = R_WI.T @ [0, 0, 9.81]
        w_I = rng.normal(size=3)
        out = wire_imu.to_probe_frame(
            wire_imu.ImuSample(f_I, w_I, float(r_i), float(p_i), 20.0), R_CI
        )
        f_C = R_WC.T @ [0, 0, 9.81]
        np.testing.assert_allclose(out.accel, f_C, atol=1e-9)
        np.testing.assert_allclose(out.gyro, R_CI @ w_I, atol=1e-12)
        assert out.roll == pytest.approx(math.atan2(f_C[1], f_C[2]), abs=1e-9)
        assert out.pitch == pytest.approx(math.atan2(-f_C[0], math.hypot(f_C[1], f_C[2])), abs=1e-9)


def test_from_si_round_trip_within_resolution_and_clips():
    rng = np.random.default_rng(21)
    for _ in range(20):
        a, w = rng.uniform(-30, 30, 3), rng.uniform(-8, 8, 3)
        r, p = rng.uniform(-math.pi, math.pi), rng.uniform(-math.pi / 2, math.pi / 2)
        (f,) = wire_imu.make_decoder().feed(wire_imu.from_si(1, 5, a, w, r, p, 36.6))
        s = wire_imu.to_si(wire_imu.decode_imu(f))
        assert np.max(np.abs(s.accel - a)) <= 0.5 * 9.80665 / 8192 + 1e-12
        assert np.max(np.abs(s.gyro - w)) <= 0.5 * math.radians(1 / 65.5) + 1e-12
        assert (
            abs(s.roll - r) <= math.radians(0.005) + 1e-12
            and abs(s.pitch - p) <= math.radians(0.005) + 1e-12
        )
        assert s.temperature == pytest.approx(36.6)
    (f,) = wire_imu.make_decoder().feed(wire_imu.from_si(1, 5, [100.0, 0, 0], [0, 0, 0], 0, 0))
    assert wire_imu.fault(wire_imu.decode_imu(f)) == 'saturated'
    with pytest.raises(ValueError, match='finite'):
        wire_imu.from_si(1, 5, [math.nan, 0, 0], [0, 0, 0], 0, 0)
    with pytest.raises(ValueError, match='accel_fs'):
        wire_imu.accel_lsb_per_g(4)


def simulated_device(n, rng, *, start_us, drift=50e-6, offset=1000.0, period=0.01):
    """(device_us raw uint32, true host time of each sample, receive time = true + delay)."""
    t_true = offset + period * np.arange(n)
    dev = (start_us + np.round((t_true - offset) * (1 + drift) * 1e6).astype(np.int64)) & 0xFFFFFFFF
    delay = 2e-4 + rng.exponential(2e-3, n)
    return dev, t_true, t_true + delay


def test_device_clock_maps_to_host_time_through_the_wrap():
    rng = np.random.default_rng(22)
    dev, t_true, t_recv = simulated_device(
        3000, rng, start_us=2**32 - 10_000_000
    )  # wraps after 10 s
    clock = DeviceClock(window=5.0)
    stamps = np.array([clock.update(d, t) for d, t in zip(dev, t_recv)])
    err = stamps - t_true
    settled = err[500:]
    # Within the least delay seen (0.2 ms + a few us of drift over the window),
    # never later than receipt.
    assert np.all(stamps <= t_recv + 1e-9)
    assert np.all(settled > 0.0) and np.all(settled < 2e-4 + 5.0 * 50e-6 + 1e-4)
    assert np.std(np.diff(stamps[500:])) < 2e-5 < np.std(np.diff(t_recv[500:]))
    assert clock.resets == 0


def test_device_clock_restarts_after_a_reboot():
    rng = np.random.default_rng(23)
    dev, t_true, t_recv = simulated_device(600, rng, start_us=123_456_789)
    dev[300:] = (dev[300:] - dev[300]) & 0xFFFFFFFF  # device reboots: its clock restarts at 0
    clock = DeviceClock(window=2.0)
    stamps = np.array([clock.update(d, t) for d, t in zip(dev, t_recv)])
    assert clock.resets == 1
    assert np.all(np.abs(stamps - t_true) < 0.02)
    with pytest.raises(ValueError, match='window'):
        DeviceClock(window=0.0)
