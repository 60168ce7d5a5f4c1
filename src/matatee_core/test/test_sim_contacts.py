"""Contact models: friction law, plate and tube geometry, the implicit-step
linearization, held-pose kinematics."""

import math

import numpy as np
import pytest

from matatee_core.rotation import rot_z
from matatee_core.sim.contacts import (
    ContactParams,
    HeldPose,
    PlateContact,
    TubeContact,
    _Friction,
    fit_centreline,
    implicit_matrix,
    load_centreline,
)


def test_mu_k_above_mu_s_is_rejected():
    with pytest.raises(ValueError, match='mu_k'):
        ContactParams(mu_s=0.2, mu_k=0.3)
    with pytest.raises(ValueError, match='k_n'):
        ContactParams(k_n=float('nan'))


def _drag(fr, N, offsets):
    """Normal load N on one contact (n = +z) whose point moves along x by the
    given offsets (quasi-static: zero velocity). Returns tangential forces."""
    k_n = fr.params.k_n
    out = []
    for x in offsets:
        f = fr.contact(0, N / k_n, 0.0, 0.0, 1.0, x, 0.0, 0.0, 0.0, 0.0, 0.0)
        out.append(f)
    return np.array(out)


def test_single_contact_sticks_below_mu_s_then_slides_at_mu_k():
    prm = ContactParams()
    fr = _Friction(prm, 1)
    N = 0.2
    k = prm.k_t * N
    x_slip = prm.mu_s * N / k  # displacement where |f| reaches mu_s N
    xs = np.linspace(0.0, 0.99 * x_slip, 20)
    f = _drag(fr, N, xs)
    np.testing.assert_allclose(f[:, 2], N)
    np.testing.assert_allclose(f[:, 0], -k * xs)  # elastic stick: anchored, no slip
    assert fr.stick[0]
    f = _drag(fr, N, [1.01 * x_slip, 2 * x_slip, 5 * x_slip])
    np.testing.assert_allclose(f[:, 0], -prm.mu_k * N)  # sliding: kinetic friction
    assert not fr.stick[0]
    # coming back: the anchor was dragged, so a small reversal re-sticks
    f = _drag(fr, N, [5 * x_slip - 1e-7])
    assert fr.stick[0] and abs(f[0, 0]) < prm.mu_k * N


def test_plate_contact_normal_force_supports_weight_on_four_spheres():
    plates = PlateContact(0.0, 0.05)
    r = 0.003
    k_n = plates.params.k_n
    d = 0.25 / 4 / k_n  # each sphere carries 0.0625 N
    centres = [(x, y, r - d) for x in (-0.02, 0.02) for y in (-0.005, 0.005)] + [
        (0.0, 0.0, 0.025)
    ] * 4  # four spheres away from both plates
    F, T, n = plates.wrench(centres, r, (0.0, 0.0, 0.01), (0, 0, 0), (0, 0, 0))
    assert n == 4
    np.testing.assert_allclose(F, [0.0, 0.0, 0.25], atol=1e-12)
    np.testing.assert_allclose(T, 0.0, atol=1e-12)
    # the ceiling pushes down
    F, _, n = plates.wrench([(0.0, 0.0, 0.05 - r + 1e-4)], r, (0, 0, 0.04), (0, 0, 0), (0, 0, 0))
    assert n == 1 and F[2] == pytest.approx(-k_n * 1e-4)


def test_implicit_matrix_equals_jacobian_form():
    # oracle: H = sum_k J_k^T (h^2 A_k + h C_k) J_k, J_k = [I, -[r_k]x]
    rng = np.random.default_rng(0)
    fr = _Friction(ContactParams(), 4)
    rows = []
    h = 1e-3
    H_ref = np.zeros((6, 6))
    g_ref = np.zeros(6)
    for k in range(4):
        r = rng.normal(0, 0.02, 3)
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        u = rng.normal(0, 0.01, 3)
        fr.kn_eff, fr.kt_eff, fr.ct_eff = 2e4, 3e3 * (k % 2), 7.0 * (k % 2)
        rows.append(fr.implicit_terms(h, *r, *n, *u))
        S = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])
        J = np.hstack([np.eye(3), -S])
        nn = np.outer(n, n)
        A = fr.kt_eff * np.eye(3) + (fr.kn_eff - fr.kt_eff) * nn
        C = fr.ct_eff * np.eye(3) + (fr.params.c_n - fr.ct_eff) * nn
        H_ref += J.T @ (h * h * A + h * C) @ J
        g_ref += J.T @ (A @ u)
    H, g = implicit_matrix(rows)
    np.testing.assert_allclose(np.array(H), H_ref, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(g, g_ref, rtol=1e-12, atol=1e-18)


def _arc(radius=0.1, n=60):
    a = np.linspace(0.0, math.pi / 2, n)
    return np.column_stack([radius * np.cos(a), radius * np.sin(a), np.full(n, 0.12)])


def test_centreline_fit_and_closest_point_on_an_arc():
    tube = TubeContact(_arc(), radius=0.01, smoothing=0.0)
    # fitted samples lie on the circle of radius 0.1 (exact points, interpolating spline)
    rad = np.linalg.norm(tube.samples[:, :2], axis=1)
    assert np.abs(rad - 0.1).max() < 2e-5
    assert tube.arclength[-1] == pytest.approx(0.1 * math.pi / 2, rel=1e-4)
    rng = np.random.default_rng(1)
    ang = rng.uniform(0.2, 1.3, 10)
    rr = 0.1 + rng.uniform(-0.008, 0.008, 10)
    q = np.column_stack([rr * np.cos(ang), rr * np.sin(ang), 0.12 + rng.uniform(-0.005, 0.005, 10)])
    foot, tang, s, inside, _ = tube.closest(q)
    expect = np.column_stack([0.1 * np.cos(ang), 0.1 * np.sin(ang), np.full(10, 0.12)])
    np.testing.assert_allclose(foot, expect, atol=2e-5)
    np.testing.assert_allclose(s, 0.1 * ang, atol=5e-5)
    # tangents of 0.5 mm chords
    np.testing.assert_allclose(
        tang, np.column_stack([-np.sin(ang), np.cos(ang), 0 * ang]), atol=3e-3
    )
    assert inside.all()


def test_tube_wall_pushes_towards_the_axis_and_ends_extend():
    line = np.column_stack([np.linspace(0.0, 0.2, 20), np.zeros(20), np.full(20, 0.1)])
    tube = TubeContact(line, radius=0.01, extension=0.05)
    r = 0.003
    k_n = tube.params.k_n
    # sphere 1 mm into the wall below the axis, at x = 0.1 and beyond the end (x = 0.23)
    for x in (0.1, 0.23):
        tube.reset()
        F, T, n = tube.wrench([(x, 0.0, 0.1 - 0.008)], r, (x, 0, 0.1), (0, 0, 0), (0, 0, 0))
        assert n == 1
        np.testing.assert_allclose(F, [0.0, 0.0, k_n * 0.001], atol=1e-9)
    tube.reset()
    F, T, n = tube.wrench([(0.26, 0.0, 0.1 - 0.008)], r, (0.26, 0, 0.1), (0, 0, 0), (0, 0, 0))
    assert n == 0  # open beyond the extension


def test_default_smoothing_stays_within_the_point_noise():
    rng = np.random.default_rng(3)
    pts = _arc(n=30) + rng.normal(0, 3e-4, (30, 3))
    S, _, _ = fit_centreline(pts)
    d = np.min(np.linalg.norm(pts[:, None, :] - S[None, :, :], axis=2), axis=1)
    assert d.max() < 1.5e-3 and np.sqrt(np.mean(d**2)) < 6e-4


def test_load_centreline_errors_name_the_file(tmp_path):
    bad = tmp_path / 'bad.csv'
    bad.write_text('x,y,z\n0,0,nan\n1,2,3\n')
    with pytest.raises(ValueError, match='bad.csv'):
        load_centreline(bad)
    with pytest.raises(ValueError, match='centreline'):
        fit_centreline(np.zeros((3, 3)))


def test_held_pose_kinematics_of_a_circle():
    # capsule on a horizontal circle of radius 0.1 m at 0.5 rad/s, heading tangent
    om, rad = 0.5, 0.1

    def pose(t):
        a = om * t
        return np.array([rad * math.cos(a), rad * math.sin(a), 0.1]), rot_z(a + math.pi / 2)

    p, R, v, w, a, alpha = HeldPose(pose, h=1e-3).kinematics(2.0)
    ang = om * 2.0
    np.testing.assert_allclose(
        v, rad * om * np.array([-math.sin(ang), math.cos(ang), 0]), atol=1e-7
    )
    np.testing.assert_allclose(
        a, -rad * om**2 * np.array([math.cos(ang), math.sin(ang), 0]), atol=1e-6
    )
    np.testing.assert_allclose(w, [0, 0, om], atol=1e-9)
    np.testing.assert_allclose(alpha, 0.0, atol=1e-6)


def test_held_pose_does_not_see_a_remount_as_motion():
    from matatee_core.sim.paths import PiecewiseSchedule

    sched = PiecewiseSchedule()
    for x in (0.0, 0.3):
        sched.add(1.0, lambda tl, x=x: (np.array([x, 0.0, 0.1]), np.eye(3)))
    held = HeldPose(sched)
    for t in (0.0, 0.99, 0.999999, 1.0, 1.005, 2.5):
        p, R, v, w, a, alpha = held.kinematics(t)
        assert np.abs(v).max() == 0 and np.abs(a).max() == 0 and np.abs(w).max() == 0
    assert held.kinematics(1.0)[0][0] == 0.3 and held.kinematics(0.99)[0][0] == 0.0
