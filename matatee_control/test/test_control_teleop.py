"""teleop_node as a separate process over DDS: the test publishes sensor_msgs/Joy and the probe
state, and reads /probe/target.

Each axis maps to its probe-centric DOF (Sec. IV-A), checked between consecutive targets
against closed forms over their own stamps: advance moves p_d along the heading x_d at
scale_advance; turn rotates m_d about x_d and flex about y_d = m_d x x_d at their scales
(Rodrigues' rotation); negative values reverse, turbo uses the turbo scales, the deadzone
reads 0. Nothing is published without the deadman, the first target is the probe's estimated
pose, a released deadman or a stale Joy stream stops the target where it is."""

import math
import time

import numpy as np
import pytest
from control_support import TARGETS, node_and_harness, probe_state_msg
from sensor_msgs.msg import Joy

from matatee_common import conversions, qos, topics
from matatee_core import rotation
from matatee_msgs.msg import ProbeState

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

NODE = 'teleop_node'
DIAG = f'{NODE}: teleop'
ENABLE, TURBO = 4, 5
AX_ADV, AX_TURN, AX_FLEX = 1, 0, 4
S_ADV, S_ROT = 0.01, math.radians(15.0)
T_ADV, T_ROT = 0.02, math.radians(30.0)
JOY_TIMEOUT = 0.5
R_PROBE = rotation.rpy_to_matrix(0.2, -0.3, 0.7)  # a tilted probe: no axis is special
P_PROBE = np.array([0.02, -0.03, 0.09])


def joy(axes=None, enable=False, turbo=False):
    a = [0.0] * 8
    for i, v in (axes or {}).items():
        a[i] = v
    b = [0] * 12
    b[ENABLE] = int(enable)
    b[TURBO] = int(turbo)
    m = Joy()
    m.header.stamp = conversions.sec_to_stamp(time.time())
    m.axes = a
    m.buttons = b
    return m


def state(p=P_PROBE, R=R_PROBE):
    return probe_state_msg(p, R)


def unpack(msg):
    t, p, m, x = conversions.target_to_numpy(msg)
    return t, p, m, x


@pytest.fixture()
def teleop(tmp_path):
    publishers = {
        'joy': (Joy, topics.JOY, qos.SENSOR),
        'state': (ProbeState, topics.PROBE_STATE, qos.STATE),
    }
    params = dict(diagnostics_period=0.2)
    with node_and_harness(NODE, tmp_path, params, publishers, TARGETS) as (h, node):
        yield h, node
        assert node.alive(), node.output()


def drive(h, duration, probe_at=P_PROBE, send_joy=True, skip=0, **joy_kw):
    """Publish Joy and the probe state at 50 Hz for `duration` s; returns the new targets but
    the first `skip` (those may still come from the previous Joy sample)."""
    n = len(h.msgs['target'])
    end = time.time() + duration
    while time.time() < end:
        if send_joy:
            h.publish('joy', joy(**joy_kw))
        h.publish('state', state(p=probe_at))
        t_next = time.time() + 0.02
        h.spin_until(lambda: time.time() >= t_next, 0.05, period=0.002)
    return [unpack(m) for _, m in h.msgs['target'][n + skip :]]


def pairs(targets):
    """Consecutive targets close enough in time to be one integration step each."""
    return [(a, b) for a, b in zip(targets, targets[1:]) if 0.0 < b[0] - a[0] < 0.09]


def test_teleop_maps_each_axis_and_ignores_input_without_deadman(teleop):
    h, node = teleop
    # 1. full stick deflection without the deadman: nothing at all
    got = drive(h, 0.6, axes={AX_ADV: 1.0, AX_TURN: 1.0, AX_FLEX: 1.0})
    assert h.spin_until(
        lambda: (
            int(h.diag(DIAG).get('joy', 0)) >= 10 and h.diag(DIAG).get('reason') == 'not_enabled'
        ),
        3.0,
    ), h.diagnostics
    got += drive(h, 0.2, axes={AX_ADV: 1.0})
    assert got == []

    # 2. deadman, sticks centred: the target is the probe's estimated pose, unchanged
    got = drive(h, 0.4, enable=True)
    assert len(got) >= 5
    for _, p, m, x in got:
        np.testing.assert_allclose(p, P_PROBE, atol=1e-12)
        np.testing.assert_allclose(m, R_PROBE[:, 2], atol=1e-12)
        np.testing.assert_allclose(x, R_PROBE[:, 0], atol=1e-12)

    def check_advance(targets, v):
        steps = pairs(targets)
        assert len(steps) >= 5
        for (t0, p0, m0, x0), (t1, p1, m1, x1) in steps:
            np.testing.assert_allclose(p1 - p0, v * (t1 - t0) * x0, atol=1e-9)
            np.testing.assert_allclose(m1, m0, atol=1e-12)

    def check_rotation(targets, w, about):
        steps = pairs(targets)
        assert len(steps) >= 5
        for (t0, p0, m0, x0), (t1, p1, m1, x1) in steps:
            axis = x0 if about == 'x' else np.cross(m0, x0)
            th = w * (t1 - t0)
            c, s = math.cos(th), math.sin(th)

            def rot(v):  # Rodrigues about the unit axis k: v c + (k x v) s + k (k . v)(1 - c)
                return v * c + np.cross(axis, v) * s + axis * (axis @ v) * (1.0 - c)

            np.testing.assert_allclose(m1, rot(m0), atol=1e-9)
            np.testing.assert_allclose(x1, rot(x0), atol=1e-9)
            np.testing.assert_allclose(p1, p0, atol=1e-12)

    # 3. each axis, both signs, and turbo
    on = dict(enable=True, skip=5)
    check_advance(drive(h, 0.4, axes={AX_ADV: 1.0}, **on), S_ADV)
    check_advance(drive(h, 0.4, axes={AX_ADV: -1.0}, **on), -S_ADV)
    check_advance(drive(h, 0.4, turbo=True, axes={AX_ADV: 1.0}, **on), T_ADV)
    # half deflection, rescaled past the 0.1 deadzone: (0.55 - 0.1) / 0.9 = 0.5
    check_advance(drive(h, 0.4, axes={AX_ADV: 0.55}, **on), 0.5 * S_ADV)
    check_rotation(drive(h, 0.4, axes={AX_TURN: 1.0}, **on), S_ROT, 'x')
    check_rotation(drive(h, 0.4, axes={AX_TURN: -1.0}, **on), -S_ROT, 'x')
    check_rotation(drive(h, 0.4, axes={AX_FLEX: 1.0}, **on), S_ROT, 'y')
    check_rotation(drive(h, 0.4, turbo=True, axes={AX_FLEX: -1.0}, **on), -T_ROT, 'y')
    # inside the deadzone: enabled but still
    still = drive(h, 0.4, axes={AX_ADV: 0.05, AX_TURN: -0.08, AX_FLEX: 0.09}, **on)
    assert len(still) >= 5 and all(
        np.array_equal(s[1], still[0][1]) and np.array_equal(s[2], still[0][2]) for s in still
    )
    last = still[-1]

    # 4. deadman released with the stick deflected: nothing published, the target kept
    got = drive(h, 0.5, axes={AX_ADV: 1.0})
    late = [g for g in got if g[0] > time.time() - 0.4]
    assert late == []
    # 5. pressed again, the probe elsewhere: continues from the kept target, not the probe pose
    got = drive(h, 0.3, probe_at=P_PROBE + [0.05, 0.02, 0.0], enable=True)
    assert (
        got
        and np.allclose(got[-1][1], last[1], atol=1e-12)
        and np.allclose(got[-1][2], last[2], atol=1e-12)
    )

    # 6. Joy stream stops with the deadman held and the stick deflected: the target stops
    drive(h, 0.3, enable=True, axes={AX_ADV: 1.0})
    t_last_joy = time.time()
    got = drive(h, 1.2, send_joy=False)  # probe states only, no Joy
    assert all(t <= t_last_joy + JOY_TIMEOUT + 0.1 for t, *_ in got)
    assert h.spin_until(lambda: h.diag(DIAG).get('reason') == 'joy_stale', 3.0)


def test_states_that_are_not_valid_give_no_initial_target_and_no_error(teleop):
    """INITIALIZING states carry no pose and a zero axis (docs/validity.md): with the deadman
    held, no target comes from them, they are counted as not valid, never rejected or logged
    as errors; the first valid state starts the target."""
    h, node = teleop
    n = len(h.msgs['target'])
    for _ in range(20):
        h.publish('joy', joy(enable=True))
        msg = ProbeState()
        msg.header.stamp = conversions.sec_to_stamp(time.time())
        msg.header.frame_id = topics.WORLD_FRAME
        msg.status = ProbeState.STATUS_INITIALIZING
        h.publish('state', msg)
        h.spin_until(lambda: False, 0.02)
    assert h.spin_until(lambda: int(h.diag(DIAG).get('states_not_valid', 0)) >= 10, 3.0), (
        h.diagnostics
    )
    assert int(h.diag(DIAG).get('states_rejected', 0)) == 0
    assert len(h.msgs['target']) == n
    assert drive(h, 0.4, enable=True)
    assert '[ERROR]' not in node.output()
