"""device_emulator -> pseudo-terminals -> sensor_array_node / imu_node, all separate processes.

Synthetic source: the configured static field (mean over samples within the noise's standard
error), an injected stuck-at-full-scale sensor and a board in error, the IMU attitude.
Live source: messages published here on remapped /sim topics come back out of the drivers
equal to within the wire's quantization, with their sequence and per-sensor status."""

import math
import time

import numpy as np
import pytest
from drivers_serial_support import CONFIG, EVERY_MESSAGE, Listener
from sensor_msgs.msg import Imu

from matatee_common import conversions, qos, testing, topics
from matatee_core import config as core_config
from matatee_drivers import wire_array
from matatee_msgs.msg import SensorArrayField

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

RIG = core_config.load_rig(CONFIG / 'rig.yaml')
IDS = list(RIG.array.sensor_ids)
BOARD = np.array([wire_array.parse_sensor_id(s)[0] for s in IDS])
LSB = RIG.array.lsb
FRAMES = 'sensor_array_node: frames'


def start(tmp_path, domain, emulator_args, extra=None):
    procs = [
        testing.NodeProcess(
            'matatee_drivers', 'device_emulator', domain, args=emulator_args, log_dir=tmp_path
        )
    ]
    links = {'sensor_array_node': tmp_path / 'array', 'imu_node': tmp_path / 'imu'}
    for name, link in links.items():
        params = dict(port=str(link), diagnostics_period=0.2, reconnect_min=0.05, reconnect_max=0.2)
        params.update((extra or {}).get(name, {}))
        procs.append(
            testing.NodeProcess(
                'matatee_drivers',
                name,
                domain,
                params_file=CONFIG / f'{name}.yaml',
                params=params,
                log_dir=tmp_path,
            )
        )
    return procs


def logs(procs):
    return '\n'.join(p.output()[-2000:] for p in procs)


def test_synthetic_source_through_ptys(tmp_path):
    domain = testing.fresh_domain_id()
    field = np.array([1e-5, 2e-5, -4e-5])
    sigma = 3e-7
    lst = Listener(
        domain,
        {
            'field': (SensorArrayField, topics.ARRAY_FIELD, EVERY_MESSAGE),
            'imu': (Imu, topics.IMU, EVERY_MESSAGE),
        },
    )
    procs = start(
        tmp_path,
        domain,
        [
            '--array-link',
            str(tmp_path / 'array'),
            '--imu-link',
            str(tmp_path / 'imu'),
            '--field',
            ','.join(map(str, field)),
            '--noise',
            str(sigma),
            '--saturate',
            'b4s1',
            '--board-error',
            '6',
            '--roll',
            '0.1',
            '--pitch',
            '-0.2',
            '--seed',
            '3',
        ],
        extra={'imu_node': {'stamp_source': 'device'}},
    )
    try:
        n = 60
        assert lst.spin_until(
            lambda: len(lst.msgs['field']) >= n and len(lst.msgs['imu']) >= n, 25.0
        ), logs(procs)
        msgs = [m for _, m in lst.msgs['field'][:n]]
        seqs = [m.sequence for m in msgs]
        assert seqs == sorted(set(seqs)), seqs  # in order, each once
        # Consecutive, unless the driver itself says it dropped frames: the wire's frames_lost,
        # or its bounded queue, which drops the oldest when its node waits for 2 s (a loaded
        # machine). Nothing is lost on the way without being counted.
        missing = seqs[-1] - seqs[0] + 1 - n
        assert missing == 0 or lst.spin_until(
            lambda: (
                lst.diag_int(FRAMES, 'queue_dropped', 0) + lst.diag_int(FRAMES, 'frames_lost', 0)
                >= missing
            ),
            10.0,
        ), (seqs, lst.diag(FRAMES))
        fields = np.array([np.reshape(m.field, (-1, 3)) for m in msgs])
        status = np.array([list(m.status) for m in msgs])
        k_sat = IDS.index('b4s1')
        expect = np.zeros(36, int)
        expect[BOARD == 6] = SensorArrayField.STATUS_INVALID
        expect[k_sat] = SensorArrayField.STATUS_SATURATED
        assert np.all(status == expect)
        ok = expect == SensorArrayField.STATUS_OK
        mean = fields[:, ok].mean(axis=0)  # (sensors, 3)
        # Standard error of a mean of n samples, plus half an LSB of rounding bias.
        assert np.all(np.abs(mean - field) < 5 * sigma / math.sqrt(n) + LSB / 2)
        std = fields[:, ok].std(axis=0).mean()
        assert 0.8 * sigma < std < 1.2 * math.hypot(sigma, LSB / math.sqrt(12))
        assert np.all(np.isnan(fields[:, BOARD == 6]))
        # IMU stamped from the device clock: never after receipt, close to it, 10 ms apart.
        t_recv = np.array([t for t, _ in lst.msgs['imu'][:n]])
        stamps = np.array([conversions.imu_to_numpy(m)[0] for _, m in lst.msgs['imu'][:n]])
        assert np.all(stamps <= t_recv) and np.all(t_recv - stamps < 0.5)
        assert abs(np.median(np.diff(stamps)) - 0.01) < 1e-3
        rp = np.array([conversions.imu_to_numpy(m)[3:] for _, m in lst.msgs['imu'][:n]])
        assert np.all(np.abs(rp.mean(axis=0) - [0.1, -0.2]) < 5 * 0.0087 / math.sqrt(n) + 1e-4)
        name = 'sensor_array_node: sensors'
        assert lst.spin_until(lambda: lst.diag(name).get('saturated_now') == 'b4s1', 5.0)
        level, message, values = lst.diagnostics[name]
        assert level == 1 and '1 saturated' in message and '4 invalid' in message
        assert all(p.alive() for p in procs), logs(procs)
    finally:
        for p in procs:
            p.stop()
        lst.close()


def test_live_source_re_encodes_what_it_hears(tmp_path):
    domain = testing.fresh_domain_id()
    sim_field, sim_imu = f'/sim{topics.ARRAY_FIELD}', f'/sim{topics.IMU}'
    lst = Listener(
        domain,
        {
            'field': (SensorArrayField, topics.ARRAY_FIELD, EVERY_MESSAGE),
            'imu': (Imu, topics.IMU, EVERY_MESSAGE),
        },
    )
    pub_field = lst.node.create_publisher(SensorArrayField, sim_field, qos.SENSOR)
    pub_imu = lst.node.create_publisher(Imu, sim_imu, qos.SENSOR)
    procs = start(
        tmp_path,
        domain,
        [
            '--source',
            'live',
            '--array-link',
            str(tmp_path / 'array'),
            '--imu-link',
            str(tmp_path / 'imu'),
            '--ros-args',
            '-r',
            f'{topics.ARRAY_FIELD}:={sim_field}',
            '-r',
            f'{topics.IMU}:={sim_imu}',
        ],
    )
    rng = np.random.default_rng(40)
    sent, sent_imu = {}, []
    try:
        assert lst.spin_until(
            lambda: (
                pub_field.get_subscription_count() > 0
                and pub_imu.get_subscription_count() > 0
                and lst.diag('sensor_array_node: serial').get('state') == 'open'
                and lst.diag('imu_node: serial').get('state') == 'open'
            ),
            25.0,
        ), logs(procs)
        seq = 5000
        deadline = time.monotonic() + 25.0
        while len(lst.msgs['field']) < 15 or len(lst.msgs['imu']) < 15:
            assert time.monotonic() < deadline, logs(procs)
            field = rng.normal(0, 2e-4, (36, 3))
            status = np.zeros(36, np.uint8)
            status[IDS.index('b1s3')] = SensorArrayField.STATUS_SATURATED
            field[IDS.index('b1s3')] = [1e-4, 4.9e-3, 0.0]  # flagged by the sim below full scale
            status[IDS.index('b5s0')] = SensorArrayField.STATUS_INVALID
            field[IDS.index('b5s0')] = np.nan
            status[IDS.index('b7s2')] = SensorArrayField.STATUS_STALE
            sent[seq] = (field, status)
            pub_field.publish(conversions.numpy_to_array_field(time.time(), field, status, seq))
            a, w = rng.normal(0, 3, 3), rng.normal(0, 1, 3)
            roll, pitch = rng.uniform(-1, 1), rng.uniform(-1, 1)
            sent_imu.append((a, w, roll, pitch))
            pub_imu.publish(
                conversions.numpy_to_imu(
                    time.time(), a, w, roll, pitch, accel_var=1e-4, gyro_var=1e-6, tilt_var=1e-4
                )
            )
            seq += 1
            lst.spin_until(lambda: False, 0.02)
        expect_status = np.zeros(36, int)
        expect_status[IDS.index('b1s3')] = SensorArrayField.STATUS_SATURATED
        expect_status[BOARD == 5] = SensorArrayField.STATUS_INVALID  # the wire flags whole boards
        expect_status[BOARD == 7] = SensorArrayField.STATUS_STALE
        for _, m in lst.msgs['field']:
            field, status = sent[m.sequence]
            got = np.reshape(m.field, (-1, 3))
            assert list(m.status) == expect_status.tolist()
            ok = expect_status != SensorArrayField.STATUS_INVALID
            ok[IDS.index('b1s3')] = False
            assert np.max(np.abs(got[ok] - field[ok])) <= LSB / 2 * (1 + 1e-9)
        # IMU: matched by value (the wire carries its own sequence), within the wire's resolution.
        for _, m in lst.msgs['imu']:
            _, a, w, roll, pitch = conversions.imu_to_numpy(m)
            err = min(
                max(
                    np.max(np.abs(a - sa)) / (9.80665 / 8192),
                    np.max(np.abs(w - sw)) / math.radians(1 / 65.5),
                    abs(roll - sr) / math.radians(0.01),
                    abs(pitch - sp) / math.radians(0.01),
                )
                for sa, sw, sr, sp in sent_imu
            )
            assert err <= 0.5 + 1e-6
        assert all(p.alive() for p in procs), logs(procs)
    finally:
        for p in procs:
            p.stop()
        lst.close()
