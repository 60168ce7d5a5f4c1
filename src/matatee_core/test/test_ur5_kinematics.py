"""UR5 forward / inverse kinematics against independent oracles: the home pose
from the DH table by hand, the product-of-exponentials formula (Lynch & Park,
Modern Robotics, 2017, Example 4.5, with scipy's matrix exponential), and
FK round trips of every IK solution.
"""

import itertools
import math

import numpy as np
import pytest
from scipy.linalg import expm

from matatee_core.arm.ur5_kinematics import (
    UnreachableError,
    UR5Limits,
    joint_motion_cost,
    select_closest,
    ur5_fk,
    ur5_ik,
    ur5_ik_branches,
    ur5_joint_frames,
    wrap_to_limits,
)

D1, A2, A3, D4, D5, D6 = 0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823


def _poe_fk(q):
    """Space-frame product of exponentials, Modern Robotics Example 4.5.

    That example's base frame is the UR5 DH base turned by pi about z (x and y
    reversed); L1 = -a2, L2 = -a3, W1 = d4, W2 = d6, H1 = d1, H2 = d5.
    """
    L1, L2, W1, W2, H1, H2 = -A2, -A3, D4, D6, D1, D5
    M = np.array([[-1, 0, 0, L1 + L2], [0, 0, 1, W1 + W2], [0, 1, 0, H1 - H2], [0, 0, 0, 1.0]])
    axes = [
        ((0, 0, 1), (0, 0, 0)),
        ((0, 1, 0), (0, 0, H1)),
        ((0, 1, 0), (L1, 0, H1)),
        ((0, 1, 0), (L1 + L2, 0, H1)),
        ((0, 0, -1), (L1 + L2, W1, 0)),
        ((0, 1, 0), (L1 + L2, 0, H1 - H2)),
    ]
    T = np.eye(4)
    for (w, point), theta in zip(axes, q):
        w = np.array(w, float)
        v = -np.cross(w, np.array(point, float))
        S = np.zeros((4, 4))
        S[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
        S[:3, 3] = v
        T = T @ expm(S * theta)
    T = T @ M
    Rz_pi = np.diag([-1.0, -1.0, 1.0, 1.0])
    return Rz_pi @ T  # back into the DH base frame


def _angle_dist(a, b):
    return np.abs((a - b + np.pi) % (2 * np.pi) - np.pi)


def test_fk_home_pose_is_the_stretched_arm():
    # q = 0: arm along -x, flange at (a2 + a3, -(d4 + d6), d1 - d5), tool z = -y.
    T = ur5_fk(np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [A2 + A3, -(D4 + D6), D1 - D5], atol=1e-15)
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-15)


def test_fk_upright_pose_by_hand():
    # q2 = q4 = -pi/2: upper arm and forearm straight up, wrist 2 axis back to -y
    # ... flange at (0, -(d4 + d6), d1 - a2 - a3 + d5), pointing -y.
    T = ur5_fk([0, -math.pi / 2, 0, -math.pi / 2, 0, 0])
    np.testing.assert_allclose(T[:3, 3], [0.0, -(D4 + D6), D1 - A2 - A3 + D5], atol=1e-15)
    np.testing.assert_allclose(T[:3, 2], [0, -1, 0], atol=1e-15)


def test_fk_matches_product_of_exponentials():
    rng = np.random.default_rng(11)
    for q in rng.uniform(-2 * np.pi, 2 * np.pi, (50, 6)):
        np.testing.assert_allclose(ur5_fk(q), _poe_fk(q), atol=1e-12)


def test_fk_batches_and_joint_frames_agree():
    rng = np.random.default_rng(12)
    q = rng.uniform(-np.pi, np.pi, (4, 3, 6))
    T = ur5_fk(q)
    assert T.shape == (4, 3, 4, 4)
    np.testing.assert_allclose(T[2, 1], ur5_fk(q[2, 1]), atol=1e-15)
    F = ur5_joint_frames(q)
    assert F.shape == (4, 3, 7, 4, 4)
    np.testing.assert_allclose(F[..., 6, :, :], T, atol=1e-15)
    np.testing.assert_allclose(F[..., 0, :, :], np.broadcast_to(np.eye(4), (4, 3, 4, 4)))
    # Frame 1 sits at the shoulder height d1 whatever q is.
    np.testing.assert_allclose(F[..., 1, 2, 3], D1, atol=1e-15)


def test_ik_round_trip_every_solution():
    rng = np.random.default_rng(0)
    n_found = []
    for q in rng.uniform(-np.pi, np.pi, (400, 6)):
        T = ur5_fk(q)
        sols = ur5_ik(T)
        n_found.append(len(sols))
        assert 1 <= len(sols) <= 8
        assert np.all(sols >= -2 * np.pi) and np.all(sols <= 2 * np.pi)
        np.testing.assert_allclose(
            ur5_fk(sols), np.broadcast_to(T, sols.shape[:1] + (4, 4)), atol=1e-9, rtol=0
        )
        # The generating configuration is among them (modulo 2 pi).
        assert _angle_dist(sols, q).max(axis=1).min() < 1e-9
        # Distinct solutions.
        d = np.abs(sols[:, None] - sols[None]).max(-1) + np.eye(len(sols))
        assert d.min() > 1e-9
    # Most random poses have all 8 (the UR5 maximum).
    assert max(n_found) == 8 and np.mean(np.array(n_found) == 8) > 0.5


def test_ik_batch_branches_match_single():
    rng = np.random.default_rng(3)
    q = rng.uniform(-np.pi, np.pi, (20, 6))
    T = ur5_fk(q)
    qb, valid = ur5_ik_branches(T.reshape(4, 5, 4, 4))
    assert qb.shape == (4, 5, 8, 6) and valid.shape == (4, 5, 8)
    qb, valid = qb.reshape(20, 8, 6), valid.reshape(20, 8)
    for i in range(20):
        single = ur5_ik(T[i])
        assert len(single) == valid[i].sum()
        np.testing.assert_allclose(
            np.sort(single, axis=0), np.sort(qb[i][valid[i]], axis=0), atol=1e-12
        )
    assert np.all(np.isnan(qb[~valid]))


def test_ik_boundary_poses_keep_precision():
    # Elbow stretched (q3 = 0) and the wrist centre on the d4 cylinder: acos
    # would lose half the digits here.
    for q in ([0.3, -0.7, 0.0, 0.4, 1.1, -0.2], [0.1, -1.2, 2.0, 0.5, 0.9, 1.3]):
        T = ur5_fk(q)
        sols = ur5_ik(T)
        assert len(sols) >= 1
        np.testing.assert_allclose(ur5_fk(sols), np.broadcast_to(T, (len(sols), 4, 4)), atol=1e-9)
    # Wrist centre exactly at radius d4 from the base axis: one theta_1.
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]  # tool z down
    T[:3, 3] = [D4, 0.0, 0.3 - D6]  # so p_05 = p - d6 z = (d4, 0, 0.3)
    p05 = T[:3, 3] - D6 * T[:3, 2]
    assert math.isclose(math.hypot(p05[0], p05[1]), D4)
    sols = ur5_ik(T)
    assert len(sols) >= 1
    np.testing.assert_allclose(ur5_fk(sols), np.broadcast_to(T, (len(sols), 4, 4)), atol=1e-9)
    assert np.ptp(sols[:, 0]) < 1e-7  # both shoulder branches coincide


def test_ik_unreachable_is_empty():
    T = np.eye(4)
    T[:3, 3] = [1.5, 0.3, 0.2]  # beyond a2 + a3 + wrist offsets
    sols = ur5_ik(T)
    assert sols.shape == (0, 6)
    # Wrist centre inside the d4 cylinder about the base axis.
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
    T[:3, 3] = [0.03, 0.02, 0.3]
    assert ur5_ik(T).shape == (0, 6)


def test_ik_wrist_singularity():
    q = np.array([0.4, -1.1, 1.3, -0.6, 0.0, 0.7])  # q5 = 0
    T = ur5_fk(q)
    # Without theta_6 fixed, the singular branches (this shoulder side) are
    # dropped; the other shoulder side is regular.
    regular = ur5_ik(T)
    assert np.all(np.abs(np.sin(regular[:, 4])) > 1e-7)
    assert _angle_dist(regular, q).max(axis=1).min() > 0.1
    sols = ur5_ik(T, q6_singular=q[5])
    assert len(sols) > len(regular)
    np.testing.assert_allclose(ur5_fk(sols), np.broadcast_to(T, (len(sols), 4, 4)), atol=1e-9)
    assert _angle_dist(sols, q).max(axis=1).min() < 1e-9
    # Another theta_6 is another member of the continuum: still exact.
    sols = ur5_ik(T, q6_singular=q[5] + 0.5)
    assert len(sols) >= 1
    np.testing.assert_allclose(ur5_fk(sols), np.broadcast_to(T, (len(sols), 4, 4)), atol=1e-9)
    singular = np.abs(np.sin(sols[:, 4])) < 1e-7
    assert singular.any()
    np.testing.assert_allclose(sols[singular, 5], q[5] + 0.5, atol=1e-12)


def test_ik_respects_narrow_limits():
    lim = UR5Limits(q_min=(-math.pi / 2,) * 6, q_max=(math.pi / 2,) * 6)
    q = np.array([0.3, -0.8, 1.0, -0.5, 0.9, 0.2])
    T = ur5_fk(q)
    sols = ur5_ik(T, lim)
    assert len(ur5_ik(T)) == 8 and 1 <= len(sols) < 8
    assert np.all(sols >= -math.pi / 2) and np.all(sols <= math.pi / 2)
    assert np.abs(sols - q).max(axis=1).min() < 1e-9


def test_ik_rejects_bad_input():
    with pytest.raises(ValueError, match='T'):
        ur5_ik(np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match='T'):
        ur5_ik(np.eye(3))
    with pytest.raises(ValueError, match='q'):
        ur5_fk([0, 0, 0])


def test_wrap_to_limits():
    q = np.array([3.5, -3.5, 7.0, -7.0, 0.1, 2 * np.pi])
    w = wrap_to_limits(q)
    np.testing.assert_allclose(_angle_dist(w, q), 0, atol=1e-12)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    lim = UR5Limits(q_min=(0.0,) * 6, q_max=(1.0,) * 6)
    w = wrap_to_limits([0.5, 0.5 + 2 * np.pi, -0.5, 2.0, 1.0 - 2 * np.pi, 0.0], lim)
    np.testing.assert_allclose(w[[0, 1, 4, 5]], [0.5, 0.5, 1.0, 0.0], atol=1e-12)
    assert np.isnan(w[2]) and np.isnan(w[3])


def _brute_closest(sols, qc, w, lim):
    """Every 2 pi shift of every joint of every solution, best by cost."""
    best, best_cost = None, np.inf
    for s in sols:
        for k in itertools.product(range(-2, 3), repeat=6):
            c = s + 2 * np.pi * np.array(k)
            if np.any(c < lim.q_min) or np.any(c > lim.q_max):
                continue
            cost = np.sum(w * (c - qc) ** 2)
            if cost < best_cost:
                best, best_cost = c, cost
    return best, best_cost


def test_select_closest_matches_brute_force():
    rng = np.random.default_rng(7)
    lim = UR5Limits()
    for _ in range(6):
        sols = rng.uniform(-np.pi, np.pi, (5, 6))
        qc = rng.uniform(-2 * np.pi, 2 * np.pi, 6)
        w = rng.uniform(0.5, 2.0, 6)
        q = select_closest(sols, qc, w)
        q_ref, cost_ref = _brute_closest(sols, qc, w, lim)
        np.testing.assert_allclose(q, q_ref, atol=1e-12)
        assert math.isclose(joint_motion_cost(q, qc, w), cost_ref, rel_tol=1e-12)


def test_select_closest_prefers_wrapped_equivalent():
    # 3 rad away directly, 2 pi - 3 = 3.28 rad the other way; with q_current at
    # 5.5 the solution at -0.5 rad is best taken as 2 pi - 0.5.
    q = select_closest(np.array([[-0.5, 0, 0, 0, 0, 0]]), [5.5, 0, 0, 0, 0, 0])
    assert math.isclose(q[0], 2 * np.pi - 0.5)


def test_select_closest_empty_raises_unreachable():
    with pytest.raises(UnreachableError):
        select_closest(np.empty((0, 6)), np.zeros(6))
    assert issubclass(UnreachableError, ValueError)


def test_limits_defaults_and_validation():
    lim = UR5Limits()
    assert lim.qd_max == (math.pi,) * 6  # 180 deg/s, UR5 datasheet
    assert lim.q_min == (-2 * math.pi,) * 6 and lim.q_max == (2 * math.pi,) * 6
    assert UR5Limits(qd_max=1.0).qd_max == (1.0,) * 6  # scalar broadcast
    with pytest.raises(ValueError, match='qd_max'):
        UR5Limits(qd_max=0.0)
    with pytest.raises(ValueError, match='qdd_max'):
        UR5Limits(qdd_max=(1, 1, 1, 1, 1, float('nan')))
    with pytest.raises(ValueError, match='q_min'):
        UR5Limits(q_min=(1.0,) * 6, q_max=(0.0,) * 6)
    with pytest.raises(ValueError, match='qd_max'):
        UR5Limits(qd_max=(1.0,) * 5)
    with pytest.raises(Exception):
        lim.qd_max = (1.0,) * 6  # frozen
