"""calibration/placement: sensor position offsets in the sweep fit. The basis excludes exactly
the array's rigid motions; the field's Jacobian against central finite differences; a sweep
read by sensors that sit off the published geometry (magpylib's cylinder at the true
positions) is fitted to its noise with the offsets recovered within their sigmas, and the
rigid part (a whole-array shift) goes into the base; a bad option is refused by name."""

import math

import calib_helpers as ch
import numpy as np
import pytest

from matatee_core.arm.ur5_kinematics import ur5_fk
from matatee_core.calibration import arm_accuracy as aa
from matatee_core.calibration import fit as cf
from matatee_core.calibration import model as cm
from matatee_core.calibration import placement as pl
from matatee_core.sim.magnets import cylinder_field_exact

RADIUS, LENGTH = 0.045, 0.090
SD = 3e-7 / 10.0  # T, standard error of a dwell mean (100 samples)
STD = 0.15e-3  # m, placement prior


def _sweep(seed, q, offsets):
    """(true params, SweepData): the readings of sensors at SENSORS + offsets (N, 3)."""
    rng = np.random.default_rng(seed)
    P = ch.true_params(rng)
    true_pos = ch.SENSORS + offsets
    b = []
    for T in ch.true_magnet_transforms(q, P):
        B = cylinder_field_exact(true_pos, T[:3, 3], T[:3, :3], 2 * RADIUS, LENGTH, P.remanence)
        b.append(np.einsum('nij,nj->ni', P.sensor_gain, B + ch.EARTH) + P.sensor_offset)
    b = np.array(b) + rng.normal(0.0, SD, (len(q), 36, 3))
    mask = np.all(np.abs(b) < 4.9e-3, axis=2)
    data = cf.SweepData(ch.SENSORS, ur5_fk(q), b, mask, np.full(b.shape[:2], SD), RADIUS, LENGTH)
    return P, data


def _nominal():
    return cm.nominal_params(36, ch.BR, ch.T_NOMINAL, ch.GEOM.flange_to_magnet)


def _per_sensor(offsets):
    """offsets less their rigid part (what the fit can see)."""
    Z = pl.placement_basis(ch.SENSORS)
    return (Z @ (Z.T @ offsets.ravel())).reshape(-1, 3)


@pytest.fixture(scope='module')
def placed():
    rng = np.random.default_rng(40)
    offsets = rng.normal(0.0, STD, (36, 3))
    q = ch.sweep_joints(zs=(0.30,))
    P, data = _sweep(41, q, offsets)
    fit = cf.fit_sweep(
        data, _nominal(), arm_position_std=0.0, arm_rotation_std=0.0, sensor_position_std=STD
    )
    return P, offsets, data, fit


def test_basis_is_the_complement_of_the_rigid_motions():
    M = pl.rigid_modes(ch.SENSORS)
    Z = pl.placement_basis(ch.SENSORS)
    assert Z.shape == (108, 102)
    np.testing.assert_allclose(Z.T @ Z, np.eye(102), atol=1e-12)
    np.testing.assert_allclose(Z.T @ M, 0.0, atol=1e-12)
    # a small rigid motion of the array, written independently: no placement coordinates
    w, t = np.radians([0.1, -0.05, 0.2]), np.array([3e-4, -2e-4, 1e-4])
    c = ch.SENSORS.mean(axis=0)
    moved = np.cross(w, ch.SENSORS - c) + t
    assert np.abs(Z.T @ moved.ravel()).max() < 1e-15
    with pytest.raises(ValueError, match='not all on one line'):
        pl.placement_basis([[0, 0, 0], [1, 0, 0], [2, 0, 0]])


def test_field_jacobian_matches_finite_differences():
    rng = np.random.default_rng(5)
    P = ch.true_params(rng)
    q = ch.sweep_joints(xs=(0.1,), ys=(-0.1,), zs=(0.3,), directions=((1, 0),))
    K = len(q)
    place = pl.SensorPlacement.for_sensors(STD, ch.SENSORS)
    c0 = rng.normal(0.0, 1e-4, place.n_params)
    e = np.zeros((K, 6))

    def field(c):
        d = cf.SweepData(
            ch.SENSORS + place.offsets(c), ur5_fk(q), np.zeros((K, 36, 3)),
            np.ones((K, 36), bool), np.ones((K, 36)), RADIUS, LENGTH,
        )  # fmt: skip
        return d

    _, _, Je = aa.field_and_jacobians(field(c0), P, ch.T_NOMINAL[:3, :3], e)
    Jc = place.jacobian(Je[..., :3])
    for m in rng.choice(place.n_params, 6, replace=False):
        dc = np.zeros_like(c0)
        dc[m] = 1e-8
        fd = (
            aa.field_with_pose_error(field(c0 + dc), P, e)
            - aa.field_with_pose_error(field(c0 - dc), P, e)
        ) / 2e-8
        assert np.abs(Jc[..., m] - fd).max() <= 1e-5 * np.abs(fd).max(), m


def test_offsets_are_fitted_to_the_noise(placed):
    P, offsets, data, fit = placed
    assert 0.8 < fit.chi2 / fit.dof < 1.2
    ok = np.isfinite(fit.residual_after)
    assert np.all(fit.residual_after[ok] < 1.5 * fit.noise[ok])
    fitted = np.array([s == 'fitted' for s in fit.placement_status])
    assert fitted.sum() >= 30  # on the 45-pose layer nearly every sensor is determined
    err = (fit.sensor_position_offset - _per_sensor(offsets))[fitted]
    z = err / fit.sensor_position_std[fitted]
    assert np.sqrt(np.mean(z**2)) < 1.5 and np.abs(z).max() < 4.5
    assert np.sqrt(np.mean(err**2)) < 0.3 * STD


def test_without_the_placement_model_the_fit_rejects_itself(placed):
    _, _, data, _ = placed
    fit = cf.fit_sweep(
        data, _nominal(), arm_position_std=0.0, arm_rotation_std=0.0, sensor_position_std=0.0
    )
    assert fit.placement is None and set(fit.placement_status) == {'held'}
    assert fit.chi2 / fit.dof > 100


def test_a_whole_array_shift_goes_into_the_base():
    t = np.array([4e-4, -3e-4, 2e-4])
    q = ch.sweep_joints(zs=(0.30,), xs=(-0.2, 0.2), ys=(-0.2, 0.2))
    P, data = _sweep(42, q, np.tile(t, (36, 1)))
    fit = cf.fit_sweep(
        data, _nominal(), arm_position_std=0.0, arm_rotation_std=0.0, sensor_position_std=STD
    )
    # no offset beyond its noise, and the base moved the other way (within its sigmas)
    assert np.abs(fit.sensor_position_offset / fit.sensor_position_std).max() < 4.5
    std = np.array([fit.estimates[f'base.{a}'].std for a in 'xyz'])
    assert np.all(np.abs(fit.params.base_position - (P.base_position - t)) < 4 * std)
    assert np.all(4 * std < 0.2 * np.abs(t))


def test_bad_placement_std_is_refused(placed):
    _, _, data, _ = placed
    with pytest.raises(ValueError, match='sensor position std'):
        cf.fit_sweep(data, _nominal(), sensor_position_std=-1e-4)
    with pytest.raises(ValueError, match='sensor position std'):
        cf.fit_sweep(data, _nominal(), sensor_position_std=math.inf)


def test_offsets_are_written_to_the_file_and_read_back(placed, tmp_path):
    from matatee_core.calibration import file as calib_file
    from matatee_core.calibration import placement_file as pf
    from matatee_core.config import ConfigError, default_config_dir, load_rig

    _, _, data, fit = placed
    rig = load_rig(default_config_dir() / 'rig.yaml')
    cal0 = calib_file.load_calibration(default_config_dir() / 'calibration.yaml', rig)
    assert cal0.sensor_position_offset is None  # files without the section: the geometry
    np.testing.assert_array_equal(pf.sensor_positions(cal0, ch.SENSORS), ch.SENSORS)
    new = calib_file.from_sweep_fit(cal0, fit, source_bag='sweep')
    path = calib_file.save_calibration(new, tmp_path / 'cal.yaml')
    back = calib_file.load_calibration(path, rig)
    np.testing.assert_allclose(back.sensor_position_offset, fit.sensor_position_offset, rtol=1e-15)
    np.testing.assert_allclose(
        back.std['sensor_positions.offset'], fit.sensor_position_std, rtol=1e-15
    )
    assert back.determined['sensor_positions.offset'] == tuple(
        s == 'fitted' for s in fit.placement_status
    )
    np.testing.assert_allclose(
        pf.sensor_positions(back, ch.SENSORS), ch.SENSORS + fit.sensor_position_offset
    )
    assert 'array-rigid placement' in back.fit['sweep']['placement_held']
    assert any('array-rigid' in t for t in back.fit['sweep']['cannot_determine'])
    with pytest.raises(ValueError, match='sensor_positions has 36 sensors, the geometry 35'):
        pf.sensor_positions(back, ch.SENSORS[:35])
    import yaml

    raw = yaml.safe_load(path.read_text())
    raw['sensor_positions']['entries'][0]['offset'] = [0.01, 0.0, 0.0]
    with pytest.raises(ConfigError, match=r'entries\[0\]\.offset: above 0.005 m'):
        calib_file.calibration_from_dict(raw, 'f')
    raw['sensor_positions']['entries'][0].update(offset=[0.0, 0.0, 0.0], id='other')
    with pytest.raises(ConfigError, match='ids differ from the sensors section'):
        calib_file.calibration_from_dict(raw, 'f')
