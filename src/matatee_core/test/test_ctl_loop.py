"""control_loop.ControlLoop without DDS: the PD wrench against its closed form, the safety holds
(each within the cycle that sees the fault), the frozen hold pose, the resume from the measured
actuator pose, the per-cycle limits of the approach, and the solver's failure mapped to a hold."""

import math

import numpy as np
import pytest
from ctl_helpers import former_solver, paper_gains

from matatee_core.control.loop import (
    CommandStatus,
    ControlLoop,
    ControlLoopConfig,
    LowPass,
    reason_kind,
)
from matatee_core.control.safety import SafetyConfig
from matatee_core.magnetics.force_dipole import dipole_force_torque
from matatee_core.magnetics.magnets import MU0

W_LO, W_HI = (-0.28, -0.28, 0.20), (0.28, 0.28, 0.45)
P_LO, P_HI = (-0.25, -0.25, 0.03), (0.25, 0.25, 0.23)
MC, MA = 3.8, 615.0
MASS = 0.032
G = (0.0, 0.0, -9.81)
DOWN = np.array([0.0, 0.0, -1.0])
MOVING = (CommandStatus.OK, CommandStatus.LIMITED, CommandStatus.INFEASIBLE)


def gains(**kw):
    """The paper's law; integral_limit as these tests were written (the default is per axis)."""
    return paper_gains(**{'integral_limit': 0.05, **kw})


def make_loop(**kw):
    safety = SafetyConfig(
        P_LO,
        P_HI,
        state_timeout=kw.pop('state_timeout', 0.1),
        target_timeout=kw.pop('target_timeout', 1.0),
    )
    solver = former_solver(W_LO, W_HI, MC, MA, **kw.pop('solver', {}))
    kw.setdefault('target_feedforward', False)  # these tests were written without it
    return ControlLoop(
        ControlLoopConfig(
            gains=kw.pop('gains', gains()),
            solver=solver,
            safety=safety,
            probe_mass=MASS,
            gravity=G,
            friction=0.1,
            **kw,
        )
    )


def activate(loop, t=0.0, p_c=(0.0, 0.0, 0.10), p_d=(0.01, 0.0, 0.10), p_a=(0.0, 0.0, 0.33)):
    loop.on_actuator_pose(t, p_a, DOWN)
    loop.on_target(t, p_d, DOWN)
    return loop.on_state(t, t, p_c, DOWN, 'TRACKING')


def test_pd_wrench_matches_closed_form_and_command_stays_in_limits():
    loop = make_loop()
    p_c, p_d, p_a = (
        np.array([0.0, 0.0, 0.10]),
        np.array([0.02, -0.01, 0.11]),
        np.array([0.0, 0.0, 0.33]),
    )
    m_d = np.array([math.sin(0.2), 0.0, -math.cos(0.2)])
    loop.on_actuator_pose(0.0, p_a, DOWN)
    loop.on_target(0.0, p_d, m_d)
    for k in range(3):  # the same pose three times: zero velocity
        cmd = loop.on_state(0.01 * k, 0.01 * k, p_c, DOWN, 'TRACKING')
        assert cmd.status in MOVING
        # eq. 19 at rest: f_d = Kp e_p - m g (friction ramps to 0), tau_d = Kpo m_c x m_d
        np.testing.assert_allclose(cmd.f_d, 15.0 * (p_d - p_c) - MASS * np.array(G), atol=1e-12)
        np.testing.assert_allclose(cmd.tau_d, 0.02 * np.cross(DOWN, m_d), atol=1e-12)
        assert np.all(cmd.p_a >= np.array(W_LO) - 1e-12) and np.all(
            cmd.p_a <= np.array(W_HI) + 1e-12
        )
        assert abs(np.linalg.norm(cmd.m_a) - 1.0) < 1e-12
        # the predicted wrench is the dipole model's at the commanded pose
        f, tau = dipole_force_torque(p_c, MC * DOWN, cmd.p_a, MA * cmd.m_a)
        np.testing.assert_allclose(cmd.f_pred, f, atol=1e-12)
        np.testing.assert_allclose(cmd.tau_pred, tau, atol=1e-12)
    # first cycle from the measured pose: at most one step (10 mm per axis, 10 deg)
    first = loop.transitions[-1]
    assert first.to_mode == 'ACTIVE'


def test_first_command_within_one_step_of_measured_pose_and_approach_walks_in():
    """Actuator 0.2 m away in x at the start: per-cycle limits walk it in, never more than the
    translation step per axis and the speed limit, and it converges to OK over the probe."""
    loop = make_loop()
    p_c, p_d = np.array([0.0, 0.0, 0.10]), np.array([0.0, 0.0, 0.10])
    prev, axis = np.array([0.2, 0.0, 0.30]), DOWN
    loop.on_actuator_pose(0.0, prev, DOWN)
    loop.on_target(0.0, p_d, DOWN)
    statuses = []
    for k in range(200):
        t = 0.01 * k
        loop.on_actuator_pose(t, prev, axis)  # the arm follows exactly
        loop.on_target(t, p_d, DOWN)
        cmd = loop.on_state(t, t, p_c, DOWN, 'TRACKING')
        assert cmd.status in MOVING
        step = np.max(np.abs(cmd.p_a - prev))
        assert step <= min(0.01, 0.25 * 0.01) + 1e-12
        prev, axis = cmd.p_a, cmd.m_a
        statuses.append(cmd.status)
    assert statuses[0] == CommandStatus.LIMITED
    assert statuses[-1] == CommandStatus.OK
    # converged over the probe: coaxial and at the height where the dipole force is m g
    assert abs(prev[0]) < 1e-3 and abs(prev[1]) < 1e-3
    r = prev[2] - p_c[2]
    f_coax = 3 * MU0 * MA * MC / (2 * math.pi * r**4)
    assert abs(f_coax - MASS * 9.81) / (MASS * 9.81) < 0.02


@pytest.mark.parametrize('status', ['LOST', 'INITIALIZING', 'NONSENSE'])
def test_unhealthy_status_holds_in_the_same_cycle_with_the_last_commanded_pose(status):
    loop = make_loop()
    cmd = activate(loop)
    for k in range(1, 5):
        cmd = loop.on_state(0.01 * k, 0.01 * k, (0.0, 0.0, 0.10), DOWN, 'TRACKING')
    assert cmd.status in MOVING
    hold = loop.on_state(0.05, 0.05, (0.0, 0.0, 0.10), DOWN, status)
    assert hold.status == CommandStatus.HOLD
    np.testing.assert_array_equal(hold.p_a, cmd.p_a)
    np.testing.assert_array_equal(hold.m_a, cmd.m_a)
    # the arm drifts (measured pose changes) while holding: the hold pose does not
    for k in range(6, 20):
        loop.on_actuator_pose(0.01 * k, (0.03, 0.0, 0.3 + 0.001 * k), DOWN)
        h = loop.on_state(0.01 * k, 0.01 * k, (0.0, 0.0, 0.10), DOWN, status)
        assert h.status == CommandStatus.HOLD
        np.testing.assert_array_equal(h.p_a, cmd.p_a)
    # resumed: starts from where the arm really is (the measured pose), within one step
    res = loop.on_state(0.2, 0.2, (0.0, 0.0, 0.10), DOWN, 'TRACKING')
    assert res.status in MOVING
    assert np.max(np.abs(res.p_a - np.array([0.03, 0.0, 0.319]))) <= 0.25 * 0.01 + 1e-12
    kinds = [reason_kind(r) for r in loop.transitions[-2].reason.split('; ')]
    assert loop.transitions[-2].to_mode == 'HOLD' and kinds[0].startswith('localization')


def test_stale_state_is_held_by_the_timer_check_within_one_period():
    loop = make_loop(state_timeout=0.1)
    cmd = activate(loop)
    period = 0.02
    t = 0.0
    out = None
    while out is None:
        t += period
        out = loop.tick(t, period)
        assert t < 1.0
    assert out.status == CommandStatus.HOLD and reason_kind(out.message) == 'state_stale'
    assert 0.1 < t <= 0.1 + period + 1e-9
    np.testing.assert_array_equal(out.p_a, cmd.p_a)
    # more ticks: HOLD at the timer rate, same pose
    for k in range(5):
        t += period
        again = loop.tick(t, period)
        assert again.status == CommandStatus.HOLD
        np.testing.assert_array_equal(again.p_a, cmd.p_a)


def test_stale_target_and_refused_target_hold():
    loop = make_loop(target_timeout=0.3)
    activate(loop)
    t = 0.0
    statuses = []
    arm = (np.array([0.0, 0.0, 0.33]), DOWN)
    while t < 0.5:
        t += 0.01
        loop.on_actuator_pose(t, *arm)
        statuses.append((t, loop.on_state(t, t, (0.0, 0.0, 0.10), DOWN, 'TRACKING')))
        arm = (statuses[-1][1].p_a, statuses[-1][1].m_a)  # the arm follows
    for tk, c in statuses:
        if tk <= 0.3 - 1e-9:
            assert c.status in MOVING, tk
        elif tk > 0.3 + 0.01:
            assert c.status == CommandStatus.HOLD and 'target_stale' in c.message
    # a refused target holds at the next check (the timer's), a valid one resumes
    loop.on_target(t, (0.0, 0.0, 0.10), DOWN)
    c = loop.on_state(t + 0.01, t + 0.01, (0.0, 0.0, 0.10), DOWN, 'TRACKING')
    assert c.status in MOVING
    check = loop.on_target(t + 0.015, (0.0, 0.0, 0.50), DOWN)
    assert not check.accepted
    h = loop.tick(t + 0.02, 0.02)
    assert h.status == CommandStatus.HOLD and 'target_refused' in h.message
    np.testing.assert_array_equal(h.p_a, c.p_a)
    assert loop.on_target(t + 0.03, (0.0, 0.01, 0.10), DOWN).accepted
    assert loop.on_state(t + 0.03, t + 0.03, (0.0, 0.0, 0.10), DOWN, 'TRACKING').status in MOVING


def test_refused_target_without_hold_option_keeps_previous_target():
    loop = make_loop(hold_on_refused_target=False)
    activate(loop, p_d=(0.01, 0.0, 0.10))
    assert not loop.on_target(0.005, (0.3, 0.0, 0.10), DOWN).accepted
    c = loop.on_state(0.01, 0.01, (0.0, 0.0, 0.10), DOWN, 'TRACKING')
    assert c.status in MOVING
    np.testing.assert_allclose(c.f_d[0], 15.0 * 0.01, atol=1e-12)  # still the old target


def test_estop_latches_until_released():
    loop = make_loop()
    cmd = activate(loop)
    e = loop.estop(0.005, 'test')
    assert e.status == CommandStatus.ESTOP
    np.testing.assert_array_equal(e.p_a, cmd.p_a)
    for k in range(1, 10):
        c = loop.on_state(0.01 * k, 0.01 * k, (0.0, 0.0, 0.10), DOWN, 'TRACKING')
        assert c.status == CommandStatus.ESTOP
        np.testing.assert_array_equal(c.p_a, cmd.p_a)
    r = loop.release(0.095)  # nothing else holds: HOLD until the next state, and says so
    assert r.status == CommandStatus.HOLD and loop.mode == 'HOLD'
    assert reason_kind(loop.reasons[0]) == 'estop_released'
    # released, the hold is where the arm stopped (its measured pose), not the old command
    np.testing.assert_array_equal(r.p_a, loop.measured[1])
    np.testing.assert_array_equal(r.p_a, (0.0, 0.0, 0.33))
    assert loop.on_state(0.1, 0.1, (0.0, 0.0, 0.10), DOWN, 'TRACKING').status in MOVING
    modes = [(tr.from_mode, tr.to_mode) for tr in loop.transitions]
    assert modes == [('HOLD', 'ACTIVE'), ('ACTIVE', 'ESTOP'), ('ESTOP', 'HOLD'), ('HOLD', 'ACTIVE')]


def test_no_actuator_pose_holds_and_publishes_nothing_without_a_pose():
    loop = make_loop()
    loop.on_target(0.0, (0.0, 0.0, 0.10), DOWN)
    assert loop.on_state(0.0, 0.0, (0.0, 0.0, 0.10), DOWN, 'TRACKING') is None
    assert 'no_actuator_pose' in loop.reasons
    loop.on_actuator_pose(0.01, (0.0, 0.0, 0.33), DOWN)
    assert loop.on_state(0.01, 0.01, (0.0, 0.0, 0.10), DOWN, 'TRACKING').status in MOVING
    # the pose stream stops: hold once it is older than actuator_pose_timeout (0.5 s)
    c = loop.on_state(0.6, 0.6, (0.0, 0.0, 0.10), DOWN, 'TRACKING')
    assert c.status == CommandStatus.HOLD and 'actuator_pose_stale' in c.message


def test_solver_failure_is_a_hold_without_a_new_pose():
    """The arm measured far outside W (more than one step): the solver fails; the loop holds
    the measured pose and never commands the solver's fallback."""
    loop = make_loop()
    loop.on_actuator_pose(0.0, (0.0, 0.0, 0.47), DOWN)  # 20 mm above W, 8 steps
    loop.on_target(0.0, (0.0, 0.0, 0.10), DOWN)
    for k in range(5):
        c = loop.on_state(0.01 * k, 0.01 * k, (0.0, 0.0, 0.10), DOWN, 'TRACKING')
        assert c.status == CommandStatus.HOLD and 'solver_failed' in c.message
        np.testing.assert_array_equal(c.p_a, [0.0, 0.0, 0.47])
    assert loop.solver_counts['FAILED'] == 5
    # brought back to within one step of W (2.5 mm at 0.25 m/s x 10 ms): projected in, moves
    loop.on_actuator_pose(0.05, (0.0, 0.0, 0.452), DOWN)
    c = loop.on_state(0.05, 0.05, (0.0, 0.0, 0.10), DOWN, 'TRACKING')
    assert c.status in MOVING and c.p_a[2] <= W_HI[2] + 1e-12


def test_low_pass_step_response():
    lp = LowPass(0.1)
    y = [lp(np.array([0.0]), 0.01)[0]] + [lp(np.array([1.0]), 0.01)[0] for _ in range(50)]
    a = 0.01 / 0.11
    np.testing.assert_allclose(y[1:], 1.0 - (1.0 - a) ** np.arange(1, 51), rtol=1e-12)
    assert LowPass(0.0)(np.array([3.0]), 0.01)[0] == 3.0
    with pytest.raises(ValueError, match='tau'):
        LowPass(-1.0)


def test_unreachable_wrench_sends_the_best_pose_inside_W_as_infeasible():
    """The probe at the workspace's low corner asked to rise 0.15 m: Kp e_p = 2.25 N upward is
    beyond what any pose in W outside min_distance gives. Once the per-cycle limits stop
    binding, the status says INFEASIBLE; every pose stays in W and outside min_distance."""
    loop = make_loop()
    p_c = np.array([0.24, 0.24, 0.04])
    loop.on_actuator_pose(0.0, (0.0, 0.0, 0.40), DOWN)
    statuses = []
    for k in range(300):
        t = 0.01 * k
        loop.on_target(t, (0.24, 0.24, 0.19), DOWN)
        cmd = loop.on_state(t, t, p_c, DOWN, 'TRACKING')
        loop.on_actuator_pose(t, cmd.p_a, cmd.m_a)
        assert cmd.status in MOVING
        assert np.all(cmd.p_a >= np.array(W_LO) - 1e-12) and np.all(
            cmd.p_a <= np.array(W_HI) + 1e-12
        )
        assert np.linalg.norm(cmd.p_a - p_c) >= 0.18 - 1e-9
        statuses.append(cmd.status)
    assert statuses[-50:] == [CommandStatus.INFEASIBLE] * 50
    assert np.linalg.norm(cmd.f_pred) < np.linalg.norm(cmd.f_d)


def test_fault_holds_the_frozen_pose_and_resumes_from_the_measured_one():
    loop = make_loop()
    cmd = activate(loop)
    h = loop.fault(0.005, 'cycle_error: test')
    assert h.status == CommandStatus.HOLD and h.message.endswith('cycle_error: test')
    np.testing.assert_array_equal(h.p_a, cmd.p_a)
    assert loop.on_state(0.01, 0.01, (0.0, 0.0, 0.10), DOWN, 'TRACKING').status in MOVING


def _moving_target_cycle(loop, v_target, jump_at=None):
    """A still probe, a target moving at v_target (m/s, {W}) from stamps 0.01 s apart; returns
    the last command."""
    p_c = np.array([0.0, 0.0, 0.10])
    loop.on_actuator_pose(0.0, (0.0, 0.0, 0.33), DOWN)
    cmd = None
    for k in range(8):
        t = 0.01 * k
        p_d = (
            p_c + np.asarray(v_target) * t + (0.05 if jump_at is not None and k >= jump_at else 0.0)
        )
        loop.on_actuator_pose(t, (0.0, 0.0, 0.33), DOWN)
        loop.on_target(t + 0.003, p_d, DOWN, stamp=t)  # received late: the stamp counts
        cmd = loop.on_state(t, t, p_c, DOWN, 'TRACKING')
    return cmd, p_d - p_c


def test_target_feedforward_adds_kd_times_the_target_velocity():
    v = np.array([0.02, -0.01, 0.0])
    cmd, e_p = _moving_target_cycle(make_loop(target_feedforward=True), v)
    # eq. 19 with de_p = p_d dot - p_c dot (the probe is still): Kp e_p + Kd v - m g
    np.testing.assert_allclose(cmd.f_d, 15.0 * e_p + 1.5 * v - MASS * np.array(G), atol=1e-12)
    # without it (the paper): de_p = -p_c dot = 0
    cmd, e_p = _moving_target_cycle(make_loop(), v)
    np.testing.assert_allclose(cmd.f_d, 15.0 * e_p - MASS * np.array(G), atol=1e-12)


def test_target_jump_gets_no_feedforward():
    # a 50 mm step in the window: 50 mm / 0.05 s = 1 m/s > max_target_speed
    loop = make_loop(target_feedforward=True, max_target_speed=0.1)
    cmd, e_p = _moving_target_cycle(loop, [0.0, 0.0, 0.0], jump_at=5)
    np.testing.assert_array_equal(loop.target_feedforward_velocity(), np.zeros(3))
    np.testing.assert_allclose(cmd.f_d, 15.0 * e_p - MASS * np.array(G), atol=1e-12)
    with pytest.raises(ValueError, match='max_target_speed'):
        make_loop(max_target_speed=float('nan'))


def test_integral_accumulates_per_cycle_and_restarts_after_a_hold():
    """With Ki the z force grows by Ki e_z dt per state (dt from the stamps, the first cycle
    nominal_dt); a hold empties it, so the first cycle after the resume adds one step again."""
    ki = 20.0
    loop = make_loop(gains=gains(ki=(0.0, 0.0, ki)))
    p_c, p_d = np.array([0.0, 0.0, 0.10]), np.array([0.0, 0.0, 0.102])
    base = 15.0 * (p_d - p_c) - MASS * np.array(G)
    loop.on_actuator_pose(0.0, (0.0, 0.0, 0.33), DOWN)
    loop.on_target(0.0, p_d, DOWN)
    for k in range(5):
        t = 0.01 * k
        loop.on_actuator_pose(t, (0.0, 0.0, 0.33), DOWN)
        cmd = loop.on_state(t, t, p_c, DOWN, 'TRACKING')
        assert cmd.status in MOVING
        assert cmd.f_d[2] - base[2] == pytest.approx(ki * 0.002 * 0.01 * (k + 1), rel=1e-9)
    hold = loop.fault(0.045, 'cycle_error: test')
    assert hold.status == CommandStatus.HOLD
    loop.on_actuator_pose(0.05, (0.0, 0.0, 0.33), DOWN)
    cmd = loop.on_state(0.05, 0.05, p_c, DOWN, 'TRACKING')
    assert cmd.f_d[2] - base[2] == pytest.approx(ki * 0.002 * 0.01, rel=1e-9)


# ---------------------------------------------------------------- integrity (issue 14)


def _run(loop, t0, n, p_a=(0.0, 0.0, 0.33), status='TRACKING', follow=True, **state):
    """n cycles 10 ms apart from t0: the arm reports p_a (or follows the commands); returns the
    commands."""
    out, arm = [], (np.asarray(p_a, float), DOWN)
    for k in range(n):
        t = t0 + 0.01 * k
        loop.on_actuator_pose(t, *arm)
        loop.on_target(t, (0.01, 0.0, 0.10), DOWN)
        c = loop.on_state(t, t, state.pop('p_c', (0.0, 0.0, 0.10)), DOWN, status, **state)
        out.append(c)
        if follow and c is not None:
            arm = (c.p_a, c.m_a)
    return out


def test_invalid_state_holds_from_the_first_cycle_and_says_why():
    loop = make_loop()
    cmd = _run(loop, 0.0, 3)[-1]
    assert cmd.status in MOVING
    h = loop.on_state(
        0.03,
        0.03,
        (0.0, 0.0, 0.10),
        DOWN,
        'DEGRADED',
        valid=False,
        reason='relative residual 0.9 > 0.7',
    )
    assert h.status == CommandStatus.HOLD and 'state_invalid: relative residual 0.9' in h.message
    np.testing.assert_array_equal(h.p_a, cmd.p_a)
    # a state published as valid but outside the probe workspace holds too (z above 0.23 m)
    loop = make_loop()
    _run(loop, 0.0, 3)
    h = loop.on_state(0.03, 0.03, (0.0, 0.0, 0.60), DOWN, 'TRACKING')
    assert h.status == CommandStatus.HOLD and reason_kind(h.message) == 'state_outside_workspace'


def test_resume_refused_from_a_pose_far_from_the_held_one_until_it_agrees():
    """The issue's fault: the measured pose stream moves 150 mm (a second source) while the
    loop holds; resuming would start eq. 20 there. It stays in HOLD and says why."""
    loop = make_loop()
    cmd = _run(loop, 0.0, 5)[-1]
    held = loop.on_state(0.05, 0.05, (0.0, 0.0, 0.10), DOWN, 'LOST')
    assert held.status == CommandStatus.HOLD
    far = cmd.p_a + [0.15, 0.0, 0.0]
    # the far stream arrives smoothly (no jump: 150 mm over 1 s)
    for k in range(100):
        t = 0.06 + 0.01 * k
        loop.on_actuator_pose(t, cmd.p_a + [0.0015 * (k + 1), 0.0, 0.0], cmd.m_a)
    for k in range(20):
        t = 1.06 + 0.01 * k
        loop.on_actuator_pose(t, far, cmd.m_a)
        loop.on_target(t, (0.01, 0.0, 0.10), DOWN)
        c = loop.on_state(t, t, (0.0, 0.0, 0.10), DOWN, 'TRACKING')
        assert c.status == CommandStatus.HOLD and 'actuator_pose_disagrees' in c.message, c.message
        np.testing.assert_array_equal(c.p_a, cmd.p_a)
    # back where it was told to hold (a jump: it settles first), then resumes from there
    back = _run(loop, 1.3, 15, p_a=cmd.p_a)
    first = next(c for c in back if c.status in MOVING)
    assert first.t >= 1.3 + 0.1 - 1e-9
    assert np.linalg.norm(first.p_a - cmd.p_a) <= 0.01 * math.sqrt(3) + 1e-12


def test_pose_jump_holds_until_the_history_settles_then_resumes_there():
    loop = make_loop()
    cmd = _run(loop, 0.0, 5)[-1]
    jumped = cmd.p_a + [0.03, 0.0, 0.0]  # 30 mm in 10 ms: faster than 1 m/s
    loop.on_actuator_pose(0.05, jumped, cmd.m_a)
    c = loop.on_state(0.05, 0.05, (0.0, 0.0, 0.10), DOWN, 'TRACKING')
    assert c.status == CommandStatus.HOLD and 'actuator_pose_jump' in c.message
    cs = _run(loop, 0.06, 15, p_a=jumped, follow=False)
    first_moving = next(i for i, c in enumerate(cs) if c.status in MOVING)
    # settle_time 0.1 s after the jump at 0.05 s
    assert 0.06 + 0.01 * first_moving >= 0.15 - 1e-9
    assert all(c.status == CommandStatus.HOLD for c in cs[:first_moving])


def test_arm_not_following_the_commands_holds():
    """Moving, the measured pose stays put while the commands walk away (a protective stop, a
    wrong pose stream): beyond the shared limit (50 mm) it holds at once."""
    loop = make_loop(solver={'max_speed': 1.0, 'max_translation_step': 0.01})
    loop.on_actuator_pose(0.0, (0.2, 0.0, 0.30), DOWN)
    out = _run(loop, 0.0, 30, p_a=(0.2, 0.0, 0.30), follow=False)
    first_hold = next(c for c in out if c.status == CommandStatus.HOLD)
    assert 'actuator_not_following' in first_hold.message
    moving = [c for c in out if c.status in MOVING]
    last = moving[-1]
    # no moving command beyond the limit plus one step from where the arm is
    assert (
        np.linalg.norm(last.p_a - np.array([0.2, 0.0, 0.30])) <= 0.05 + 0.01 * math.sqrt(3) + 1e-9
    )


def test_condition_holds_until_cleared_and_clock_reset_forgets_the_old_timeline():
    loop = make_loop()
    _run(loop, 0.0, 3)
    loop.set_condition(
        'publishers', 'second_publisher: /actuator/pose from /sim_node, /replay_node'
    )
    h = loop.tick(0.03, 0.01)
    assert h.status == CommandStatus.HOLD and 'second_publisher' in h.message
    loop.set_condition('publishers', None)
    assert _run(loop, 0.04, 2)[-1].status in MOVING
    # the clock restarts at 0 (a sim restarted): old stamps would be "from the future"
    loop.reset_time()
    assert loop.tick(0.0, 0.01).status == CommandStatus.HOLD
    assert _run(loop, 0.001, 3)[-1].status in MOVING
