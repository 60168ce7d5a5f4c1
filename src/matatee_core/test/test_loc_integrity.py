"""Protection level (localization/integrity.py): its constant against scipy's chi-square, its
coverage on Gaussian errors of any covariance shape, the variance factor widening it where the
innovations are larger than the model says, and the pipeline publishing it (inf when held)."""

import math

import numpy as np
import pytest
from scipy import stats

from matatee_core.localization import validity
from matatee_core.localization.integrity import (
    K99_3D,
    VarianceFactor,
    protection_level,
    systematic_covariance,
)


def test_k_is_the_99_percent_chi_square_quantile_of_3_dof():
    assert K99_3D == pytest.approx(math.sqrt(stats.chi2.ppf(0.99, 3)), rel=1e-12)


def _random_covariance(rng, stds):
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return Q @ np.diag(np.square(stds)) @ Q.T


@pytest.mark.parametrize('stds', [(1e-3, 1e-3, 1e-3), (3e-3, 1e-3, 2e-4), (5e-3, 1e-4, 1e-4)])
def test_gaussian_errors_stay_within_the_level_99_percent_of_the_time(stds):
    rng = np.random.default_rng(7)
    P = _random_covariance(rng, stds)
    e = rng.multivariate_normal(np.zeros(3), P, size=200_000)
    pl = protection_level(P)
    exceed = float(np.mean(np.linalg.norm(e, axis=1) > pl))
    assert exceed <= 0.0105  # never above 1 % (sampling: 0.02 % std)
    if np.ptp(stds) == 0:  # isotropic: the bound is tight, exactly 1 %
        assert exceed == pytest.approx(0.01, abs=0.001)


def test_a_4x4_covariance_uses_its_position_block_and_the_floor_adds():
    P = np.diag([4e-6, 1e-6, 1e-6, 9.0])  # the huge yaw variance does not count
    assert protection_level(P) == pytest.approx(K99_3D * 2e-3)
    assert protection_level(P, floor=5e-4) == pytest.approx(K99_3D * 2e-3 + 5e-4)
    assert math.isnan(protection_level(np.full((4, 4), np.nan)))
    with pytest.raises(ValueError, match='floor'):
        protection_level(P, floor=-1.0)


def test_variance_factor_follows_the_mean_nis_per_dof_and_never_shrinks_the_level():
    vf = VarianceFactor(tau=0.5)
    assert vf.value == 1.0
    dof = 68
    for k in range(400):  # innovations twice the modelled std: NIS/dof ~ 4
        vf.update(0.01 * k, 4.0 * dof, dof)
    assert vf.value == pytest.approx(4.0, rel=1e-6)
    P = np.eye(3) * 1e-6
    assert protection_level(P, vf.value) == pytest.approx(2 * protection_level(P))
    assert protection_level(P, 0.2) == protection_level(P)  # s < 1 does not tighten it
    vf.update(5.0, math.nan, dof)  # no NIS: ignored
    vf.update(5.0, 1.0, 0)
    assert vf.value == pytest.approx(4.0, rel=1e-6)
    vf.reset()
    assert vf.value == 1.0


def test_an_inconsistent_model_is_covered_once_the_factor_has_learnt_it():
    # The world's error is 3x the filter's claimed std; the factor from the NIS restores 99 %.
    rng = np.random.default_rng(3)
    P = _random_covariance(rng, (1e-3, 5e-4, 2e-4))
    e = 3.0 * rng.multivariate_normal(np.zeros(3), P, size=100_000)
    vf = VarianceFactor(tau=1.0)
    dof = 3
    Pinv = np.linalg.inv(P)
    for k, ek in enumerate(e[:2000]):
        vf.update(0.01 * k, float(ek @ Pinv @ ek), dof)
    assert vf.value == pytest.approx(9.0, rel=0.25)
    exceed_model = np.mean(np.linalg.norm(e, axis=1) > protection_level(P))
    exceed_scaled = np.mean(np.linalg.norm(e, axis=1) > protection_level(P, vf.value))
    assert exceed_model > 0.3 and exceed_scaled < 0.02


def test_protection_rule_and_its_config():
    assert validity.protection_rule(0.004, None) == ''
    assert validity.protection_rule(0.004, 0.005) == ''
    assert 'protection level 6 mm > max_protection_level 5 mm' in validity.protection_rule(
        0.006, 0.005
    )
    assert validity.protection_rule(math.nan, 0.005) == 'protection level not finite'
    assert validity.HealthConfig().max_protection_level is None
    with pytest.raises(ValueError, match='max_protection_level'):
        validity.HealthConfig(max_protection_level=-0.01)
    with pytest.raises(ValueError, match='protection_tau'):
        validity.HealthConfig(protection_tau=0.0)
    with pytest.raises(ValueError, match='protection_floor'):
        validity.HealthConfig(protection_floor=-1e-3)
    rules = validity.ValidityRules(
        validity.HealthConfig(max_protection_level=0.005), [-1] * 3, [1] * 3, 10.0
    )
    facts = validity.UpdateFacts(
        np.zeros(3),
        np.eye(4) * 1e-8,
        36,
        nis=36.0,
        dof=104,
        relative_residual=0.01,
        protection_level=0.006,
    )
    assert rules.failures(facts) == (validity.protection_rule(0.006, 0.005),)


def _jacobian_and_noise(roll, pitch):
    from loc_helpers import MOMENT, SENSORS

    from matatee_core.magnetics.field_dipole import capsule_field_and_jacobian

    B, J = capsule_field_and_jacobian(
        SENSORS, np.array([0.03, -0.02, 0.08]), 0.6, roll, pitch, MOMENT
    )
    var = (3e-7) ** 2 + (0.012 * np.linalg.norm(B, axis=1)) ** 2
    return B, J, var


def test_systematic_covariance_is_the_spread_of_the_least_squares_shift_by_sensor_biases():
    # Monte Carlo: biases beta_i ~ N(0, c_i I_3) move the weighted LS estimate by
    # Y^-1 H' W beta; their covariance is P_sys.
    B, J, var = _jacobian_and_noise(0.3, -0.2)
    c = (0.02 * np.linalg.norm(B, axis=1)) ** 2
    P = systematic_covariance(J, var, c)
    H = J.reshape(-1, 4)
    w = np.repeat(1.0 / var, 3)
    A = np.linalg.solve(H.T @ (w[:, None] * H), H.T * w)
    rng = np.random.default_rng(11)
    beta = rng.normal(size=(20000, H.shape[0])) * np.repeat(np.sqrt(c), 3)
    dx = beta @ A.T
    np.testing.assert_allclose(np.cov(dx.T), P, rtol=0.05, atol=1e-3 * np.abs(P).max())
    # no bias, no systematic part; twice the bias std, four times the covariance
    np.testing.assert_allclose(systematic_covariance(J, var, 0 * c), 0.0, atol=0.0)
    np.testing.assert_allclose(systematic_covariance(J, var, 4 * c), 4 * P, rtol=1e-12)


def test_systematic_covariance_leaves_out_an_unobserved_yaw():
    # A vertical magnet axis: the field does not depend on yaw (docs/paper-errata.md E3).
    B, J, var = _jacobian_and_noise(0.0, 0.0)
    P = systematic_covariance(J, var, (0.02 * np.linalg.norm(B, axis=1)) ** 2)
    assert np.isfinite(P).all()
    assert abs(P[3, 3]) < 1e-12 and 1e-9 < P[0, 0] < 1e-5


def test_the_systematic_part_adds_to_the_scaled_covariance_in_the_level():
    P = np.diag([1e-8, 1e-8, 4e-8, 1e-4])
    S = np.diag([3e-8, 0.0, 0.0, 0.0])
    # lambda_max(2 P + S) = max(2e-8 + 3e-8, 8e-8) = 8e-8, then 5e-8 along x only
    assert protection_level(P, 2.0, systematic=S) == pytest.approx(K99_3D * math.sqrt(8e-8))
    S[0, 0] = 9e-8
    assert protection_level(P, 2.0, systematic=S) == pytest.approx(K99_3D * math.sqrt(11e-8))
    assert protection_level(P, 2.0, systematic=None) == protection_level(P, 2.0)


def test_systematic_covariance_of_a_tilt_bias_through_the_model_and_through_the_imu():
    # (a) roll and pitch taken as known with a bias q ~ N(0, s^2 I): the LS estimate of
    # [p, yaw] moves by -A H_q q; (b) roll and pitch estimated with the IMU's as a measurement
    # of variance v whose bias b ~ N(0, s^2): the estimate moves by Y^-1 Lambda b.
    from loc_helpers import MOMENT, SENSORS

    from matatee_core.magnetics.field_dipole import capsule_field_and_jacobian

    p0, s2, v = np.array([0.03, -0.02, 0.08]), math.radians(1.5) ** 2, math.radians(1.0) ** 2
    B, J = capsule_field_and_jacobian(SENSORS, p0, 0.6, 0.3, -0.2, MOMENT, tilt=True)
    var = (3e-7) ** 2 + (0.012 * np.linalg.norm(B, axis=1)) ** 2
    zero = np.zeros(len(var))
    rng = np.random.default_rng(5)
    w = np.repeat(1.0 / var, 3)
    q = rng.normal(0.0, math.sqrt(s2), (20000, 2))
    H4, Hq = J[:, :, :4].reshape(-1, 4), J[:, :, 4:].reshape(-1, 2)
    A = np.linalg.solve(H4.T @ (w[:, None] * H4), H4.T * w)
    dx = -(q @ (A @ Hq).T)
    P = systematic_covariance(J[:, :, :4], var, zero, J[:, :, 4:], [s2, s2])
    np.testing.assert_allclose(np.cov(dx.T), P, rtol=0.05, atol=1e-3 * np.abs(P).max())
    lam = np.array([0, 0, 0, 0, 1 / v, 1 / v])
    H6 = J.reshape(-1, 6)
    Y = H6.T @ (w[:, None] * H6) + np.diag(lam)
    dx = (q * lam[4:]) @ np.linalg.inv(Y)[4:, :]  # Y^-1 Lambda b, Y symmetric
    P6 = systematic_covariance(
        J, var, zero, prior_information=lam, prior_bias_variance=[0] * 4 + [s2] * 2
    )
    np.testing.assert_allclose(np.cov(dx.T), P6, rtol=0.05, atol=1e-3 * np.abs(P6).max())
    # the field pins the magnet axis: through the IMU, the yaw moves less than through the model
    assert P6[3, 3] < P[3, 3]
