"""The team filter's slow states (TeamFilter capsule_moment_std, actuator_moment_std,
background_offset_std): the field model h = (1 + s_c) B_c(x) + s_a B_a + b_0, its Jacobian,
and what it estimates on data whose magnets or background differ from the nominal ones."""

import math

import numpy as np
import pytest
from loc_helpers import MOMENT, SENSORS, cylinder_actuator, dipole_capsule
from numdiff_helpers import central_difference

from matatee_core.localization.filter_team import TeamFilter
from matatee_core.rotation import rpy_to_matrix

ROLL, PITCH, YAW = 0.3, -0.2, 0.6  # rad
P_TRUE = np.array([0.03, -0.02, 0.09])  # m, {W}
SIGMA = 3e-7  # T


def _filter(**kw):
    return TeamFilter(SENSORS, MOMENT, sensor_noise=SIGMA, **kw)


def test_jacobian_of_the_scaled_model_matches_finite_differences():
    f = _filter(capsule_moment_std=0.02, actuator_moment_std=0.02, background_offset_std=1e-6)
    assert f.n_h == 11 and f.dim == 14  # p, yaw, roll, pitch, s_c, s_a, b_0 | v
    x = np.zeros(f.dim)
    x[:3], x[3], x[4], x[5], x[6], x[7] = P_TRUE, YAW, ROLL, PITCH, 0.013, -0.021
    x[8:11] = (4e-7, -2e-7, 1e-7)
    ba = cylinder_actuator(np.array([0.05, 0.02, 0.30]), rpy_to_matrix(math.pi, 0.2, 0.0))

    def h(dx):
        return f._model(SENSORS, x + np.r_[dx, np.zeros(3)], ROLL, PITCH, ba)[0]

    B, J = f._model(SENSORS, x, ROLL, PITCH, ba)
    np.testing.assert_allclose(h(np.zeros(11)), B, rtol=0, atol=1e-18)
    num = central_difference(h, 1e-7, n=11)
    np.testing.assert_allclose(J, num, rtol=1e-5, atol=1e-12)


def _track(f, field, n=300, actuator_field=None, seed=3):
    rng = np.random.default_rng(seed)
    f.initialize(np.r_[P_TRUE + [1e-3, -1e-3, 5e-4], YAW + 0.02], ROLL, PITCH)
    for _ in range(n):
        f.predict(0.01, None, np.zeros(3))
        z = field + rng.normal(0.0, SIGMA, field.shape)
        u = f.update(z, ROLL, PITCH, actuator_field=actuator_field)
        assert u.accepted, u.reason
    return f


def test_a_capsule_moment_off_by_3_percent_is_estimated_and_removes_the_range_bias():
    field = dipole_capsule(P_TRUE, ROLL, PITCH, YAW, moment=1.03 * MOMENT)
    plain = _track(_filter(), field)
    scaled = _track(_filter(capsule_moment_std=0.02), field)
    assert scaled.capsule_moment_scale == pytest.approx(1.03, abs=2e-3)
    assert plain.capsule_moment_scale == 1.0
    err_plain = np.linalg.norm(plain.x[:3] - P_TRUE)
    err_scaled = np.linalg.norm(scaled.x[:3] - P_TRUE)
    assert err_plain > 5e-4  # a 3 % moment error moves the estimate by ~1 % of the range
    assert err_scaled < 0.2 * err_plain


def test_an_actuator_field_subtracted_2_percent_short_is_estimated():
    # The filter is given the capsule field plus 2 % of the actuator's (an actuator whose
    # moment is 2 % above the model's), and the modelled actuator field.
    ba = cylinder_actuator(np.array([0.05, 0.02, 0.25]), rpy_to_matrix(math.pi, 0.0, 0.0))
    field = dipole_capsule(P_TRUE, ROLL, PITCH, YAW) + 0.02 * ba
    opts = dict(actuator_model_error=0.01)
    plain = _track(_filter(**opts), field, actuator_field=ba)
    scaled = _track(_filter(actuator_moment_std=0.03, **opts), field, actuator_field=ba)
    assert scaled.actuator_moment_scale == pytest.approx(1.02, abs=1e-3)
    err_plain = np.linalg.norm(plain.x[:3] - P_TRUE)
    err_scaled = np.linalg.norm(scaled.x[:3] - P_TRUE)
    assert err_scaled < 0.2 * err_plain


def test_a_uniform_background_offset_is_estimated():
    # 0.4 uT left at every sensor by a background taken before the room's field drifted.
    offset = np.array([3e-7, -2e-7, 1.5e-7])
    field = dipole_capsule(P_TRUE, ROLL, PITCH, YAW) + offset
    plain = _track(_filter(), field)
    with_bg = _track(_filter(background_offset_std=1e-6), field)
    np.testing.assert_allclose(with_bg.background_offset, offset, rtol=0, atol=5e-8)
    np.testing.assert_array_equal(plain.background_offset, np.zeros(3))
    err_plain = np.linalg.norm(plain.x[:3] - P_TRUE)
    err_bg = np.linalg.norm(with_bg.x[:3] - P_TRUE)
    assert err_bg < 0.3 * err_plain


def test_the_scale_is_kept_across_initialize_with_the_prior_spread():
    field = dipole_capsule(P_TRUE, ROLL, PITCH, YAW, moment=0.98 * MOMENT)
    f = _track(_filter(capsule_moment_std=0.02), field)
    s = f.capsule_moment_scale
    assert s == pytest.approx(0.98, abs=3e-3)
    f.initialize(np.r_[P_TRUE, YAW], ROLL, PITCH)
    assert f.capsule_moment_scale == s
    assert f.P[6, 6] == pytest.approx(0.02**2)


def test_an_unobserved_scale_stays_bounded_by_its_stationary_spread():
    # No actuator field: s_a is not observed; the Gauss-Markov model keeps its variance at the
    # prior's instead of growing without bound.
    f = _filter(actuator_moment_std=0.02, moment_time_constant=1.0)
    f.initialize(np.r_[P_TRUE, YAW], ROLL, PITCH)
    for _ in range(500):
        f.predict(0.01, None, np.zeros(3))
    assert f.P[6, 6] == pytest.approx(0.02**2, rel=1e-9)


@pytest.mark.parametrize(
    'kw, match',
    [
        (dict(capsule_moment_std=-0.1), 'capsule_moment_std'),
        (dict(actuator_moment_std=math.nan), 'actuator_moment_std'),
        (dict(moment_time_constant=0.0), 'moment_time_constant'),
        (dict(background_offset_std=-1e-7), 'background_offset_std'),
        (dict(background_time_constant=-1.0), 'background_time_constant'),
    ],
)
def test_bad_moment_options_are_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        _filter(**kw)
