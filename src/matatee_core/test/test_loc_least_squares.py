import math

import numpy as np
import pytest
from loc_helpers import MOMENT, SENSORS, cuboid_capsule, dipole_capsule, yaw_error

from matatee_core.localization.least_squares import (
    CapsuleLeastSquares,
    LeastSquaresTracker,
    covariance_from_information,
    wrap_angle,
)


@pytest.fixture(scope='module')
def solver():
    return CapsuleLeastSquares(SENSORS, MOMENT)


def _random_poses(n, seed, lo=(-0.25, -0.25, 0.05), hi=(0.25, 0.25, 0.20), tilt=(0.15, 0.6)):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        p = rng.uniform(lo, hi)
        # Tilted magnet axis (yaw observable): |roll| or |pitch| well away from 0.
        roll = rng.choice([-1, 1]) * rng.uniform(*tilt)
        pitch = rng.uniform(-0.6, 0.6)
        out.append((p, roll, pitch, rng.uniform(-math.pi, math.pi)))
    return out


def test_global_init_anywhere_in_workspace_noise_free_dipole(solver):
    poses = _random_poses(12, seed=1)
    # and the workspace corners at both extreme heights
    poses += [
        (np.array([x, y, z]), 0.3, -0.2, 2.5)
        for x in (-0.25, 0.25)
        for y in (-0.25, 0.25)
        for z in (0.05, 0.20)
    ]
    for p, r, pi, y in poses:
        res = solver.solve(dipole_capsule(p, r, pi, y), r, pi)
        assert res.success and res.converged, res.reason
        assert np.linalg.norm(res.position - p) < 1e-4
        assert math.degrees(yaw_error(res.yaw, y)) < 0.05
        assert res.residual_rms < 1e-9
        assert -math.pi < res.yaw <= math.pi


def test_global_init_cuboid_capsule_realism(solver):
    # Finite 20 x 15 x 11 mm magnet vs the dipole model: sub-mm, ~1 deg at worst.
    for p, r, pi, y in _random_poses(6, seed=2):
        res = solver.solve(cuboid_capsule(p, r, pi, y), r, pi)
        assert res.success, res.reason
        assert np.linalg.norm(res.position - p) < 1.5e-3
        assert math.degrees(yaw_error(res.yaw, y)) < 2.0
        assert res.relative_residual < 0.02


def test_global_init_with_masked_sensors(solver):
    p, r, pi, y = np.array([0.1, -0.12, 0.08]), -0.4, 0.3, -2.0
    z = dipole_capsule(p, r, pi, y)
    mask = np.ones(36, bool)
    mask[[0, 5, 7, 14, 15, 21, 22, 30]] = False
    z[~mask] = 1.0  # garbage in dropped sensors must not matter
    res = solver.solve(z, r, pi, mask=mask)
    assert res.success and res.sensors_used == 28
    assert np.linalg.norm(res.position - p) < 1e-6


def test_no_capsule_is_reported_as_failure(solver):
    rng = np.random.default_rng(4)
    res = solver.solve(rng.normal(0, 3e-7, (36, 3)), 0.2, 0.1)
    assert not res.success
    assert res.reason


def test_vertical_axis_gives_position_and_a_capped_yaw_variance(solver):
    p = np.array([-0.07, 0.02, 0.15])
    res = solver.solve(dipole_capsule(p, 0.0, 0.0, 0.7), 0.0, 0.0)
    assert res.success
    assert np.linalg.norm(res.position - p) < 1e-6
    assert res.covariance[3, 3] > 1.0  # yaw unobservable: no information


def test_tracker_follows_a_slow_motion_from_its_last_solution(solver):
    tr = LeastSquaresTracker(solver)
    with pytest.raises(ValueError):
        tr.update(np.zeros((36, 3)), 0, 0)
    p0, r, pi, y0 = np.array([0.0, 0.0, 0.1]), 0.3, -0.2, 3.1
    tr.reset(np.r_[p0, y0])
    for k in range(40):
        p = p0 + np.array([1e-3, -5e-4, 2e-4]) * k
        y = wrap_angle(y0 + 0.01 * k)  # crosses +pi
        res = tr.update(dipole_capsule(p, r, pi, y), r, pi)
        assert res.success
        assert np.linalg.norm(res.position - p) < 1e-7
        assert yaw_error(res.yaw, y) < 1e-6
        assert -math.pi < res.yaw <= math.pi


def test_wrap_angle():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-7.0) == pytest.approx(-7.0 + 2 * math.pi)


def test_covariance_from_information_regular_and_singular():
    A = np.array([[4.0, 1, 0, 0], [1, 3, 0, 0], [0, 0, 2, 0], [0, 0, 0, 5]])
    np.testing.assert_allclose(covariance_from_information(A), np.linalg.inv(A))
    A[3, 3] = 0.0
    C = covariance_from_information(A, max_var=[1, 1, 1, 9.0])
    np.testing.assert_allclose(C[:3, :3], np.linalg.inv(A[:3, :3]), rtol=1e-12)
    assert C[3, 3] == pytest.approx(9.0)
    assert np.all(np.linalg.eigvalsh(C) > 0)


def test_bad_inputs_raise(solver):
    with pytest.raises(ValueError, match='field'):
        solver.solve(np.zeros((35, 3)), 0, 0)
    with pytest.raises(ValueError, match='roll'):
        solver.solve(np.zeros((36, 3)), float('nan'), 0)
    with pytest.raises(ValueError, match='mask'):
        solver.solve(np.zeros((36, 3)), 0, 0, mask=np.ones(36))
    with pytest.raises(ValueError, match='x0'):
        solver.refine(np.zeros((36, 3)), 0, 0, x0=[0, 0, 0.1])
    with pytest.raises(ValueError, match='moment_magnitude'):
        CapsuleLeastSquares(SENSORS, -1.0)


def test_vertical_axis_keeps_the_yaw_prior(solver):
    p = np.array([0.12, 0.02, 0.09])
    res = solver.solve(dipole_capsule(p, 0.0, 0.0, 0.0), 0.0, 0.0, yaw_prior=1.234)
    assert res.success and res.yaw == pytest.approx(1.234)
    assert np.linalg.norm(res.position - p) < 1e-6
