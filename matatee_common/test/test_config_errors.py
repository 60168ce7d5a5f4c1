"""Configuration errors of every node (matatee_common.params.run_node), each node a separate
process started from its installed executable: an undeclared parameter given to the node by
name (params file entry or -p), a missing or malformed --params-file, and a file a parameter
names that cannot be read. Each stops the node at start with exit status 2 and one line on
stderr naming the key or the file, never a traceback. A key under the `/**` wildcard is shared
with other nodes and does not stop it."""

import subprocess

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray

from matatee_common import testing, topics

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

CONTROLLER = ('matatee_control', 'controller_node')
LOCALIZATION = ('matatee_localization', 'localization_node')
SIM = ('matatee_sim', 'sim_node')
TRAJECTORY = ('matatee_control', 'trajectory_node')


@pytest.fixture(scope='module')
def domain():
    """One domain id for every start of this module (a machine has 90): each node stops before
    it talks to anyone."""
    return testing.fresh_domain_id()


def start_failure(domain, node, ros_args, timeout=120.0):
    """(exit status, stderr) of a node started with these ROS arguments, which must stop it."""
    package, name = node
    cmd = [str(testing.executable(package, name)), '--ros-args', *ros_args]
    proc = subprocess.run(
        cmd, env=testing.ros_env(domain), capture_output=True, text=True, timeout=timeout
    )
    return proc.returncode, proc.stderr


def assert_configuration_error(code, stderr, *named):
    """Exit 2, one `configuration error` line naming everything in `named`, no traceback."""
    assert code == 2, stderr
    assert 'Traceback' not in stderr, stderr
    lines = [ln for ln in stderr.splitlines() if 'configuration error' in ln]
    assert len(lines) == 1, stderr
    for text in named:
        assert text in lines[0], stderr


def params_file(tmp_path, text, name='params.yaml'):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize(
    'node, typo, nearest',
    [
        (CONTROLLER, 'state_timout', 'state_timeout'),
        (LOCALIZATION, 'lost_timout', 'lost_timeout'),
        (SIM, 'rate_facter', 'rate_factor'),
    ],
)
def test_an_undeclared_key_under_the_node_name_stops_it(domain, tmp_path, node, typo, nearest):
    path = params_file(tmp_path, f'{node[1]}:\n  ros__parameters:\n    {typo}: 0.5\n')
    assert_configuration_error(
        *start_failure(domain, node, ['--params-file', path]),
        f"unknown parameter '{typo}'",
        f"nearest declared: '{nearest}'",
    )


def test_an_undeclared_key_under_a_namespaced_or_nested_entry_stops_it(domain, tmp_path):
    for text in (
        '/**/controller_node:\n  ros__parameters:\n    team:\n      kp_z: 1.0\n',
        '/:\n  controller_node:\n    ros__parameters:\n      team:\n        kp_z: 1.0\n',
    ):
        path = params_file(tmp_path, text)
        assert_configuration_error(
            *start_failure(domain, CONTROLLER, ['--params-file', path]),
            "unknown parameter 'team.kp_z'",
        )


def test_an_undeclared_key_on_the_command_line_stops_it(domain):
    assert_configuration_error(
        *start_failure(domain, LOCALIZATION, ['-p', 'min_sensor:=8']),
        "unknown parameter 'min_sensor'",
        "nearest declared: 'min_sensors'",
    )


def test_a_key_under_the_wildcard_is_shared_and_does_not_stop_the_node(tmp_path):
    """`/**` keys are for every node; this one is controller_node's own typo-free config plus a
    key only another node could declare. The node runs: its /diagnostics arrive."""
    path = params_file(
        tmp_path,
        '/**:\n  ros__parameters:\n    background_source: topic\n'
        'controller_node:\n  ros__parameters:\n    state_timeout: 0.1\n',
    )
    domain = testing.fresh_domain_id()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    listener = rclpy.create_node('config_test', context=context)
    seen = []
    listener.create_subscription(
        DiagnosticArray, topics.DIAGNOSTICS, lambda m: seen.extend(s.name for s in m.status), 10
    )
    node = testing.NodeProcess(*CONTROLLER, domain, params_file=path)
    try:
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(listener)
        running = False
        for _ in range(3000):  # up to ~60 s: the node's first report, or its exit
            executor.spin_once(timeout_sec=0.02)
            running = any(name.startswith('controller_node') for name in seen)
            if running or not node.alive():
                break
        assert running and node.alive(), node.output()
    finally:
        node.stop()
        listener.destroy_node()
        rclpy.shutdown(context=context)


@pytest.mark.parametrize(
    'text, named',
    [
        (None, ['cannot read', 'No such file']),  # missing
        ('controller_node:\n  ros__parameters:\n    kp: [1, 2\n', ['invalid YAML']),  # YAML syntax
        ('controller_node:\n  state_timeout: 0.1\n', ['ros__parameters']),  # not a params file
    ],
)
def test_a_missing_or_malformed_params_file(domain, tmp_path, text, named):
    path = tmp_path / 'controller.yaml'
    if text is not None:
        path.write_text(text)
    assert_configuration_error(
        *start_failure(domain, CONTROLLER, ['--params-file', str(path)]), str(path), *named
    )


@pytest.mark.parametrize(
    'node, params',
    [
        (CONTROLLER, {'rig_file': '{missing}'}),
        (CONTROLLER, {'calibration_file': '{missing}'}),
        (LOCALIZATION, {'background_source': 'file', 'background_file': '{missing}'}),
        (LOCALIZATION, {'background_source': 'file', 'background_file': '{garbage}'}),
        (LOCALIZATION, {'calibration_file': '{missing}'}),
        (SIM, {'scenario': '{missing}'}),
        (SIM, {'truth_calibration_file': '{missing}'}),
        (TRAJECTORY, {'path': 'centreline', 'centreline_file': '{missing}'}),
    ],
)
def test_a_file_that_cannot_be_read(domain, tmp_path, node, params):
    files = {
        'missing': str(tmp_path / 'no_such_file.yaml'),
        'garbage': str(tmp_path / 'garbage.npz'),
    }
    (tmp_path / 'garbage.npz').write_bytes(b'not an npz archive\n')
    args = []
    for key, value in params.items():
        args += ['-p', f'{key}:={value.format(**files)}']
    named = [v.format(**files) for v in params.values() if v.startswith('{')]
    assert_configuration_error(*start_failure(domain, node, args), *named)


def test_a_scenario_whose_centreline_is_missing(domain, tmp_path):
    """The sim's scenario names its own file (the tube's centreline), relative to itself."""
    from matatee_core.sim import scenarios as sim_scenarios

    text = (sim_scenarios.scenario_dir() / 'esophagus.yaml').read_text()
    scenario = params_file(
        tmp_path, text.replace('../esophagus_centreline.csv', 'gone.csv'), 'esophagus.yaml'
    )
    assert_configuration_error(
        *start_failure(domain, SIM, ['-p', f'scenario:={scenario}']), 'gone.csv'
    )
