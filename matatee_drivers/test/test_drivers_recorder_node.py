"""recorder_node as a separate process over DDS: every topic of a full graph at 100 Hz into an
MCAP bag that rosbags and the mcap library (independent readers) accept, with metadata
version 9, the offered QoS (latched topics latched), the type hashes rmw reports, and our
custom messages' ros2msg schemas embedded; rclpy's own deserializer gets the messages back."""

import time

import drivers_recorder_support as support
import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu

from matatee_common import conversions as cv
from matatee_common import qos, testing, topics
from matatee_core import config as core_config
from matatee_msgs.msg import ArrayGeometry, ProbeState, SensorArrayField

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

graph = support.graph  # the fixture


def _publishers(node):
    return {
        topics.ARRAY_FIELD: node.create_publisher(SensorArrayField, topics.ARRAY_FIELD, qos.SENSOR),
        topics.IMU: node.create_publisher(Imu, topics.IMU, qos.SENSOR),
        topics.ACTUATOR_POSE: node.create_publisher(PoseStamped, topics.ACTUATOR_POSE, qos.SENSOR),
        topics.GROUND_TRUTH: node.create_publisher(PoseStamped, topics.GROUND_TRUTH, qos.SENSOR),
        topics.PROBE_STATE: node.create_publisher(ProbeState, topics.PROBE_STATE, qos.STATE),
    }


def test_records_a_full_graph_without_loss(graph, tmp_path):
    domain, node = graph
    rig = core_config.load_rig(core_config.default_config_dir() / 'rig.yaml')
    # Latched before the recorder exists: it must still get it (TRANSIENT_LOCAL).
    geo_pub = node.create_publisher(ArrayGeometry, topics.ARRAY_GEOMETRY, qos.LATCHED)
    geo = cv.geometry_msg(rig.array, 1.0)
    geo_pub.publish(geo)
    pubs = _publishers(node)
    bag = tmp_path / 'bag'
    rng = np.random.default_rng(0)
    sent = {t: [] for t in pubs}
    written = testing.RecorderReports(node)
    with support.recorder_process(domain, bag, flush_period=0.2, diagnostics_period=0.2) as rec:
        assert testing.spin_until(
            node,
            lambda: (
                all(p.get_subscription_count() > 0 for p in pubs.values())
                and geo_pub.get_subscription_count() > 0
            ),
            20.0,
        ), rec.output()
        # The full graph's sensor rates: every topic at 100 Hz, for 1.5 s.
        t0 = time.monotonic()
        for k in range(150):
            t = 100.0 + 0.01 * k
            f = cv.numpy_to_array_field(t, rng.normal(0, 1e-5, (36, 3)), np.zeros(36), k)
            imu = cv.numpy_to_imu(
                t,
                [0, 0, 9.81],
                [0.0, 0.0, 0.01 * k],
                0.1,
                -0.05,
                accel_var=1e-4,
                gyro_var=1e-6,
                tilt_var=1e-5,
            )
            pose = cv.pose_stamped(t, [0.01 * k, 0.0, 0.3], np.eye(3))
            truth = cv.pose_stamped(t, [0.0, 0.001 * k, 0.1], np.eye(3))
            state = ProbeState(header=f.header, status=1, filter='team', nis=float(k))
            for topic, msg in (
                (topics.ARRAY_FIELD, f),
                (topics.IMU, imu),
                (topics.ACTUATOR_POSE, pose),
                (topics.GROUND_TRUTH, truth),
                (topics.PROBE_STATE, state),
            ):
                pubs[topic].publish(msg)
                sent[topic].append(msg)
            delay = t0 + 0.01 * (k + 1) - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        # Let the last messages arrive (the recorder has written at least what was sent), then
        # stop as Ctrl-C would.
        mark, n_sent = written.mark(), 1 + sum(len(m) for m in sent.values())
        assert testing.spin_until(node, lambda: written.settled(mark, n_sent), 30.0), (
            n_sent,
            written.reports[-3:],
            rec.output(),
        )
        assert rec.stop() == 0, rec.output()
    out = rec.output()
    assert 'closed' in out and '0 dropped' in out, out

    # metadata.yaml: rosbag2 version 9, MCAP, per-topic counts, QoS, type hashes.
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    by_topic = {t['topic_metadata']['name']: t for t in meta['topics_with_message_count']}
    for topic, msgs in sent.items():
        assert by_topic[topic]['message_count'] == len(msgs), topic
    assert '/rosout' not in by_topic and '/parameter_events' not in by_topic
    latched = by_topic[topics.ARRAY_GEOMETRY]
    assert latched['message_count'] == 1
    assert latched['topic_metadata']['offered_qos_profiles'][0]['durability'] == 'transient_local'
    assert (
        by_topic[topics.ARRAY_FIELD]['topic_metadata']['offered_qos_profiles'][0]['reliability']
        == 'reliable'
    )
    infos = node.get_publishers_info_by_topic(topics.PROBE_STATE)
    assert by_topic[topics.PROBE_STATE]['topic_metadata']['type_description_hash'] == str(
        infos[0].topic_type_hash
    )

    # rosbags reads it; rclpy's deserializer gives back exactly what was published.
    from rosbags.rosbag2 import Reader

    got = {}
    with Reader(bag) as reader:
        for conn, _t, raw in reader.messages():
            got.setdefault(conn.topic, []).append(bytes(raw))
    fields = [deserialize_message(b, SensorArrayField) for b in got[topics.ARRAY_FIELD]]
    assert [m.sequence for m in fields] == list(range(150))
    np.testing.assert_array_equal(
        np.array(fields[77].field), np.array(sent[topics.ARRAY_FIELD][77].field)
    )
    imus = [deserialize_message(b, Imu) for b in got[topics.IMU]]
    assert imus[42].angular_velocity.z == pytest.approx(0.42)
    g = deserialize_message(got[topics.ARRAY_GEOMETRY][0], ArrayGeometry)
    assert list(g.positions) == list(geo.positions)

    # The mcap library: ros2 profile, ros2msg schemas with their dependencies, CRC-checked.
    from mcap.reader import make_reader

    with open(next(bag.glob('*.mcap')), 'rb') as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
        n = sum(1 for _ in reader.iter_messages())
    assert header.profile == 'ros2'
    assert n == sum(len(v) for v in got.values())
    schemas = {s.name: s for s in summary.schemas.values()}
    s = schemas['matatee_msgs/msg/SensorArrayField']
    text = s.data.decode()
    assert s.encoding == 'ros2msg'
    assert 'uint8[] status' in text and '\nMSG: std_msgs/Header\n' in text
    assert '\nMSG: builtin_interfaces/Time\n' in text
    channels = {c.topic: c for c in summary.channels.values()}
    assert channels[topics.ARRAY_GEOMETRY].message_encoding == 'cdr'
    assert 'transient_local' in channels[topics.ARRAY_GEOMETRY].metadata['offered_qos_profiles']


def test_bag_folder_name_and_bad_parameter(graph, tmp_path):
    domain, node = graph
    pub = node.create_publisher(Imu, topics.IMU, qos.SENSOR)
    with testing.NodeProcess(
        'matatee_drivers',
        'recorder_node',
        domain,
        params={
            'bag_root': str(tmp_path),
            'scenario': 'line push',
            'topics': [topics.IMU],
            'discovery_period': 0.2,
        },
    ) as rec:
        assert testing.spin_until(node, lambda: pub.get_subscription_count() > 0, 20.0), (
            rec.output()
        )
        assert rec.stop() == 0
    (bag,) = list(tmp_path.iterdir())
    stamp, scenario = bag.name.split('_', 1)
    assert scenario == 'line_push' and len(stamp) == len('20261213-101500') and stamp[8] == '-'
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['custom_data']['scenario'] == 'line push'
    names = {t['topic_metadata']['name'] for t in meta['topics_with_message_count']}
    assert names == {topics.IMU}  # the configured set only, not /diagnostics
    with testing.NodeProcess(
        'matatee_drivers',
        'recorder_node',
        domain,
        params={'bag_root': str(tmp_path), 'compression': 'lzma'},
    ) as bad:
        assert testing.wait_exit(bad, 20.0) and bad.proc.returncode == 2
        assert "compression" in bad.output() and 'lzma' in bad.output()
