"""bench/harsh_protocol.py and bench_harsh_rig.py: the hidden truth is read back as the sim
makes its readings and poses (oracles: the sim's own readings with noise off, its physical
actuator pose, a rigid motion composed here), re-reporting through the nominal calibration
reproduces the recorded poses, and the fixed-point rotation covers the 20 points."""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[3] / 'bench'
sys.path.insert(0, str(BENCH))

import bench_harsh_rig as bench  # noqa: E402
import bench_localization_accuracy as acc  # noqa: E402
import harsh_protocol as hp  # noqa: E402

from matatee_core.rotation import matrix_to_rpy, rotvec_to_matrix  # noqa: E402
from matatee_core.sim.sensors import ArrayParams  # noqa: E402
from matatee_core.sim.world import SimConfig, SimWorld  # noqa: E402


@pytest.fixture(scope='module')
def short_fixed_point():
    """1 s of the first fixed point (actuator moving above) on the harsh sim, rig seed 3."""
    return acc._sim_recording(
        'fp',
        'fixed_points',
        True,
        max_time=1.0,
        points=[0],
        keep_world=True,
        seed=3,
        rig_seed=3,
        error_profile='harsh',
    )


def _act_poses(rec):
    return [d for _, kind, d in rec.events if kind == 'act']


def test_reporting_through_the_nominal_calibration_reproduces_the_recorded_poses(
    short_fixed_point,
):
    rec = short_fixed_point
    _, nominal = hp.nominal_calibration()
    again, sensors = hp.reported_through(rec, nominal)
    recorded, redone = _act_poses(rec), _act_poses(again)
    assert len(recorded) == len(rec.joints) == len(redone) > 50
    for (p0, R0), (p1, R1) in zip(recorded, redone):
        np.testing.assert_allclose(p1, p0, atol=1e-12)
        np.testing.assert_allclose(R1, R0, atol=1e-12)
    assert again.moment == pytest.approx(rec.moment, rel=1e-12)
    assert again.actuator.remanence == pytest.approx(rec.actuator.remanence, rel=1e-12)
    np.testing.assert_array_equal(sensors.gain, np.broadcast_to(np.eye(3), sensors.gain.shape))


def test_a_moved_base_moves_every_reported_pose_by_that_rigid_motion(short_fixed_point):
    rec = short_fixed_point
    _, nominal = hp.nominal_calibration()
    D = np.eye(4)
    D[:3, :3] = rotvec_to_matrix([0.0, 0.0, 0.01])
    D[:3, 3] = [0.001, -0.002, 0.0005]
    T = D @ nominal.base_transform
    moved = dataclasses.replace(nominal, base_xyz=T[:3, 3], base_rpy=matrix_to_rpy(T[:3, :3]))
    again, _ = hp.reported_through(rec, moved)
    for (p0, R0), (p1, R1) in zip(_act_poses(rec), _act_poses(again)):
        np.testing.assert_allclose(p1, D[:3, :3] @ p0 + D[:3, 3], atol=1e-12)
        np.testing.assert_allclose(R1, D[:3, :3] @ R0, atol=1e-12)


def test_true_chain_is_the_worlds_physical_actuator_pose(short_fixed_point):
    world = short_fixed_point.world
    p, R = hp.true_chain(world, [world.arm.q])
    p_t, R_t = world.actuator_true_pose()
    np.testing.assert_allclose(p[0], p_t, atol=1e-12)
    np.testing.assert_allclose(R[0], R_t, atol=1e-12)
    # ... and it is not the reported one (the harsh arm's absolute error is there)
    assert np.linalg.norm(p[0] - world.actuator_pose()[0]) > 1e-4


def test_true_sensor_gains_map_a_field_to_the_sims_readings():
    """Noise off, quantization at 1e-13 T: reading(B) - reading(0) = G_true B for any field B."""
    exact = ArrayParams(lsb=1e-13, code_limit=10**13, noise_std=0.0, jitter_std=0.0)
    world = SimWorld(
        SimConfig(seed=4, rig_seed=4, error_profile='harsh', contact='absent', array=exact)
    )
    G = hp.true_sensor_gains(world)
    B = np.random.default_rng(0).uniform(-1e-4, 1e-4, (G.shape[0], 3))
    diff = world.array.measure(B)[0] - world.array.measure(np.zeros_like(B))[0]
    np.testing.assert_allclose(diff, np.einsum('nij,nj->ni', G, B), rtol=0, atol=2e-13)
    # the harsh draws are in it: gains 2 %, misalignment 1.5 deg, cross-axis 0.5 %
    assert 0.005 < np.abs(G - np.eye(3)).mean() < 0.05


def test_known_pose_offset_is_a_fixed_rigid_motion_per_seed():
    R, t = hp.known_pose_offset(100)
    R2, t2 = hp.known_pose_offset(100)
    np.testing.assert_array_equal(R, R2)
    np.testing.assert_array_equal(t, t2)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert not np.allclose(t, hp.known_pose_offset(101)[1])
    # drawn with the profile's base registration spreads (1 mm, 0.1 deg per axis)
    assert np.abs(t).max() < 5 * hp.HARSH.base_position_std


def test_capsule_series_moves_the_truth_by_the_offset(short_fixed_point):
    R, t = hp.known_pose_offset(7)
    s = hp.capsule_series(short_fixed_point, (R, t))
    truth = [d for _, kind, d in short_fixed_point.events if kind == 'array']
    assert len(s['t']) == len(truth) > 50
    np.testing.assert_allclose(s['p_known'][5], R @ truth[5][2] + t, atol=1e-15)
    np.testing.assert_allclose(s['R_known'][5], R @ truth[5][3], atol=1e-15)


def test_rotating_points_run_each_of_the_20_once_over_five_seeds():
    runs = [bench.points_of(i, 'rotate') for i in range(5)]
    assert sorted(p for r in runs for p in r) == list(range(20))
    for r in runs:  # one per height (5 points per height in fixed_points.yaml)
        assert sorted(p // 5 for p in r) == [0, 1, 2, 3]
    assert bench.points_of(3, 'all') == list(range(20))


class _Est:
    """The fields of a LocalizationEstimate the scoring reads."""

    def __init__(self, valid, covariance, level):
        self.valid = valid
        self.covariance = covariance
        self.protection_level = level


def test_score_pools_errors_levels_and_position_nees():
    """Two valid frames and one not valid past the warm-up, one inside it: NEES is
    e^T P^-1 e of the valid ones (written out for a diagonal P), errors in mm."""
    P = np.diag([1e-6, 4e-6, 9e-6, 1e-4])  # m^2 (x y z), rad^2 (yaw)
    R = np.eye(3)
    seg = [(0.0, 10.0, (0.0, 0.0, 0.10))]
    e1, e2 = np.array([1e-3, 2e-3, 0.0]), np.array([0.0, 0.0, 3e-3])
    frames = [
        (0.1, 'TRACKING', e1, R, np.zeros(3), R, _Est(True, P, 5e-3)),  # warm-up: not scored
        (1.0, 'TRACKING', e1, R, np.zeros(3), R, _Est(True, P, 5e-3)),
        (2.0, 'TRACKING', e2, R, np.zeros(3), R, _Est(True, P, 2e-3)),
        (3.0, 'LOST', e2, R, np.zeros(3), R, _Est(False, P, np.inf)),
    ]
    g = bench.score(frames, seg)[100]
    np.testing.assert_allclose(g['pos'], [1e3 * np.hypot(1e-3, 2e-3), 3.0])
    np.testing.assert_allclose(g['nees'], [1.0 + 1.0, 1.0])
    assert g['lost'] == 1
    s = bench.summarize([g])
    assert s['nees_per_dof'] == pytest.approx(1.5 / 3.0)
    assert s['protection']['exceed'] == pytest.approx(0.5)  # 3 mm > 2 mm, 2.2 mm < 5 mm
    assert s['protection']['max_valid_error_mm'] == pytest.approx(3.0)


def test_capsule_tilt_truth_is_the_true_moment_direction_in_the_fits_imu_frame():
    """The fit's model direction R_imu a(tx, ty) (calibration.capsule.capsule_axis) at the
    hidden tilt the bench derives reproduces the true moment direction R_true tilt e_z, with
    the IMU's roll/pitch biased and the known yaw off; a fit at that truth scores 0 sigmas."""
    from types import SimpleNamespace

    from matatee_core.calibration.capsule import capsule_axis
    from matatee_core.rotation import rpy_to_matrix

    tilt = rotvec_to_matrix([0.03, -0.02, 0.0])
    R_true = rpy_to_matrix(*np.radians(acc.TILT_RPY_DEG))
    R_known = rotvec_to_matrix([0.0, 0.0, 0.002]) @ R_true  # the known yaw 0.1 deg off
    bias = np.radians([0.7, -0.4])
    n = 5
    series = dict(
        t=np.arange(n, dtype=float),
        t_imu=np.arange(n, dtype=float),
        roll=np.full(n, np.radians(acc.TILT_RPY_DEG[0]) + bias[0]),
        pitch=np.full(n, np.radians(acc.TILT_RPY_DEG[1]) + bias[1]),
        R_true=np.repeat(R_true[None], n, 0),
        R_known=np.repeat(R_known[None], n, 0),
    )
    world = SimpleNamespace(
        rig=SimpleNamespace(capsule_axis_tilt=tilt, capsule_remanence_factor=1.01),
        imu=SimpleNamespace(roll_pitch_bias=bias),
    )
    rec = SimpleNamespace(world=world, moment=3.8)
    first = hp.capsule_against_truth(rec, series, _fit_at(3.8, (0.0, 0.0)), 1.0)
    tx = first['parameters']['capsule.axis_tilt_x']['true']
    ty = first['parameters']['capsule.axis_tilt_y']['true']
    yaw = np.arctan2(R_known[1, 0], R_known[0, 0])
    R_imu = rpy_to_matrix(series['roll'][0], series['pitch'][0], yaw)
    np.testing.assert_allclose(R_imu @ capsule_axis((tx, ty))[0], R_true @ tilt[:, 2], atol=1e-12)
    at_truth = hp.capsule_against_truth(rec, series, _fit_at(3.8 * 1.01, (tx, ty)), 1.0)
    for row in at_truth['parameters'].values():
        assert row['sigmas'] == pytest.approx(0.0, abs=1e-6)
    assert at_truth['axis_error_deg']['after'] == pytest.approx(0.0, abs=1e-5)


def _fit_at(moment, tilt):
    """A CapsuleFit-like record with the given values (1-sigma 1e-3 each)."""
    from types import SimpleNamespace

    names = ('capsule.moment', 'capsule.axis_tilt_x', 'capsule.axis_tilt_y')
    return SimpleNamespace(
        moment=moment,
        moment_std=1e-3,
        axis_tilt=tuple(tilt),
        axis_tilt_std=(1e-3, 1e-3),
        status={n: 'fitted' for n in names},
        values=lambda: (moment, tuple(tilt)),
        residual_before=np.ones(3),
        residual_after=np.ones(3),
        noise=np.ones(3),
        chi2=1.0,
        dof=1,
        n_poses=5,
    )
