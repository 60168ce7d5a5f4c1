"""calib_capsule: capsule moment and axis tilt from known probe poses."""

import math

import numpy as np
import pytest
from calib_helpers import EARTH, SENSORS

from matatee_core.calibration import capsule as cc
from matatee_core.calibration.fit import CalibrationError
from matatee_core.magnetics.field_dipole import dipole_field
from matatee_core.magnetics.magnets import cuboid_volume, moment_from_remanence
from matatee_core.rotation import rot_x, rot_y, rpy_to_matrix
from matatee_core.sim.magnets import cuboid_field_exact
from matatee_core.sim.paths import spiral_points

DIMS = (0.020, 0.015, 0.011)
M0 = moment_from_remanence(1.45, cuboid_volume(DIMS))
TX, TY = math.radians(0.7), math.radians(-0.4)
SPIRAL = spiral_points((0.0, 0.0), 0.03, 0.22, 0.05, 0.20, 2.0)[::12]


def dipole_readings(P, R_mag, moment):
    return np.array([dipole_field(SENSORS, p, moment * R_mag[:, 2]) for p in P]) + EARTH


def data_for(P, R_probe, F, min_distance=0.0, noise=3e-7):
    K = len(P)
    mask = np.linalg.norm(SENSORS[None] - P[:, None], axis=2) >= min_distance
    return cc.CapsuleData(
        SENSORS, P, np.repeat(R_probe[None], K, 0), F, mask, np.full((K, 36), noise), 'test'
    )


def test_noise_free_dipole_data_recover_moment_and_tilt():
    R_probe = rpy_to_matrix(0.1, -0.05, 0.3)
    R_mag = R_probe @ rot_y(TY) @ rot_x(TX)
    m_true = 1.013 * M0
    fit = cc.fit_capsule(data_for(SPIRAL, R_probe, dipole_readings(SPIRAL, R_mag, m_true)), M0)
    assert fit.rank == 3 and fit.not_determined == ()
    assert abs(fit.moment - m_true) <= 1e-6 * m_true
    assert abs(fit.axis_tilt[0] - TX) <= 1e-6 * math.radians(1)
    assert abs(fit.axis_tilt[1] - TY) <= 1e-6 * math.radians(1)
    assert np.nanmax(fit.residual_after) < 1e-4 * np.nanmax(fit.residual_before)


def test_exact_cuboid_with_distant_pairs_is_close():
    # The dipole model misses the cuboid's multipoles; at >= 0.12 m they are small.
    R_probe = rpy_to_matrix(0.0, 0.0, 0.3)
    R_mag = R_probe @ rot_y(TY) @ rot_x(TX)
    Br = 1.45 * 1.015
    F = np.array([cuboid_field_exact(SENSORS, p, R_mag, DIMS, Br) for p in SPIRAL]) + EARTH
    fit = cc.fit_capsule(data_for(SPIRAL, R_probe, F, min_distance=0.12), M0)
    m_true = moment_from_remanence(Br, cuboid_volume(DIMS))
    assert abs(fit.moment / m_true - 1) < 3e-3
    assert abs(fit.axis_tilt[0] - TX) < math.radians(0.05)
    assert abs(fit.axis_tilt[1] - TY) < math.radians(0.05)


def test_static_capsule_determines_nothing():
    # With the background free per sensor, one pose carries no information.
    P = np.repeat(SPIRAL[40:41], 30, axis=0)
    R = np.eye(3)
    fit = cc.fit_capsule(data_for(P, R, dipole_readings(P, R, M0)), M0)
    assert set(fit.not_determined) == set(cc.CAPSULE_NAMES)
    assert fit.moment is None and fit.axis_tilt == (None, None)
    assert fit.values() == (M0, (0.0, 0.0))


def test_imu_frame_absorbs_the_imu_tilt():
    # Magnet along the probe's z; the IMU reports roll 0.3 deg too much: the axis
    # relative to the IMU frame is then Rx(-0.3 deg) z.
    t = np.arange(len(SPIRAL)) * 0.1
    R_probe = rpy_to_matrix(0.0, 0.0, 0.2)
    F = dipole_readings(SPIRAL, R_probe, M0)
    status = np.zeros((len(t), 36), int)

    def data(**frame):
        return cc.capsule_data_from_series(
            t,
            F,
            status,
            t,
            SPIRAL,
            np.repeat(R_probe[None], len(t), 0),
            SENSORS,
            noise_std=3e-7,
            sample_interval=0.0,
            min_distance=0.0,
            **frame,
        )

    imu = data(t_imu=t, roll=np.full(len(t), math.radians(0.3)), pitch=np.zeros(len(t)))
    fit = cc.fit_capsule(imu, M0)
    assert abs(fit.axis_tilt[0] + math.radians(0.3)) < 1e-9
    assert abs(fit.axis_tilt[1]) < 1e-9 and abs(fit.moment / M0 - 1) < 1e-9
    assert abs(cc.fit_capsule(data(frame='pose'), M0).axis_tilt[0]) < 1e-9


def test_errors():
    with pytest.raises(CalibrationError, match='only 5 probe poses'):
        P = SPIRAL[:5]
        cc.fit_capsule(data_for(P, np.eye(3), dipole_readings(P, np.eye(3), M0)), M0)
    with pytest.raises(CalibrationError, match='needs IMU samples'):
        t = np.arange(10.0)
        cc.capsule_data_from_series(
            t,
            np.zeros((10, 36, 3)),
            np.zeros((10, 36)),
            t,
            SPIRAL[:10],
            np.tile(np.eye(3), (10, 1, 1)),
            SENSORS,
            noise_std=3e-7,
        )
    with pytest.raises(ValueError, match="unknown capsule parameter 'Br'"):
        cc.fit_capsule(
            data_for(SPIRAL, np.eye(3), dipole_readings(SPIRAL, np.eye(3), M0)), M0, fit='Br'
        )
