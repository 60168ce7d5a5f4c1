import math

import numpy as np
import pytest
from loc_helpers import MOMENT, SENSORS, dipole_capsule, linear_run, specific_force, yaw_error

from matatee_core.localization.ekf_paper import PaperEKF, paper_process_noise
from matatee_core.localization.least_squares import CapsuleLeastSquares
from matatee_core.magnetics.field_dipole import capsule_field_and_jacobian, stack_jacobian


def test_q_readings():
    np.testing.assert_array_equal(paper_process_noise('literal'), np.diag([0.01, 0.01, 0.01, 30.0]))
    assert paper_process_noise('degrees')[3, 3] == pytest.approx(30 * (math.pi / 180) ** 2)
    assert paper_process_noise('std')[0, 0] == pytest.approx(1e-4)
    assert paper_process_noise('std')[3, 3] == pytest.approx(math.radians(30) ** 2)
    with pytest.raises(ValueError):
        paper_process_noise('rad')


def test_converges_from_global_ls_start_and_tracks_noise_free():
    roll, pitch = 0.35, -0.25
    run = list(
        linear_run([-0.1, 0.05, 0.09], [0.01, -0.005, 0.002], roll, pitch, 2.9, 0.3, n=120)
    )  # yaw crosses +pi
    ls = CapsuleLeastSquares(SENSORS, MOMENT)
    t, p, yaw, acc, gyro, B = run[0]
    res = ls.solve(B, roll, pitch)
    f = PaperEKF(SENSORS, MOMENT)
    f.initialize(res.x, roll, pitch)
    prev = run[0]
    for t, p, yaw, acc, gyro, B in run[1:]:
        f.predict(0.01, prev[3], prev[4])  # u_{t-1}, as eq. 16-18
        u = f.update(B, roll, pitch)
        assert u.accepted and u.dof == 108
        prev = (t, p, yaw, acc, gyro)
        assert np.linalg.norm(f.x[:3] - p) < 1e-4
        assert math.degrees(yaw_error(f.x[3], yaw)) < 0.05
        assert -math.pi < f.x[3] <= math.pi
    np.testing.assert_allclose(f.P, f.P.T, rtol=0, atol=1e-18)
    assert np.all(np.linalg.eigvalsh(f.P) > 0)


def test_prediction_matches_closed_forms():
    f = PaperEKF(SENSORS, MOMENT)
    # Static tilted probe: the accelerometer reads -R^T g, p must not move.
    r, pi, y = 0.3, -0.4, 1.0
    f.initialize([0.0, 0.0, 0.1, y], r, pi)
    f.predict(0.01, specific_force(r, pi, y), np.zeros(3))
    np.testing.assert_allclose(f.x, [0.0, 0.0, 0.1, y], atol=1e-15)
    np.testing.assert_allclose(f.P, paper_process_noise() * 2)  # P0 = Q, then + Q
    # Accelerating at a = [0.2, 0, 0] m/s^2: p += a dt^2 / 2 (v_c = 0).
    f.initialize([0.0, 0.0, 0.1, y], r, pi)
    f.predict(0.05, specific_force(r, pi, y, [0.2, 0.0, 0.0]), None)
    np.testing.assert_allclose(f.x[:3], [0.5 * 0.2 * 0.05**2, 0.0, 0.1], atol=1e-15)
    # Level probe turning about its z: yaw += w dt.
    f.initialize([0.0, 0.0, 0.1, 3.0], 0.0, 0.0)
    f.predict(0.1, None, [0.0, 0.0, 2.0])
    assert f.x[3] == pytest.approx(math.remainder(3.2, 2 * math.pi))


def test_gain_and_joseph_update_against_the_explicit_formulas():
    p, r, pi, y = np.array([0.02, -0.03, 0.11]), 0.4, 0.1, -0.5
    f = PaperEKF(SENSORS, MOMENT, q_reading='std')
    x0 = np.r_[p + 2e-3, y + 0.03]
    f.initialize(x0, r, pi)
    f.predict(0.01, None, None)
    Pb = f.P.copy()
    z = dipole_capsule(p, r, pi, y)
    f.update(z, r, pi)
    B, J = capsule_field_and_jacobian(SENSORS, x0[:3], x0[3], r, pi, MOMENT)
    H = stack_jacobian(J)
    Nt = 1e-10 * np.eye(108)
    K = Pb @ H.T @ np.linalg.inv(H @ Pb @ H.T + Nt)  # eq. 20 as printed
    x = x0 + K @ (z - B).reshape(-1)
    np.testing.assert_allclose(f.x, x, rtol=0, atol=1e-12)
    P_simple = (np.eye(4) - K @ H) @ Pb  # = Joseph for the optimal K
    np.testing.assert_allclose(f.P, P_simple, rtol=1e-6, atol=1e-20)


def test_masked_sensors_are_not_used():
    p, r, pi, y = np.array([0.02, -0.03, 0.11]), 0.4, 0.1, -0.5
    z = dipole_capsule(p, r, pi, y)
    mask = np.ones(36, bool)
    mask[:10] = False
    z[:10] = 1.0
    f = PaperEKF(SENSORS, MOMENT)
    f.initialize(np.r_[p, y], r, pi)
    u = f.update(z, r, pi, mask=mask)
    assert u.sensors_used == 26 and u.dof == 78
    np.testing.assert_allclose(f.x, np.r_[p, y], atol=1e-12)


def test_bad_inputs_raise_and_state_is_unchanged():
    f = PaperEKF(SENSORS, MOMENT)
    with pytest.raises(ValueError, match='initialize'):
        f.predict(0.01)
    f.initialize([0.0, 0.0, 0.1, 0.0], 0.1, 0.1)
    x, P = f.x.copy(), f.P.copy()
    with pytest.raises(ValueError, match='field'):
        f.update(np.zeros((35, 3)), 0.1, 0.1)
    with pytest.raises(ValueError, match='dt'):
        f.predict(-0.01)
    with pytest.raises(ValueError, match='gyro'):
        f.predict(0.01, None, [0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match='mask'):
        f.update(np.zeros((36, 3)), 0.1, 0.1, mask=np.ones(36, int))
    np.testing.assert_array_equal(f.x, x)
    np.testing.assert_array_equal(f.P, P)
