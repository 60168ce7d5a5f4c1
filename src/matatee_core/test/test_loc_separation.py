import numpy as np
import pytest
from loc_helpers import ACTUATOR, EARTH, SENSORS, cuboid_capsule, cylinder_actuator

from matatee_core.localization.separation import (
    ActuatorParams,
    actuator_field,
    capsule_field,
    saturated_mask,
)
from matatee_core.rotation import frame_from_axis


def test_capsule_field_recovers_the_capsule_from_magpylib_scene():
    # Scene from magpylib: earth + finite capsule + finite actuator cylinder.
    rng = np.random.default_rng(3)
    offsets = rng.normal(0, 2e-6, SENSORS.shape)
    background = EARTH + offsets
    b_c = cuboid_capsule([0.03, -0.05, 0.12], 0.2, -0.3, 1.0)
    p_a = np.array([0.05, -0.02, 0.40])
    R_a = frame_from_axis([0.3, -0.2, -1.0])
    measured = background + b_c + cylinder_actuator(p_a, R_a)
    params = ActuatorParams.from_dimensions(**ACTUATOR)
    got = capsule_field(measured, background, p_a, R_a[:, 2], params, SENSORS)
    # Derby-Olbert vs magpylib agree to rounding: the capsule field is left.
    np.testing.assert_allclose(got, b_c, rtol=0, atol=1e-11)


def test_no_actuator_subtracts_background_only_and_axis_length_is_irrelevant():
    m = np.arange(108.0).reshape(36, 3) * 1e-6
    b = np.ones((36, 3)) * 1e-6
    np.testing.assert_array_equal(capsule_field(m, b, None, None, None, SENSORS), m - b)
    p = ActuatorParams.coerce(dict(radius=0.045, length=0.09, remanence=1.35))
    f1 = actuator_field(SENSORS, [0, 0, 0.4], [0, 0, 1], p)
    f2 = actuator_field(SENSORS, [0, 0, 0.4], [0, 0, 7.5], p)
    np.testing.assert_allclose(f1, f2, rtol=1e-14)


def test_actuator_params_coerce():
    a = ActuatorParams.coerce(dict(diameter=0.09, length=0.09, remanence=1.35))
    assert a == ActuatorParams(0.045, 0.09, 1.35)
    with pytest.raises(ValueError):
        ActuatorParams.coerce(dict(length=0.09, remanence=1.35))
    with pytest.raises(ValueError):
        ActuatorParams.coerce(dict(radius=-1, length=0.09, remanence=1.35))


def test_bad_shapes_raise():
    m = np.zeros((36, 3))
    with pytest.raises(ValueError, match='measured'):
        capsule_field(m[:35], m, None, None, None, SENSORS)
    with pytest.raises(ValueError, match='background'):
        capsule_field(m, m[:, :2], None, None, None, SENSORS)
    with pytest.raises(ValueError, match='actuator_axis'):
        actuator_field(SENSORS, [0, 0, 0.4], [0, 0, 0], ActuatorParams(0.045, 0.09, 1.35))


def test_saturated_mask():
    m = np.zeros((4, 3))
    m[1, 2] = -4.95e-3
    m[2, 0] = 4.8e-3
    m[3] = np.nan
    assert saturated_mask(m, 5e-3).tolist() == [False, True, False, True]
