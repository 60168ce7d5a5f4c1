"""sim_node as a separate process over DDS: every topic at its rate, commands obeyed, bad
commands refused while it keeps running, bad scenarios stop it at start with a message."""

import math
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.qos import HistoryPolicy, QoSProfile
from sensor_msgs.msg import Imu

from matatee_common import conversions as cv
from matatee_common import qos, testing, topics
from matatee_msgs.msg import (
    ActuatorCommand,
    ArrayGeometry,
    BackgroundField,
    MagnetParameters,
    SensorArrayField,
)

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)


@pytest.fixture
def graph():
    with testing.probe_graph('sim_test_probe') as g:
        yield g


def _collect(node, msg_type, topic, q=qos.SENSOR):
    """Every message of a topic, with its receipt time. The listener keeps 10,000 (the
    profile's reliability and durability): a Python test process that falls behind a 100 Hz
    stream on a loaded machine must not drop what the sim did publish."""
    got = []
    keep = QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=10000,
        reliability=q.reliability,
        durability=q.durability,
    )
    node.create_subscription(msg_type, topic, lambda m: got.append((time.monotonic(), m)), keep)
    return got


def test_sim_publishes_every_topic_and_obeys_a_command(graph):
    domain, node = graph
    fields = _collect(node, SensorArrayField, topics.ARRAY_FIELD)
    imus = _collect(node, Imu, topics.IMU)
    poses = _collect(node, PoseStamped, topics.ACTUATOR_POSE)
    truth = _collect(node, PoseStamped, topics.GROUND_TRUTH)
    geom = _collect(node, ArrayGeometry, topics.ARRAY_GEOMETRY, qos.LATCHED)
    bg = _collect(node, BackgroundField, topics.ARRAY_BACKGROUND, qos.LATCHED)
    mags = _collect(node, MagnetParameters, topics.RIG_MAGNETS, qos.LATCHED)
    cmd_pub = node.create_publisher(ActuatorCommand, topics.ACTUATOR_COMMAND, qos.STATE)
    with testing.NodeProcess('matatee_sim', 'sim_node', domain, params={'scenario': 'line'}) as sim:
        assert testing.spin_until(node, lambda: len(fields) > 20 and geom and bg and mags, 40), (
            sim.output()
        )
        # Rates of the sample schedule over a 2 s window, from the samples' own stamps (the
        # median interval): what this Python listener manages to take per wall second is its
        # own throughput on a loaded machine, not the sim's rate
        n0 = {k: len(v) for k, v in dict(f=fields, i=imus, p=poses, t=truth).items()}
        t0 = time.monotonic()
        testing.spin_until(node, lambda: time.monotonic() - t0 > 2.0, 3.0)

        def rate(got, n):
            stamps = np.array([cv.stamp_to_sec(m.header.stamp) for _, m in got[n:]])
            return 1.0 / float(np.median(np.diff(stamps)))

        rates = {k: rate(v, n0[k]) for k, v in dict(f=fields, i=imus, p=poses, t=truth).items()}
        assert 80 < rates['f'] < 120 and 80 < rates['i'] < 120 and 80 < rates['t'] < 120, rates
        assert 100 < rates['p'] < 150, rates
        _, field, status, _ = cv.array_field_to_numpy(fields[-1][1], expected_count=36)
        assert len(geom[-1][1].positions) == 108 and bg[-1][1].source.startswith('sim')
        assert mags[-1][1].capsule_moment > 3.0 and np.all(status == 0)
        # Command the actuator 30 mm along +x, axis still down: the measured pose follows.
        p0, R0 = cv.pose_to_numpy(poses[-1][1].pose)
        goal = p0 + np.array([0.03, 0.0, 0.0])
        cmd = cv.command_msg(
            0.0, goal, [0, 0, -1], [0] * 3, [0] * 3, [0] * 3, [0] * 3, ActuatorCommand.STATUS_OK
        )
        for _ in range(5):
            cmd_pub.publish(cmd)
            rclpy.spin_once(node, timeout_sec=0.02)

        def arrived():
            p, _ = cv.pose_to_numpy(poses[-1][1].pose)
            return np.linalg.norm(p - goal) < 1e-3

        assert testing.spin_until(node, arrived, 10.0), sim.output()
        # A NaN command and one outside W are refused; the node keeps publishing.
        bad = cv.command_msg(0.0, goal, [0, 0, -1], [0] * 3, [0] * 3, [0] * 3, [0] * 3, 0)
        bad.position.x = math.nan
        far = cv.command_msg(
            0.0, [0.0, 0.0, 0.9], [0, 0, -1], [0] * 3, [0] * 3, [0] * 3, [0] * 3, 0
        )
        cmd_pub.publish(bad)
        cmd_pub.publish(far)
        n = len(fields)
        # the refusals are logged when the sim's executor takes the commands (a sim catching up
        # after its start steps first): wait for them, then for 50 more samples
        assert testing.spin_until(
            node, lambda: 'refused' in sim.output() and 'NaN' in sim.output(), 10.0
        ), sim.output()
        assert testing.spin_until(node, lambda: len(fields) > n + 50, 5.0)
        p, _ = cv.pose_to_numpy(poses[-1][1].pose)
        assert np.linalg.norm(p - goal) < 2e-3
        assert sim.alive()


def test_unknown_scenario_stops_at_start_with_its_name(graph):
    domain, _ = graph
    with testing.NodeProcess(
        'matatee_sim', 'sim_node', domain, params={'scenario': 'no_such_scenario'}
    ) as sim:
        sim.proc.wait(30)
    assert sim.proc.returncode == 2
    assert 'no_such_scenario' in sim.output()
