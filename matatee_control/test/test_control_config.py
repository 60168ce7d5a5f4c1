"""config/<node>.yaml of each control node: the same parameter names as the node declares, each
commented, and loadable (types and ranges accepted by the node itself)."""

import re

import pytest
import rclpy
import yaml
from control_support import CONFIG

from matatee_common import testing

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

NODES = {
    'controller_node': 'matatee_control.controller_node:ControllerNode',
    'teleop_node': 'matatee_control.teleop_node:TeleopNode',
    'trajectory_node': 'matatee_control.trajectory_node:TrajectoryNode',
}


@pytest.mark.parametrize('name', sorted(NODES))
def test_yaml_matches_declared_parameters_and_loads(name, monkeypatch):
    path = CONFIG / f'{name}.yaml'
    data = yaml.safe_load(path.read_text())
    assert list(data) == [name]
    values = data[name]['ros__parameters']
    # every parameter line carries its comment (unit + meaning; the value is the default:
    # matatee_common/test/test_config_defaults.py)
    for line in path.read_text().splitlines():
        m = re.match(r'^    (\w+):', line)
        if m:
            assert '#' in line, f'{name}: {m.group(1)} has no comment'

    monkeypatch.setenv('ROS_DOMAIN_ID', str(testing.fresh_domain_id()))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    module, cls = NODES[name].split(':')
    node_class = getattr(__import__(module, fromlist=[cls]), cls)
    rclpy.init(args=['--ros-args', '--params-file', str(path)])  # the nodes use the default context
    try:
        node = node_class()
        try:
            # minus rclpy's own (use_sim_time, start_type_description_service)
            declared = {
                n
                for n in node._parameters
                if n not in ('use_sim_time', 'start_type_description_service')
            }
            assert declared == set(values), declared ^ set(values)
            for key, value in values.items():
                got = node.get_parameter(key).value
                got = list(got) if isinstance(got, (list, tuple)) or hasattr(got, 'tolist') else got
                assert got == value, key
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown()
