"""controller_node under the faults of issue 14, as a separate process over DDS: the test
process plays localization, the target source and the arm driver (control_support.Loop, in
lockstep), and adds the faults: an actuator pose stream in a foreign frame or far away, a
second publisher on /actuator/pose or /actuator/command, states the localization marked not
valid or outside the workspace, the e-stop released, the clock jumping back."""

import time

import numpy as np
import pytest
import rclpy
from control_support import (
    COMMANDS,
    CONTROLLER,
    CONTROLLER_INPUTS,
    DOWN,
    HOLD,
    INPUTS,
    MOVING,
    P_A,
    P_D,
    PUBLISHERS,
    SAFETY,
    assert_same_pose,
    call,
    controller_under_test,
    node_and_harness,
    pose_of,
    state_msg,
)
from geometry_msgs.msg import PoseStamped
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Bool

from matatee_common import conversions, qos, topics
from matatee_core import rotation
from matatee_msgs.msg import ActuatorCommand, ProbeState

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

GRAPH_PERIOD = 0.1


@pytest.fixture(scope='module')
def ctl(tmp_path_factory):
    yield from controller_under_test(
        tmp_path_factory.mktemp('integrity'),
        dict(diagnostics_period=0.2, graph_check_period=GRAPH_PERIOD, transition_log_period=60.0),
        follow=True,
    )


def holds_with(loop, kind, steps=30):
    """Steps until a HOLD carrying `kind` (the node may need a graph check to notice)."""
    for _ in range(steps):
        c = loop.step()
        if c.status == HOLD and kind in c.status_message:
            return c
        assert c.status in MOVING or c.status == HOLD, c.status_message
    raise AssertionError(f'no hold with {kind}: last {c.status} {c.status_message}')


def first_hold(loop, n, reason):
    """The first HOLD after command n carries `reason` and the pose of the last moving command
    before it (a reply to an earlier state may still have been in flight)."""
    assert loop.h.spin_until(lambda: any(c.status == HOLD for _, c in loop.cmds[n:]), 3.0)
    i = next(i for i in range(n, len(loop.cmds)) if loop.cmds[i][1].status == HOLD)
    hold = loop.cmds[i][1]
    assert reason in hold.status_message, hold.status_message
    last = next(c for _, c in reversed(loop.cmds[:i]) if c.status in MOVING)
    assert_same_pose(hold, last)
    return hold


def test_foreign_frame_actuator_pose_is_rejected_and_moves_nothing(ctl):
    """The issue's stream at the real pose + 150 mm in a foreign frame: rejected, counted;
    the commands stay where the real arm is."""
    loop, client, _ = ctl
    loop.activate(client)
    n_rejected = int(loop.h.diag(INPUTS).get('poses_rejected', 0))
    for _ in range(10):
        loop.h.publish(
            'pose',
            conversions.pose_stamped(
                time.time(), P_A + [0.15, 0.0, 0.0], rotation.frame_from_axis(DOWN), frame_id='base'
            ),
        )
        cmd = loop.step()
        assert np.linalg.norm(pose_of(cmd)[0] - P_A) < 0.03, cmd.status_message
    assert loop.h.spin_until(
        lambda: int(loop.h.diag(INPUTS).get('poses_rejected', 0)) >= n_rejected + 10, 3.0
    )
    assert "frame_id 'base'" in loop.h.diag(INPUTS)['last_error']


def test_invalid_state_and_state_outside_workspace_hold_in_their_cycle(ctl):
    loop, client, _ = ctl
    loop.activate(client)
    n = len(loop.cmds)
    msg = state_msg(ProbeState.STATUS_DEGRADED, stamp=time.time())
    msg.valid = False
    msg.status_message = 'estimate left the workspace'
    loop.h.publish('state', msg)
    first_hold(loop, n, 'state_invalid: estimate left the workspace')
    assert loop.resumes(steps=10)
    loop.activate(client)
    n = len(loop.cmds)
    loop.h.publish(
        'state', state_msg(p=np.array([0.0, 0.0, 0.629]), stamp=time.time())
    )  # valid, but z = 629 mm
    first_hold(loop, n, 'state_outside_workspace')
    assert loop.resumes(steps=10)


@pytest.mark.parametrize(
    'topic,msg_type',
    [(topics.ACTUATOR_POSE, PoseStamped), (topics.ACTUATOR_COMMAND, ActuatorCommand)],
)
def test_second_publisher_holds_until_it_is_gone(ctl, topic, msg_type):
    """A second node publishing on the actuator's topics (a replay, a second driver): the
    controller holds and names it on /diagnostics; gone, the loop resumes."""
    loop, client, _ = ctl
    loop.activate(client)
    other = rclpy.create_node('replay_node', context=loop.h.context)
    pub = other.create_publisher(msg_type, topic, qos.STATE)
    try:
        hold = holds_with(loop, 'second_publisher')
        assert '/replay_node' in hold.status_message
        assert loop.h.spin_until(
            lambda: '/replay_node' in loop.h.diagnostics.get(PUBLISHERS, (0, ''))[1],
            3.0,
        )
        assert all(loop.step().status == HOLD for _ in range(5))
    finally:
        other.destroy_publisher(pub)
        other.destroy_node()
    for _ in range(50):
        if loop.step().status in MOVING:
            break
    else:
        raise AssertionError('never resumed after the second publisher left')


def test_estop_release_reply_is_the_mode_in_force_and_false_is_logged(ctl):
    loop, client, node = ctl
    loop.activate(client)
    assert call(loop.h, client, True, 'test engage').success
    loop.h.publish('estop', Bool(data=False))
    res = call(loop.h, client, False, 'test release')
    # HOLD until the next state: 'estop_released: motion resumes with the next probe state',
    # or the reason in force (the last state went stale during the call)
    assert res.success and 'now HOLD: ' in res.message and 'now ESTOP' not in res.message, (
        res.message
    )
    assert loop.resumes()
    assert loop.h.spin_until(lambda: 'false ignored' in node.output(), 5.0)
    d = loop.h.diag(SAFETY)
    assert int(d['transitions_to_estop']) >= 1 and int(d['transitions_to_hold']) >= 1
    assert int(d['holds_estop']) >= 1


def test_transition_logs_are_rate_limited_but_all_counted(ctl):
    """Flapping ACTIVE <-> HOLD twenty times logs one line per transition_log_period (60 s
    here) after the first, and /diagnostics counts every one."""
    loop, client, node = ctl
    loop.activate(client)
    before = node.output().count('ACTIVE -> HOLD')
    n0 = int(loop.h.diag(SAFETY).get('transitions_to_hold', 0))
    for _ in range(20):
        # replies in flight, states delivered late on a loaded machine: step until it shows
        assert any(loop.step(ProbeState.STATUS_LOST).status == HOLD for _ in range(10))
        assert loop.resumes(steps=20)
    assert loop.h.spin_until(
        lambda: int(loop.h.diag(SAFETY).get('transitions_to_hold', 0)) >= n0 + 20, 3.0
    )
    # An unthrottled line logged after every transition: once it is in the file, so is every
    # line the node logged before it (one stream, in order).
    assert call(loop.h, client, False, 'log sentinel').success
    assert loop.h.spin_until(
        lambda: 'e-stop release requested (log sentinel)' in node.output(), 10.0
    )
    assert node.output().count('ACTIVE -> HOLD') - before <= 1


def test_clock_jump_back_resets_time_state_and_the_loop_carries_on(tmp_path):
    """use_sim_time: /clock at 100 s, then restarted at 1 s (a sim restarted, a bag replayed
    again). Without a reset every new stamp is 'before the previous' and the loop never moves."""
    publishers = {**CONTROLLER_INPUTS, 'clock': (Clock, topics.CLOCK, 10)}
    params = dict(use_sim_time=True)
    with node_and_harness(CONTROLLER, tmp_path, params, publishers, COMMANDS) as (h, node):

        def run(t0, steps):
            """Clock, pose, target and state at t0 + 10 ms k (sim time); the statuses."""
            out = []
            for k in range(steps):
                t = t0 + 0.01 * k
                n = len(h.msgs['cmd'])
                h.publish('clock', Clock(clock=conversions.sec_to_stamp(t)))
                h.spin_until(lambda: False, 0.01)
                h.publish('pose', conversions.pose_stamped(t, P_A, rotation.frame_from_axis(DOWN)))
                h.publish('target', conversions.target_msg(t, P_D, DOWN, source='test'))
                h.publish('state', state_msg(stamp=t))
                h.spin_until(lambda: len(h.msgs['cmd']) > n, 1.0)
                out.extend(c.status for _, c in h.msgs['cmd'][n:])
            return out

        assert any(s in MOVING for s in run(100.0, 60)), node.output()
        after = run(1.0, 60)
        assert any(s in MOVING for s in after[-20:]), node.output()
        assert node.output().count('clock jumped back') == 1
