"""calib_file: the versioned calibration YAML: round trip, the nominal file,
resolution with rig.yaml, and errors that name the key."""

import copy
import math

import numpy as np
import pytest
import yaml
from calib_helpers import true_params

from matatee_core.calibration import file as cfile
from matatee_core.config import ConfigError, default_config_dir, load_rig
from matatee_core.rotation import rpy_to_matrix

CONFIG = default_config_dir()


@pytest.fixture(scope='module')
def rig():
    return load_rig(CONFIG / 'rig.yaml')


@pytest.fixture(scope='module')
def fitted(rig):
    rng = np.random.default_rng(21)
    P = true_params(rng)
    cal = cfile.nominal_calibration(rig)
    std = {
        'actuator.remanence': 2e-5,
        'actuator.axis_tilt': np.array([1e-5, 2e-5]),
        'actuator.magnet_offset': np.array([1e-6, 2e-6, 3e-6]),
        'base.xyz': np.array([1e-5, 1e-5, 2e-5]),
        'base.rpy': np.array([1e-6, 1e-6, 1e-6]),
        'sensors.gain': np.full((36, 3, 3), 1e-5),
        'sensors.offset': np.full((36, 3), 1e-9),
    }
    det = {
        'actuator.remanence': True,
        'actuator.axis_tilt': True,
        'actuator.magnet_offset': (True, True, False),
        'base.xyz': (True, True, False),
        'base.rpy': True,
        'sensors.gain': (True,) * 35 + (False,),
        'sensors.offset': (True,) * 36,
    }
    cal = cfile.with_params(
        cal,
        P,
        std=std,
        determined=det,
        source_bag='bags/x_calibration_sweep',
        fit={'residual_rms_after_uT': [0.03] * 3, 'rank': 443},
    )
    cal = cfile.with_capsule(
        cal,
        3.81,
        (0.01, -0.02),
        std={'capsule.moment': 0.001},
        determined={'capsule.moment': True, 'capsule.axis_tilt': True},
    )
    return P, cal


def test_nominal_file_loads_and_resolves_to_rig_values(rig):
    cal = cfile.load_calibration(CONFIG / 'calibration.yaml')
    assert cal.schema_version == 1 and cal.nominal == {'actuator', 'base', 'sensors', 'capsule'}
    with pytest.raises(ValueError, match='nominal'):
        cal.base_transform
    r = cfile.load_calibration(CONFIG / 'calibration.yaml', rig)
    assert r.resolved
    assert r.actuator_remanence == rig.actuator.remanence
    assert np.array_equal(r.actuator_magnet_offset, [0.0, 0.0, rig.flange_to_magnet])
    assert np.allclose(r.base_transform[:3, :3], rpy_to_matrix(*rig.arm_base_rpy), atol=0)
    assert np.array_equal(r.base_transform[:3, 3], rig.arm_base_xyz)
    assert np.array_equal(r.flange_to_magnet_transform[:3, :3], np.eye(3))
    assert r.sensor_ids == rig.array.sensor_ids
    assert np.array_equal(r.sensor_gain, np.tile(np.eye(3), (36, 1, 1)))
    assert r.capsule_moment == rig.capsule.moment
    b = np.random.default_rng(0).normal(size=(36, 3))
    assert np.array_equal(r.correct_field(b), b)


def test_round_trip_is_exact(fitted, tmp_path):
    P, cal = fitted
    path = cfile.save_calibration(cal, tmp_path / 'sub' / 'calibration.yaml')
    back = cfile.load_calibration(path)
    assert back.resolved
    assert back.source_bag == 'bags/x_calibration_sweep' and back.date == cal.date
    assert back.actuator_remanence == P.remanence
    assert np.array_equal(back.actuator_axis_tilt, P.axis_tilt)
    assert np.array_equal(back.sensor_gain, P.sensor_gain)
    assert np.array_equal(back.sensor_offset, P.sensor_offset)
    assert np.allclose(rpy_to_matrix(*back.base_rpy), P.base_rotation, atol=1e-15)
    assert back.capsule_moment == 3.81 and np.array_equal(back.capsule_axis_tilt, [0.01, -0.02])
    assert back.determined['actuator.magnet_offset'] == (True, True, False)
    assert back.determined['sensors.gain'][35] is False
    assert back.std['actuator.remanence'] == 2e-5
    assert np.array_equal(back.std['sensors.gain'], np.full((36, 3, 3), 1e-5))
    assert back.std['capsule.axis_tilt'] is None
    assert back.fit['rank'] == 443
    # the pose chain of the file is the one of the parameters
    T = back.base_transform @ back.flange_to_magnet_transform
    assert np.allclose(T[:3, 3], P.base_rotation @ P.magnet_offset + P.base_position, atol=1e-15)


def test_recorded_text_parses_back(fitted, rig):
    _, cal = fitted
    text = cfile.calibration_text(cal)
    assert text.startswith('#') and cfile.CALIBRATION_TOPIC in text
    again = cfile.parse_calibration_text(text, 'bag:/rig/calibration', rig)
    assert np.array_equal(again.sensor_gain, cal.sensor_gain)


@pytest.fixture(scope='module')
def fitted_dict(fitted):
    return yaml.safe_load(cfile.calibration_text(fitted[1]))


def _mutated(d, fn):
    d = copy.deepcopy(d)
    fn(d)
    return d


@pytest.mark.parametrize(
    'mutate, key',
    [
        (lambda d: d.update(schema_version=2), 'schema_version'),
        (lambda d: d.update(extra=1), 'extra'),
        (lambda d: d.pop('date'), 'date'),
        (lambda d: d.update(date='yesterday'), 'date'),
        (lambda d: d['actuator']['remanence'].update(value='1.3'), 'actuator.remanence.value'),
        (
            lambda d: d['actuator']['remanence'].update(value=float('nan')),
            'actuator.remanence.value',
        ),
        (lambda d: d['actuator']['axis_tilt'].update(value=[0.0]), 'actuator.axis_tilt.value'),
        (
            lambda d: d['actuator']['magnet_offset'].update(std=[1.0, -1.0, 0.0]),
            'actuator.magnet_offset.std',
        ),
        (lambda d: d['base']['xyz'].update(determined='yes'), 'base.xyz.determined'),
        (lambda d: d['base'].pop('rpy'), 'base.rpy'),
        (
            lambda d: d['sensors']['entries'][3].update(gain=[[1, 0, 0], [0, 1, 0], [0, 0, 0]]),
            r'sensors.entries\[3\].gain',
        ),
        (lambda d: d['sensors']['entries'][4].update(id='b0s0'), 'duplicate sensor ids'),
        (lambda d: d['sensors']['entries'][2].pop('offset'), r'sensors.entries\[2\].offset'),
        (lambda d: d['capsule']['moment'].update(value=-3.8), 'capsule.moment.value'),
        (lambda d: d.update(base='nominl'), 'base'),
    ],
)
def test_bad_values_are_config_errors_naming_the_key(fitted_dict, mutate, key):
    d = _mutated(fitted_dict, mutate)
    with pytest.raises(ConfigError, match=key):
        cfile.calibration_from_dict(d, 'cal.yaml')


def test_sensor_count_must_match_the_rig(fitted_dict, rig):
    d = _mutated(fitted_dict, lambda d: d['sensors']['entries'].pop())
    cal = cfile.calibration_from_dict(d, 'cal.yaml')
    with pytest.raises(ConfigError, match='35 entries, the rig has 36'):
        cfile.resolve_calibration(cal, rig)


def test_invalid_yaml_and_missing_file(tmp_path):
    p = tmp_path / 'bad.yaml'
    p.write_text('schema_version: [1\n')
    with pytest.raises(ConfigError, match='bad.yaml'):
        cfile.load_calibration(p)
    with pytest.raises(ConfigError, match='cannot read'):
        cfile.load_calibration(tmp_path / 'none.yaml')


def test_to_calib_params_and_moment(fitted):
    P, cal = fitted
    Q = cfile.to_calib_params(cal)
    assert np.array_equal(Q.sensor_gain, P.sensor_gain) and Q.remanence == P.remanence
    from matatee_core.magnetics.magnets import cylinder_volume, moment_from_remanence

    v = cylinder_volume(0.09, 0.09)
    assert cfile.actuator_moment(cal, v) == moment_from_remanence(P.remanence, v)
    a = cfile.capsule_axis_in_probe(cal)
    assert abs(np.linalg.norm(a) - 1) < 1e-15 and abs(a[1] - math.sin(-0.01) * 1) < 1e-15
