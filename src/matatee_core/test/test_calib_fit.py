"""calib_fit: recovery of the true parameters from sweeps generated with
magpylib and an explicit pose chain; identifiability; error handling."""

import math

import numpy as np
import pytest
from calib_helpers import (
    BR,
    EARTH,
    GEOM,
    SENSORS,
    T_NOMINAL,
    readings,
    sweep_joints,
    true_magnet_transforms,
    true_params,
)

from matatee_core.arm.actuator_arm import DEFAULT_Q_HOME, joints_for_magnet
from matatee_core.calibration import fit as cf
from matatee_core.calibration import model as cm

RADIUS, LENGTH = 0.045, 0.090
NOISE = 3e-7


def nominal():
    return cm.nominal_params(36, BR, T_NOMINAL, GEOM.flange_to_magnet)


def make_data(q, P, noise=0.0, rng=None, n_avg=100, source='test sweep'):
    TBF, b = readings(q, P)
    sigma = np.full(b.shape[:2], NOISE / math.sqrt(n_avg))
    if noise:
        b = b + rng.normal(0.0, noise / math.sqrt(n_avg), b.shape)
    mask = np.all(np.abs(b) < 4.9e-3, axis=2)  # saturated near the magnet
    return cf.SweepData(SENSORS, TBF, b, mask, sigma, RADIUS, LENGTH, source)


def rel_err(fit_val, true_val, name):
    scale = cf.PRIOR_SCALE[name] * (abs(true_val) if name == 'actuator.remanence' else 1.0)
    return abs(fit_val - true_val) / max(abs(true_val), scale)


@pytest.fixture(scope='module')
def full_sweep():
    rng = np.random.default_rng(11)
    P = true_params(rng)
    q = sweep_joints(zs=(0.30, 0.42))
    return P, q, make_data(q, P)


def test_noise_free_sweep_recovers_every_parameter(full_sweep):
    P, _, data = full_sweep
    fit = cf.fit_sweep(data, nominal())
    assert fit.success and fit.not_determined == ()
    th_true = cm.global_vector(P, T_NOMINAL[:3, :3])
    th_fit = cm.global_vector(fit.params, T_NOMINAL[:3, :3])
    for j, name in enumerate(cm.GLOBAL_NAMES):
        assert fit.estimates[name].determined
        assert rel_err(th_fit[j], th_true[j], name) <= 1e-6, name
    # The truth's gains have mean diagonal 1 (the array-scale gauge), so Br is absolute.
    assert fit.estimates['actuator.remanence'].status == 'gauge'
    assert np.abs(fit.params.sensor_gain - P.sensor_gain).max() <= 1e-6
    o_eff = np.einsum('nij,j->ni', P.sensor_gain, EARTH) + P.sensor_offset
    assert np.abs(fit.params.sensor_offset - o_eff).max() <= 1e-6 * np.abs(o_eff).max()
    assert fit.rank_requested == fit.n_requested - 1  # the gauge direction
    assert np.nanmax(fit.residual_after) < 1e-3 * np.nanmin(fit.residual_before)


def test_noisy_sweep_uncertainties_are_consistent(full_sweep):
    P, q, _ = full_sweep
    rng = np.random.default_rng(12)
    data = make_data(q, P, noise=NOISE, rng=rng)
    fit = cf.fit_sweep(data, nominal())
    assert 0.7 < fit.chi2 / fit.dof < 1.3
    th_true = cm.global_vector(P, T_NOMINAL[:3, :3])
    th_fit = cm.global_vector(fit.params, T_NOMINAL[:3, :3])
    z = [(th_fit[j] - th_true[j]) / fit.estimates[n].std for j, n in enumerate(cm.GLOBAL_NAMES)]
    assert np.all(np.abs(z) < 5.0), dict(zip(cm.GLOBAL_NAMES, np.round(z, 2)))
    zg = (fit.params.sensor_gain - P.sensor_gain) / fit.gain_std
    assert np.abs(zg).max() < 6.0 and 0.6 < np.std(zg) < 1.4
    # residual after calibration at the noise of the dwell means
    ok = np.isfinite(fit.residual_after)
    assert np.all(fit.residual_after[ok] < 1.5 * fit.noise[ok])
    assert np.all(fit.residual_before[ok] > 10 * fit.noise[ok])


def test_constant_orientation_sweep_cannot_separate_flange_and_base_height():
    # Axis always down and joint 6 fixed: the offset along tool z moves the magnet
    # exactly like the base's z. Neither is determined; the rest still is. (The reported
    # poses taken as exact: with the arm's pose errors free, the flange's lateral offset is
    # determined only through their prior and is not determined either.)
    rng = np.random.default_rng(13)
    P = true_params(rng)
    q, qc = [], np.array(DEFAULT_Q_HOME)
    for z in (0.30, 0.42):
        for x in (-0.2, 0.0, 0.2):
            for y in (-0.2, 0.0, 0.2):
                qc = joints_for_magnet(np.array([x, y, z]), np.array([0.0, 0.0, -1.0]), qc, GEOM)
                q.append(qc)
    data = make_data(np.array(q), P)
    fit = cf.fit_sweep(data, nominal(), arm_position_std=0.0, arm_rotation_std=0.0)
    assert set(fit.not_determined) == {'actuator.offset_z', 'base.z'}
    for name in fit.not_determined:
        assert fit.estimates[name].value is None and fit.estimates[name].std is None
    assert {'actuator.offset_z', 'base.z'} == set(fit.null_directions[0])
    # the combination is kept: the calibration still reproduces the sweep
    assert np.nanmax(fit.residual_after) < 1e-3 * np.nanmin(fit.residual_before)
    th_true = cm.global_vector(P, T_NOMINAL[:3, :3])
    th_fit = cm.global_vector(fit.params, T_NOMINAL[:3, :3])
    for j in (1, 2, 3, 4, 9, 10, 11):
        assert rel_err(th_fit[j], th_true[j], cm.GLOBAL_NAMES[j]) <= 1e-6, cm.GLOBAL_NAMES[j]
    # base x, y, z absorb the held offset along tool z: the magnet poses are right.
    p_fit, u_fit = cm.magnet_poses(data.flange_poses, fit.params)
    p_true, u_true = cm.magnet_poses(data.flange_poses, P)
    assert np.abs(p_fit - p_true).max() <= 1e-9 and np.abs(u_fit - u_true).max() <= 1e-9


def test_without_gauge_remanence_is_not_determined_with_the_gains(full_sweep):
    _, _, data = full_sweep
    fit = cf.fit_sweep(data, nominal(), gauge=None)
    assert 'actuator.remanence' in fit.not_determined
    assert fit.estimates['actuator.remanence'].value is None
    assert fit.params.remanence == BR  # kept at the start
    assert all(s == 'fitted' for s in fit.gain_status)


def test_remanence_is_absolute_when_the_gains_are_not_fitted():
    rng = np.random.default_rng(14)
    P = true_params(rng)
    P = P.replace(sensor_gain=np.tile(np.eye(3), (36, 1, 1)))
    data = make_data(sweep_joints(zs=(0.35,)), P)
    fit = cf.fit_sweep(data, nominal(), fit='actuator,base')
    assert fit.estimates['actuator.remanence'].status == 'fitted'
    assert abs(fit.params.remanence - P.remanence) <= 1e-6 * P.remanence
    assert all(s == 'held' for s in fit.gain_status)


def test_sensor_seen_in_too_few_poses_is_reported():
    rng = np.random.default_rng(15)
    P = true_params(rng)
    data = make_data(sweep_joints(zs=(0.35,)), P)
    mask = data.mask.copy()
    mask[3:, 5] = False  # sensor 5: three poses only
    data = cf.SweepData(
        data.sensors, data.flange_poses, data.field, mask, data.sigma, RADIUS, LENGTH, 'few'
    )
    fit = cf.fit_sweep(data, nominal())
    assert fit.gain_status[5] == 'not_determined'
    assert 'sensor[5].gain' in fit.not_determined
    assert np.array_equal(fit.params.sensor_gain[5] / fit.params.sensor_gain[5][0, 0], np.eye(3))
    assert sum(s == 'fitted' for s in fit.gain_status) == 35


def test_too_short_sweep_is_a_clear_error():
    rng = np.random.default_rng(16)
    data = make_data(
        sweep_joints(xs=(0.0,), ys=(0.0,), zs=(0.35,), directions=((1, 0),)), true_params(rng)
    )
    with pytest.raises(cf.CalibrationError, match=r'only 2 stationary actuator poses'):
        cf.fit_sweep(data, nominal())


def test_all_saturated_is_a_clear_error():
    rng = np.random.default_rng(17)
    data = make_data(sweep_joints(zs=(0.35,)), true_params(rng))
    data = cf.SweepData(
        data.sensors,
        data.flange_poses,
        data.field,
        np.zeros_like(data.mask),
        data.sigma,
        RADIUS,
        LENGTH,
        'sat',
    )
    with pytest.raises(cf.CalibrationError, match='no sensor has a usable reading'):
        cf.fit_sweep(data, nominal())


def test_parse_fit():
    assert cf.parse_fit('actuator') == (list(range(6)), False)
    assert cf.parse_fit(['base', 'sensors']) == (list(range(6, 12)), True)
    assert cf.parse_fit('actuator.remanence,base.z') == ([0, 8], False)
    with pytest.raises(ValueError, match="'actuatr'"):
        cf.parse_fit('actuatr')
    with pytest.raises(ValueError, match='nothing to fit'):
        cf.parse_fit(' , ')


def test_sweep_from_series_averages_dwells_and_recovers_flange_poses():
    rng = np.random.default_rng(18)
    P = true_params(rng)
    q = sweep_joints(xs=(0.0, 0.2), ys=(0.0,), zs=(0.35,), directions=((1, 0),))
    T_true = true_magnet_transforms(q, P)
    TBF, b = readings(q, P)
    K = len(q)
    # Reported poses: the nominal chain (what a driver with the nominal calibration says).
    Pn = nominal()
    p_rep, _ = cm.magnet_poses(TBF, Pn)
    R_rep = (
        np.einsum('ij,kjl->kil', Pn.base_rotation, TBF[:, :3, :3])
        @ cm.flange_to_magnet_transform(Pn)[:3, :3]
    )
    # 2 s dwell per pose, 1 s of motion between (poses interpolated, readings garbage)
    t_pose, pp, RR, F, st = [], [], [], [], []
    t = 0.0
    for k in range(K):
        for _ in range(250):  # 125 Hz for 2 s
            t_pose.append(t)
            pp.append(p_rep[k])
            RR.append(R_rep[k])
            t += 0.008
        for j in range(125):  # moving
            t_pose.append(t)
            pp.append(p_rep[k] + (j + 1) * 1e-4)
            RR.append(R_rep[k])
            t += 0.008
    t_pose = np.array(t_pose)
    ta = np.arange(0.0, t, 0.01)
    for tt in ta:
        k = min(int(tt // 3.0), K - 1)
        moving = (tt % 3.0) > 2.0
        F.append(b[k] + (1e-4 if moving else 0.0) + rng.normal(0, NOISE, (36, 3)))
        st.append(np.zeros(36, int))
    F, st = np.array(F), np.array(st)
    st[:, 4] = 1  # sensor 4 saturated throughout
    data = cf.sweep_from_series(
        ta,
        F,
        st,
        t_pose,
        np.array(pp),
        np.array(RR),
        SENSORS,
        Pn.base_transform,
        cm.flange_to_magnet_transform(Pn),
        RADIUS,
        LENGTH,
        noise_std=NOISE,
        settle=0.2,
    )
    assert data.n_poses == K
    assert np.abs(data.flange_poses - TBF).max() <= 1e-12
    assert not data.mask[:, 4].any() and data.mask[:, 0].all()
    n = np.round((NOISE / data.sigma[0, 0]) ** 2)
    assert 170 <= n <= 182  # 1.8 s of 100 Hz samples
    assert np.abs(data.field[:, 0] - b[:, 0]).max() < 5 * NOISE / math.sqrt(n)
    assert np.allclose(T_true[:, :3, 3], cm.magnet_poses(data.flange_poses, P)[0], atol=1e-12)


def test_find_dwells():
    t = np.arange(0, 10, 0.01)
    p = np.zeros((t.size, 3))
    p[t > 4, 0] = 0.1 * (t[t > 4] - 4)  # moving after 4 s
    p[t > 6, 0] = 0.2  # still again after 6 s
    R = np.tile(np.eye(3), (t.size, 1, 1))
    d = cf.find_dwells(t, p, R, min_duration=0.5)
    assert len(d) == 2
    assert d[0][0] == 0.0 and abs(d[0][1] - 4.0) < 0.02
    assert abs(d[1][0] - 6.0) < 0.02 and abs(d[1][1] - 9.99) < 1e-9


def test_gauge_is_dropped_when_no_gain_can_be_fitted():
    # Every sensor sees only three poses: no gain matrix is determined, so the
    # sensors' own scale fixes Br (no gauge needed) and Br is fitted absolutely.
    rng = np.random.default_rng(19)
    P = true_params(rng).replace(sensor_gain=np.tile(np.eye(3), (36, 1, 1)))
    data = make_data(sweep_joints(zs=(0.35,)), P)
    mask = np.zeros_like(data.mask)
    for i in range(36):
        mask[rng.choice(np.flatnonzero(data.mask[:, i]), 3, replace=False), i] = True
    data = cf.SweepData(
        data.sensors, data.flange_poses, data.field, mask, data.sigma, RADIUS, LENGTH, 'three each'
    )
    fit = cf.fit_sweep(data, nominal())
    assert all(s == 'not_determined' for s in fit.gain_status)
    assert fit.gauge == '' and fit.estimates['actuator.remanence'].status == 'fitted'
    assert abs(fit.params.remanence - P.remanence) <= 1e-6 * P.remanence


def test_recommended_sweep_poses_reach_each_grid_position_with_each_axis():
    from matatee_core.arm.actuator_arm import magnet_pose_from_joints
    from matatee_core.calibration import sweep as calib_sweep

    q = calib_sweep.sweep_joints(
        xs=(-0.2, 0.2), ys=(0.0,), zs=(0.36,), directions=((1, 0), (0, -1))
    )
    axes = calib_sweep.sweep_axes(30.0, ((1, 0), (0, -1)))
    assert q.shape == (2 * 3, 6)
    np.testing.assert_allclose(axes[1], [0.5, 0.0, -math.sqrt(3) / 2], atol=1e-12)
    for k, (x, a) in enumerate((x, a) for x in (-0.2, 0.2) for a in axes):
        p, R = magnet_pose_from_joints(q[k], GEOM)
        np.testing.assert_allclose(p, [x, 0.0, 0.36], atol=1e-9)
        np.testing.assert_allclose(R[:, 2], a, atol=1e-9)
    np.testing.assert_allclose(q[:3, 5], [0.0, math.pi / 2, -math.pi / 2])  # joint 6 cycles


def test_dwell_pose_is_the_settled_one_not_the_first_sample_of_the_run():
    """An arm that settles within pos_tol after the still run begins: the dwell's pose must be
    the one of the averaged window (the bug: the run's first sample, up to 20 um off, ~1 uT
    next to the magnet)."""
    R = np.eye(3)
    R[:, 2] = [0.0, 0.0, -1.0]
    R[:, 1] = [0.0, -1.0, 0.0]
    final = np.array([0.0, 0.0, 0.30])
    t_pose = np.arange(0.0, 2.0, 0.01)
    creep = np.clip(1.0 - t_pose / 0.15, 0.0, 1.0)[:, None] * np.array([1.5e-5, 0.0, 0.0])
    p_a = final + creep  # 15 um off at the start, still after 0.15 s
    R_a = np.repeat(R[None], t_pose.size, axis=0)
    t_arr = np.arange(0.0, 2.0, 0.01)
    from matatee_core.sim.magnets import cylinder_field_exact

    B = cylinder_field_exact(SENSORS, final, R, 0.090, 0.090, BR)
    field = np.repeat(B[None], t_arr.size, axis=0)
    status = np.zeros(field.shape[:2], dtype=int)
    data = cf.sweep_from_series(
        t_arr,
        field,
        status,
        t_pose,
        p_a,
        R_a,
        SENSORS,
        T_NOMINAL,
        cm.flange_to_magnet_transform(cm.nominal_params(len(SENSORS), BR, T_NOMINAL)),
        0.045,
        0.090,
        noise_std=3e-7,
        settle=0.2,
        min_duration=0.5,
    )
    p_model, _ = cm.magnet_poses(data.flange_poses, cm.nominal_params(len(SENSORS), BR, T_NOMINAL))
    np.testing.assert_allclose(p_model[0], final, atol=1e-12)
