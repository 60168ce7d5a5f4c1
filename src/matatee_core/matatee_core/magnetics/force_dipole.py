"""Dipole-dipole force and torque on the capsule, and their Jacobian in the
actuator's pose: the controller's model (paper Sec. IV-D-1, eqs. 14-16) and
the input to its actuator-pose solver (eq. 20).

    b   = mu0 / (4 pi |p|^5) (3 p p^T - |p|^2 I) m_a,  p = p_c - p_a  (eq. 16)
    f   = grad (m_c . b)                                                (eq. 14)
        = 3 mu0 / (4 pi |p|^5) [ (m_a.p) m_c + (m_c.p) m_a + (m_a.m_c) p
                                 - 5 (m_a.p)(m_c.p) p / |p|^2 ]
    tau = m_c x b                                                       (eq. 15)

The closed form of f is that of Yung, Landecker & Villani, "An analytic
solution for the force between two magnetic dipoles", Magn. Electr.
Separation 9, 39-52 (1998). All vectors world frame, SI (m, A m^2, N, N m).
Equation numbers follow the project's numbering of the paper (14 = F_f,
16 = F_b, 20 = F_actuator_update in the LaTeX labels).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from matatee_core.magnetics.magnets import MU0
from matatee_core.validate import vec3 as _vec3

__all__ = ['field_gradient_dipole', 'dipole_force_torque', 'dipole_force_torque_jacobian']

_K = MU0 / (4.0 * math.pi)
_EYE3 = np.eye(3)
_MIN_R2 = 1e-18  # m^2; closer than 1 nm the dipole model is singular


def _separation(a, b, what):
    p = a - b
    p2 = float(p @ p)
    if p2 < _MIN_R2:
        raise ValueError(f'{what} coincide: the dipole model is singular there')
    return p, p2


def _skew(v):
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _cross(u, v):
    # np.cross costs ~15 us on 3-vectors (generic axis handling); this ~1 us.
    u0, u1, u2 = u
    v0, v1, v2 = v
    return np.array([u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0])


def _gradient(p, p2, m):
    """G_ij = d b_i / d x_j of a dipole m at offset p (symmetric, traceless):
    3 mu0 / (4 pi |p|^5) [ (m.p)(I - 5 p p^T / |p|^2) + m p^T + p m^T ]
    (the spatial gradient of eq. 16; minus the paper's d b / d p_c in J_i).
    """
    a = float(m @ p)
    c = 3.0 * _K / (p2 * p2 * math.sqrt(p2))
    w = m - (2.5 * a / p2) * p
    pw = p[:, None] * w
    return c * (pw + pw.T + a * _EYE3)


def _field(p, p2, m):
    """Eq. 16: b = mu0 / (4 pi |p|^3) (3 (m.p) p / |p|^2 - m)."""
    return (_K / (p2 * math.sqrt(p2))) * ((3.0 * float(m @ p) / p2) * p - m)


def field_gradient_dipole(
    position_field: npt.ArrayLike, p_src: npt.ArrayLike, m_src: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Spatial gradient (3, 3) G_ij = d b_i / d x_j at position_field of the
    field of a dipole m_src at p_src (gradient of paper eq. 16; Jackson 3rd
    ed. eq. 5.56 differentiated). Symmetric and traceless in free space.
    """
    x = _vec3(position_field, 'position_field')
    ps = _vec3(p_src, 'p_src')
    m = _vec3(m_src, 'm_src')
    p, p2 = _separation(x, ps, 'position_field and p_src')
    return _gradient(p, p2, m)


def dipole_force_torque(
    p_c: npt.ArrayLike, m_c: npt.ArrayLike, p_a: npt.ArrayLike, m_a: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Force f (3,) N and torque tau (3,) N m on the capsule dipole m_c at p_c
    in the field of the actuator dipole m_a at p_a: f = grad(m_c . b_a)
    (paper eq. 14, closed form of Yung et al. 1998) and tau = m_c x b_a
    (eq. 15), b_a from eq. 16. The force on the actuator is -f (Newton's
    third law); the torque on it is not -tau (different moment arms).
    """
    pc = _vec3(p_c, 'p_c')
    mc = _vec3(m_c, 'm_c')
    pa = _vec3(p_a, 'p_a')
    ma = _vec3(m_a, 'm_a')
    p, p2 = _separation(pc, pa, 'p_c and p_a')
    f = _force(p, p2, mc, ma)
    tau = _cross(mc, _field(p, p2, ma))
    return f, tau


def _force(p, p2, mc, ma):
    al = float(ma @ p)
    be = float(mc @ p)
    ga = float(ma @ mc)
    c = 3.0 * _K / (p2 * p2 * math.sqrt(p2))
    return c * (al * mc + be * ma + (ga - 5.0 * al * be / p2) * p)


def dipole_force_torque_jacobian(
    p_c: npt.ArrayLike, m_c: npt.ArrayLike, p_a: npt.ArrayLike, m_a: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(f, tau, J) with J (6, 6) = d [f; tau] / d [p_a; m_a], analytic.

    With p = p_c - p_a, alpha = m_a.p, beta = m_c.p, gamma = m_a.m_c, s = |p|^2,
    f = 3K [ s^-5/2 (alpha m_c + beta m_a + gamma p) - 5 s^-7/2 alpha beta p ]
    (K = mu0 / 4 pi), so

      df/dp   = 3K [ s^-5/2 (m_c m_a^T + m_a m_c^T + gamma I)
                     - 5 s^-7/2 (alpha m_c p^T + beta m_a p^T + gamma p p^T
                                 + beta p m_a^T + alpha p m_c^T + alpha beta I)
                     + 35 s^-9/2 alpha beta p p^T ],      df/dp_a = -df/dp
      df/dm_a = G(p, m_c)   (f is symmetric in m_a, m_c: the gradient of m_c's
                             own field at offset p)
      dtau/dp_a = -[m_c]x G(p, m_a),
      dtau/dm_a =  [m_c]x K (3 p p^T - s I) s^-5/2   (eq. 16 is linear in m_a).

    Row blocks [f; tau], column blocks [p_a; m_a].
    """
    pc = _vec3(p_c, 'p_c')
    mc = _vec3(m_c, 'm_c')
    pa = _vec3(p_a, 'p_a')
    ma = _vec3(m_a, 'm_a')
    p, s = _separation(pc, pa, 'p_c and p_a')
    al = float(ma @ p)
    be = float(mc @ p)
    ga = float(ma @ mc)
    rs = math.sqrt(s)
    s5 = 1.0 / (s * s * rs)  # s^-5/2
    s7 = s5 / s
    s9 = s7 / s
    f = 3.0 * _K * (s5 * (al * mc + be * ma + ga * p) - 5.0 * s7 * al * be * p)

    # The six outer products of df/dp pair up: with u = alpha m_c + beta m_a,
    # alpha m_c p^T + beta m_a p^T = u p^T and beta p m_a^T + alpha p m_c^T = p u^T.
    pp = p[:, None] * p
    cma = mc[:, None] * ma
    up = (al * mc + be * ma)[:, None] * p
    dfdp = (
        3.0
        * _K
        * (
            s5 * (cma + cma.T)
            - 5.0 * s7 * (up + up.T)
            + (35.0 * s9 * al * be - 5.0 * s7 * ga) * pp
            + (s5 * ga - 5.0 * s7 * al * be) * _EYE3
        )
    )

    Sc = _skew(mc)
    D = _K * s5 * (3.0 * pp - s * _EYE3)  # b = D m_a (eq. 16)
    tau = Sc @ (D @ ma)

    J = np.empty((6, 6))
    J[:3, :3] = -dfdp
    J[:3, 3:] = _gradient(p, s, mc)
    J[3:, :3] = -Sc @ _gradient(p, s, ma)
    J[3:, 3:] = Sc @ D
    return f, tau, J
