"""Rig configuration: the shipped file loads; every kind of bad value is a ConfigError that
names the file, the key and the value."""

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from matatee_core import config

RIG = Path(__file__).resolve().parents[3] / 'config' / 'rig.yaml'


@pytest.fixture
def rig_dict():
    return yaml.safe_load(RIG.read_text())


def test_shipped_rig_matches_the_paper():
    rig = config.load_rig(RIG)
    assert rig.array.count == 36
    xs = np.unique(rig.array.positions[:, 0])
    np.testing.assert_allclose(xs, [-0.3, -0.18, -0.06, 0.06, 0.18, 0.3])
    np.testing.assert_allclose(np.diff(xs), 0.12)
    assert rig.capsule.shape == 'cuboid' and rig.actuator.shape == 'cylinder'
    # docs/paper-errata.md E8: about 3.8 and 600 A m^2 from Br V / mu0.
    assert 3.6 < rig.capsule.moment < 4.0
    assert 580 < rig.actuator.moment < 640
    # 9 boards x 4 sensors, each id once.
    assert len(set(rig.array.sensor_ids)) == 36
    assert {s[:2] for s in rig.array.sensor_ids} == {f'b{b}' for b in range(9)}


def test_moment_override_wins(rig_dict):
    rig_dict['actuator']['moment'] = 598.5
    assert config.rig_from_dict(rig_dict).actuator.moment == 598.5


def _bad(rig_dict, path, value):
    d = copy.deepcopy(rig_dict)
    node = d
    for k in path[:-1]:
        node = node[k]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


@pytest.mark.parametrize(
    'path, value, words',
    [
        (('capsule', 'dimensions'), [0.02, -0.015, 0.011], r'capsule.dimensions\[1\]: must be > 0'),
        (('capsule', 'dimensions'), [0.02, 0.015], 'expected a list of 3'),
        (('actuator', 'remanence'), float('nan'), 'actuator.remanence: must be finite'),
        (('actuator', 'remanence'), 13.5, 'actuator.remanence: must be <= 2.0'),
        (('actuator', 'shape'), 'sphere', 'actuator.shape'),
        (('array', 'lsb'), 'fast', 'array.lsb: expected a number'),
        (('array', 'rate'), True, 'array.rate: expected a number'),
        (('array', 'boards'), 4, 'does not divide'),
        (('flange_to_magnet',), 0.0, 'flange_to_magnet: must be > 0'),
        (('probe_workspace', 'hi'), [0.25, 0.25, 0.01], 'hi must exceed lo'),
        (('earth_field',), [0.0, 0.0, 0.5], 'not an environmental field'),
        (('capsule', 'colour'), 'red', r"unknown key\(s\) \['colour'\]"),
        (('probe_mass',), KeyError, r"missing key\(s\) \['probe_mass'\]"),
        (('actuator_command_limit',), KeyError, r"missing key\(s\) \['actuator_command_limit'\]"),
        (
            ('actuator_command_limit', 'max_distance'),
            0.0,
            'actuator_command_limit.max_distance: must be > 0',
        ),
        (
            ('actuator_command_limit', 'max_distance'),
            float('inf'),
            'actuator_command_limit.max_distance: must be finite',
        ),
        (
            ('actuator_command_limit', 'max_angle'),
            4.0,
            'actuator_command_limit.max_angle: must be <= 3.14',
        ),
        (('actuator_command_limit', 'max_angle'), KeyError, r"missing key\(s\) \['max_angle'\]"),
        (('actuator_command_limit', 'max_speed'), 0.25, r"unknown key\(s\) \['max_speed'\]"),
    ],
)
def test_bad_values_are_named(rig_dict, path, value, words):
    with pytest.raises(config.ConfigError, match=words) as err:
        config.rig_from_dict(_bad(rig_dict, path, value), source='rig-under-test.yaml')
    assert 'rig-under-test.yaml' in str(err.value)


def test_missing_and_unparsable_files_are_named(tmp_path):
    with pytest.raises(config.ConfigError, match='cannot read'):
        config.load_rig(tmp_path / 'nope.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('array: [unclosed\n')
    with pytest.raises(config.ConfigError, match='bad.yaml: invalid YAML'):
        config.load_rig(bad)


def test_box_contains():
    rig = config.load_rig(RIG)
    assert rig.probe_workspace.contains([0.0, 0.0, 0.1])
    assert not rig.probe_workspace.contains([0.0, 0.0, 0.5])
    assert not rig.probe_workspace.contains([np.nan, 0.0, 0.1])


def test_arm_base_pose_is_the_reachable_default_mount():
    from matatee_core.arm import actuator_arm

    rig = config.load_rig(RIG)
    np.testing.assert_allclose(
        rig.arm_base_pose(), np.array(actuator_arm.DEFAULT_BASE_POSE_WORLD), atol=1e-12
    )
