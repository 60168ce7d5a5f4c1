"""config/<node>.yaml holds each node's declared defaults, nothing else: the same keys (a YAML key
the node does not declare, or a declared one the file leaves out, fails) and the same values
(the code default is the one place a value is set; docs/tuning.md says why it is what it is).

Each node is built in-process with no parameters given; Parameters.declare is wrapped to record
every default as declared (a node that then stops at start, replay_node without a bag, has
declared them all by then)."""

import importlib
import math

import pytest
import rclpy
import yaml

from matatee_common import params, testing
from matatee_core import config as core_config

pytestmark = pytest.mark.dds

NODES = {
    'controller_node': 'matatee_control.controller_node:ControllerNode',
    'teleop_node': 'matatee_control.teleop_node:TeleopNode',
    'trajectory_node': 'matatee_control.trajectory_node:TrajectoryNode',
    'localization_node': 'matatee_localization.localization_node:LocalizationNode',
    'imu_node': 'matatee_drivers.imu_node:ImuNode',
    'recorder_node': 'matatee_drivers.recorder_node:RecorderNode',
    'sensor_array_node': 'matatee_drivers.sensor_array_node:SensorArrayNode',
    'ur5_node': 'matatee_drivers.ur5_node:UR5Node',
    'replay_node': 'matatee_sim.replay_node:ReplayNode',
    'sim_node': 'matatee_sim.sim_node:SimNode',
}


@pytest.fixture(scope='module')
def domain():
    return testing.fresh_domain_id()


def _flatten(table, prefix=''):
    for key, value in table.items():
        if isinstance(value, dict):
            yield from _flatten(value, f'{prefix}{key}.')
        else:
            yield f'{prefix}{key}', value


def declared_defaults(name, monkeypatch) -> dict:
    """name -> default of every parameter the node declares through Parameters."""
    recorded = {}
    declare = params.Parameters.declare

    def recording(self, key, default, *args, **kwargs):
        recorded[key] = default
        return declare(self, key, default, *args, **kwargs)

    monkeypatch.setattr(params.Parameters, 'declare', recording)
    module, cls = NODES[name].split(':')
    node_class = getattr(importlib.import_module(module), cls)
    rclpy.init(args=['--ros-args'])
    try:
        try:
            node = node_class()
        except (params.ParameterError, ValueError, OSError):
            node = None  # stopped after its declarations (replay_node: no bag given)
        if node is not None:
            params._close(node)
    finally:
        rclpy.shutdown()
    return recorded


def same(yaml_value, default) -> bool:
    """Equal as the node would take it: floats to 1e-12 (a YAML literal of math.radians(3)
    may round the last digit), lists elementwise, everything else exactly and of its type."""
    if isinstance(default, (list, tuple)):
        return (
            isinstance(yaml_value, list)
            and len(yaml_value) == len(default)
            and all(same(a, b) for a, b in zip(yaml_value, default))
        )
    if isinstance(default, float):
        return (
            isinstance(yaml_value, (int, float))
            and not isinstance(yaml_value, bool)
            and math.isclose(yaml_value, default, rel_tol=1e-12, abs_tol=0.0)
        )
    return type(yaml_value) is type(default) and yaml_value == default


@pytest.mark.parametrize('name', sorted(NODES))
def test_yaml_values_are_the_declared_defaults(name, domain, monkeypatch):
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    path = core_config.default_config_dir() / f'{name}.yaml'
    data = yaml.safe_load(path.read_text())
    assert list(data) == [name], f'{path}: one entry, named for the node'
    given = dict(_flatten(data[name]['ros__parameters']))
    defaults = declared_defaults(name, monkeypatch)
    undeclared = sorted(set(given) - set(defaults))
    missing = sorted(set(defaults) - set(given))
    assert not undeclared, f'{path}: keys {name} does not declare: {undeclared}'
    assert not missing, f'{path}: declared parameters missing from the file: {missing}'
    differ = {k: (given[k], defaults[k]) for k in sorted(given) if not same(given[k], defaults[k])}
    assert not differ, f'{path}: YAML value != declared default (yaml, code): {differ}'


def test_same_compares_as_the_node_takes_values():
    assert same(0.05235987755982988, math.radians(3.0))
    assert same([5.0, 8.0, 2.0], [5.0, 8.0, 2.0]) and not same([5.0, 8.0], [5.0, 8.0, 2.0])
    assert not same(0.00873, math.radians(0.5))
    assert not same(True, 1) and not same(1, True) and not same('1', 1)
