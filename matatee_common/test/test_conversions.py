"""Conversions between messages and numpy: round trips and rejection of malformed input."""

import math

import numpy as np
import pytest

from matatee_common import conversions as cv
from matatee_core import rotation
from matatee_msgs.msg import SensorArrayField


def test_array_field_round_trip():
    rng = np.random.default_rng(1)
    field = rng.normal(size=(36, 3)) * 1e-5
    status = np.zeros(36, np.uint8)
    status[4] = SensorArrayField.STATUS_SATURATED
    msg = cv.numpy_to_array_field(12.25, field, status, 77)
    t, f2, s2, seq = cv.array_field_to_numpy(msg, expected_count=36)
    assert t == pytest.approx(12.25)
    np.testing.assert_array_equal(f2, field)
    np.testing.assert_array_equal(s2, status)
    assert seq == 77


@pytest.mark.parametrize(
    'mutate, words',
    [
        (lambda m: setattr(m, 'field', list(m.field)[:-1]), '3 per sensor'),
        (lambda m: setattr(m, 'status', bytes([0] * 35)), '3 per sensor'),
        (lambda m: setattr(m, 'field', [math.nan] + list(m.field)[1:]), 'NaN'),
        (lambda m: setattr(m, 'status', bytes([9] + [0] * 35)), 'unknown sensor status'),
    ],
)
def test_array_field_rejects_malformed(mutate, words):
    msg = cv.numpy_to_array_field(1.0, np.zeros((36, 3)), np.zeros(36, np.uint8), 0)
    mutate(msg)
    with pytest.raises(cv.MessageError, match=words):
        cv.array_field_to_numpy(msg, expected_count=36)


def test_array_field_rejects_wrong_sensor_count():
    msg = cv.numpy_to_array_field(1.0, np.zeros((16, 3)), np.zeros(16, np.uint8), 0)
    with pytest.raises(cv.MessageError, match='16 sensors'):
        cv.array_field_to_numpy(msg, expected_count=36)


def test_nan_on_flagged_sensor_is_allowed():
    field = np.zeros((36, 3))
    field[3] = np.nan
    status = np.zeros(36, np.uint8)
    status[3] = SensorArrayField.STATUS_INVALID
    _, f, s, _ = cv.array_field_to_numpy(cv.numpy_to_array_field(0.0, field, status, 0))
    assert np.isnan(f[3]).all() and s[3] == 2


def test_pose_round_trip():
    R = rotation.rpy_to_matrix(0.2, -0.3, 1.1)
    p, R2 = cv.pose_to_numpy(cv.numpy_to_pose([0.1, -0.2, 0.15], R))
    np.testing.assert_allclose(p, [0.1, -0.2, 0.15])
    np.testing.assert_allclose(R2, R, atol=1e-12)


def test_imu_round_trip_keeps_roll_pitch():
    msg = cv.numpy_to_imu(
        3.5,
        [0.1, 0.2, 9.7],
        [0.01, -0.02, 0.03],
        0.25,
        -0.15,
        accel_var=1e-4,
        gyro_var=1e-6,
        tilt_var=1e-5,
    )
    t, a, w, roll, pitch = cv.imu_to_numpy(msg)
    assert t == pytest.approx(3.5)
    np.testing.assert_allclose(a, [0.1, 0.2, 9.7])
    np.testing.assert_allclose(w, [0.01, -0.02, 0.03])
    assert roll == pytest.approx(0.25) and pitch == pytest.approx(-0.15)


def test_imu_without_orientation_rejected():
    msg = cv.numpy_to_imu(0.0, [0, 0, 9.8], [0, 0, 0], 0, 0, accel_var=1, gyro_var=1, tilt_var=1)
    msg.orientation_covariance[0] = -1.0
    with pytest.raises(cv.MessageError, match='roll/pitch'):
        cv.imu_to_numpy(msg)


def test_target_rejects_non_unit_axis():
    msg = cv.target_msg(0.0, [0, 0, 0.1], [0, 0, -1])
    msg.magnet_axis.z = -3.0
    with pytest.raises(cv.MessageError, match='unit'):
        cv.target_to_numpy(msg)


def test_stamp_round_trip_and_rejection():
    assert cv.stamp_to_sec(cv.sec_to_stamp(1234.5678901)) == pytest.approx(1234.5678901, abs=1e-9)
    with pytest.raises(cv.MessageError):
        cv.sec_to_stamp(float('nan'))
