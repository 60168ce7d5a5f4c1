"""sim_node as a separate process over DDS: a command far from the arm (inside W) is refused as
ur5_node refuses it, with rig.yaml's shared limit, and the arm holds; one within the limit still
moves it; a second publisher on /actuator/command or /actuator/pose is reported on /diagnostics."""

import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped

from matatee_common import conversions as cv
from matatee_common import qos, testing, topics
from matatee_core.config import default_config_dir, load_rig
from matatee_msgs.msg import ActuatorCommand

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

RIG = load_rig(default_config_dir() / 'rig.yaml')
LIMIT = RIG.actuator_command_limit
DOWN = [0.0, 0.0, -1.0]


class Probe:
    """The test's side of the graph: /actuator/pose and /diagnostics in, commands out."""

    def __init__(self, node):
        self.node = node
        self.poses = []
        self.diag = {}
        self.reports = 0
        node.create_subscription(
            PoseStamped,
            topics.ACTUATOR_POSE,
            lambda m: self.poses.append(cv.pose_to_numpy(m.pose)[0]),
            qos.SENSOR,
        )
        node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, 50)
        self.pub = node.create_publisher(ActuatorCommand, topics.ACTUATOR_COMMAND, qos.STATE)

    def _on_diag(self, msg):
        for st in msg.status:
            self.diag[st.name] = (st.level[0], st.message, {kv.key: kv.value for kv in st.values})
        self.reports += 1

    def value(self, name, key, default=None):
        return self.diag.get(name, (None, None, {}))[2].get(key, default)

    def until(self, predicate, timeout):
        return testing.spin_until(self.node, predicate, timeout)

    def command(self, p_a, status=ActuatorCommand.STATUS_OK):
        self.pub.publish(
            cv.command_msg(time.time(), p_a, DOWN, [0] * 3, [0] * 3, [0] * 3, [0] * 3, status)
        )


@pytest.fixture
def sim():
    domain = testing.fresh_domain_id()
    rclpy.init(domain_id=domain)
    node = rclpy.create_node('sim_limit_test')
    probe = Probe(node)
    try:
        with testing.NodeProcess(
            'matatee_sim', 'sim_node', domain, params={'scenario': 'line'}
        ) as proc:
            assert probe.until(
                lambda: (
                    len(probe.poses) > 20
                    and probe.pub.get_subscription_count() > 0
                    and 'sim_node: world' in probe.diag
                ),
                40,
            ), proc.output()
            probe.proc = proc
            yield probe
            assert proc.alive(), proc.output()
    finally:
        node.destroy_node()
        rclpy.shutdown()


def _far_inside_w(p0, distance):
    """A point `distance` from p0 towards the corner of W farthest from it (inside W)."""
    lo, hi = RIG.actuator_workspace.lo, RIG.actuator_workspace.hi
    corner = np.where(np.abs(lo - p0) > np.abs(hi - p0), lo, hi)
    assert np.linalg.norm(corner - p0) > distance
    return p0 + distance * (corner - p0) / np.linalg.norm(corner - p0)


def test_a_far_command_inside_w_is_refused_and_the_arm_holds(sim):
    p0 = sim.poses[-1]
    far = _far_inside_w(p0, 0.331)  # the 331 mm, inside W
    assert RIG.actuator_workspace.contains(far)
    sim.command(far)  # one command, as in the issue
    assert sim.until(lambda: int(sim.value('sim_node: world', 'refused_too_far', 0)) == 1, 10), (
        sim.proc.output()
    )
    assert float(sim.value('sim_node: world', 'refused_too_far_distance_m')) == pytest.approx(
        0.331, abs=1e-4
    )
    assert sim.diag['sim_node: world'][0] == 1 and '331.0 mm' in sim.diag['sim_node: world'][1]
    # The arm stays where it was for the next 100 poses (0.8 s at 125 Hz): not even a start.
    n = len(sim.poses)
    assert sim.until(lambda: len(sim.poses) > n + 100, 10)
    assert max(np.linalg.norm(p - p0) for p in sim.poses[n:]) < 1e-6
    # A command within the limit still moves it there.
    near = p0 + 0.8 * LIMIT.max_distance * (far - p0) / np.linalg.norm(far - p0)
    for _ in range(3):
        sim.command(near)
    assert sim.until(lambda: np.linalg.norm(sim.poses[-1] - near) < 1e-3, 15), sim.proc.output()
    assert int(sim.value('sim_node: world', 'refused_too_far')) == 1
    assert 'refused' in sim.proc.output() and '331.0 mm' in sim.proc.output()
    # HOLD and ESTOP are holds wherever their pose field points: counted as holds, not refused.
    holds = int(sim.value('sim_node: world', 'holds'))
    sim.command(far, ActuatorCommand.STATUS_HOLD)
    sim.command(far, ActuatorCommand.STATUS_ESTOP)
    assert sim.until(lambda: int(sim.value('sim_node: world', 'holds')) == holds + 2, 10)
    assert int(sim.value('sim_node: world', 'refused_too_far')) == 1
    assert np.linalg.norm(sim.poses[-1] - near) < 1e-3


def test_a_second_publisher_on_command_or_pose_is_reported(sim):
    status = 'sim_node: publishers'
    me = '/' + sim.node.get_name()
    assert sim.until(lambda: sim.value(status, topics.ACTUATOR_COMMAND) == me, 10), sim.diag
    assert sim.diag[status][0] == 0
    second = rclpy.create_node('second_controller')
    try:
        second.create_publisher(ActuatorCommand, topics.ACTUATOR_COMMAND, qos.STATE)
        assert sim.until(lambda: sim.diag[status][0] == 2, 10), sim.diag
        assert sim.value(status, topics.ACTUATOR_COMMAND) == f'/second_controller, {me}'
        assert (
            '/second_controller' in sim.diag[status][1]
            and topics.ACTUATOR_COMMAND in sim.diag[status][1]
        )
        # Logged once, not at every check: several reports later there is still one line.
        n = sim.reports
        assert sim.until(lambda: sim.reports > n + 3, 10)
        assert sim.proc.output().count(f'on {topics.ACTUATOR_COMMAND}, at most 1 expected') == 1
    finally:
        second.destroy_node()
    assert sim.until(lambda: sim.diag[status][0] == 0, 10), sim.diag
    # A second source of the arm's pose: a second sim, even under the same node name.
    twin = rclpy.create_node('sim_node')
    try:
        twin.create_publisher(PoseStamped, topics.ACTUATOR_POSE, qos.SENSOR)
        assert sim.until(lambda: sim.diag[status][0] == 2, 10), sim.diag
        assert sim.value(status, topics.ACTUATOR_POSE) == '/sim_node'
        assert sim.value(status, topics.ACTUATOR_COMMAND) == me
    finally:
        twin.destroy_node()
