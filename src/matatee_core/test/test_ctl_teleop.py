"""Teleoperation: each joystick axis drives its probe-centric DOF (Sec. IV-A),
nothing moves without the deadman button or with a stale Joy stream."""

import math

import numpy as np
import pytest

from matatee_core.control.teleop import (
    TeleopConfig,
    TeleopIntegrator,
    apply_deadzone,
    keyboard_to_joy,
)

CFG = TeleopConfig()
P0 = np.array([0.01, -0.02, 0.1])
X0 = np.array([0.0, 1.0, 0.0])  # heading along world y
Z0 = np.array([0.0, 0.0, -1.0])  # magnet axis down
Y0 = np.cross(Z0, X0)  # probe y = z x x = (1, 0, 0)


def joy(adv=0.0, turn=0.0, flex=0.0, enable=True, turbo=False, cfg=CFG):
    axes = [0.0] * 8
    axes[cfg.axis_advance] = adv
    axes[cfg.axis_turn] = turn
    axes[cfg.axis_flex] = flex
    buttons = [0] * 8
    buttons[cfg.enable_button] = int(enable)
    buttons[cfg.enable_turbo_button] = int(turbo)
    return axes, buttons


def run(integ, seconds, rate=50.0, t0=0.0, joy_every=1, sample=None):
    """Update at `rate` for `seconds`, re-sending `sample` every joy_every steps."""
    p, z, x = P0.copy(), Z0.copy(), X0.copy()
    n = int(round(seconds * rate))
    out = None
    for k in range(n + 1):
        t = t0 + k / rate
        if sample is not None and k % joy_every == 0:
            integ.on_joy(t, *sample)
        out = integ.update(t, p, z, x)
        p, z, x = out.p_d, out.m_d, out.x_d
    return out


def angle(u, v):
    return math.atan2(np.linalg.norm(np.cross(u, v)), u @ v)


def test_advance_moves_along_heading_only():
    out = run(TeleopIntegrator(CFG), 2.0, sample=joy(adv=1.0))
    np.testing.assert_allclose(out.p_d, P0 + 2.0 * CFG.scale_advance * X0, atol=1e-12)
    np.testing.assert_allclose(out.m_d, Z0, atol=1e-12)
    np.testing.assert_allclose(out.x_d, X0, atol=1e-12)
    out = run(TeleopIntegrator(CFG), 1.0, sample=joy(adv=-1.0))  # withdraw
    np.testing.assert_allclose(out.p_d, P0 - CFG.scale_advance * X0, atol=1e-12)


def test_turn_rotates_about_probe_x():
    out = run(TeleopIntegrator(CFG), 1.0, sample=joy(turn=1.0))
    th = CFG.scale_turn * 1.0
    # right-handed about x: z -> z cos + (x cross z) sin
    np.testing.assert_allclose(
        out.m_d, Z0 * math.cos(th) + np.cross(X0, Z0) * math.sin(th), atol=1e-12
    )
    np.testing.assert_allclose(out.x_d, X0, atol=1e-12)  # heading unchanged
    np.testing.assert_allclose(out.p_d, P0, atol=1e-15)


def test_flex_rotates_about_probe_y():
    out = run(TeleopIntegrator(CFG), 1.0, sample=joy(flex=-1.0))  # anteflex
    th = -CFG.scale_flex
    np.testing.assert_allclose(
        out.m_d, Z0 * math.cos(th) + np.cross(Y0, Z0) * math.sin(th), atol=1e-12
    )
    np.testing.assert_allclose(
        out.x_d, X0 * math.cos(th) + np.cross(Y0, X0) * math.sin(th), atol=1e-12
    )
    assert abs(out.m_d @ Y0) < 1e-12  # y axis fixed
    np.testing.assert_allclose(out.p_d, P0, atol=1e-15)


def test_turbo_scales_and_partial_axis():
    out = run(TeleopIntegrator(CFG), 1.0, sample=joy(adv=1.0, turbo=True))
    assert np.linalg.norm(out.p_d - P0) == pytest.approx(CFG.turbo_scale_advance)
    out = run(TeleopIntegrator(CFG), 1.0, sample=joy(adv=0.55))
    assert np.linalg.norm(out.p_d - P0) == pytest.approx(0.5 * CFG.scale_advance)  # dz 0.1


def test_no_deadman_no_motion():
    out = run(TeleopIntegrator(CFG), 1.0, sample=joy(adv=1.0, turn=1.0, flex=1.0, enable=False))
    np.testing.assert_array_equal(out.p_d, P0)
    np.testing.assert_allclose(out.m_d, Z0)
    assert not out.moving and out.reason == 'not_enabled'
    # turbo alone is not an enable
    out = run(TeleopIntegrator(CFG), 1.0, sample=joy(adv=1.0, enable=False, turbo=True))
    np.testing.assert_array_equal(out.p_d, P0)


def test_stale_joy_holds_target():
    integ = TeleopIntegrator(CFG)
    integ.on_joy(0.0, *joy(adv=1.0))
    out = None
    p, z, x = P0.copy(), Z0.copy(), X0.copy()
    for k in range(101):  # 2 s at 50 Hz, one Joy message at t = 0
        out = integ.update(k / 50.0, p, z, x)
        p, z, x = out.p_d, out.m_d, out.x_d
    # moved only while the message was younger than joy_timeout (0.5 s)
    assert np.linalg.norm(p - P0) == pytest.approx(CFG.joy_timeout * CFG.scale_advance)
    assert out.reason == 'joy_stale' and not out.moving
    assert TeleopIntegrator(CFG).update(0.0, P0, Z0, X0).reason == 'no_joy'


def test_deadzone_and_max_dt():
    assert apply_deadzone(0.05, 0.1) == 0.0
    assert apply_deadzone(-0.1, 0.1) == pytest.approx(0.0)
    assert apply_deadzone(1.0, 0.1) == 1.0 and apply_deadzone(-1.0, 0.1) == -1.0
    out = run(TeleopIntegrator(CFG), 1.0, sample=joy(adv=0.09, turn=-0.08))
    np.testing.assert_array_equal(out.p_d, P0)
    assert out.reason == 'idle'
    # a stalled caller: one 5 s gap integrates at most max_dt
    integ = TeleopIntegrator(CFG)
    integ.on_joy(0.0, *joy(adv=1.0))
    integ.update(0.0, P0, Z0, X0)
    integ.on_joy(5.0, *joy(adv=1.0))
    out = integ.update(5.0, P0, Z0, X0)
    assert np.linalg.norm(out.p_d - P0) == pytest.approx(CFG.max_dt * CFG.scale_advance)


def test_short_joy_message_reads_zero():
    integ = TeleopIntegrator(CFG)
    integ.on_joy(0.0, [1.0], [0, 0, 0, 0, 1])  # only axis 0 (turn) present
    integ.update(0.0, P0, Z0, X0)
    out = integ.update(0.02, P0, Z0, X0)
    assert out.moving
    np.testing.assert_allclose(out.p_d, P0)  # advance axis 1 missing: 0
    assert angle(out.m_d, Z0) == pytest.approx(0.02 * CFG.scale_turn)


def test_keyboard_mapping_drives_the_right_dof():
    for key, dof in [
        ('w', 'adv'),
        ('s', 'adv'),
        ('a', 'turn'),
        ('d', 'turn'),
        ('r', 'flex'),
        ('f', 'flex'),
    ]:
        out = run(TeleopIntegrator(CFG), 0.5, sample=keyboard_to_joy(key))
        moved = np.linalg.norm(out.p_d - P0) > 0
        turned = angle(out.x_d, X0) < 1e-12 and angle(out.m_d, Z0) > 0
        flexed = angle(out.x_d, X0) > 0
        assert (moved, turned, flexed) == (dof == 'adv', dof == 'turn', dof == 'flex'), key
    ax, bt = keyboard_to_joy('W')
    assert bt[CFG.enable_button] == 1 and bt[CFG.enable_turbo_button] == 1
    assert ax[CFG.axis_advance] == 1.0
    ax, bt = keyboard_to_joy(' ')
    assert not any(ax) and not any(bt)
    out = run(TeleopIntegrator(CFG), 0.5, sample=keyboard_to_joy(' '))
    np.testing.assert_array_equal(out.p_d, P0)
    with pytest.raises(ValueError, match='key'):
        keyboard_to_joy('ww')


def test_config_validation():
    with pytest.raises(ValueError, match='deadzone'):
        TeleopConfig(deadzone=1.0)
    with pytest.raises(ValueError, match='enable_button'):
        TeleopConfig(enable_button=-1)
    with pytest.raises(ValueError, match='joy_timeout'):
        TeleopConfig(joy_timeout=0.0)
    with pytest.raises(ValueError, match='parallel'):
        TeleopIntegrator().update(0.0, P0, Z0, Z0)
