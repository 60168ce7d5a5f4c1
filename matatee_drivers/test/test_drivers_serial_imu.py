"""imu_node as a separate process reading a real pseudo-terminal behind a symlinked stable path.

Checks: SI values rotated into {C} by mount_rpy (oracle: unit factors of the data sheet and
gravity-implied roll/pitch), sensor_msgs/Imu covariances (yaw not measured), stamps; frames the
IMU marks bad, implausible or saturated, and corrupted frames, never published and each counted
on /diagnostics; the port closing and a new device appearing at the same path."""

import math
import time

import numpy as np
import pytest
import yaml
from drivers_serial_support import CONFIG, EVERY_MESSAGE, Listener, Pty
from sensor_msgs.msg import Imu

from matatee_common import conversions, testing, topics
from matatee_core import rotation
from matatee_drivers import wire_imu

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

NODE = 'imu_node'
SERIAL, FRAMES, IMU = f'{NODE}: serial', f'{NODE}: frames', f'{NODE}: imu'
OK = wire_imu.IMU_DATA_READY | wire_imu.IMU_ATTITUDE_VALID
G = 9.80665


def chip_frame(
    seq, roll_cdeg, pitch_cdeg, gyro=(100, -200, 300), status=OK, config=0x05, accel=None
):
    """A resting chip at the given attitude: accel = R_WI^T [0 0 g] at 8192 LSB/g."""
    R_WI = rotation.rpy_to_matrix(
        math.radians(roll_cdeg / 100), math.radians(pitch_cdeg / 100), 0.0
    )
    if accel is None:
        accel = [int(round(v)) for v in R_WI.T @ [0, 0, 8192]]
    return wire_imu.encode_imu(
        seq, seq * 10_000, accel, gyro, roll_cdeg, pitch_cdeg, 2875, status, config
    ), accel


def test_imu_values_faults_and_reconnect(tmp_path):
    defaults = yaml.safe_load((CONFIG / 'imu_node.yaml').read_text())[NODE]['ros__parameters']
    domain = testing.fresh_domain_id()
    link = tmp_path / 'matatee_imu'
    pty = Pty(link)
    lst = Listener(domain, {'imu': (Imu, topics.IMU, EVERY_MESSAGE)})
    node = testing.NodeProcess(
        'matatee_drivers',
        NODE,
        domain,
        params_file=CONFIG / f'{NODE}.yaml',
        params=dict(
            port=str(link),
            mount_rpy=[0.0, 0.0, math.pi / 2],
            diagnostics_period=0.2,
            reconnect_min=0.05,
            reconnect_max=0.4,
        ),
        log_dir=tmp_path,
    )
    try:

        def wait(pred, what, timeout=15.0):
            assert lst.spin_until(pred, timeout), (
                f'{what}: {lst.diagnostics}\n{node.output()[-3000:]}'
            )

        # Warm up (pyserial flushes input on open: write once the port is open).
        wait(lambda: lst.diag(SERIAL).get('state') == 'open', 'port open')
        seq = 0
        written = {}
        deadline = time.monotonic() + 20
        while not lst.msgs['imu']:
            assert time.monotonic() < deadline, node.output()
            pty.write(chip_frame(seq, 0, 0)[0])
            seq += 1
            lst.spin_until(lambda: bool(lst.msgs['imu']), 0.3)
        decoded = seq
        n0 = len(lst.msgs['imu'])

        # Good frames at several attitudes.
        attitudes = [(1234, -567), (-9000, 4500), (17999, -8999), (0, 0), (-450, 3000)]
        before = time.time()
        for r, p in attitudes:
            frame, accel = chip_frame(seq, r, p)
            written[seq] = (r, p, accel)
            pty.write(frame)
            seq += 1
        wait(lambda: len(lst.msgs['imu']) == n0 + len(attitudes), 'good frames published')
        after = time.time()
        R_CI = rotation.rot_z(math.pi / 2)
        for (t_recv, m), (r, p, accel) in zip(lst.msgs['imu'][n0:], written.values()):
            t, a, w, roll, pitch = conversions.imu_to_numpy(m)
            a_chip = np.array(accel) * G / 8192
            w_chip = np.radians(np.array([100, -200, 300]) / 65.5)
            np.testing.assert_allclose(a, [-a_chip[1], a_chip[0], a_chip[2]], atol=1e-9)
            np.testing.assert_allclose(w, [-w_chip[1], w_chip[0], w_chip[2]], atol=1e-12)
            R_WI = rotation.rpy_to_matrix(math.radians(r / 100), math.radians(p / 100), 0.0)
            f_C = R_CI @ R_WI.T @ [0, 0, 1.0]
            assert abs(roll - math.atan2(f_C[1], f_C[2])) < 1e-9
            assert abs(pitch - math.atan2(-f_C[0], math.hypot(f_C[1], f_C[2]))) < 1e-9
            tv, av, gv = (
                defaults['tilt_noise'] ** 2,
                defaults['accel_noise'] ** 2,
                defaults['gyro_noise'] ** 2,
            )
            assert list(m.orientation_covariance) == [tv, 0, 0, 0, tv, 0, 0, 0, 1e6]
            assert list(m.linear_acceleration_covariance) == [av, 0, 0, 0, av, 0, 0, 0, av]
            assert list(m.angular_velocity_covariance) == [gv, 0, 0, 0, gv, 0, 0, 0, gv]
            assert m.header.frame_id == topics.PROBE_FRAME
            assert before - 0.01 <= t <= after
        decoded += len(attitudes)

        # Frames that must not be published, then one good frame.
        bad = [
            chip_frame(seq + 0, 100, 100, status=OK | wire_imu.IMU_BUS_ERROR)[0],
            chip_frame(seq + 1, 100, 100, status=wire_imu.IMU_DATA_READY)[0],
            chip_frame(seq + 2, 100, 100, status=wire_imu.IMU_ATTITUDE_VALID)[0],
            chip_frame(seq + 3, 18001, 100)[0],
            chip_frame(seq + 4, 100, 100, accel=[0, 0, 32767])[0],
            chip_frame(seq + 5, 100, 100, config=0x25)[0],
        ]
        corrupted = bytearray(chip_frame(seq + 6, 100, 100)[0])
        corrupted[20] ^= 0x40
        good, _ = chip_frame(seq + 7, 200, -300)
        n1 = len(lst.msgs['imu'])
        pty.write(b''.join(bad) + bytes(corrupted) + good)
        seq += 8
        decoded += len(bad) + 1
        # (the diagnostics and the Imu messages are separate topics: wait for both)
        wait(
            lambda: (
                lst.diag_int(FRAMES, 'frames_ok') == decoded
                and lst.diag_int(IMU, 'published') == decoded - len(bad)
                and len(lst.msgs['imu']) >= n1 + 1
            ),
            'fault counts',
        )
        assert len(lst.msgs['imu']) == n1 + 1
        _, _, _, roll, pitch = conversions.imu_to_numpy(lst.msgs['imu'][-1][1])
        # The good one: under the Rz(90 deg) mount,
        # chip roll 2 / pitch -3 deg is probe roll 3 / pitch 2.
        assert abs(roll - math.radians(3.0)) < 1e-3 and abs(pitch - math.radians(2.0)) < 1e-3
        d = lst.diag(IMU)
        for reason in (
            'bus_error',
            'attitude_invalid',
            'stale',
            'attitude_out_of_range',
            'saturated',
            'bad_config',
        ):
            assert int(d[f'dropped_{reason}']) == 1, reason
        assert int(d['dropped_rejected']) == 0
        f = lst.diag(FRAMES)
        assert (
            int(f['crc_errors']) == 1
            and int(f['sequence_gaps']) == 1
            and int(f['frames_lost']) == 1
        )
        assert int(f['garbage_bytes']) == wire_imu.FRAME_LENGTH

        # The device vanishes; a new one appears at the same path.
        pty.close()
        wait(lambda: lst.diag_int(SERIAL, 'disconnects') == 1, 'disconnect seen')
        assert node.alive()
        pty = Pty(link)
        wait(
            lambda: lst.diag_int(SERIAL, 'opens') == 2 and lst.diag(SERIAL)['state'] == 'open',
            'reopened',
        )
        n2 = len(lst.msgs['imu'])
        pty.write(b''.join(chip_frame(seq + i, 0, 0)[0] for i in range(5)))
        wait(lambda: len(lst.msgs['imu']) == n2 + 5, 'published after reconnect')
        assert node.alive(), 'the node died'
    finally:
        node.stop()
        lst.close()
        pty.close()
