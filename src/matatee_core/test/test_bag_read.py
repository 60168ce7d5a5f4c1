"""bag_read: a bag written by rosbags' own Writer read back into arrays, and clear BagErrors
for every way a bag can be wrong."""

import shutil

import numpy as np
import pytest

from matatee_core.bags import read as bag_read
from matatee_core.bags import synthetic as bag_synthetic
from matatee_core.bags.read import BagError


@pytest.fixture(scope='module')
def run():
    return bag_synthetic.synthetic_run(0.5, seed=3)


@pytest.fixture(scope='module')
def bag(run, tmp_path_factory):
    return bag_synthetic.write_bag(
        tmp_path_factory.mktemp('b') / 'good', bag_synthetic.messages(run)
    )


def test_fields_come_back_as_the_arrays_that_were_written(run, bag):
    data = bag_read.read_bag(bag)
    t, field, status = bag_read.array_samples(data['/array/field'])
    np.testing.assert_array_equal(field, run.field)  # float64 survives CDR bit for bit
    np.testing.assert_array_equal(status, run.status)
    np.testing.assert_allclose(t, run.t, atol=1e-9)
    np.testing.assert_array_equal(data['/array/field']['sequence'], np.arange(len(run.t)))
    tt, p, q = bag_read.poses(data['/sim/ground_truth'])
    np.testing.assert_array_equal(p, run.p_c)
    R = bag_read.rotations(q)
    from matatee_core.rotation import rpy_to_matrix

    np.testing.assert_allclose(R[7], rpy_to_matrix(*run.rpy[7]), atol=1e-12)
    imu = data['/imu/data']
    np.testing.assert_array_equal(imu['angular_velocity'], run.gyro)
    assert imu['orientation_covariance'].shape == (len(run.t), 9)
    geo = data['/array/geometry']
    np.testing.assert_array_equal(geo['positions'][0].reshape(-1, 3), run.sensors)
    assert geo['sensor_ids'][0][:2] == ['b0s0', 'b0s1']
    assert data['/rig/magnets']['capsule_moment'][0] == run.moment
    # Log times are the writer's, in ns -> s.
    assert np.all(np.diff(data['/array/field'].log_time) > 0)


def test_info_lists_topics_counts_and_latched_qos(run, bag):
    info = bag_read.bag_info(bag)
    assert info.storage == 'mcap' and info.version == 9
    assert info.topics['/array/field'].count == len(run.t)
    assert info.topics['/array/field'].msgtype == 'matatee_msgs/msg/SensorArrayField'
    assert info.topics['/array/geometry'].latched and not info.topics['/imu/data'].latched
    assert info.message_count == sum(t.count for t in info.topics.values())


def test_topic_filter_reads_only_what_is_asked(bag):
    data = bag_read.read_bag(bag, ['/imu/data'])
    assert set(data.topics) == {'/imu/data'}


def test_missing_topic_is_a_bag_error_naming_it(run, tmp_path):
    path = bag_synthetic.write_bag(
        tmp_path / 'noimu', bag_synthetic.messages(run), skip_topics=('/imu/data',)
    )
    with pytest.raises(BagError, match=r'missing topic\(s\) /imu/data'):
        bag_read.read_bag(path, required=['/imu/data', '/array/field'])
    data = bag_read.read_bag(path)
    with pytest.raises(BagError, match='/imu/data is not in the bag'):
        data['/imu/data']
    with pytest.raises(BagError, match='/imu/data'):
        data.require('/imu/data')


def test_corrupt_message_is_a_bag_error_naming_topic_and_index(run, tmp_path):
    path = bag_synthetic.write_bag(
        tmp_path / 'corrupt', bag_synthetic.messages(run), corrupt=('/array/field', 17)
    )
    with pytest.raises(BagError, match=r'/array/field message 17 .* is corrupt'):
        bag_read.read_bag(path)
    # Other topics still read.
    assert len(bag_read.read_bag(path, ['/imu/data'])['/imu/data']) == len(run.t)


def test_truncated_mcap_is_a_bag_error_suggesting_repair(bag, tmp_path):
    cut = tmp_path / 'cut'
    shutil.copytree(bag, cut)
    mcap = next(cut.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match='truncated.*matatee bag repair'):
        bag_read.read_bag(cut)


def test_missing_metadata_and_missing_bag_are_bag_errors(bag, tmp_path):
    bare = tmp_path / 'bare'
    shutil.copytree(bag, bare)
    (bare / 'metadata.yaml').unlink()
    with pytest.raises(BagError, match='metadata.yaml is missing.*repair'):
        bag_read.bag_info(bare)
    with pytest.raises(BagError, match='no such bag'):
        bag_read.read_bag(tmp_path / 'nothing')
    empty = tmp_path / 'empty'
    empty.mkdir()
    with pytest.raises(BagError, match='metadata.yaml is missing'):
        bag_read.read_bag(empty)


def test_inconsistent_array_message_is_rejected():
    td = bag_read.TopicData(
        '/array/field',
        'x',
        np.zeros(2),
        {'field': np.zeros((2, 9)), 'status': np.zeros((2, 4), np.uint8)},
    )
    with pytest.raises(BagError, match='9 field values for 4 sensors'):
        bag_read.array_samples(td)
    td = bag_read.TopicData(
        '/p',
        'x',
        np.zeros(1),
        {'pose.position': np.zeros((1, 3)), 'pose.orientation': np.zeros((1, 4))},
    )
    with pytest.raises(BagError, match='message 0 has an invalid pose'):
        bag_read.poses(td)
