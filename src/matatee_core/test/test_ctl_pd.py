"""PD law of eq. 19, pose/velocity errors and the velocity estimator
(paper Sec. IV-D-2)."""

import math

import numpy as np
import pytest
from ctl_helpers import paper_gains

from matatee_core.control.pd import (
    STANDARD_GRAVITY,
    ErrorIntegral,
    PDGains,
    VelocityEstimator,
    friction_force,
    pd_wrench,
    pose_errors,
    velocity_errors,
)

G = (0.0, 0.0, -9.81)


ZERO = (0.0, 0.0, 0.0)


def wrench(gains, e_p=ZERO, de_p=ZERO, e_o=ZERO, de_o=ZERO, p_c_dot=ZERO, **plant):
    """pd_wrench (eq. 19) with the errors and the probe velocity zero unless given; plant
    (mass, friction, gravity) defaults to a massless, frictionless probe under G."""
    plant = {'mass': 0.0, 'friction': 0.0, 'gravity': G, **plant}
    return pd_wrench(e_p, de_p, e_o, de_o, p_c_dot, gains, **plant)


def test_pd_wrench_hand_computed():
    gains = paper_gains(kp=10.0, kd=2.0, kpo=0.03, kdo=0.002, velocity_deadband=0.01)
    v = np.array([0.02, 0.0, 0.0])  # |v| above the deadband
    e_p = np.array([0.01, -0.02, 0.0])
    de_p = -v
    e_o = np.array([0.0, 0.5, 0.0])
    de_o = np.array([0.1, 0.0, 0.0])
    f, tau = pd_wrench(e_p, de_p, e_o, de_o, v, gains, mass=0.03, friction=0.1, gravity=G)
    # by hand: 10 e_p = (0.1, -0.2, 0); 2 de_p = (-0.04, 0, 0);
    # -m g = (0, 0, 0.2943); -f_res = +0.1 v/|v| = (0.1, 0, 0)
    np.testing.assert_allclose(f, [0.16, -0.2, 0.2943], atol=1e-12)
    # 0.03 (0, .5, 0) + 0.002 (0.1, 0, 0)
    np.testing.assert_allclose(tau, [0.0002, 0.015, 0.0], atol=1e-15)


def test_pd_wrench_matrix_gains_hand_computed():
    kpo = [[0, 0, 0], [0, 0, 0], [0, 0, 1.0]]
    gains = paper_gains(kp=(1.0, 2.0, 3.0), kd=0.0, kpo=kpo, kdo=0.0)
    f, tau = wrench(gains, e_p=[1, 1, 1], e_o=[1, 1, 1])
    np.testing.assert_allclose(f, [1, 2, 3])
    np.testing.assert_allclose(tau, [0, 0, 1])


def test_friction_deadband_ramp_and_rest():
    np.testing.assert_array_equal(friction_force([0, 0, 0], 0.1, 0.01), [0, 0, 0])
    # half the deadband: half the friction, still opposing the motion
    np.testing.assert_allclose(friction_force([0.005, 0, 0], 0.1, 0.01), [-0.05, 0, 0])
    # outside: eq. 17 exactly, magnitude f_res whatever the speed
    f = friction_force([0.0, -3.0, 4.0], 0.1, 0.01)
    np.testing.assert_allclose(f, [0.0, 0.06, -0.08])
    # continuous at the deadband edge
    a = friction_force([0.01 - 1e-9, 0, 0], 0.1, 0.01)
    b = friction_force([0.01 + 1e-9, 0, 0], 0.1, 0.01)
    assert abs(a[0] - b[0]) < 1e-7


def test_pose_errors_closed_form():
    th = 0.3
    m_d = np.array([math.sin(th), 0.0, math.cos(th)])
    e_p, e_o = pose_errors([0.1, 0.2, 0.3], [0, 0, 2.0], [0.15, 0.1, 0.3], m_d)
    np.testing.assert_allclose(e_p, [0.05, -0.1, 0.0], atol=1e-15)
    # z x (sin, 0, cos) = (0, sin, 0): torque about +y turns z towards +x
    np.testing.assert_allclose(e_o, [0.0, math.sin(th), 0.0], atol=1e-15)
    de_p, de_o = velocity_errors([0.01, 0, 0], [0.2, 0, 0], [0, 0, 1])
    np.testing.assert_allclose(de_p, [-0.01, 0, 0])
    np.testing.assert_allclose(de_o, np.cross([0.2, 0, 0], [0, 0, 1]))
    de_p, _ = velocity_errors([0.01, 0, 0], [0, 0, 0], [0, 0, 1], p_d_dot=[0.03, 0, 0])
    np.testing.assert_allclose(de_p, [0.02, 0, 0])


def test_closed_loop_position_converges_with_plant_of_eq18():
    """The probe dynamics of eq. 18 (gravity + constant friction) driven by
    f = f_d: the compensation cancels them and the PD converges."""
    gains = PDGains()
    m, fr, dt = 0.03, 0.1, 5e-4
    p, v = np.array([0.05, -0.03, 0.02]), np.zeros(3)
    p_d = np.zeros(3)
    for _ in range(int(3.0 / dt)):
        e_p, _ = pose_errors(p, [0, 0, 1], p_d, [0, 0, 1])
        f_d, _ = pd_wrench(e_p, -v, np.zeros(3), np.zeros(3), v, gains, m, fr, gravity=G)
        f_tot = f_d + m * np.array(G) + friction_force(v, fr, gains.velocity_deadband)
        v = v + f_tot / m * dt
        p = p + v * dt
    assert np.linalg.norm(p - p_d) < 1e-3


def test_closed_loop_orientation_converges():
    """A rigid rotor (I = 8e-6 kg m^2) with the magnetic torque tau_d: m_c
    turns onto m_d, i.e. the signs of e_o and de_o are right."""
    gains = PDGains()
    inertia, dt = 8e-6, 1e-4
    m_d = np.array([0.0, 0.0, -1.0])
    th = 1.0
    rx = np.array([[1, 0, 0], [0, math.cos(th), -math.sin(th)], [0, math.sin(th), math.cos(th)]])
    ry90 = np.array([[0, 0, 1.0], [0, 1, 0], [-1.0, 0, 0]])
    R = rx @ ry90  # m_c = x: 90 deg from m_d
    w = np.zeros(3)
    for _ in range(int(0.5 / dt)):
        m_c = R[:, 2]
        m_dot = np.cross(w, m_c)
        _, e_o = pose_errors([0, 0, 0], m_c, [0, 0, 0], m_d)
        _, de_o = velocity_errors([0, 0, 0], m_dot, m_d)
        _, tau = pd_wrench(np.zeros(3), np.zeros(3), e_o, de_o, np.zeros(3), gains, 0.0, 0.0)
        w = w + tau / inertia * dt
        a = np.linalg.norm(w) * dt
        if a > 0:
            k = w / np.linalg.norm(w)
            K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
            R = (np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K) @ R
    assert math.degrees(math.acos(np.clip(R[:, 2] @ m_d, -1, 1))) < 0.5


def test_velocity_estimator_ramp_with_jitter():
    rng = np.random.default_rng(1)
    v = np.array([0.01, -0.02, 0.005])
    w = 0.4  # rad/s, moment turning about y
    est = VelocityEstimator(window=5)
    t = 0.0
    times = []
    for k in range(40):
        t += 0.01 + rng.uniform(-0.003, 0.003)
        times.append(t)
        p = np.array([0.1, 0.2, 0.05]) + v * t
        m = np.array([math.sin(w * t), 0.0, math.cos(w * t)])
        vp, vm = est.update(t, p, m)
    np.testing.assert_allclose(vp, v, rtol=1e-9)
    # SMA of moment differences over the window: the chord over 5 steps
    t0 = times[-6]
    chord = (
        np.array([math.sin(w * t), 0, math.cos(w * t)])
        - np.array([math.sin(w * t0), 0, math.cos(w * t0)])
    ) / (t - t0)
    np.testing.assert_allclose(vm, chord, rtol=1e-9)
    # close to the derivative at the window's middle
    tm = 0.5 * (t + t0)
    np.testing.assert_allclose(vm, [w * math.cos(w * tm), 0, -w * math.sin(w * tm)], atol=1e-4)


def test_velocity_estimator_window_is_a_moving_average():
    """After a velocity step, the estimate is the mix k/N of the new and old
    velocity for k < N steps and the new one after N steps."""
    n, dt = 4, 0.01
    est = VelocityEstimator(window=n)
    v1, v2 = 0.02, -0.01
    p = 0.0
    for k in range(10):
        est.update(k * dt, [p, 0, 0], [0, 0, 1])
        p += v1 * dt
    p -= v1 * dt
    t0 = 9 * dt
    for k in range(1, n + 2):
        p += v2 * dt
        vp, _ = est.update(t0 + k * dt, [p, 0, 0], [0, 0, 1])
        expect = (min(k, n) * v2 + max(n - k, 0) * v1) / n
        assert vp[0] == pytest.approx(expect, abs=1e-12)


def test_velocity_estimator_edges():
    est = VelocityEstimator(window=3, max_gap=0.2)
    vp, vm = est.update(0.0, [0, 0, 0], [0, 0, 1])
    assert not vp.any() and not vm.any()
    est.update(0.01, [0.001, 0, 0], [0, 0, 1])
    # duplicate time ignored
    vp, _ = est.update(0.01, [5.0, 0, 0], [0, 0, 1])
    assert vp[0] == pytest.approx(0.1)
    with pytest.raises(ValueError, match='earlier'):
        est.update(0.005, [0, 0, 0], [0, 0, 1])
    # a gap restarts the window: no velocity across a dropout
    vp, _ = est.update(1.0, [1.0, 0, 0], [0, 0, 1])
    assert not vp.any()
    with pytest.raises(ValueError, match='window'):
        VelocityEstimator(window=0)
    with pytest.raises(ValueError, match='m_hat_c'):
        est.update(2.0, [0, 0, 0], [0, 0, 0])


def test_gain_validation():
    with pytest.raises(ValueError, match='kp'):
        PDGains(kp=-1.0)
    with pytest.raises(ValueError, match='kd'):
        PDGains(kd=[1.0, 2.0])
    with pytest.raises(ValueError, match='velocity_deadband'):
        PDGains(velocity_deadband=0.0)
    with pytest.raises(ValueError, match='mass'):
        wrench(PDGains(), mass=-1, friction=0.1, gravity=STANDARD_GRAVITY)
    with pytest.raises(ValueError, match='friction'):
        wrench(PDGains(), mass=0.03, friction=float('nan'), gravity=STANDARD_GRAVITY)
    assert PDGains(kp=np.array([1.0, 2.0, 3.0])) == PDGains(kp=(1.0, 2.0, 3.0))


def test_force_limit_caps_the_request_beyond_gravity_keeping_its_direction():
    gains = paper_gains(kp=40.0, kd=0.0, kpo=0.0, kdo=0.0, force_limit=0.3)
    # 100 mm off in y and 1 mm low: Kp e_p = (0, -4, 0.04) N, |.| = 4.0002 N
    f, _ = wrench(gains, e_p=[0, -0.1, 0.001], mass=0.03)
    fb = f - np.array([0.0, 0.0, 0.03 * 9.81])  # remove the gravity compensation
    assert np.linalg.norm(fb) == pytest.approx(0.3, rel=1e-12)
    np.testing.assert_allclose(fb / 0.3, np.array([0, -4, 0.04]) / math.hypot(4, 0.04), atol=1e-12)
    # below the cap: untouched (the paper's law)
    f_small, _ = wrench(gains, e_p=[0.001, 0, 0], mass=0.03)
    np.testing.assert_allclose(f_small, [0.04, 0, 0.03 * 9.81], atol=1e-12)
    # the paper: no cap
    f_inf, _ = wrench(paper_gains(kp=40.0), e_p=[0, -0.1, 0])
    np.testing.assert_allclose(f_inf, [0, -4, 0], atol=1e-12)


def test_torque_limit_caps_the_desired_torque_keeping_its_direction():
    gains = PDGains(kp=0.0, kd=0.0, kpo=0.02, kdo=0.0, torque_limit=0.001)
    e_o = np.cross([0.0, 0.0, -1.0], [math.sin(0.3), 0.0, -math.cos(0.3)])  # 0.3 rad off
    _, tau = wrench(gains, e_o=e_o)
    assert np.linalg.norm(tau) == pytest.approx(0.001, rel=1e-12)  # 0.02 sin 0.3 = 5.9 mN m, capped
    np.testing.assert_allclose(tau / 0.001, e_o / np.linalg.norm(e_o), atol=1e-12)
    _, small = wrench(gains, e_o=0.01 * e_o)
    np.testing.assert_allclose(small, 0.02 * 0.01 * e_o, atol=1e-15)  # below: eq. 19
    for bad in (0.0, -1.0, float('nan')):
        with pytest.raises(ValueError, match='torque_limit'):
            PDGains(torque_limit=bad)


def test_force_limit_validation():
    for bad in (0.0, -1.0, float('nan'), 'x'):
        with pytest.raises(ValueError, match='force_limit'):
            PDGains(force_limit=bad)
    assert PDGains(force_limit=float('inf')).force_limit == math.inf


def test_error_integral_hand_computed_and_bounded():
    """f_i = Ki sum(e_p dt) per axis, each axis clipped to integral_limit; reset empties it."""
    gains = paper_gains(ki=(0.0, 2.0, 20.0), integral_limit=0.05)
    acc = ErrorIntegral(gains)
    assert acc.active
    e = np.array([0.01, 0.002, -0.001])
    f = acc.update(e, 0.01)
    np.testing.assert_allclose(f, [0.0, 2.0 * 0.002 * 0.01, -20.0 * 0.001 * 0.01], atol=1e-15)
    for _ in range(1000):  # z would reach -0.2 N unbounded
        f = acc.update(e, 0.01)
    np.testing.assert_allclose(f, [0.0, 1001 * 4e-5, -0.05], rtol=1e-12)
    f = acc.update(-e, 0.01)  # no wind-up past the bound: it comes back at once
    assert f[2] == pytest.approx(-0.05 + 2e-4)
    acc.reset()
    np.testing.assert_array_equal(acc.force, np.zeros(3))
    assert not ErrorIntegral(paper_gains()).active  # ki = 0: the paper's PD
    with pytest.raises(ValueError):
        PDGains(integral_limit=-1.0)
    with pytest.raises(ValueError):
        acc.update(e, -0.01)


def test_integral_removes_the_steady_error_of_a_mass_mismatch():
    """Eq. 18's plant with a probe 10 % heavier than the law's mass: the PD alone settles
    m_err g / Kp low (closed form); with a z integral the error goes to 0."""
    m_true, m_model, dt, kp = 0.0355, 0.032, 1e-3, 5.0
    for ki, expect in ((0.0, -(m_true - m_model) * 9.81 / kp), (20.0, 0.0)):
        gains = paper_gains(kp=kp, kd=0.5, ki=(0.0, 0.0, ki), integral_limit=0.1)
        acc = ErrorIntegral(gains)
        p, v = np.zeros(3), np.zeros(3)
        for _ in range(int(20.0 / dt)):
            e_p, _ = pose_errors(p, [0, 0, 1], np.zeros(3), [0, 0, 1])
            f_i = acc.update(e_p, dt) if acc.active else None
            f_d, _ = pd_wrench(
                e_p, -v, np.zeros(3), np.zeros(3), v, gains, m_model, 0.0, gravity=G, f_i=f_i
            )
            v = v + (f_d + m_true * np.array(G)) / m_true * dt
            p = p + v * dt
        assert p[2] == pytest.approx(expect, abs=2e-5)


def test_error_integral_zone_and_per_axis_limits():
    """An axis integrates only while |e_p| < integral_zone; the limits are per axis."""
    gains = PDGains(ki=(2.0, 2.0, 20.0), integral_limit=(0.005, 0.005, 0.05), integral_zone=0.005)
    acc = ErrorIntegral(gains)
    f = acc.update([0.1, 0.004, -0.002], 0.01)  # x far outside the zone: not integrated
    np.testing.assert_allclose(f, [0.0, 2.0 * 0.004 * 0.01, -20.0 * 0.002 * 0.01], atol=1e-15)
    for _ in range(10000):
        f = acc.update([0.004, 0.004, 0.004], 0.01)
    np.testing.assert_allclose(f, [0.005, 0.005, 0.05], atol=1e-15)
    assert acc.saturated_axes() == ('x', 'y', 'z')
    acc.update([0.0, -0.004, 0.0], 0.01)
    assert acc.saturated_axes() == ('x', 'z')
    for bad in (
        dict(integral_zone=0.0),
        dict(integral_zone=float('nan')),
        dict(integral_limit=(0.1, 0.1)),
        dict(integral_limit=(0.1, -0.1, 0.1)),
    ):
        with pytest.raises(ValueError):
            PDGains(**bad)
