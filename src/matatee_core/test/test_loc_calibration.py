import numpy as np
import pytest
from loc_helpers import ACTUATOR, EARTH, SENSORS, cylinder_actuator
from scipy.spatial.transform import Rotation

from matatee_core.calibration.array_affine import ArrayCalibration, fit_array_calibration
from matatee_core.localization.separation import ActuatorParams, actuator_field
from matatee_core.rotation import frame_from_axis


def _sweep(seed=0, noise=3e-7):
    """Actuator through a grid of poses; truth A_i, c_i drawn at random."""
    rng = np.random.default_rng(seed)
    N = SENSORS.shape[0]
    mis = Rotation.from_rotvec(rng.normal(0, np.radians(0.5), (N, 3))).as_matrix()
    A = (1.0 + rng.normal(0, 0.005, (N, 3)))[:, :, None] * mis.transpose(0, 2, 1)
    o = rng.normal(0, 2e-6, (N, 3))
    params = ActuatorParams.from_dimensions(**ACTUATOR)
    meas, model = [], []
    for x in (-0.2, 0.0, 0.2):
        for y in (-0.2, 0.0, 0.2):
            for z in (0.25, 0.40):
                for ax in ([0, 0, -1.0], [0.5, 0, -0.866], [0, -0.5, -0.866]):
                    R = frame_from_axis(ax)
                    p = np.array([x, y, z])
                    B = cylinder_actuator(p, R) + EARTH  # magpylib truth
                    bm = actuator_field(SENSORS, p, R[:, 2], params)
                    for _ in range(4):  # 4 samples per pose
                        meas.append(
                            np.einsum('nij,nj->ni', A, B) + o + rng.normal(0, noise, B.shape)
                        )
                        model.append(bm)
    return np.array(meas), np.array(model), A, np.einsum('nij,j->ni', A, EARTH) + o


def test_fit_recovers_gain_and_offset_and_correct_inverts_them():
    meas, model, A, c = _sweep()
    cal = fit_array_calibration(meas, model)
    assert cal.valid.all()
    np.testing.assert_allclose(cal.gain, A, atol=4e-4)  # noise-limited at far sensors
    np.testing.assert_allclose(cal.offset, c, atol=2e-7)
    assert np.nanmax(cal.residual_rms) < 4e-7  # down to the noise
    # A reading of an unseen field is mapped back to that field.
    rng = np.random.default_rng(9)
    B = rng.normal(0, 1e-3, SENSORS.shape)
    reading = np.einsum('nij,nj->ni', A, B) + c
    np.testing.assert_allclose(cal.correct(reading), B, atol=1.5e-6)
    # with a given background instead of the fitted offset
    np.testing.assert_allclose(cal.correct(reading + 1e-6, background=c + 1e-6), B, atol=1.5e-6)
    # and without calibration the same reading is off by the gain errors (~1e-5 T)
    assert np.abs((reading - c) - B).max() > 5e-6


def test_flagged_samples_skipped_and_unexcited_sensor_invalid():
    meas, model, A, c = _sweep(seed=1)
    K = meas.shape[0]
    status = np.zeros((K, 36), int)
    status[::3, 4] = 1
    meas[::3, 4] = 4.9e-3  # clipped garbage, flagged
    model[:, 7] = model[0, 7]  # sensor 7 sees one field only
    cal = fit_array_calibration(meas, model, status)
    assert cal.samples[4] == K - len(range(0, K, 3))
    np.testing.assert_allclose(cal.gain[4], A[4], atol=5e-4)
    assert not cal.valid[7] and np.array_equal(cal.gain[7], np.eye(3))


def test_save_load_and_bad_inputs(tmp_path):
    meas, model, A, c = _sweep(seed=2)
    cal = fit_array_calibration(meas, model)
    cal.save(tmp_path / 'cal.npz')
    back = ArrayCalibration.load(tmp_path / 'cal.npz', n_sensors=36)
    np.testing.assert_array_equal(back.gain, cal.gain)
    with pytest.raises(ValueError, match='36 sensors'):
        ArrayCalibration.load(tmp_path / 'cal.npz', n_sensors=35)
    with pytest.raises(ValueError, match='shape'):
        fit_array_calibration(meas[:, :5], model)
    with pytest.raises(ValueError, match='measured'):
        cal.correct(np.zeros((5, 3)))
