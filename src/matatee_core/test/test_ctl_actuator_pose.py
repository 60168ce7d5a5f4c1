"""ctl_actuator_pose: the measured actuator pose's checks against closed forms (distances and
angles of hand-made poses), each rule failing alone."""

import math

import numpy as np
import pytest

from matatee_core.control.actuator_pose import ActuatorPoseConfig, ActuatorPoseMonitor

DOWN = np.array([0.0, 0.0, -1.0])
P0 = np.array([0.0, 0.0, 0.33])


def tilted(deg):
    a = math.radians(deg)
    return np.array([math.sin(a), 0.0, -math.cos(a)])


def test_out_of_order_and_future_stamps_are_rejected_and_change_nothing():
    mon = ActuatorPoseMonitor(ActuatorPoseConfig(future_tolerance=0.05))
    assert mon.add(1.0, 1.0, P0, DOWN) == ''
    assert 'before the previous' in mon.add(1.01, 0.99, P0 + 0.001, DOWN)
    assert 'ahead of the clock' in mon.add(1.01, 1.07, P0, DOWN)
    assert mon.latest[0] == 1.0 and np.array_equal(mon.latest[1], P0)
    with pytest.raises(ValueError, match='p_a'):
        mon.add(1.02, 1.02, [np.nan, 0.0, 0.3], DOWN)


def test_jump_beyond_arm_speed_holds_until_the_new_history_settles():
    cfg = ActuatorPoseConfig(max_speed=1.0, jump_tolerance=0.005, settle_time=0.1)
    mon = ActuatorPoseMonitor(cfg)
    mon.add(0.0, 0.0, P0, DOWN)
    # 8 ms later, 12 mm: 1.0 m/s x 8 ms + 5 mm = 13 mm allowed
    assert mon.add(0.008, 0.008, P0 + [0.012, 0.0, 0.0], DOWN) == '' and not mon.reasons(0.008)
    # 8 ms later 14 mm more: a jump (accepted, restarts the history, holds)
    assert mon.add(0.016, 0.016, P0 + [0.026, 0.0, 0.0], DOWN) == ''
    assert [r.split(':')[0] for r in mon.reasons(0.016)] == ['actuator_pose_jump']
    t = 0.016
    while t < 0.016 + 0.1 - 1e-9:
        t += 0.008
        mon.add(t, t, P0 + [0.026, 0.0, 0.0], DOWN)
        if t - 0.016 < 0.1 - 1e-9:
            assert mon.reasons(t), t
    assert mon.reasons(t) == ()
    assert mon.jumps == 1


def test_angular_jump_and_stale_pose():
    mon = ActuatorPoseMonitor(
        ActuatorPoseConfig(
            max_angular_speed=math.pi, jump_angle_tolerance=math.radians(3.0), timeout=0.5
        )
    )
    mon.add(0.0, 0.0, P0, DOWN)
    mon.add(0.01, 0.01, P0, tilted(4.0))  # 180 deg/s x 10 ms + 3 = 4.8 deg allowed
    assert not mon.reasons(0.01)
    mon.add(0.02, 0.02, P0, tilted(9.0))  # 5 deg more in 10 ms: a jump
    assert mon.reasons(0.02)[0].startswith('actuator_pose_jump')
    assert mon.reasons(0.53)[0].startswith('actuator_pose_stale')


def test_offset_from_a_reference_uses_the_shared_limit():
    mon = ActuatorPoseMonitor(ActuatorPoseConfig(max_distance=0.05, max_angle=math.radians(18.0)))
    assert mon.offset_reason('k', P0, DOWN, 'x') == ''  # no pose yet: nothing to compare
    mon.add(0.0, 0.0, P0 + [0.0, 0.049, 0.0], DOWN)
    assert mon.offset_reason('k', P0, DOWN, 'the held pose') == ''
    mon.add(0.1, 0.1, P0 + [0.0, 0.051, 0.0], DOWN)
    why = mon.offset_reason('actuator_pose_disagrees', P0, DOWN, 'the held pose')
    assert why.startswith('actuator_pose_disagrees:') and '51 mm' in why
    mon.add(0.2, 0.2, P0, tilted(19.0))
    assert '19.0 deg' in mon.offset_reason('k', P0, DOWN, 'x')
    mon.reset()
    assert mon.reasons(0.3) == ('no_actuator_pose',)


@pytest.mark.parametrize(
    'kw', [dict(max_distance=0.0), dict(timeout=-1.0), dict(max_speed=math.nan)]
)
def test_config_rejects_bad_values(kw):
    with pytest.raises(ValueError):
        ActuatorPoseConfig(**kw)
