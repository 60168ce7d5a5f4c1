"""controller_node as a separate process over DDS; the test process plays localization
(/probe/state), the target source, the arm driver (/actuator/pose) and the operator (e-stop topic
and service), and reads /actuator/command.

States are sent in lockstep (one state, then its command), so "within one cycle" is exact: the
command computed on the first faulty state must already hold. Faults that come without a state
(a stale state, a stale or refused target) must be held by the node's safety timer within one
timer period: ages are taken from the controller's own command stamps, exact on the side of
"not yet" and with SLACK for message delivery on a loaded machine on the other (the exact
timing is test_control_loop.py's). Every hold carries the last commanded pose, never a new one."""

import time

import numpy as np
import pytest
import yaml
from control_support import (
    CONFIG,
    EPS,
    ESTOP,
    HOLD,
    INPUTS,
    MOVING,
    P_A,
    P_C,
    P_D,
    SAFETY,
    SOLVER,
    assert_same_pose,
    call,
    controller_under_test,
    pose_of,
    state_msg,
)
from std_msgs.msg import Bool

from matatee_common import conversions, topics
from matatee_core import config as core_config
from matatee_msgs.msg import ProbeState

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

TARGET_TIMEOUT = 0.3
STATE_TIMEOUT = 0.1
SAFETY_RATE = 50.0
PERIOD = 1.0 / SAFETY_RATE
SLACK = 0.25  # s, delivery and scheduling slack of a loaded 2-core machine
RIG = core_config.load_rig(CONFIG / 'rig.yaml')
# the node runs with config/controller_node.yaml: its gains and limits, not the declared defaults
PARAMS = yaml.safe_load((CONFIG / 'controller_node.yaml').read_text())['controller_node'][
    'ros__parameters'
]


def expected_force(e_p):
    """f_d of eq. 19 for a still probe under config/controller_node.yaml's gains and force cap."""
    f = np.asarray(PARAMS['kp'], float) * np.asarray(e_p, float)
    lim = PARAMS['force_limit']
    if lim > 0 and np.linalg.norm(f) > lim:
        f = f * (lim / np.linalg.norm(f))
    return f - RIG.probe_mass * RIG.gravity


@pytest.fixture(scope='module')
def ctl(tmp_path_factory):
    yield from controller_under_test(
        tmp_path_factory.mktemp('controller'),
        dict(
            target_timeout=TARGET_TIMEOUT,
            state_timeout=STATE_TIMEOUT,
            safety_rate=SAFETY_RATE,
            diagnostics_period=0.2,
        ),
    )


def test_normal_state_and_target_give_a_command_inside_W(ctl):
    loop, client, node = ctl
    n0 = len(loop.cmds)
    loop.activate(client)
    first = next(c for _, c in loop.cmds[n0:] if c.status in MOVING)
    assert first.header.frame_id == topics.WORLD_FRAME
    for _ in range(5):
        cmd = loop.step()
        for _ in range(3):  # a loaded machine may deliver a state late: that hold is correct
            if not (cmd.status == HOLD and 'state_stale' in cmd.status_message):
                break
            cmd = loop.step()
        assert cmd.status in MOVING, cmd.status_message
        p, m = pose_of(cmd)
        assert RIG.actuator_workspace.contains(p)
        assert abs(np.linalg.norm(m) - 1.0) < 1e-9
        assert np.linalg.norm(p - P_C) >= 0.18 - 1e-9  # min_distance
        # eq. 19 at rest (a still probe): f_d = Kp e_p - m g with |Kp e_p| capped at force_limit,
        # tau_d = Kpo (m_c x m_d) = 0
        f_d, tau_d = conversions.wrench_to_numpy(cmd.desired_wrench)
        np.testing.assert_allclose(f_d, expected_force(P_D - P_C), atol=1e-9)
        np.testing.assert_allclose(tau_d, 0.0, atol=1e-12)
        assert cmd.solve_time > 0.0 and cmd.solver_iterations >= 0
        # CPU time of one thread cannot exceed the wall time it spanned (1 ms: clock granularity)
        assert 0.0 < cmd.solve_cpu_time <= cmd.solve_time + 1e-3
    # the first command after the start moved at most one step (the speed limit over the
    # nominal 10 ms) from the measured pose
    p0, _ = pose_of(first)
    assert np.max(np.abs(p0 - P_A)) <= PARAMS['max_speed'] * PARAMS['nominal_dt'] + 1e-9

    def solves():
        d = loop.h.diag(SOLVER)
        return int(d.get('solver_OK', 0)) + int(d.get('solver_LIMITED', 0))

    assert loop.h.spin_until(lambda: solves() >= 6, 3.0), loop.h.diag(SOLVER)
    d = loop.h.diag(SOLVER)
    assert float(d['solve_time_p50_ms']) > 0.0 and float(d['solve_time_p99_ms']) >= float(
        d['solve_time_p50_ms']
    )
    assert 0.0 < float(d['solve_cpu_p50_ms']) <= float(d['solve_cpu_p99_ms'])


@pytest.mark.parametrize(
    'status,reason',
    [
        (ProbeState.STATUS_LOST, 'localization_lost'),
        (ProbeState.STATUS_INITIALIZING, 'localization_initializing'),
    ],
)
def test_lost_or_initializing_holds_within_one_cycle(ctl, status, reason):
    loop, client, _ = ctl
    loop.activate(client)
    last = loop.step()
    assert last.status in MOVING
    hold = loop.step(status)
    assert hold.status == HOLD and reason in hold.status_message
    assert_same_pose(hold, last)
    for _ in range(10):
        again = loop.step(status)
        assert again.status == HOLD
        assert_same_pose(again, last)
    assert loop.h.spin_until(lambda: reason in loop.h.diag(SAFETY).get('last_transition', ''), 3.0)
    assert loop.h.diagnostics[SAFETY][0] == 1  # WARN while holding


def test_stale_state_holds_within_timeout_plus_one_timer_period(ctl):
    loop, client, _ = ctl
    loop.activate(client)
    last = loop.step()
    assert last.status in MOVING
    t_last = loop.t_state  # the last state's stamp; now no more states
    t_recv, hold = loop.next_command(timeout=2.0)
    while hold.status in MOVING:  # a reply still in flight (a loaded machine)
        assert conversions.stamp_to_sec(hold.header.stamp) - t_last <= STATE_TIMEOUT
        last = hold
        t_recv, hold = loop.next_command(timeout=2.0)
    assert hold.status == HOLD and 'state_stale' in hold.status_message
    age = conversions.stamp_to_sec(hold.header.stamp) - t_last
    assert STATE_TIMEOUT < age <= STATE_TIMEOUT + PERIOD + SLACK, age
    assert_same_pose(hold, last)
    for _ in range(5):  # the timer keeps saying HOLD, same pose
        _, again = loop.next_command()
        assert again.status == HOLD
        assert_same_pose(again, last)


def test_stale_target_holds(ctl):
    loop, client, _ = ctl
    loop.activate(client)
    t_target = loop.t_target
    seen = []
    while time.time() - t_target < TARGET_TIMEOUT + SLACK + 0.1:
        seen.append(loop.step(target=False))
    ages = [conversions.stamp_to_sec(c.header.stamp) - t_target for c in seen]
    for age, cmd in zip(ages, seen):
        # the controller received the target after it was sent: its own age is at most this
        if age < TARGET_TIMEOUT - EPS:
            assert cmd.status in MOVING, (age, cmd.status_message)
        elif age > TARGET_TIMEOUT + SLACK:
            assert cmd.status == HOLD and 'target_stale' in cmd.status_message, (
                age,
                cmd.status_message,
            )
    assert seen[0].status in MOVING and seen[-1].status == HOLD
    holds = [c for c in seen if c.status == HOLD]
    moving = [c for c in seen if c.status in MOVING]
    assert holds and all(pose_of(c)[0].tolist() == pose_of(moving[-1])[0].tolist() for c in holds)
    assert loop.resumes()  # a fresh target resumes


def test_target_outside_workspace_is_refused_and_holds(ctl):
    loop, client, _ = ctl
    loop.activate(client)
    last = loop.step()
    t0 = time.time()
    loop.target(p=[0.0, 0.0, RIG.probe_workspace.hi[2] + 0.05])  # above the workspace
    _, hold = loop.next_command(timeout=1.0)  # no state sent: the safety timer says it
    assert hold.status == HOLD and 'target_refused' in hold.status_message
    assert conversions.stamp_to_sec(hold.header.stamp) - t0 <= PERIOD + SLACK
    assert_same_pose(hold, last)
    bad = [0.3, 0.0, 0.1]
    for _ in range(5):
        loop.target(p=bad)
        c = loop.step(target=False)
        assert c.status == HOLD
        assert_same_pose(c, last)
    assert loop.h.spin_until(lambda: int(loop.h.diag(SAFETY).get('refused_targets', 0)) >= 6, 3.0)
    assert loop.resumes()  # a valid target resumes


def test_estop_topic_latches_until_released_by_the_service(ctl):
    loop, client, _ = ctl
    loop.activate(client)
    last = loop.step()
    loop.h.publish('estop', Bool(data=True))
    _, stop = loop.next_command()
    assert stop.status == ESTOP
    assert_same_pose(stop, last)
    for _ in range(5):
        c = loop.step()
        assert c.status == ESTOP
        assert_same_pose(c, last)
    loop.h.publish('estop', Bool(data=False))  # not a release
    for _ in range(5):
        assert loop.step().status == ESTOP
    assert loop.h.spin_until(lambda: loop.h.diagnostics.get(SAFETY, (0,))[0] == 2, 3.0)  # ERROR
    res = call(loop.h, client, False, 'test release')
    assert res.success and 'released' in res.message
    statuses = [loop.step().status for _ in range(3)]
    assert statuses[-1] in MOVING and ESTOP not in statuses


def test_estop_service_latches_until_released(ctl):
    loop, client, _ = ctl
    loop.activate(client)
    last = loop.step()
    res = call(loop.h, client, True, 'test engage')
    assert res.success
    _, stop = loop.next_command()
    assert stop.status == ESTOP and 'test engage' in stop.status_message
    assert_same_pose(stop, last)
    for _ in range(5):
        c = loop.step()
        assert c.status == ESTOP
        assert_same_pose(c, last)
    assert call(loop.h, client, False, 'test release').success
    statuses = [loop.step().status for _ in range(3)]
    assert statuses[-1] in MOVING and ESTOP not in statuses


def test_malformed_state_is_rejected_counted_and_the_node_keeps_running(ctl):
    loop, client, node = ctl
    loop.activate(client)
    n = len(loop.cmds)
    loop.h.publish('state', state_msg(nan=True))
    assert loop.h.spin_until(lambda: int(loop.h.diag(INPUTS).get('states_rejected', 0)) >= 1, 3.0)
    assert all(c.status in MOVING or c.status == HOLD for _, c in loop.cmds[n:])
    assert loop.resumes()
    assert node.alive()
