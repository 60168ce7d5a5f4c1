"""Safety supervisor: every hold condition, the latched e-stop, refused
targets, and the transition record."""

import pytest

from matatee_core.control.safety import SafetyConfig, SafetyState, SafetySupervisor

LO, HI = (-0.25, -0.25, 0.0), (0.25, 0.25, 0.2)


def ready(t=0.0, **kw):
    """A supervisor that is ACTIVE at time t."""
    sup = SafetySupervisor(SafetyConfig(workspace_lo=LO, workspace_hi=HI, **kw))
    sup.update_state(t, 'TRACKING')
    assert sup.update_target(t, [0.0, 0.0, 0.1]).accepted
    assert sup.evaluate(t).state is SafetyState.ACTIVE
    return sup


def test_starts_in_hold_until_state_and_target():
    sup = SafetySupervisor(SafetyConfig(workspace_lo=LO, workspace_hi=HI))
    d = sup.evaluate(0.0)
    assert d.state is SafetyState.HOLD and not d.may_move
    assert set(d.reasons) == {'no_state', 'no_target'}
    sup.update_state(0.0, 'tracking')  # case-insensitive
    assert sup.evaluate(0.01).reasons == ('no_target',)
    sup.update_target(0.01, [0, 0, 0.1])
    d = sup.evaluate(0.02)
    assert d.state is SafetyState.ACTIVE and d.may_move and d.reasons == ()
    tr = sup.transitions
    assert len(tr) == 1
    assert (tr[0].time, tr[0].from_state, tr[0].to_state) == (
        0.02,
        SafetyState.HOLD,
        SafetyState.ACTIVE,
    )


def test_stale_state_holds_and_recovers():
    sup = ready(0.0)
    assert sup.evaluate(0.1).state is SafetyState.ACTIVE  # exactly the limit: still fresh
    d = sup.evaluate(0.1001)
    assert d.state is SafetyState.HOLD
    assert d.reasons[0].startswith('state_stale')
    sup.update_state(0.15, 'TRACKING')
    sup.update_target(0.15, [0, 0, 0.1])
    assert sup.evaluate(0.16).state is SafetyState.ACTIVE
    kinds = [(t.from_state, t.to_state) for t in sup.transitions]
    assert kinds[-2:] == [
        (SafetyState.ACTIVE, SafetyState.HOLD),
        (SafetyState.HOLD, SafetyState.ACTIVE),
    ]
    assert sup.transitions[-2].reason.startswith('state_stale')


def test_state_timeout_is_configurable():
    sup = ready(0.0, state_timeout=0.5)
    assert sup.evaluate(0.4).state is SafetyState.ACTIVE
    assert sup.evaluate(0.6).state is SafetyState.HOLD


@pytest.mark.parametrize(
    'status,reason',
    [
        ('LOST', 'localization_lost'),
        ('INITIALIZING', 'localization_initializing'),
        ('WHATEVER', 'localization_status_unknown'),
    ],
)
def test_localization_status_holds(status, reason):
    sup = ready(0.0)
    sup.update_state(0.01, status)
    d = sup.evaluate(0.02)
    assert d.state is SafetyState.HOLD
    assert any(r.startswith(reason) for r in d.reasons)
    assert sup.transitions[-1].reason.startswith(reason)
    sup.update_state(0.03, 'TRACKING')
    assert sup.evaluate(0.04).state is SafetyState.ACTIVE


def test_stale_target_holds_and_none_disables():
    sup = ready(0.0, target_timeout=0.5)
    for k in range(1, 8):
        sup.update_state(0.1 * k, 'TRACKING')
    d = sup.evaluate(0.7)
    assert d.state is SafetyState.HOLD and d.reasons[0].startswith('target_stale')
    sup2 = ready(0.0, target_timeout=None)
    sup2.update_state(10.0, 'TRACKING')
    assert sup2.evaluate(10.0).state is SafetyState.ACTIVE


def test_estop_latched_until_release():
    sup = ready(0.0)
    d = sup.estop(0.01, 'operator')
    assert d.state is SafetyState.ESTOP and 'estop: operator' in d.reasons
    # all other conditions healthy: still latched
    for k in range(2, 10):
        sup.update_state(0.01 * k, 'TRACKING')
        sup.update_target(0.01 * k, [0, 0, 0.1])
        assert sup.evaluate(0.01 * k).state is SafetyState.ESTOP
    d = sup.release(0.1)
    assert d.state is SafetyState.ACTIVE
    assert sup.transitions[-2][1:3] == (SafetyState.ACTIVE, SafetyState.ESTOP)
    assert sup.transitions[-1][1:3] == (SafetyState.ESTOP, SafetyState.ACTIVE)
    assert 'estop_released' in sup.transitions[-1].reason
    # release while the state is stale: goes to HOLD, not ACTIVE
    sup.estop(0.2)
    d = sup.release(0.5)
    assert d.state is SafetyState.HOLD
    assert sup.transitions[-1].to_state is SafetyState.HOLD


def test_target_outside_workspace_refused():
    sup = ready(0.0)
    chk = sup.update_target(0.01, [0.0, 0.3, 0.1])
    assert not chk.accepted and chk.reason.startswith('target_outside_workspace')
    assert sup.target.tolist() == [0.0, 0.0, 0.1]  # previous kept
    assert not sup.update_target(0.02, [0.0, 0.0, float('nan')]).accepted
    assert sup.refused_targets == 2 and sup.last_refusal[0] == 0.02
    # refused targets do not refresh the target: it goes stale
    sup = ready(0.0, target_timeout=0.2)
    for k in range(1, 5):
        sup.update_state(0.1 * k, 'TRACKING')
        sup.update_target(0.1 * k, [1.0, 0.0, 0.1])
    assert sup.evaluate(0.4).reasons[0].startswith('target_stale')


def test_future_stamp_and_pop_transitions():
    sup = ready(0.0)
    sup.update_state(1.0, 'TRACKING')  # clock skew
    d = sup.evaluate(0.05)
    assert d.state is SafetyState.HOLD and d.reasons[0].startswith('state_from_future')
    new = sup.pop_transitions()
    assert [t.to_state for t in new] == [SafetyState.ACTIVE, SafetyState.HOLD]
    assert sup.pop_transitions() == ()
    sup.estop(0.06)
    assert [t.to_state for t in sup.pop_transitions()] == [SafetyState.ESTOP]


def test_config_validation():
    with pytest.raises(ValueError, match='state_timeout'):
        SafetyConfig(workspace_lo=LO, workspace_hi=HI, state_timeout=0.0)
    with pytest.raises(ValueError, match='workspace_lo'):
        SafetyConfig(workspace_lo=HI, workspace_hi=LO)
    with pytest.raises(ValueError, match='healthy_statuses'):
        SafetyConfig(workspace_lo=LO, workspace_hi=HI, healthy_statuses=('OK', 'LOST'))
    sup = ready(0.0)
    with pytest.raises(ValueError, match='status'):
        sup.update_state(0.0, 3)
    with pytest.raises(ValueError, match='p_d'):
        sup.update_target(0.0, [0, 0])


def test_invalid_or_out_of_workspace_state_holds_until_a_valid_one_inside():
    sup = ready(0.0)
    sup.update_state(
        0.01, 'DEGRADED', valid=False, position=[0.0, 0.0, 0.1], reason='NIS/dof 40 > 10'
    )
    d = sup.evaluate(0.01)
    assert d.state is SafetyState.HOLD and d.reasons == ('state_invalid: NIS/dof 40 > 10',)
    sup.update_state(0.02, 'TRACKING', valid=True, position=[0.0, 0.0, 0.25])  # z above 0.2 m
    assert sup.evaluate(0.02).reasons[0].startswith('state_outside_workspace')
    sup.update_state(0.03, 'TRACKING', valid=True, position=[0.0, 0.0, float('nan')])
    assert sup.evaluate(0.03).reasons == ('state_invalid: position not finite',)
    sup.update_state(0.04, 'TRACKING', valid=True, position=[0.0, 0.0, 0.19])
    assert sup.evaluate(0.04).state is SafetyState.ACTIVE


def test_reset_time_forgets_state_and_target_stamps_but_not_the_estop():
    sup = ready(10.0)
    sup.estop(10.0, 'operator')
    sup.reset_time()
    d = sup.evaluate(0.0)  # the clock restarted at 0
    assert d.state is SafetyState.ESTOP and 'no_state' in d.reasons and 'no_target' in d.reasons
    sup.update_state(0.0, 'TRACKING')
    sup.update_target(0.0, [0.0, 0.0, 0.1])
    sup.release(0.01)
    assert sup.evaluate(0.01).state is SafetyState.ACTIVE


def test_a_kept_state_from_the_future_gives_way_to_the_new_timeline():
    """After a clock jump back a state of the old timeline may still arrive; it holds
    (from the future) and a state of the new timeline replaces it."""
    sup = ready(1.0)
    sup.update_state(100.0, 'TRACKING', t_now=1.0)
    assert sup.evaluate(1.0).reasons[0].startswith('state_from_future')
    sup.update_state(1.01, 'TRACKING', t_now=1.01)
    assert sup.evaluate(1.01).state is SafetyState.ACTIVE
    sup.update_state(0.5, 'TRACKING', t_now=1.02)  # an old one of this timeline: ignored
    assert sup.evaluate(1.02).state is SafetyState.ACTIVE
