"""Actuator-pose solver of eq. 20: reproduces reachable wrenches, respects W
and the per-cycle limits, agrees with scipy's finite-difference least squares,
and the wrench it predicts is the physical one (magpylib oracle)."""

import math

import magpylib as magpy
import numpy as np
import pytest
from ctl_helpers import former_solver
from scipy.optimize import least_squares, minimize

from matatee_core.control.actuator_solver import (
    ActuatorSolver,
    SolverStatus,
    project_torque,
    solve_actuator_pose,
)
from matatee_core.magnetics.force_dipole import dipole_force_torque

M_C, M_A = 3.8, 600.0
LO, HI = (-0.3, -0.3, 0.15), (0.3, 0.3, 0.45)
INF = math.inf


def rig_config(**kw):
    """The former solver (ctl_helpers.former_solver) on this file's box W and moments."""
    args = dict(workspace_lo=LO, workspace_hi=HI, capsule_moment=M_C, actuator_moment=M_A)
    return former_solver(**{**args, **kw})


def free_config(**kw):
    """No per-cycle limits: eq. 20 with the box W only."""
    args = dict(
        max_translation_step=INF,
        max_rotation_step=INF,
        max_speed=INF,
        max_angular_speed=INF,
        min_distance=0.0,
        max_iterations=100,
    )
    return rig_config(**{**args, **kw})


def per_cycle_config(step, rot, max_speed=INF, max_angular_speed=INF, min_distance=0.0):
    """Per-cycle limits from the previous pose: the step box (m) and the rotation cone (rad)."""
    return rig_config(
        max_translation_step=step,
        max_rotation_step=rot,
        max_speed=max_speed,
        max_angular_speed=max_angular_speed,
        min_distance=min_distance,
    )


def weighted_residual(cfg, p_c, m_hat_c, f_req, tau_p, p_a, m_a):
    """The residual eq. 20 minimises, as the solver weighs it (force, projected torque,
    magnitude term), recomputed from dipole_force_torque for the scipy references."""
    f, tau = dipole_force_torque(p_c, M_C * m_hat_c, p_a, m_a)
    return np.concatenate(
        [
            (f - f_req) / cfg.force_scale,
            (tau - tau_p) / cfg.torque_scale,
            [cfg.magnitude_weight * (np.linalg.norm(m_a) / M_A - 1)],
        ]
    )


def rotate(u, axis, angle):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    return (
        u * math.cos(angle) + np.cross(k, u) * math.sin(angle) + k * (k @ u) * (1 - math.cos(angle))
    )


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def magpylib_wrench(p_c, m_c, p_a, m_a, h=1e-5):
    """Independent oracle: b from magpylib's dipole, tau = m_c x b, f = grad(m_c . b)
    by central differences."""
    src = magpy.misc.Dipole(position=p_a, moment=m_a)
    obs = [p_c]
    for i in range(3):
        for s in (1, -1):
            e = np.zeros(3)
            e[i] = s * h
            obs.append(p_c + e)
    B = magpy.getB(src, np.array(obs))
    f = np.array([(m_c @ B[1 + 2 * i] - m_c @ B[2 + 2 * i]) / (2 * h) for i in range(3)])
    return f, np.cross(m_c, B[0])


def random_reachable(rng, p_c):
    p_a = p_c + np.array(
        [rng.uniform(-0.06, 0.06), rng.uniform(-0.06, 0.06), rng.uniform(0.20, 0.25)]
    )
    m_hat = unit(rng.normal(size=3))
    return p_a, m_hat


def test_reproduces_reachable_wrench_from_other_warm_start():
    rng = np.random.default_rng(7)
    cfg = free_config()
    for _ in range(12):
        p_c = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.05, 0.1)])
        m_hat_c = unit(rng.normal(size=3))
        p_true, u_true = random_reachable(rng, p_c)
        f_req, tau_req = dipole_force_torque(p_c, M_C * m_hat_c, p_true, M_A * u_true)
        p0 = p_true + np.array([0.03, -0.02, 0.02])
        u0 = rotate(u_true, [1, 1, 0], math.radians(20))
        sol = solve_actuator_pose(cfg, p_c, m_hat_c, f_req, tau_req, p0, u0, dt=0.01)
        assert sol.status is SolverStatus.OK, sol
        assert np.linalg.norm(sol.force - f_req) <= 0.01 * np.linalg.norm(f_req)
        assert np.linalg.norm(sol.torque - tau_req) <= 0.01 * np.linalg.norm(tau_req)
        assert np.all(sol.p_a >= LO) and np.all(sol.p_a <= HI)
        assert np.linalg.norm(sol.m_hat_a) == pytest.approx(1.0)


def test_predicted_wrench_is_the_physical_one():
    """The reported wrench (normalized moment) matches a magpylib dipole at the
    commanded pose: what the arm will actually produce."""
    p_c = np.array([0.02, -0.01, 0.08])
    m_hat_c = unit([0.2, 0.1, -1.0])
    f_req = np.array([0.05, -0.1, 0.4])
    tau_req = np.array([0.004, -0.002, 0.0])
    cfg = free_config(magnitude_weight=0.0)
    p0, u0 = p_c + [0, 0, 0.22], [0, 0, -1]
    sol = solve_actuator_pose(cfg, p_c, m_hat_c, f_req, tau_req, p0, u0, dt=0.01)
    f, tau = magpylib_wrench(p_c, M_C * m_hat_c, sol.p_a, M_A * sol.m_hat_a)
    np.testing.assert_allclose(sol.force, f, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(sol.torque, tau, rtol=1e-7, atol=1e-12)


def test_paper_free_moment_gives_a_scaled_wrench():
    """magnitude_weight = 0 is eq. 20 as written: m_a free, then normalized.
    f, tau are linear in m_a, so the normalized moment produces the solved
    wrench scaled by M / |m_a*|: parallel to the request, not equal to it."""
    rng = np.random.default_rng(3)
    p_c = np.array([0.0, 0.0, 0.1])
    m_hat_c = np.array([0.0, 0.0, -1.0])
    p_true, u_true = random_reachable(rng, p_c)
    f_req, tau_req = dipole_force_torque(p_c, M_C * m_hat_c, p_true, M_A * u_true)
    cfg = free_config(magnitude_weight=0.0)
    p0 = p_true + [0.03, 0.03, 0.01]
    sol = solve_actuator_pose(cfg, p_c, m_hat_c, f_req, tau_req, p0, u_true, dt=0.01)
    w = np.array([10.0] * 3 + [200.0] * 3)  # the solver's residual weights
    w_req = w * np.concatenate([f_req, tau_req])
    w_got = w * np.concatenate([sol.force, sol.torque])
    scale = M_A / np.linalg.norm(sol.m_a)
    assert abs(scale - 1.0) > 0.01  # a different member of the family
    assert np.linalg.norm(w_got - scale * w_req) <= 1e-3 * np.linalg.norm(w_req)


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_matches_scipy_finite_difference_least_squares(seed):
    """Same problem (weights, magnitude term, box W) solved by scipy's TRF
    with 2-point finite differences from the same start: same minimum. The
    request comes from a pose below W's floor, so the box is active and the
    minimum has a non-zero residual (the harder case for Gauss-Newton)."""
    rng = np.random.default_rng(seed)
    lo, hi = (-0.3, -0.3, 0.3), (0.3, 0.3, 0.45)
    cfg = free_config(workspace_lo=lo, workspace_hi=hi)
    p_c = np.array([0.05, 0.0, 0.1])
    m_hat_c = unit([0.3, 0.0, -1.0])
    p_out = np.array([0.05 + rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 0.25])
    u_out = unit(rng.normal(size=3))
    f_req, tau_req = dipole_force_torque(p_c, M_C * m_hat_c, p_out, M_A * u_out)
    tau_p = project_torque(tau_req, m_hat_c)
    p0, u0 = np.array([0.05, 0.0, 0.35]), unit(u_out + 0.3 * rng.normal(size=3))
    sol = solve_actuator_pose(cfg, p_c, m_hat_c, f_req, tau_req, p0, u0, dt=0.01)

    def resid(x):
        return weighted_residual(cfg, p_c, m_hat_c, f_req, tau_p, x[:3], x[3:])

    lb = np.concatenate([lo, [-np.inf] * 3])
    ub = np.concatenate([hi, [np.inf] * 3])
    ref = least_squares(
        resid,
        np.concatenate([p0, M_A * u0]),
        jac='2-point',
        bounds=(lb, ub),
        method='trf',
        x_scale=np.array([0.05] * 3 + [M_A] * 3),
        xtol=1e-14,
        ftol=1e-14,
        gtol=1e-14,
        max_nfev=2000,
    )
    assert ref.x[2] == pytest.approx(lo[2], abs=1e-6)  # box active in the reference
    assert sol.p_a[2] == pytest.approx(lo[2], abs=1e-9)
    x = np.concatenate([sol.p_a, sol.m_a])
    my_cost = 0.5 * float(resid(x) @ resid(x))
    assert my_cost == pytest.approx(ref.cost, rel=1e-5)
    np.testing.assert_allclose(sol.p_a, ref.x[:3], atol=1e-4)
    np.testing.assert_allclose(sol.m_a, ref.x[3:], atol=0.01 * M_A)
    assert sol.status is SolverStatus.INFEASIBLE
    assert 'workspace' in sol.active


def test_per_cycle_limited_optimum_matches_slsqp():
    """With the step box and the rotation cone both active (LIMITED), the
    solution is the constrained optimum: scipy's SLSQP with the cone as an
    explicit inequality finds no lower cost."""
    step, rot = 0.003, math.radians(2.0)
    cfg = per_cycle_config(step, rot)
    p_c = np.array([0.0, 0.0, 0.1])
    m_hat_c = unit([0.1, 0.0, -1.0])
    p_prev, u_prev = np.array([0.0, 0.0, 0.33]), np.array([0.0, 0.0, -1.0])
    # the wrench of a pose 30 mm and 25 deg away: not reachable in one cycle
    f_req, tau_req = dipole_force_torque(
        p_c, M_C * m_hat_c, [0.03, 0.01, 0.31], M_A * rotate(u_prev, [0, 1, 0], math.radians(25))
    )
    tau_p = project_torque(tau_req, m_hat_c)
    sol = solve_actuator_pose(cfg, p_c, m_hat_c, f_req, tau_req, p_prev, u_prev, dt=0.01)
    assert sol.status is SolverStatus.LIMITED
    assert {'translation_step', 'rotation_step'} <= set(sol.active)

    def cost(x):
        r = weighted_residual(cfg, p_c, m_hat_c, f_req, tau_p, x[:3], x[3:] * M_A)
        return 0.5 * float(r @ r)

    cone = {'type': 'ineq', 'fun': lambda x: x[3:] @ u_prev / np.linalg.norm(x[3:]) - math.cos(rot)}
    bounds = [(p_prev[i] - step, p_prev[i] + step) for i in range(3)] + [(None, None)] * 3
    ref = minimize(
        cost,
        np.concatenate([p_prev, u_prev]),
        method='SLSQP',
        bounds=bounds,
        constraints=[cone],
        # 1e-14 is below what SLSQP's line search resolves at this cost (~0.2): with one BLAS
        # thread it stopped at the optimum with "Positive directional derivative" (status 8)
        options={'ftol': 1e-12, 'maxiter': 1000},
    )
    mine = cost(np.concatenate([sol.p_a, sol.m_a / M_A]))
    assert ref.success
    assert mine <= ref.fun * (1 + 1e-3)
    np.testing.assert_allclose(sol.p_a, ref.x[:3], atol=2e-5)
    assert math.acos(np.clip(sol.m_hat_a @ u_prev, -1, 1)) == pytest.approx(rot, abs=1e-9)


def test_motion_weight_trades_wrench_for_smaller_moves():
    rng = np.random.default_rng(9)
    p_c = np.array([0.0, 0.0, 0.1])
    m_hat_c = np.array([0.0, 0.0, -1.0])
    p_true, u_true = random_reachable(rng, p_c)
    f_req, tau_req = dipole_force_torque(p_c, M_C * m_hat_c, p_true, M_A * u_true)
    p0 = p_true + [0.02, 0.02, 0.0]
    moves, errors = [], []
    for w in (0.0, 0.1, 1.0):
        sol = solve_actuator_pose(
            free_config(motion_weight=w), p_c, m_hat_c, f_req, tau_req, p0, u_true, dt=0.01
        )
        moves.append(np.linalg.norm(sol.p_a - p0))
        errors.append(sol.relative_error)
    assert moves[0] > moves[1] > moves[2]
    assert errors[0] < 1e-3 < errors[1] < errors[2]


def test_infeasible_requests_stay_inside_w_and_limits():
    rng = np.random.default_rng(11)
    step, rot, vmax, wmax = 0.004, math.radians(3.0), 0.2, math.radians(60.0)
    cfg = per_cycle_config(step, rot, max_speed=vmax, max_angular_speed=wmax, min_distance=0.15)
    p_c = np.array([0.0, 0.0, 0.1])
    p_prev = np.array([0.0, 0.0, 0.32])
    u_prev = np.array([0.0, 0.0, -1.0])
    statuses = set()
    for k in range(40):
        m_hat_c = unit([rng.normal(0, 0.3), rng.normal(0, 0.3), -1.0])
        f_req = rng.normal(size=3) * rng.choice([0.1, 1.0, 5.0])  # 5 N: unreachable
        tau_req = rng.normal(size=3) * rng.choice([0.005, 0.1])
        dt = rng.choice([0.005, 0.01, 0.05])
        sol = solve_actuator_pose(cfg, p_c, m_hat_c, f_req, tau_req, p_prev, u_prev, dt)
        statuses.add(sol.status)
        assert np.all(sol.p_a >= np.array(LO) - 1e-12) and np.all(sol.p_a <= np.array(HI) + 1e-12)
        lim = min(step, vmax * dt)
        assert np.max(np.abs(sol.p_a - p_prev)) <= lim + 1e-12
        ang = math.acos(np.clip(sol.m_hat_a @ u_prev, -1, 1))
        assert ang <= min(rot, wmax * dt) + 1e-7
        assert np.linalg.norm(sol.p_a - p_c) >= 0.15 - 1e-9
        if np.linalg.norm(f_req) > 4.0:
            assert sol.status in (SolverStatus.LIMITED, SolverStatus.INFEASIBLE)
        p_prev, u_prev = sol.p_a, sol.m_hat_a
    assert SolverStatus.LIMITED in statuses


def test_unreachable_force_is_infeasible_at_min_distance():
    """10 N straight up is beyond any pose (2.7 N at 0.15 m): the solver goes
    as close as allowed, no closer, and reports INFEASIBLE."""
    cfg = free_config(min_distance=0.15)
    p_c = np.array([0.0, 0.0, 0.1])
    sol = solve_actuator_pose(
        cfg, p_c, [0, 0, -1], [0, 0, 10.0], [0, 0, 0], [0.0, 0.0, 0.33], [0, 0, -1], dt=0.01
    )
    assert sol.status is SolverStatus.INFEASIBLE
    assert 'min_distance' in sol.active
    assert np.linalg.norm(sol.p_a - p_c) == pytest.approx(0.15, abs=1e-6)
    coaxial = 3 * 4e-7 * math.pi * M_A * M_C / (2 * math.pi * 0.15**4)
    assert sol.force[2] == pytest.approx(coaxial, rel=1e-3)


def test_unsatisfiable_constraints_give_safe_poses():
    cfg = rig_config(max_translation_step=0.005, min_distance=0.15)
    # previous pose far outside W: no pose satisfies both W and the step limit
    sol = solve_actuator_pose(
        cfg, [0, 0, 0.1], [0, 0, -1], [0, 0, 0.1], [0, 0, 0], [0.0, 0.0, 0.6], [0, 0, -1], dt=0.01
    )
    assert sol.status is SolverStatus.FAILED
    np.testing.assert_array_equal(sol.p_a, [0.0, 0.0, 0.6])
    # capsule right under the actuator, closer than min_distance to all
    # reachable points: retreat to the farthest reachable one (LIMITED: the
    # step limit is what keeps it inside the distance)
    sol = solve_actuator_pose(
        cfg, [0, 0, 0.14], [0, 0, -1], [0, 0, 0.1], [0, 0, 0], [0.0, 0.0, 0.2], [0, 0, -1], dt=0.01
    )
    assert sol.status is SolverStatus.LIMITED and 'min_distance' in sol.active
    assert 'retreating' in sol.message
    np.testing.assert_allclose(np.abs(sol.p_a - [0, 0, 0.2]), 0.0025, atol=1e-12)
    assert sol.p_a[2] == pytest.approx(0.2025)
    # no step limit, but all of W is closer than min_distance: INFEASIBLE, at
    # the point of W farthest from the capsule (a top corner)
    cfg = free_config(
        min_distance=0.15, workspace_lo=(-0.05, -0.05, 0.15), workspace_hi=(0.05, 0.05, 0.22)
    )
    sol = solve_actuator_pose(
        cfg, [0, 0, 0.14], [0, 0, -1], [0, 0, 0.1], [0, 0, 0], [0.0, 0.0, 0.2], [0, 0, -1], dt=0.01
    )
    assert sol.status is SolverStatus.INFEASIBLE and 'min_distance' in sol.active
    np.testing.assert_allclose(np.abs(sol.p_a), [0.05, 0.05, 0.22])


def test_torque_along_capsule_axis_is_dropped():
    rng = np.random.default_rng(5)
    p_c = np.array([0.0, 0.05, 0.1])
    m_hat_c = unit([0.1, 0.0, -1.0])
    p_true, u_true = random_reachable(rng, p_c)
    f_req, tau_req = dipole_force_torque(p_c, M_C * m_hat_c, p_true, M_A * u_true)
    spin = 0.01 * m_hat_c  # unreachable: about the capsule's own axis
    sol = solve_actuator_pose(
        free_config(), p_c, m_hat_c, f_req, tau_req + spin, p_true + [0.02, 0, 0], u_true, dt=0.01
    )
    assert abs(sol.torque_desired @ m_hat_c) < 1e-15
    np.testing.assert_allclose(sol.torque_desired, tau_req, atol=1e-12)
    assert sol.status is SolverStatus.OK


def test_solver_class_tracks_moving_probe_warm_started():
    cfg = rig_config()
    solver = ActuatorSolver(cfg)
    with pytest.raises(ValueError, match='p_a_prev'):
        solver.solve([0, 0, 0.1], [0, 0, -1], [0, 0, 0.3], [0, 0, 0], dt=0.01)
    solver.reset([0.0, 0.0, 0.32], [0, 0, -1])
    m_hat_c = np.array([0.0, 0.0, -1.0])
    prev = solver.last[0]
    for k in range(100):
        p_c = np.array([0.001 * k, 0.0, 0.1])
        # a wrench the actuator can make from right above the moving probe
        f_req, tau_req = dipole_force_torque(
            p_c, M_C * m_hat_c, p_c + [0.005, 0, 0.22], M_A * np.array([0, 0, -1.0])
        )
        sol = solver.solve(p_c, m_hat_c, f_req, tau_req, dt=0.01)
        assert np.max(np.abs(sol.p_a - prev)) <= cfg.max_translation_step + 1e-12
        prev = sol.p_a
    assert sol.status is SolverStatus.OK
    assert sol.iterations <= 5


def test_validation():
    with pytest.raises(ValueError, match='workspace_lo'):
        rig_config(
            workspace_lo=(0, 0, 1), workspace_hi=(1, 1, 0.5), capsule_moment=1, actuator_moment=1
        )
    with pytest.raises(ValueError, match='actuator_moment'):
        rig_config(capsule_moment=1, actuator_moment=-1)
    cfg = free_config()
    with pytest.raises(ValueError, match='dt'):
        solve_actuator_pose(
            cfg, [0, 0, 0.1], [0, 0, 1], [0, 0, 0], [0, 0, 0], [0, 0, 0.3], [0, 0, 1], dt=0.0
        )
    with pytest.raises(ValueError, match='m_hat_c'):
        solve_actuator_pose(
            cfg, [0, 0, 0.1], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0.3], [0, 0, 1], dt=0.01
        )
    with pytest.raises(ValueError, match='f_d'):
        solve_actuator_pose(
            cfg, [0, 0, 0.1], [0, 0, 1], [0, np.nan, 0], [0, 0, 0], [0, 0, 0.3], [0, 0, 1], dt=0.01
        )
