"""matatee_common.params.finite_vector: the array check the nodes share."""

import math

import pytest

from matatee_common.params import ParameterError, finite_vector


def test_finite_vector_accepts_n_finite_numbers_and_names_the_parameter_otherwise():
    check = finite_vector('kp', 3, minimum=0.0, what='numbers (x, y, z in {W})')
    check([5.0, 5, 0.0])
    for bad in (
        [1.0, 2.0],
        [1.0, 2.0, 3.0, 4.0],
        [1.0, math.nan, 2.0],
        [1.0, -0.1, 2.0],
        [1.0, math.inf, 2.0],
    ):
        with pytest.raises(
            ParameterError, match=r"'kp' must be 3 finite numbers \(x, y, z in \{W\}\) >= 0"
        ):
            check(bad)
    finite_vector('tool_offset', 6)([-1.0, 0, 0, 0, 0, 0])  # no minimum: negatives allowed
    with pytest.raises(ParameterError, match="'mount_rpy' must be 3 finite angles in rad"):
        finite_vector('mount_rpy', 3, what='angles in rad')([0.0, 0.0])


def test_params_files_are_read_from_the_ros_argument_sections_only():
    from matatee_common.params import ros_params_files

    argv = [
        'node',
        '--params-file',
        'not-ros.yaml',
        '--ros-args',
        '--params-file',
        'a.yaml',
        '-p',
        'x:=1',
        '--',
        '--params-file',
        'app.yaml',
        '--ros-args',
        '--params-file',
        'b.yaml',
    ]
    assert ros_params_files(argv) == ['a.yaml', 'b.yaml']


def test_wildcard_keys_are_shared_unless_the_node_is_named_too():
    from matatee_common.params import shared_parameter_keys

    data = {
        '/**': {
            'ros__parameters': {
                'use_sim_time': True,
                'rig_file': 'a.yaml',
                'team': {'accel_noise': 5.0},
            }
        },
        '/ns/*': {'ros__parameters': {'port': '/dev/x'}},
        'controller_node': {'ros__parameters': {'rig_file': 'b.yaml'}},
        '/': {'other_node': {'ros__parameters': {'speed': 1.0}}},
    }
    assert shared_parameter_keys([data], 'controller_node') == {
        'use_sim_time',
        'team.accel_noise',
        'port',
    }
    # named for this node (nested namespace form, or a wildcard namespace): not shared
    assert shared_parameter_keys(
        [data, {'/**/other_node': {'ros__parameters': {'port': 1}}}], 'other_node'
    ) == {'use_sim_time', 'rig_file', 'team.accel_noise'}


def test_read_file_names_the_parameter_and_the_file(tmp_path):
    import numpy as np

    from matatee_common.params import read_file

    good = tmp_path / 'good.npz'
    np.savez(good, a=np.arange(3))
    assert read_file('background_file', good, lambda p: np.load(p)['a'].tolist()) == [0, 1, 2]
    for path, why in (
        (tmp_path / 'missing.npz', 'No such file'),
        (good, 'is not a file in the archive'),
    ):
        with pytest.raises(
            ParameterError, match=f"parameter 'background_file': cannot use {path}: .*{why}"
        ):
            read_file('background_file', path, lambda p: np.load(p)['b'])
