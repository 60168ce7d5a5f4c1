"""`matatee calibrate` (cli_calibrate) end to end on bags written like the
recorder's: a sweep, a capsule run, and the bags it must refuse."""

import math

import numpy as np
import pytest
from calib_helpers import (
    SENSORS,
    T_NOMINAL,
    pose_msg,
    sweep_bag_messages,
    sweep_joints,
    true_params,
    write_bag,
)

from matatee_core.calibration import file as calib_file
from matatee_core.calibration import model as cm
from matatee_core.cli import calibrate as cli_calibrate
from matatee_core.config import default_config_dir, load_rig


@pytest.fixture(scope='module')
def rig():
    return load_rig(default_config_dir() / 'rig.yaml')


@pytest.fixture(scope='module')
def nominal(rig):
    return calib_file.load_calibration(default_config_dir() / 'calibration.yaml', rig)


@pytest.fixture(scope='module')
def truth():
    return true_params(np.random.default_rng(31))


def write_sweep_bag(path, q, truth, nominal):
    """A sweep bag at path over joint angles q, the actuator poses reported and the
    calibration recorded with `nominal`."""
    write_bag(
        path,
        sweep_bag_messages(
            q,
            truth,
            nominal.base_transform,
            nominal.flange_to_magnet_transform,
            calibration_text=calib_file.calibration_text(nominal),
        ),
    )
    return path


@pytest.fixture(scope='module')
def sweep_bag(tmp_path_factory, truth, nominal):
    q = sweep_joints(
        xs=(-0.2, 0.2), ys=(-0.2, 0.2), zs=(0.36,), directions=((1, 0), (0, 1), (-1, 0))
    )
    return write_sweep_bag(tmp_path_factory.mktemp('bags') / 'sweep', q, truth, nominal)


def test_sweep_bag_to_calibration_file(sweep_bag, truth, tmp_path, capsys):
    out = tmp_path / 'cal.yaml'
    assert cli_calibrate.main([str(sweep_bag), '--out', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'calibration in force: bag /rig/calibration' in text and 'wrote' in text
    cal = calib_file.load_calibration(out)
    assert cal.source_bag == str(sweep_bag.resolve()) and cal.schema_version == 1
    assert {'actuator', 'base', 'sensors'}.isdisjoint(cal.nominal) and 'capsule' not in cal.nominal
    P = calib_file.to_calib_params(cal)
    th_t = cm.global_vector(truth, T_NOMINAL[:3, :3])
    th_f = cm.global_vector(P, T_NOMINAL[:3, :3])
    assert np.abs(th_f - th_t).max() <= 1e-7  # noise-free bag
    assert np.abs(P.sensor_gain - truth.sensor_gain).max() <= 1e-6
    assert cal.determined['actuator.remanence'] is True and cal.std['actuator.remanence'] > 0
    assert cal.fit['sweep']['poses'] == 16 and cal.fit['sweep']['not_determined'] == []
    # refuses to overwrite
    assert cli_calibrate.main([str(sweep_bag), '--out', str(out)]) == 2
    assert 'exists' in capsys.readouterr().err


def test_bag_without_recorded_calibration_uses_the_default_with_a_warning(
    truth, nominal, tmp_path, capsys
):
    q = sweep_joints(
        xs=(-0.2, 0.2), ys=(0.0,), zs=(0.36,), directions=((1, 0), (0, 1), (-1, 0), (0, -1))
    )
    path = tmp_path / 'nocal'
    write_bag(
        path,
        sweep_bag_messages(q, truth, nominal.base_transform, nominal.flange_to_magnet_transform),
    )
    assert cli_calibrate.main([str(path), '--dry-run', '--fit', 'actuator,base']) == 0
    io = capsys.readouterr()
    assert 'has no /rig/calibration' in io.err and 'calibration.yaml' in io.err
    assert 'actuator.remanence' in io.out and not (tmp_path / 'nocal.calibration.yaml').exists()


def test_bag_with_two_different_calibrations_warns_and_uses_the_last(
    truth, nominal, tmp_path, capsys
):
    """Two nodes of a run given different files latch different texts: the report says so."""
    import dataclasses

    q = sweep_joints(
        xs=(-0.2, 0.2), ys=(0.0,), zs=(0.36,), directions=((1, 0), (0, 1), (-1, 0), (0, -1))
    )
    other = dataclasses.replace(nominal, date='2026-01-01T00:00:00+00:00')
    msgs = list(
        sweep_bag_messages(
            q,
            truth,
            nominal.base_transform,
            nominal.flange_to_magnet_transform,
            calibration_text=calib_file.calibration_text(other),
        )
    )
    msgs.insert(
        1,
        (
            '/rig/calibration',
            'std_msgs/msg/String',
            0.0,
            dict(data=calib_file.calibration_text(nominal)),
        ),
    )
    path = tmp_path / 'twocal'
    write_bag(path, msgs)
    assert cli_calibrate.main([str(path), '--dry-run', '--fit', 'actuator,base']) == 0
    io = capsys.readouterr()
    assert '2 different calibrations on /rig/calibration' in io.err, io.err


def test_too_short_bag_is_a_clear_error(truth, nominal, tmp_path, capsys):
    q = sweep_joints(xs=(0.0,), ys=(0.0,), zs=(0.36,), directions=((1, 0), (0, 1)))
    path = write_sweep_bag(tmp_path / 'short', q, truth, nominal)
    assert cli_calibrate.main([str(path), '--dry-run']) == 2
    assert 'only 3 stationary actuator poses, need at least 8' in capsys.readouterr().err


def test_corrupt_and_incomplete_bags_are_clear_errors(sweep_bag, tmp_path, capsys):
    import shutil

    bad = tmp_path / 'truncated'
    shutil.copytree(sweep_bag, bad)
    mcap = next(bad.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    assert cli_calibrate.main([str(bad), '--dry-run']) == 2
    err = capsys.readouterr().err
    assert 'matatee calibrate:' in err and str(bad) in err and 'repair' in err
    assert cli_calibrate.main([str(tmp_path / 'nothing'), '--dry-run']) == 2
    assert 'no such bag' in capsys.readouterr().err
    # a bag without actuator poses
    path = tmp_path / 'noposes'
    write_bag(
        path,
        [
            m
            for m in sweep_bag_messages(
                sweep_joints(xs=(0.0,), ys=(0.0,), zs=(0.36,), directions=((1, 0),)),
                true_params(np.random.default_rng(1)),
                T_NOMINAL,
                np.eye(4),
            )
            if m[0] != '/actuator/pose'
        ],
    )
    assert cli_calibrate.main([str(path), '--dry-run']) == 2
    assert 'missing topic(s) /actuator/pose' in capsys.readouterr().err


def test_bad_fit_names_fail_before_reading(sweep_bag, capsys):
    assert cli_calibrate.main([str(sweep_bag), '--fit', 'actuator,bse', '--dry-run']) == 2
    assert "unknown group or parameter 'bse'" in capsys.readouterr().err


def _capsule_bag(path, nominal, P, R_c, m, a, truth=True):
    """A capsule-step bag at path: the probe (moment m, axis a in {W}, probe frame R_c) at the
    positions P (one every 0.1 s from 0.01 s): /array/field (its dipole field plus the Earth's),
    /imu/data, the geometry and calibration, and /sim/ground_truth when truth."""
    from matatee_core.magnetics.field_dipole import dipole_field
    from matatee_core.rotation import quat_from_matrix

    geom = (
        '/array/geometry',
        'matatee_msgs/msg/ArrayGeometry',
        0.0,
        dict(
            positions=SENSORS.ravel(),
            sensor_ids=[f's{i}' for i in range(36)],
            lsb=1.5e-7,
            full_scale=4.9e-3,
            noise_std=3e-7,
            rate=100.0,
        ),
    )
    calt = (
        '/rig/calibration',
        'std_msgs/msg/String',
        0.0,
        dict(data=calib_file.calibration_text(nominal)),
    )
    msgs = [geom, calt]
    from matatee_core.bags import types as bag_types

    T = bag_types.typestore().types
    qi = quat_from_matrix(R_c)
    for k, p in enumerate(P):
        t = 0.1 * k + 0.01
        if truth:
            msgs.append(('/sim/ground_truth', 'geometry_msgs/msg/PoseStamped', t, pose_msg(p, R_c)))
        msgs.append(
            (
                '/imu/data',
                'sensor_msgs/msg/Imu',
                t,
                dict(
                    orientation=T['geometry_msgs/msg/Quaternion'](
                        x=qi[0], y=qi[1], z=qi[2], w=qi[3]
                    ),
                    orientation_covariance=np.full(9, 1e-6),
                    angular_velocity=T['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0),
                    angular_velocity_covariance=np.zeros(9),
                    linear_acceleration=T['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=9.81),
                    linear_acceleration_covariance=np.zeros(9),
                ),
            )
        )
        f = dipole_field(SENSORS, p, m * a) + np.array([0.0, 2.2e-5, -4.3e-5])
        msgs.append(
            (
                '/array/field',
                'matatee_msgs/msg/SensorArrayField',
                t,
                dict(sequence=k, field=f.ravel(), status=np.zeros(36, np.uint8)),
            )
        )
    write_bag(path, msgs)
    return path


def test_capsule_bag(tmp_path, nominal, rig, capsys):
    from matatee_core.rotation import rot_x, rpy_to_matrix
    from matatee_core.sim.paths import spiral_points

    P = spiral_points((0.0, 0.0), 0.03, 0.22, 0.05, 0.20, 2.0)[::15]
    R_c = rpy_to_matrix(0.2, -0.1, 0.4)
    m = 3.9
    a = R_c @ rot_x(math.radians(0.5))[:, 2]  # magnet tilted 0.5 deg in {C}
    path = _capsule_bag(tmp_path / 'spiral', nominal, P, R_c, m, a)
    out = tmp_path / 'capsule.yaml'
    assert cli_calibrate.main([str(path), '--fit', 'capsule', '--out', str(out)]) == 0
    cal = calib_file.load_calibration(out)
    assert abs(cal.capsule_moment - m) <= 1e-6 * m
    assert (
        abs(cal.capsule_axis_tilt[0] - math.radians(0.5)) <= 1e-7
        and abs(cal.capsule_axis_tilt[1]) <= 1e-7
    )
    assert cal.determined['capsule.moment'] is True and cal.std['capsule.moment'] > 0
    # the other sections are the calibration in force (here the nominal one)
    assert cal.actuator_remanence == nominal.actuator_remanence
    assert np.array_equal(cal.sensor_gain, nominal.sensor_gain)


def test_capsule_bag_from_fixed_points_without_a_pose_topic(tmp_path, nominal, capsys):
    """A fixture holds the probe at 3 known points, 2 s each, and no topic carries its pose:
    --probe-points gives the positions, the fixture's yaw and the windows."""
    from matatee_core.rotation import rot_x, rpy_to_matrix

    pts = [(0.15, -0.1, 0.06), (-0.12, 0.14, 0.08), (0.0, 0.05, 0.12)]
    R_c = rpy_to_matrix(0.2, -0.1, 0.4)
    m = 3.9
    a = R_c @ rot_x(math.radians(0.5))[:, 2]
    P = [p for p in pts for _ in range(20)]  # 20 samples at 0.1 s: 2 s per point
    path = _capsule_bag(tmp_path / 'fixed', nominal, P, R_c, m, a, truth=False)
    points = tmp_path / 'points.yaml'
    points.write_text(
        'points:\n'
        + ''.join(f'  - {{position: {list(p)}, rpy: [0.2, -0.1, 0.4]}}\n' for p in pts)
        + 'dwell: 2.0\nsettle: 0.2\n'
    )
    out = tmp_path / 'capsule.yaml'
    args = [str(path), '--fit', 'capsule', '--probe-points', str(points), '--out', str(out)]
    assert cli_calibrate.main(args) == 0
    cal = calib_file.load_calibration(out)
    assert abs(cal.capsule_moment - m) <= 1e-6 * m
    assert abs(cal.capsule_axis_tilt[0] - math.radians(0.5)) <= 1e-6
    # without the file the bag has no probe poses at all
    assert cli_calibrate.main([str(path), '--fit', 'capsule', '--dry-run']) == 2
    assert 'missing topic' in capsys.readouterr().err


def test_a_real_rig_sweep_bag_takes_the_magnets_and_geometry_from_the_rig_file(
    truth, nominal, tmp_path, capsys
):
    """No sim_node on the rig: no /rig/magnets (and here no /array/geometry either); the
    rig file stands in, stderr says so, and the fit is the one of the full bag."""
    q = sweep_joints(xs=(-0.2, 0.2), ys=(-0.2, 0.2), zs=(0.36,), directions=((1, 0), (0, 1)))
    msgs = sweep_bag_messages(
        q,
        truth,
        nominal.base_transform,
        nominal.flange_to_magnet_transform,
        calibration_text=calib_file.calibration_text(nominal),
    )
    write_bag(tmp_path / 'sim', msgs)
    rig_only = [m for m in msgs if m[0] not in ('/rig/magnets', '/array/geometry')]
    write_bag(tmp_path / 'rig', rig_only)
    assert cli_calibrate.main([str(tmp_path / 'sim'), '--out', str(tmp_path / 'a.yaml')]) == 0
    err = capsys.readouterr().err
    assert 'magnets from bag /rig/magnets' in err and 'geometry from bag /array/geometry' in err
    assert cli_calibrate.main([str(tmp_path / 'rig'), '--out', str(tmp_path / 'b.yaml')]) == 0
    err = capsys.readouterr().err
    assert 'magnets from ' in err and 'rig.yaml (no /rig/magnets in the bag)' in err
    assert 'rig.yaml (no /array/geometry in the bag)' in err
    a = calib_file.load_calibration(tmp_path / 'a.yaml')
    b = calib_file.load_calibration(tmp_path / 'b.yaml')
    assert a.actuator_remanence == pytest.approx(b.actuator_remanence, rel=1e-12)
    np.testing.assert_allclose(a.sensor_gain, b.sensor_gain, atol=1e-12)


def test_a_4x4_array_calibrates_without_a_rig_edit(nominal, tmp_path, capsys):
    """16 sensors in /array/geometry, 36 in config/rig.yaml: the nominal sensors of the
    calibration in force become identity for the bag's 16, and their gains are fitted."""
    c = (np.arange(4) - 1.5) * 0.10
    sensors = np.array([[x, y, 0.0] for y in c for x in c])
    truth = true_params(np.random.default_rng(41), n=16)
    q = sweep_joints(
        xs=(-0.2, 0.2), ys=(-0.2, 0.2), zs=(0.36,), directions=((1, 0), (0, 1), (-1, 0))
    )
    raw = calib_file.load_calibration(default_config_dir() / 'calibration.yaml')
    assert 'sensors' in raw.nominal  # the file in force leaves the sensors nominal
    msgs = sweep_bag_messages(
        q,
        truth,
        nominal.base_transform,
        nominal.flange_to_magnet_transform,
        calibration_text=calib_file.calibration_text(raw),
        sensors=sensors,
    )
    write_bag(tmp_path / 'b', [m for m in msgs if m[0] != '/rig/magnets'])
    out = tmp_path / 'cal.yaml'
    assert cli_calibrate.main([str(tmp_path / 'b'), '--out', str(out)]) == 0, capsys.readouterr()
    cal = calib_file.load_calibration(out)
    assert cal.sensor_ids == tuple(f's{i}' for i in range(16))
    P = calib_file.to_calib_params(cal)
    assert np.abs(P.sensor_gain - truth.sensor_gain).max() <= 1e-6  # noise-free bag
