"""rotation.py against scipy.spatial.transform.Rotation and finite differences."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from matatee_core import rotation as rot

RNG_SEED = 20261213


@pytest.fixture
def rng():
    return np.random.default_rng(RNG_SEED)


def random_rpy(rng, n):
    return np.column_stack(
        [
            rng.uniform(-math.pi, math.pi, n),
            rng.uniform(-0.49 * math.pi, 0.49 * math.pi, n),
            rng.uniform(-math.pi, math.pi, n),
        ]
    )


def test_elementary_rotations_match_scipy(rng):
    for a in rng.uniform(-4, 4, 20):
        for f, ax in ((rot.rot_x, 'x'), (rot.rot_y, 'y'), (rot.rot_z, 'z')):
            np.testing.assert_allclose(f(a), Rotation.from_euler(ax, a).as_matrix(), atol=1e-15)


def test_elementary_rotations_broadcast():
    a = np.linspace(-1, 1, 5)
    R = rot.rot_z(a)
    assert R.shape == (5, 3, 3)
    np.testing.assert_allclose(R[3], rot.rot_z(a[3]), atol=0)


def test_rpy_is_zyx_product_and_matches_scipy(rng):
    for roll, pitch, yaw in random_rpy(rng, 50):
        R = rot.rpy_to_matrix(roll, pitch, yaw)
        np.testing.assert_allclose(
            R, rot.rot_z(yaw) @ rot.rot_y(pitch) @ rot.rot_x(roll), atol=1e-15
        )
        # Intrinsic Z-Y'-X'' = extrinsic x-y-z (ROS tf RPY).
        np.testing.assert_allclose(
            R, Rotation.from_euler('ZYX', [yaw, pitch, roll]).as_matrix(), atol=1e-15
        )


def test_rpy_broadcasts():
    R = rot.rpy_to_matrix(np.array([0.1, 0.2]), 0.3, np.array([[0.0], [1.0]]))
    assert R.shape == (2, 2, 3, 3)
    np.testing.assert_allclose(R[1, 0], rot.rpy_to_matrix(0.1, 0.3, 1.0), atol=1e-15)


def test_rpy_round_trip(rng):
    for roll, pitch, yaw in random_rpy(rng, 200):
        back = rot.matrix_to_rpy(rot.rpy_to_matrix(roll, pitch, yaw))
        np.testing.assert_allclose(back, (roll, pitch, yaw), atol=1e-12)


@pytest.mark.parametrize('pitch', [math.pi / 2, -math.pi / 2])
def test_rpy_gimbal_lock_reconstructs_matrix(pitch):
    R = rot.rpy_to_matrix(0.4, pitch, -1.1)
    roll2, pitch2, yaw2 = rot.matrix_to_rpy(R)
    assert roll2 == 0.0
    assert pitch2 == pytest.approx(pitch, abs=1e-8)
    np.testing.assert_allclose(rot.rpy_to_matrix(roll2, pitch2, yaw2), R, atol=1e-12)


def test_quaternion_matches_scipy_and_round_trips(rng):
    for q in Rotation.random(200, random_state=RNG_SEED).as_quat():
        R = Rotation.from_quat(q).as_matrix()
        q2 = rot.quat_from_matrix(R)
        assert q2[3] >= 0.0
        # q and -q are the same rotation.
        assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-13
        np.testing.assert_allclose(rot.matrix_from_quat(q2), R, atol=1e-14)


def test_quaternion_near_pi_rotations():
    # Traces near -1: the w-branch of Shepperd's method would divide by ~0.
    for axis in np.eye(3):
        for ang in (math.pi, math.pi - 1e-9):
            R = Rotation.from_rotvec(ang * axis).as_matrix()
            np.testing.assert_allclose(rot.matrix_from_quat(rot.quat_from_matrix(R)), R, atol=1e-13)


def test_matrix_from_quat_normalizes():
    q = np.array([0.1, -0.2, 0.3, 0.9])
    np.testing.assert_allclose(
        rot.matrix_from_quat(3.0 * q), Rotation.from_quat(q).as_matrix(), atol=1e-15
    )
    np.testing.assert_allclose(rot.matrix_from_quat([0, 0, 0, 1]), np.eye(3), atol=0)


@pytest.mark.parametrize('scale', [0.0, 1e-12, 1e-6, 1e-4, 1e-3, 0.3, 2.0, 3.1])
def test_rotvec_matches_scipy(rng, scale):
    for _ in range(10):
        w = rng.normal(size=3)
        w *= scale / np.linalg.norm(w)
        np.testing.assert_allclose(
            rot.rotvec_to_matrix(w), Rotation.from_rotvec(w).as_matrix(), atol=1e-15
        )
        if scale < 3.0:
            np.testing.assert_allclose(rot.matrix_to_rotvec(rot.rotvec_to_matrix(w)), w, atol=1e-13)


def test_magnet_axis_is_third_column(rng):
    for roll, pitch, yaw in random_rpy(rng, 50):
        np.testing.assert_allclose(
            rot.magnet_axis(roll, pitch, yaw), rot.rpy_to_matrix(roll, pitch, yaw)[:, 2], atol=1e-15
        )
    angles = random_rpy(rng, 7)
    np.testing.assert_allclose(
        rot.magnet_axis(*angles.T), rot.rpy_to_matrix(*angles.T)[:, :, 2], atol=1e-15
    )


def test_magnet_axis_d_yaw_matches_finite_difference(rng):
    h = 1e-6
    for roll, pitch, yaw in random_rpy(rng, 50):
        fd = (rot.magnet_axis(roll, pitch, yaw + h) - rot.magnet_axis(roll, pitch, yaw - h)) / (
            2 * h
        )
        d = rot.magnet_axis_d_yaw(roll, pitch, yaw)
        np.testing.assert_allclose(d, fd, atol=1e-9)
        # Independent identity: turning about world z, dm/dyaw = e_z x m.
        np.testing.assert_allclose(
            d, np.cross([0, 0, 1], rot.magnet_axis(roll, pitch, yaw)), atol=1e-15
        )
        np.testing.assert_allclose(
            rot.magnet_axis_and_d_yaw(roll, pitch, yaw),
            np.column_stack([rot.magnet_axis(roll, pitch, yaw), d]),
            atol=1e-15,
        )
    angles = random_rpy(rng, 4)
    np.testing.assert_allclose(
        rot.magnet_axis_d_yaw(*angles.T), [rot.magnet_axis_d_yaw(*a) for a in angles], atol=1e-15
    )


@pytest.mark.parametrize('yaw', [0.0, 0.7, -2.5])
def test_vertical_axis_yaw_derivative_vanishes(yaw):
    # docs/paper-errata.md E3: yaw is unobservable for a vertical moment.
    np.testing.assert_allclose(rot.magnet_axis(0.0, 0.0, yaw), [0, 0, 1], atol=1e-15)
    np.testing.assert_array_equal(rot.magnet_axis_d_yaw(0.0, 0.0, yaw), np.zeros(3))
    # m = -z (roll = pi), the paper's line experiments.
    np.testing.assert_allclose(rot.magnet_axis_d_yaw(math.pi, 0.0, yaw), np.zeros(3), atol=1e-15)


def test_rotation_angle(rng):
    for R in Rotation.random(50, random_state=RNG_SEED):
        Ra = R.as_matrix()
        w = rng.normal(size=3)
        for ang in (1e-10, 1e-7, 0.3, 2.0, math.pi - 1e-6):
            dR = Rotation.from_rotvec(ang * w / np.linalg.norm(w))
            Rb = (R * dR).as_matrix()
            assert rot.rotation_angle(Ra, Rb) == pytest.approx(ang, rel=1e-6, abs=1e-15)
            assert rot.rotation_angle(Rb, Ra) == pytest.approx(ang, rel=1e-6, abs=1e-15)
        assert rot.rotation_angle(Ra, Ra) < 1e-15


def test_rotation_angle_equals_arccos_formula(rng):
    # docs/paper-errata.md E6, away from 0 and pi where arccos is well conditioned.
    for Ra, Rb in zip(
        Rotation.random(20, random_state=1).as_matrix(),
        Rotation.random(20, random_state=2).as_matrix(),
    ):
        ref = math.acos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))
        if 1e-3 < ref < math.pi - 1e-3:
            assert rot.rotation_angle(Ra, Rb) == pytest.approx(ref, rel=1e-9)


def test_axis_angle_between(rng):
    u = np.array([1.0, 0, 0])
    assert rot.axis_angle_between(u, u) == 0.0
    assert rot.axis_angle_between(u, -u) == pytest.approx(math.pi, abs=1e-15)
    tiny = 1e-10
    assert rot.axis_angle_between(u, [math.cos(tiny), math.sin(tiny), 0]) == pytest.approx(
        tiny, rel=1e-9
    )
    for _ in range(20):
        a, b = rng.normal(size=3), rng.normal(size=3)
        ref = math.acos(a @ b / np.linalg.norm(a) / np.linalg.norm(b))
        assert rot.axis_angle_between(a, b) == pytest.approx(ref, rel=1e-9)
        assert rot.axis_angle_between(5 * a, b) == pytest.approx(ref, rel=1e-12)


def _assert_rotation(R):
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)


def test_frame_from_axis(rng):
    for _ in range(50):
        z = rng.normal(size=3)
        R = rot.frame_from_axis(2.0 * z)
        _assert_rotation(R)
        np.testing.assert_allclose(R[:, 2], z / np.linalg.norm(z), atol=1e-15)
        # x is the projection of world x: no other unit x normal to z is closer.
        ex = np.array([1.0, 0, 0])
        proj = ex - (ex @ R[:, 2]) * R[:, 2]
        np.testing.assert_allclose(R[:, 0], proj / np.linalg.norm(proj), atol=1e-14)
        hint = rng.normal(size=3)
        Rh = rot.frame_from_axis(z, x_hint=hint)
        _assert_rotation(Rh)
        assert Rh[:, 0] @ hint > 0
        assert abs(Rh[:, 0] @ Rh[:, 2]) < 1e-14
        # A rotated copy of the hinted frame keeps z but moves x away from hint.
        assert Rh[:, 0] @ hint >= (Rh @ rot.rot_z(0.1))[:, 0] @ hint


def test_frame_from_axis_parallel_fallbacks():
    R = rot.frame_from_axis([3.0, 0, 0])
    _assert_rotation(R)
    np.testing.assert_allclose(R[:, 2], [1, 0, 0], atol=0)
    np.testing.assert_allclose(R[:, 0], [0, 1, 0], atol=1e-15)
    R = rot.frame_from_axis([0, 0, -1], x_hint=[0, 0, 1])
    _assert_rotation(R)
    np.testing.assert_allclose(R[:, 0], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(R[:, 2], [0, 0, -1], atol=0)


@pytest.mark.parametrize(
    'call, match',
    [
        (lambda: rot.matrix_to_rpy(np.ones((3, 3))), 'not a rotation'),
        (lambda: rot.matrix_to_rpy(np.diag([1.0, 1.0, -1.0])), 'not a rotation'),
        (lambda: rot.quat_from_matrix(np.eye(4)), 'shape'),
        (lambda: rot.matrix_from_quat([0, 0, 0, 0]), 'non-zero'),
        (lambda: rot.matrix_from_quat([0, 0, 1]), 'shape'),
        (lambda: rot.rotvec_to_matrix([np.nan, 0, 0]), 'finite'),
        (lambda: rot.rotation_angle(np.eye(3), np.zeros((3, 3))), 'not a rotation'),
        (lambda: rot.axis_angle_between([0, 0, 0], [1, 0, 0]), 'non-zero'),
        (lambda: rot.frame_from_axis([0, 0, 0]), 'z_axis'),
        (lambda: rot.frame_from_axis([0, 0, 1], x_hint=[0, 0]), 'x_hint'),
        (lambda: rot.magnet_axis(0.0, float('inf'), 0.0), 'finite'),
        (lambda: rot.rpy_to_matrix(0.0, 0.0, np.nan), 'yaw'),
    ],
)
def test_bad_inputs_raise(call, match):
    with pytest.raises(ValueError, match=match):
        call()
