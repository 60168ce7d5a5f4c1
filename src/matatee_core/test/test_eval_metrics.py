"""eval_metrics against hand-computed cases."""

import math

import numpy as np
import pytest

from matatee_core.evaluation import metrics as em
from matatee_core.rotation import rot_x, rot_z, rotvec_to_matrix, rpy_to_matrix


def test_position_error_is_euclidean():
    p = np.array([[1.0, 2.0, 2.0], [0.0, 0.0, 0.0], [3.0, -4.0, 0.0]])
    np.testing.assert_allclose(em.position_error(p, np.zeros((3, 3))), [3.0, 0.0, 5.0])
    with pytest.raises(ValueError, match='p_est has 3 samples, p_true has 2'):
        em.position_error(p, np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r'p_true must have shape \(K, 3\)'):
        em.position_error(p, np.zeros(3))


def test_rotation_error_is_the_minimum_rotation_angle():
    w = np.array([0.3, -0.2, 0.5])
    R_est = np.stack([rot_z(0.3), rotvec_to_matrix(w), rot_x(math.pi)])
    R_true = np.stack([np.eye(3), np.eye(3), np.eye(3)])
    np.testing.assert_allclose(
        em.rotation_error(R_est, R_true), [0.3, np.linalg.norm(w), math.pi], atol=1e-12
    )
    # Relative rotation only: the same offset applied on both sides does not change it.
    Q = rpy_to_matrix(0.4, -0.1, 2.0)
    np.testing.assert_allclose(
        em.rotation_error(Q @ R_est, Q @ R_true)[:2], [0.3, np.linalg.norm(w)], atol=1e-12
    )


def test_axis_error_between_magnet_axes():
    u = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, 0, 2.0]])
    v = np.array([[0, 1.0, 0], [0, 0, -1.0], [1.0, 0, 1.0]])
    np.testing.assert_allclose(em.axis_error(u, v), [math.pi / 2, math.pi, math.pi / 4], atol=1e-12)


def test_per_axis_errors_signed_and_yaw_wrapped():
    p_true = np.zeros((2, 3))
    p_est = np.array([[0.001, -0.002, 0.003], [0.003, 0.0, -0.001]])
    R_true = np.stack([rpy_to_matrix(0.0, 0.0, math.radians(-179.0)), rpy_to_matrix(0.1, 0.2, 0.3)])
    R_est = np.stack([rpy_to_matrix(0.0, 0.0, math.radians(179.0)), rpy_to_matrix(0.15, 0.1, 0.35)])
    d_p, d_rpy = em.per_axis_errors(p_est, p_true, R_est, R_true)
    np.testing.assert_allclose(d_p, p_est)
    np.testing.assert_allclose(d_rpy[0], [0.0, 0.0, math.radians(-2.0)], atol=1e-12)  # not 358 deg
    np.testing.assert_allclose(d_rpy[1], [0.05, -0.1, 0.05], atol=1e-12)
    mean, std = em.mean_std(d_p * 1e3)
    np.testing.assert_allclose(mean, [2.0, -1.0, 1.0])
    np.testing.assert_allclose(std, [math.sqrt(2.0), math.sqrt(2.0), math.sqrt(8.0)])


def test_mean_std_and_summary_hand_values():
    m, s = em.mean_std(np.array([1.0, 2.0, 3.0, 4.0, np.nan]))
    assert m == pytest.approx(2.5) and s == pytest.approx(math.sqrt(5.0 / 3.0))
    s = em.summarize([3.0, 4.0, np.inf])
    assert (s.n, s.mean, s.max, s.median) == (2, 3.5, 4.0, 3.5)
    assert s.std == pytest.approx(math.sqrt(0.5)) and s.rms == pytest.approx(math.sqrt(12.5))
    assert em.summarize([7.0]).std == 0.0
    assert em.summarize([]).n == 0 and math.isnan(em.summarize([]).mean)
    assert em.summarize([1.0, 3.0]).scaled(1e3).mean == pytest.approx(2000.0)


def test_steady_state_after_t0():
    t = 100.0 + np.arange(11.0)  # starts at 100 s: t0 counts from the first sample
    err = np.arange(11.0)
    s = em.steady_state(t, err, 9.0)
    assert (s.n, s.mean) == (2, 9.5) and s.std == pytest.approx(math.sqrt(0.5))
    assert em.steady_state(t, err, 0.0).n == 11
    assert em.steady_state(t, err, 3.0, t_start=95.0).mean == pytest.approx(5.0)  # t >= 98
    with pytest.raises(ValueError, match='t0 must be finite and >= 0'):
        em.steady_state(t, err, -1.0)


def test_lateral_offset_from_a_polyline():
    path = np.array([[0.0, 0, 0], [2.0, 0, 0], [2.0, 2.0, 0]])  # an L
    pts = np.array([[1.0, 1.0, 0], [3.0, 1.0, 0], [-1.0, 0, 0], [2.5, 3.0, 0], [1.0, 0, 0.5]])
    np.testing.assert_allclose(
        em.lateral_offset(pts, path), [1.0, 1.0, 1.0, math.hypot(0.5, 1.0), 0.5]
    )
    np.testing.assert_allclose(em.lateral_offset(pts[:1], path[:1]), [math.sqrt(2.0)])
    with pytest.raises(ValueError, match='path'):
        em.lateral_offset(pts, np.zeros((0, 3)))


def test_line_fit_and_offset():
    s = np.linspace(-1, 1, 7)
    d = np.array([1.0, 2.0, 2.0]) / 3.0
    o = np.array([0.1, -0.2, 0.3])
    c, u = em.fit_line(o + np.outer(s, d))
    assert abs(abs(u @ d) - 1.0) < 1e-12
    n = np.cross(d, [0.0, 0.0, 1.0])
    n /= np.linalg.norm(n)
    q = o + 0.5 * d + 0.004 * n
    np.testing.assert_allclose(em.line_offset(q[None], c, u), [0.004], atol=1e-12)
    with pytest.raises(ValueError, match='all points coincide'):
        em.fit_line(np.zeros((3, 3)))


def test_time_matching():
    tr = np.array([0.0, 0.01, 0.02, 0.03])
    np.testing.assert_array_equal(
        em.match_nearest([0.004, 0.018, 0.5, -0.002], tr, 0.003), [-1, 2, -1, 0]
    )
    np.testing.assert_array_equal(em.match_previous([-1.0, 0.0, 0.015, 9.0], tr), [-1, 0, 1, 3])
    np.testing.assert_array_equal(em.match_nearest([0.1], [], 1.0), [-1])
