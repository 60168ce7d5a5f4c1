"""Robust per-sensor weighting of the team filter (localization.robust_weights, TeamFilter's
`robust` option) on a world the filter does not model: the capsule's exact field (magpylib
Cuboid) at sensors 2-3 mm from where the filter believes them, one with a 5 uT offset."""

import math

import numpy as np
import pytest
from loc_helpers import MOMENT, SENSORS, cuboid_capsule, dipole_capsule, linear_run
from numdiff_helpers import central_difference

from matatee_core.localization.filter_team import TeamFilter
from matatee_core.localization.least_squares import CapsuleLeastSquares
from matatee_core.localization.robust_weights import ROBUST_KINDS, robust_weight
from matatee_core.magnetics.field_dipole import capsule_field_and_jacobian, stack_jacobian

SIGMA = 3e-7  # T, per-axis sensor noise (IIS2MDC)
ROLL, PITCH, YAW = 0.2, -0.15, 0.7  # rad
START = (0.04, -0.03, 0.10)  # m, {W}: above sensors 14, 15, 20, 21
DISPLACED = {7: 2.0e-3, 15: 2.5e-3, 26: 3.0e-3}  # sensor -> placement error (m)
OFFSET = {20: (5e-6, 0.0, 0.0)}  # sensor -> offset (T)


def _rho(d, kind, c):
    """The M-estimators' costs (Zhang 1997, Table 1), for the finite-difference check."""
    if kind == 'huber':
        return d * d / 2 if d <= c else c * (d - c / 2)
    if kind == 'student_t':
        return c * c / 2 * math.log1p((d / c) ** 2)
    return d * d / 2


@pytest.mark.parametrize('kind', ROBUST_KINDS)
def test_weight_is_rho_prime_over_d_and_continuous(kind):
    c = 2.0
    w = robust_weight([0.0, c, 2 * c], kind, c)
    expected = {'none': [1, 1, 1], 'huber': [1, 1, 0.5], 'student_t': [1, 0.5, 0.2]}[kind]
    np.testing.assert_allclose(w, expected, rtol=0, atol=1e-15)
    # w(d) = rho'(d) / d, rho'(d) by central differences of the cost
    for d in (0.3, 1.0, 1.9, 2.1, 3.0, 7.5):
        drho = float(central_difference(lambda s: _rho(d + s[0], kind, c), 1e-6, n=1)[0])
        assert robust_weight(d, kind, c) == pytest.approx(drho / d, rel=1e-7), d
    # continuous at c, non-increasing, in (0, 1]
    eps = 1e-9
    lo, hi = robust_weight([c - eps, c + eps], kind, c)
    assert abs(lo - hi) < 1e-8
    d = np.linspace(0.0, 50.0, 2001)
    w = robust_weight(d, kind, c)
    assert np.all(np.diff(w) <= 1e-15) and np.all(w > 0) and np.all(w <= 1)


def test_bad_robust_options_raise():
    for kind, c, match in [
        ('tukey', 2.0, 'robust must be one of'),
        (None, 2.0, 'robust must be one of'),
        ('huber', 0.0, 'robust_threshold'),
        ('huber', -1.0, 'robust_threshold'),
        ('student_t', math.nan, 'robust_threshold'),
        ('student_t', 'two', 'robust_threshold'),
    ]:
        with pytest.raises(ValueError, match=match):
            TeamFilter(SENSORS, MOMENT, robust=kind, robust_threshold=c)
        with pytest.raises(ValueError, match=match):
            robust_weight(1.0, kind, c)


def _one_linearization_filter(kind, max_reweights):
    """A 4-state filter with the white sensor noise only, no gates and one linearization per
    update, robust weights `kind` at c = 2."""
    return TeamFilter(
        SENSORS,
        MOMENT,
        motion_model='random_walk',
        estimate_tilt=False,
        sensor_noise=SIGMA,
        capsule_model_error=0.0,
        capsule_size_error=0.0,
        sensor_gate=None,
        update_gate=None,
        max_iterations=1,
        max_reweights=max_reweights,
        robust=kind,
        robust_threshold=2.0,
    )


def test_weighted_update_equals_the_kalman_form_with_inflated_noise():
    # One step, no gates, one iteration, no reweighting: the robust update is the Kalman
    # update with sensor i's variance sigma_i^2 / w_i, w_i from
    # d_i^2 = nu_i' (J_i P J_i' + sigma_i^2 I)^-1 nu_i; its NIS is nu' S_w^-1 nu with that S_w;
    # the down-weighted sensor adds less information.
    p, y = np.array([0.04, 0.01, 0.09]), 0.8
    x0 = np.r_[p + [3e-4, -2e-4, 1e-4], y - 0.01]
    P0 = np.diag([1e-7, 2e-7, 1e-7, 1e-4])
    z = dipole_capsule(p, ROLL, PITCH, y) + np.random.default_rng(0).normal(0, SIGMA, (36, 3))
    z[14] += [4e-6, -3e-6, 2e-6]  # inside any gate, far outside the noise
    out = {}
    for kind in ('none', 'student_t'):
        f = _one_linearization_filter(kind, max_reweights=0)
        f.initialize(x0, ROLL, PITCH, P0=P0)
        out[kind] = (f.update(z, ROLL, PITCH), f.x.copy(), f.P.copy())
    B, J = capsule_field_and_jacobian(SENSORS, x0[:3], x0[3], ROLL, PITCH, MOMENT)
    nu = z - B
    S_i = J @ P0 @ J.transpose(0, 2, 1) + SIGMA**2 * np.eye(3)
    d = np.sqrt(np.einsum('ni,ni->n', nu, np.linalg.solve(S_i, nu[:, :, None])[:, :, 0]))
    w = 1.0 / (1.0 + (d / 2.0) ** 2)
    H = stack_jacobian(J)
    S = H @ P0 @ H.T + np.diag(np.repeat(SIGMA**2 / w, 3))
    K = P0 @ H.T @ np.linalg.inv(S)
    u, x, P = out['student_t']
    np.testing.assert_allclose(x, x0 + K @ nu.reshape(-1), rtol=0, atol=1e-12)
    np.testing.assert_allclose(P, (np.eye(4) - K @ H) @ P0, rtol=1e-6, atol=1e-22)
    assert u.nis == pytest.approx(nu.reshape(-1) @ np.linalg.solve(S, nu.reshape(-1)), rel=1e-6)
    assert w[14] < 0.1 and w.max() <= 1.0
    # less information: the robust covariance is larger (PSD order), never smaller
    assert np.linalg.eigvalsh(P - out['none'][2]).min() > -1e-24


def test_reweighting_ends_at_the_weights_of_its_own_linearized_residual():
    # One linearization (max_iterations 1), re-solved with weights from its own residual: the
    # step is (within the 0.05 weight tolerance) the Kalman update with w_i = w(d_i), d_i the
    # sensor's residual nu_i - J_i dx after that step, and it moves off the first step's
    # (prior-innovation) weights toward them.
    p, y = np.array([0.04, 0.01, 0.09]), 0.8
    x0 = np.r_[p + [3e-4, -2e-4, 1e-4], y - 0.01]
    P0 = np.diag([1e-7, 2e-7, 1e-7, 1e-4])
    z = dipole_capsule(p, ROLL, PITCH, y) + np.random.default_rng(0).normal(0, SIGMA, (36, 3))
    z[14] += [4e-6, -3e-6, 2e-6]
    xs = {}
    for reweights in (0, 20):
        f = _one_linearization_filter('student_t', max_reweights=reweights)
        f.initialize(x0, ROLL, PITCH, P0=P0)
        f.update(z, ROLL, PITCH)
        xs[reweights] = f.x.copy()
    B, J = capsule_field_and_jacobian(SENSORS, x0[:3], x0[3], ROLL, PITCH, MOMENT)
    nu = z - B
    H = stack_jacobian(J)

    def kalman(w):
        S = H @ P0 @ H.T + np.diag(np.repeat(SIGMA**2 / w, 3))
        return x0 + P0 @ H.T @ np.linalg.solve(S, nu.reshape(-1))

    def weights(x):
        r = nu - (J @ (x - x0))
        return 1.0 / (1.0 + (np.linalg.norm(r, axis=1) / SIGMA / 2.0) ** 2)

    def off_fixed_point(x):
        return np.linalg.norm((kalman(weights(x)) - x)[:3])

    x = xs[20]
    w_end = weights(x)
    step = np.linalg.norm((x - x0)[:3])
    assert off_fixed_point(x) < 0.02 * step
    assert off_fixed_point(x) < 0.3 * off_fixed_point(xs[0])
    assert w_end[14] < 0.1


def _world():
    """The sensors where they really are and their offsets (T)."""
    rng = np.random.default_rng(0)
    true = SENSORS.copy()
    for i, shift in DISPLACED.items():
        v = rng.normal(size=3)
        true[i] += shift * v / np.linalg.norm(v)
    offset = np.zeros_like(SENSORS)
    for i, b in OFFSET.items():
        offset[i] = b
    return true, offset


def _track(robust, moving, harsh=True, n=200, warmup=50, seed=3):
    """The team filter (localization_node's options) given the nominal sensor positions, on
    the exact field at the true ones plus noise; (position RMS error (m), mean position NEES)
    after the warm-up. A static capsule or one drifting at 5.8 mm/s."""
    true, offset = _world() if harsh else (SENSORS, np.zeros_like(SENSORS))
    rng = np.random.default_rng(seed)
    v = (0.005, 0.003, 0.0) if moving else (0.0, 0.0, 0.0)

    def field(p, r, pi, y):
        return cuboid_capsule(p, r, pi, y, sensors=true) + offset + rng.normal(0, SIGMA, (36, 3))

    run = list(linear_run(START, v, ROLL, PITCH, YAW, 0.0, n, field=field))
    fix = CapsuleLeastSquares(SENSORS, MOMENT).solve(run[0][5], ROLL, PITCH)
    f = TeamFilter(SENSORS, MOMENT, sensor_noise=SIGMA, accel_noise=5.0, robust=robust)
    f.initialize(fix.x, ROLL, PITCH, P0=fix.covariance + np.diag([1e-8] * 3 + [1e-4]))
    err2, nees = [], []
    for k, (_, p, _, _, gyro, B) in enumerate(run[1:], start=1):
        f.predict(0.01, None, gyro)
        assert f.update(B, ROLL, PITCH).accepted
        if k >= warmup:
            e = f.x[:3] - p
            err2.append(e @ e)
            nees.append(e @ np.linalg.solve(f.P[:3, :3], e))
    return math.sqrt(np.mean(err2)), float(np.mean(nees))


@pytest.mark.parametrize('moving', [False, True], ids=['static', 'moving'])
def test_robust_weighting_on_displaced_and_offset_sensors(moving):
    # Measured (seeds fixed), none -> student_t at c = 2: static 0.81 -> 0.52 mm, mean NEES
    # 7.0 -> 2.2; moving 0.79 -> 0.51 mm, NEES 6.7 -> 2.1 (3 dof: none overconfident).
    e_none, nees_none = _track('none', moving)
    e_rob, nees_rob = _track('student_t', moving)
    assert e_rob < 0.75 * e_none, (e_rob, e_none)
    # The position NEES over the run (3 dof; the samples are correlated, so a wide band):
    # consistent with robust weights, overconfident without.
    assert 1.0 < nees_rob < 4.5 and nees_none > 4.5, (nees_rob, nees_none)


def test_robust_weighting_on_the_nominal_world_changes_little():
    # The same run with the sensors where the filter believes them: the error changes by less
    # than 0.05 mm (measured 0.254 -> 0.225 mm; mean NEES 0.77 -> 0.56, both conservative:
    # the capsule_model_error budget is larger than the cuboid's departure from a dipole).
    e_none, _ = _track('none', True, harsh=False)
    e_rob, nees_rob = _track('student_t', True, harsh=False)
    assert abs(e_rob - e_none) < 5e-5, (e_rob, e_none)
    assert nees_rob < 4.5
