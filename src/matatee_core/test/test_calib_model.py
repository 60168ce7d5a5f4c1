"""calib_model: the cylinder field's derivatives, the pose chain and its
derivatives, against magpylib, finite differences and explicit 4 x 4
products."""

import math

import numpy as np
import pytest
from calib_helpers import (
    GEOM,
    SENSORS,
    T_NOMINAL,
    sweep_joints,
    true_magnet_transforms,
    true_params,
)
from scipy.spatial.transform import Rotation

from matatee_core.arm.actuator_arm import magnet_pose_from_joints
from matatee_core.arm.ur5_kinematics import ur5_fk
from matatee_core.calibration import model as cm
from matatee_core.magnetics.field_cylinder import cylinder_field, cylinder_field_local
from matatee_core.magnetics.magnets import MU0
from matatee_core.rotation import frame_from_axis
from matatee_core.sim.magnets import cylinder_field_exact

R, LEN, BR = 0.045, 0.090, 1.35


def _points(rng, p, u):
    """Sensors around a magnet at p with axis u: random, on the axis, on the
    cylinder rho = R beyond the end face, near the axis."""
    s = rng.uniform(-0.3, 0.3, (40, 3))
    s[:, 2] = rng.uniform(-0.05, 0.05, 40)
    e1 = np.cross(u, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    s[0] = p + 0.2 * u  # on the axis
    s[1] = p + 0.08 * u + R * e1  # rho = R, z > L
    s[2] = p - 0.15 * u + 1e-6 * e1  # near the axis
    return s


def test_local_values_match_the_reference_kernel():
    rng = np.random.default_rng(0)
    rho = np.r_[0.0, 1e-9, R, rng.uniform(0.0, 0.4, 50)]
    z = np.r_[0.2, -0.3, 0.1, rng.uniform(0.06, 0.4, 50) * rng.choice([-1, 1], 50)]
    br, bz, *_ = cm.cylinder_local_derivatives(rho, z, R, LEN / 2, BR)
    rr, rz = cylinder_field_local(rho, z, R, LEN / 2, BR / MU0)
    scale = np.abs(rz).max()
    assert np.abs(br - rr).max() <= 1e-13 * scale
    assert np.abs(bz - rz).max() <= 1e-13 * scale


def test_local_derivatives_against_finite_differences_of_magpylib():
    rng = np.random.default_rng(1)
    rho = np.r_[0.0, R, R * (1 + 1e-7), rng.uniform(0.0, 0.35, 30)]
    z = np.r_[0.15, 0.12, -0.2, rng.uniform(0.07, 0.35, 30) * rng.choice([-1, 1], 30)]
    out = cm.cylinder_local_derivatives(rho, z, R, LEN / 2, BR)

    def mp(r, zz):
        pts = np.column_stack([r, np.zeros_like(r), zz])
        b = cylinder_field_exact(pts, np.zeros(3), np.eye(3), 2 * R, LEN, BR)
        return b[:, 0], b[:, 2]

    h = 1e-5
    # b_rho is odd and b_z even in rho: at rho = 0, b(-h) = (-b_rho(h), b_z(h)).
    sign = np.where(rho - h < 0, -1.0, 1.0)
    lo = mp(np.abs(rho - h), z)
    fr = [(mp(rho + h, z)[0] - sign * lo[0]) / (2 * h), (mp(rho + h, z)[1] - lo[1]) / (2 * h)]
    fz = [(a - b) / (2 * h) for a, b in zip(mp(rho, z + h), mp(rho, z - h))]
    scale = np.abs(np.array(out[2:])).max(axis=0)
    for got, want in ((out[2], fr[0]), (out[3], fz[0]), (out[4], fr[1]), (out[5], fz[1])):
        assert np.all(np.abs(got - want) <= 1e-6 * scale + 1e-9)


@pytest.mark.parametrize('axis', [[0.2, -0.1, -1.0], [0.0, 0.0, -1.0], [0.6, 0.3, -0.74]])
def test_cartesian_field_and_jacobians(axis):
    rng = np.random.default_rng(2)
    u = np.asarray(axis) / np.linalg.norm(axis)
    p = np.array([0.05, -0.02, 0.33])
    s = _points(rng, p, u)
    B, dBdp, dBdu = cm.cylinder_field_derivatives(s, p, u, R, LEN, BR)
    Bm = cylinder_field_exact(s, p, frame_from_axis(u), 2 * R, LEN, BR)
    assert np.abs(B - Bm).max() <= 1e-12 * np.abs(Bm).max()
    h = 1e-5
    scale = np.abs(dBdp).max(axis=(1, 2))[:, None]
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        fd = (cylinder_field(s, p + e, u, R, LEN, BR) - cylinder_field(s, p - e, u, R, LEN, BR)) / (
            2 * h
        )
        assert np.all(np.abs(fd - dBdp[:, :, j]) <= 1e-6 * scale)
    # dB/du along the two tangent directions (rotating the axis)
    t1 = np.cross(u, [1.0, 0.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(u, t1)
    a = 1e-6
    scale = np.abs(dBdu).max(axis=(1, 2))[:, None]
    for t in (t1, t2):
        fd = (
            cylinder_field(s, p, math.cos(a) * u + math.sin(a) * t, R, LEN, BR)
            - cylinder_field(s, p, math.cos(a) * u - math.sin(a) * t, R, LEN, BR)
        ) / (2 * a)
        assert np.all(np.abs(fd - dBdu @ t) <= 1e-6 * scale)


def test_field_gradient_is_curl_and_divergence_free():
    # Outside the magnet dB/dp = -grad B is symmetric and traceless.
    rng = np.random.default_rng(3)
    u = np.array([0.3, 0.1, -0.9])
    u /= np.linalg.norm(u)
    _, dBdp, _ = cm.cylinder_field_derivatives(
        _points(rng, np.zeros(3), u), np.zeros(3), u, R, LEN, BR
    )
    sc = np.abs(dBdp).max()
    assert np.abs(dBdp - dBdp.transpose(0, 2, 1)).max() <= 1e-12 * sc
    assert np.abs(np.trace(dBdp, axis1=1, axis2=2)).max() <= 1e-12 * sc


def test_magnet_poses_match_explicit_transform_products():
    rng = np.random.default_rng(4)
    P = true_params(rng)
    q = sweep_joints(xs=(0.0, 0.2), ys=(-0.2,), zs=(0.35,))
    T = true_magnet_transforms(q, P)
    p, u = cm.magnet_poses(ur5_fk(q), P)
    assert np.abs(p - T[:, :3, 3]).max() <= 1e-14
    assert np.abs(u - T[:, :3, 2]).max() <= 1e-14
    # the transform itself
    TFA = cm.flange_to_magnet_transform(P)
    want = Rotation.from_euler('YX', [P.axis_tilt[1], P.axis_tilt[0]]).as_matrix()
    assert np.abs(TFA[:3, :3] - want).max() <= 1e-15


def test_nominal_pose_chain_is_the_arm_geometry():
    q = sweep_joints(xs=(0.0,), ys=(0.0, 0.2), zs=(0.3,))
    P = cm.nominal_params(36, BR, T_NOMINAL, GEOM.flange_to_magnet)
    p, u = cm.magnet_poses(ur5_fk(q), P)
    pa, Ra = magnet_pose_from_joints(q, GEOM)
    assert np.abs(p - pa).max() <= 1e-14 and np.abs(u - Ra[..., :, 2]).max() <= 1e-14


def test_flange_poses_from_reported_magnet_poses_invert_the_chain():
    rng = np.random.default_rng(5)
    P = true_params(rng)
    q = sweep_joints(xs=(-0.2, 0.1), ys=(0.0,), zs=(0.3,))
    T = true_magnet_transforms(q, P)
    TBF = cm.flange_poses_from_magnet_poses(
        T[:, :3, 3], T[:, :3, :3], P.base_transform, cm.flange_to_magnet_transform(P)
    )
    assert np.abs(TBF - ur5_fk(q)).max() <= 1e-13


def test_pose_derivatives_against_finite_differences():
    rng = np.random.default_rng(6)
    P = true_params(rng)
    R_ref = T_NOMINAL[:3, :3]
    TBF = ur5_fk(sweep_joints(xs=(0.0, 0.2), ys=(0.1,), zs=(0.3,)))
    th = cm.global_vector(P, R_ref)
    p, u, dp, du = cm.magnet_pose_derivatives(TBF, P, R_ref)
    h = 1e-7
    for j in range(12):
        e = np.zeros(12)
        e[j] = h
        pp, up = cm.magnet_poses(TBF, cm.with_global(P, th + e, R_ref))
        pm, um = cm.magnet_poses(TBF, cm.with_global(P, th - e, R_ref))
        assert np.abs((pp - pm) / (2 * h) - dp[..., j]).max() <= 1e-7
        assert np.abs((up - um) / (2 * h) - du[..., j]).max() <= 1e-7


def test_sweep_jacobian_against_finite_differences():
    rng = np.random.default_rng(7)
    P = true_params(rng)
    R_ref = T_NOMINAL[:3, :3]
    TBF = ur5_fk(sweep_joints(xs=(-0.2, 0.2), ys=(0.0,), zs=(0.3,)))
    B, J = cm.sweep_true_field_and_jacobian(SENSORS, TBF, P, R, LEN, R_ref)
    B0 = cm.sweep_true_field(SENSORS, TBF, P, R, LEN)
    assert np.abs(B - B0).max() <= 1e-13 * np.abs(B0).max()
    th = cm.global_vector(P, R_ref)
    steps = np.array([1e-6, 1e-7, 1e-7, 1e-7, 1e-7, 1e-7, 1e-7, 1e-7, 1e-7, 1e-8, 1e-8, 1e-8])
    for j in range(12):
        e = np.zeros(12)
        e[j] = steps[j]
        fd = (
            cm.sweep_true_field(SENSORS, TBF, cm.with_global(P, th + e, R_ref), R, LEN)
            - cm.sweep_true_field(SENSORS, TBF, cm.with_global(P, th - e, R_ref), R, LEN)
        ) / (2 * steps[j])
        sc = np.abs(J[..., j]).max()
        assert np.abs(fd - J[..., j]).max() <= 1e-5 * sc, cm.GLOBAL_NAMES[j]


def test_sensor_model_and_correction_are_inverse():
    rng = np.random.default_rng(8)
    P = true_params(rng)
    B = rng.normal(0, 1e-4, (5, 36, 3))
    b = cm.apply_sensor_model(B, P.sensor_gain, P.sensor_offset)
    assert np.abs(b[2, 7] - (P.sensor_gain[7] @ B[2, 7] + P.sensor_offset[7])).max() <= 1e-20
    assert np.abs(cm.correct_readings(b, P.sensor_gain, P.sensor_offset) - B).max() <= 1e-18


def test_bad_input_names_the_argument():
    with pytest.raises(ValueError, match='sensor_gain'):
        cm.CalibParams(
            1.35, np.zeros(2), np.zeros(3), np.zeros(3), np.eye(3), np.eye(3), np.zeros(3)
        )
    with pytest.raises(ValueError, match='remanence'):
        cm.CalibParams(
            float('nan'),
            np.zeros(2),
            np.zeros(3),
            np.zeros(3),
            np.eye(3),
            np.tile(np.eye(3), (2, 1, 1)),
            np.zeros((2, 3)),
        )
    with pytest.raises(ValueError, match='base_rotation'):
        cm.CalibParams(
            1.35,
            np.zeros(2),
            np.zeros(3),
            np.zeros(3),
            2 * np.eye(3),
            np.tile(np.eye(3), (2, 1, 1)),
            np.zeros((2, 3)),
        )
    P = cm.nominal_params(36, BR, T_NOMINAL)
    with pytest.raises(ValueError, match='flange_poses'):
        cm.magnet_poses(np.eye(3), P)
    with pytest.raises(ValueError, match='sensors'):
        cm.sweep_true_field(np.zeros((4, 2)), np.eye(4), P, R, LEN)
    with pytest.raises(ValueError, match='theta'):
        cm.with_global(P, np.zeros(11), np.eye(3))
