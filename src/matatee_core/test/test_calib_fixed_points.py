"""calibration/fixed_points: the capsule step without a robot holding the probe. A sim run of
config/scenarios/fixed_points.yaml (probe in a fixture at known points, the actuator moving
250 mm above it; nominal profile) is fitted from the points alone (the known positions and
the IMU's roll and pitch), the actuator's field subtracted with its model: the capsule
moment, started 3 % off, lands on the sim's within 0.5 %; the points file is validated."""

import dataclasses
import math

import numpy as np
import pytest
from calib_helpers import WorldRecorder

from matatee_core.calibration import file as calib_file
from matatee_core.calibration import fixed_points as fp
from matatee_core.calibration.capsule import capsule_data_from_series, fit_capsule
from matatee_core.config import ConfigError, default_config_dir, load_rig
from matatee_core.localization.separation import ActuatorParams, actuator_field
from matatee_core.magnetics.magnets import cuboid_volume, moment_from_remanence
from matatee_core.sim.scenarios import build_world, load_scenario, scenario_dir

POINTS = (2, 7)  # (0, 0, 50 mm) and (0, 0, 100 mm)


@pytest.fixture(scope='module')
def run():
    scn = load_scenario(scenario_dir() / 'fixed_points.yaml')
    sp = scn.probe.script
    script = dataclasses.replace(sp, points=tuple(sp.points[i] for i in POINTS))
    probe = dataclasses.replace(scn.probe, script=script)
    scn = dataclasses.replace(scn, probe=probe, duration=len(POINTS) * sp.dwell)
    world = build_world(scn, physics_rate=500.0)
    rec = WorldRecorder(world)
    while world.t < scn.duration - 1e-9:
        rec.step(0.01)
    out = rec.arrays()
    cfg = world.config
    out['m_true'] = moment_from_remanence(
        cfg.probe.magnet_remanence, cuboid_volume(cfg.probe.magnet_size)
    )
    out['act'] = ActuatorParams.from_dimensions(
        cfg.actuator_diameter, cfg.actuator_length, cfg.actuator_remanence
    )
    out['world'], out['scn'] = world, scn
    return out


def test_capsule_moment_from_fixed_points(run):
    scn = run['scn']
    sp = scn.probe.script
    pts = fp.points_from_dict(
        {
            'points': [{'position': list(p)} for p in sp.points],
            'dwell': sp.dwell,
            'settle': 1.0,
        },
        'test points',
    )
    # windows are from the first array sample; the sim's first is at ~0.01 s
    t_p, p_c, R_c = fp.pose_series(pts, 0.0)
    idx = np.clip(np.searchsorted(run['tp'], run['t'], side='right') - 1, 0, len(run['tp']) - 1)
    sensors = run['world'].array.positions
    B_act = np.array(
        [actuator_field(sensors, run['pa'][k], run['Ra'][k][:, 2], run['act']) for k in idx]
    )
    # the sensor correction a sweep would have fitted: here the sim's own gains and offsets
    # (an uncorrected 0.5 % gain error on the actuator's ~1 mT is ~2 % of the capsule's field)
    arr = run['world'].array
    G = np.einsum('ni,nji->nij', arr.gain, arr.misalignment)
    rig = load_rig(default_config_dir() / 'rig.yaml')
    cal0 = calib_file.load_calibration(default_config_dir() / 'calibration.yaml', rig)
    P = calib_file.to_calib_params(cal0).replace(sensor_gain=G, sensor_offset=arr.offset)
    cal = calib_file.with_params(cal0, P, sections=('sensors',))
    keep = fp.in_windows(pts, 0.0, run['t'])
    assert 0 < keep.sum() < keep.size
    data = capsule_data_from_series(
        run['t'][keep],
        run['field'][keep],
        run['status'][keep],
        t_p,
        p_c,
        R_c,
        sensors,
        noise_std=run['world'].config.array.noise_std,
        t_imu=run['ti'],
        roll=run['rp'][:, 0],
        pitch=run['rp'][:, 1],
        frame='imu',
        calibration=cal,
        actuator_field=B_act[keep],
        source='fixed points',
    )
    assert data.n_poses > 100
    # only samples inside the windows (the probe at a known point)
    d = np.linalg.norm(data.positions[:, None] - np.array(sp.points)[None], axis=2).min(axis=1)
    assert d.max() < 1e-12
    m0 = 1.03 * run['m_true']
    fit = fit_capsule(data, m0, (0.0, 0.0))
    assert fit.status['capsule.moment'] == 'fitted'
    assert abs(fit.moment - run['m_true']) < 0.005 * run['m_true']
    assert abs(fit.moment - run['m_true']) < 0.2 * abs(m0 - run['m_true'])
    # the nominal capsule's axis is the probe's z: no tilt beyond the fit's noise
    assert all(abs(t) < math.radians(0.5) for t in fit.values()[1])


def test_pose_series_holds_each_point_inside_its_window_only():
    pts = fp.points_from_dict(
        {
            'points': [
                {'position': [0.1, 0.0, 0.05], 'rpy': [0.0, 0.0, 0.5], 't': [1.0, 2.0]},
                {'position': [0.0, 0.1, 0.10]},
            ],
            'dwell': 3.0,
            'start': 2.0,
        }
    )
    assert pts[1].window == (5.0, 8.0)  # start + 1 dwell
    t, p, R = fp.pose_series(pts, 100.0, rate=10.0)
    assert t[0] == 101.0 and t[-1] == 108.0 and np.all(np.diff(t) >= 0)
    assert not np.any((t > 102.0) & (t < 105.0))
    np.testing.assert_array_equal(p[t <= 102.0], np.tile([0.1, 0.0, 0.05], ((t <= 102.0).sum(), 1)))
    c, s = math.cos(0.5), math.sin(0.5)
    np.testing.assert_allclose(R[0], [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)


@pytest.mark.parametrize(
    'data, match',
    [
        ([], 'expected a mapping'),
        ({'points': []}, 'points: expected a non-empty list'),
        ({'points': [{'position': [0, 0]}]}, r'points\[0\]\.position: expected a list of 3'),
        ({'points': [{'position': [0, 0, 0]}]}, r'points\[0\]\.t: missing'),
        ({'points': [{'position': [0, 0, 0], 't': [2, 1]}]}, 't_end > t_start'),
        ({'points': [{'position': [0, 0, 0], 'yaw': 1}]}, r'points\[0\]: expected'),
        ({'points': [{'position': [0, 0, 0]}], 'dwell': -1}, 'dwell: expected a finite'),
        ({'points': [{'position': [0, 0, 0]}], 'speed': 1}, 'speed: unknown key'),
    ],
)
def test_bad_points_files_are_refused_by_key(data, match):
    with pytest.raises(ConfigError, match=match):
        fp.points_from_dict(data, 'pts.yaml')
