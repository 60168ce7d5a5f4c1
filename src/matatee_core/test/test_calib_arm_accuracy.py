"""calibration/arm_accuracy: the per-dwell pose errors of the arm in the sweep fit. Jacobians
against central finite differences; a sweep whose magnet poses carry drawn pose errors (poses
composed with scipy rotations, fields from magpylib's cylinder) is fitted with chi2/dof near 1
and the pose errors and parameters within their sigmas, where the exact-pose model is
rejected by its own chi-square; bad options are refused by name."""

import math

import calib_helpers as ch
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from matatee_core.arm.ur5_kinematics import ur5_fk
from matatee_core.calibration import arm_accuracy as aa
from matatee_core.calibration import fit as cf
from matatee_core.calibration import model as cm
from matatee_core.sim.magnets import cylinder_field_exact

RADIUS, LENGTH = 0.045, 0.090
NOISE = 3e-7  # T per sample
N_AVG = 100  # samples per dwell
POS_STD, ROT_STD = 1.0e-3, math.radians(0.1)


def _sweep_with_pose_errors(seed, q):
    """(true params, true pose errors (K, 6), SweepData): readings of magnets at the chain's
    pose moved by a drawn error (dp in {W}; the axis turned by Exp(dw) in {W})."""
    rng = np.random.default_rng(seed)
    P = ch.true_params(rng)
    err = np.column_stack(
        [rng.normal(0, POS_STD, (len(q), 3)), rng.normal(0, ROT_STD, (len(q), 3))]
    )
    b = []
    for T, e in zip(ch.true_magnet_transforms(q, P), err):
        p = T[:3, 3] + e[:3]
        R = Rotation.from_rotvec(e[3:]).as_matrix() @ T[:3, :3]
        B = cylinder_field_exact(ch.SENSORS, p, R, 2 * RADIUS, LENGTH, P.remanence)
        b.append(np.einsum('nij,nj->ni', P.sensor_gain, B + ch.EARTH) + P.sensor_offset)
    b = np.array(b)
    sd = NOISE / math.sqrt(N_AVG)
    b = b + rng.normal(0.0, sd, b.shape)
    mask = np.all(np.abs(b) < 4.9e-3, axis=2)
    data = cf.SweepData(ch.SENSORS, ur5_fk(q), b, mask, np.full(b.shape[:2], sd), RADIUS, LENGTH)
    return P, err, data


def _nominal():
    return cm.nominal_params(36, ch.BR, ch.T_NOMINAL, ch.GEOM.flange_to_magnet)


@pytest.fixture(scope='module')
def sweep():
    q = ch.sweep_joints(xs=(-0.2, 0.0, 0.2), ys=(-0.2, 0.2), zs=(0.32,))
    return _sweep_with_pose_errors(21, q)


def test_jacobians_match_finite_differences():
    rng = np.random.default_rng(3)
    P = ch.true_params(rng)
    q = ch.sweep_joints(xs=(0.1,), ys=(-0.1,), zs=(0.3,), directions=((1, 0),))
    K = len(q)
    d = cf.SweepData(
        ch.SENSORS, ur5_fk(q), np.zeros((K, 36, 3)), np.ones((K, 36), bool),
        np.ones((K, 36)), RADIUS, LENGTH,
    )  # fmt: skip
    e = np.column_stack([rng.normal(0, 1e-3, (K, 3)), rng.normal(0, 2e-3, (K, 3))])
    R_ref = ch.T_NOMINAL[:3, :3]
    B, J, Je = aa.field_and_jacobians(d, P, R_ref, e)
    np.testing.assert_allclose(B, aa.field_with_pose_error(d, P, e), rtol=0, atol=1e-15)
    th = cm.global_vector(P, R_ref)
    for j, h in enumerate([1e-6] + [1e-7] * 11):
        hj = h * (abs(th[0]) if j == 0 else 1.0)
        Bp = aa.field_with_pose_error(d, cm.with_global(P, th + hj * np.eye(12)[j], R_ref), e)
        Bm = aa.field_with_pose_error(d, cm.with_global(P, th - hj * np.eye(12)[j], R_ref), e)
        fd = (Bp - Bm) / (2 * hj)
        assert np.abs(J[..., j] - fd).max() <= 1e-5 * np.abs(fd).max() + 1e-12, cm.GLOBAL_NAMES[j]
    for c in range(6):
        de = np.zeros_like(e)
        de[:, c] = 1e-7
        fd = (
            aa.field_with_pose_error(d, P, e + de) - aa.field_with_pose_error(d, P, e - de)
        ) / 2e-7
        assert np.abs(Je[..., c] - fd).max() <= 1e-5 * np.abs(fd).max(), aa.POSE_ERROR_NAMES[c]


def test_pose_errors_are_fitted_and_the_chi_square_is_honest(sweep):
    P, err, data = sweep
    fit = cf.fit_sweep(data, _nominal(), arm_position_std=POS_STD, arm_rotation_std=ROT_STD)
    # the model now matches the data: chi2/dof ~ 1 (dof ~ 2e3: +-0.1 is 3 sigma)
    assert 0.8 < fit.chi2 / fit.dof < 1.2
    ok = np.isfinite(fit.residual_after)
    assert np.all(fit.residual_after[ok] < 1.5 * fit.noise[ok])
    # each dwell's magnet, placed by the fitted chain plus its fitted error, is where it was
    # (the split between the base / flange and the errors' mean is the prior's)
    assert fit.pose_error.shape == err.shape == fit.pose_error_std.shape
    p_t, u_t = cm.magnet_poses(data.flange_poses, P)
    p_t = p_t + err[:, :3]
    u_t = np.einsum('kij,kj->ki', Rotation.from_rotvec(err[:, 3:]).as_matrix(), u_t)
    p_f, u_f = cm.magnet_poses(data.flange_poses, fit.params)
    p_f = p_f + fit.pose_error[:, :3]
    u_f = np.einsum('kij,kj->ki', Rotation.from_rotvec(fit.pose_error[:, 3:]).as_matrix(), u_f)
    assert np.linalg.norm(p_f - p_t, axis=1).max() < 20e-6
    assert np.degrees(np.arccos(np.clip(np.sum(u_f * u_t, axis=1), -1, 1))).max() < 0.01
    # ... while the reported chain alone is off by the arm's error
    assert np.linalg.norm(cm.magnet_poses(data.flange_poses, P)[0] - p_t, axis=1).max() > 1e-3
    # the parameters are within 4 of their (now honest) sigmas of the truth
    th_true = cm.global_vector(P, ch.T_NOMINAL[:3, :3])
    for j, name in enumerate(cm.GLOBAL_NAMES[1:], start=1):
        e = fit.estimates[name]
        assert e.determined, name
        assert abs(e.value - th_true[j]) < 4 * e.std, name
    assert fit.arm == aa.ArmAccuracy(POS_STD, ROT_STD)


def test_without_the_arm_model_the_fit_rejects_itself(sweep):
    _, _, data = sweep
    fit = cf.fit_sweep(data, _nominal(), arm_position_std=0.0, arm_rotation_std=0.0)
    assert fit.arm is None and fit.pose_error_std.shape == (0, 6)
    assert fit.chi2 / fit.dof > 100


def test_defaults_are_the_arms_documented_accuracy():
    import inspect

    sig = inspect.signature(cf.fit_sweep).parameters
    assert sig['arm_position_std'].default == aa.ARM_POSITION_STD == 1.0e-3
    assert (
        sig['arm_rotation_std'].default == aa.ARM_ROTATION_STD == pytest.approx(math.radians(0.1))
    )


@pytest.mark.parametrize(
    'p, r, match',
    [
        (-1e-3, 1e-3, 'arm position std'),
        (1e-3, float('nan'), 'arm rotation std'),
        (0.0, 1e-3, 'both be > 0, or both 0'),
    ],
)
def test_bad_arm_stds_are_refused(sweep, p, r, match):
    _, _, data = sweep
    with pytest.raises(ValueError, match=match):
        cf.fit_sweep(data, _nominal(), arm_position_std=p, arm_rotation_std=r)
