"""Exact field of an axially magnetized cylinder (the actuator magnet).

Derby & Olbert, "Cylindrical magnets and ideal solenoids", Am. J. Phys.
78(3), 229-235 (2010), eqs. for B_rho and B_z, through Bulirsch's generalized
complete elliptic integral cel (Numer. Math. 13, 305-315 (1969)). This is the
paper's cylinder block, eqs. 2-13 (Sec. IV-C-1: C(kc, p, c, s), b_rho, b_z,
b_phi, alpha, beta, k, xi, eta, P_1, P_2), with ONE CORRECTION: the paper's
eta = (rho - R)/(rho + R) has the wrong sign; Derby & Olbert's
gamma = (R - rho)/(R + rho) is used (docs/paper-errata.md E1; with the paper's sign
b_z of the 90 x 90 mm actuator is wrong by ~0.2 T).

Valid everywhere: outside, inside (as B, not H), on the axis, and on the
surface. On the side surface b_z jumps by mu0 M; exactly on it the mean of
the two sides is returned. On the edge rings (rho = R, |z| = L) b_rho is
logarithmically infinite and the field is undefined: B = 0 is returned
there, as magpylib does.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from matatee_core.magnetics.magnets import MU0
from matatee_core.validate import finite as _finite
from matatee_core.validate import positive as _positive

__all__ = ['cel', 'cylinder_field_local', 'cylinder_field']

# Bulirsch's stopping test |g - k| <= g * tol. Convergence is quadratic, so
# the result is accurate to ~tol^2, i.e. to rounding for tol = sqrt(eps).
_CEL_TOL = 1.5e-8
_CEL_MAX_ITER = 60
_ONES3 = np.ones(3)


def _agm_iterations(kc):
    """Iterations Bulirsch's loop needs for modulus |kc| > 0.

    The stopping test involves only the AGM pair (em, k), which depends on kc
    alone, not on p, c, s; the count grows as |kc| moves away from 1 in
    either direction. So the worst element of an array fixes one count for
    all, and the vectorized loop needs no per-iteration convergence test
    (extra iterations on converged elements leave the result unchanged: the
    scaled recursion is at its fixed point).
    """
    k = kc
    g = 1.0
    em = k + 1.0
    kk = k
    n = 0
    while abs(g - k) > g * _CEL_TOL and n < _CEL_MAX_ITER:
        k = 2.0 * math.sqrt(kk)
        kk = k * em
        g = em
        em = k + em
        n += 1
    return n


def _cel(kc, p, c, s):
    """Bulirsch's cel for broadcast arrays, kc != 0 (not checked).

    Real arrays take any kc and p. Complex arrays need Re kc > 0 and Re p > 0:
    then nothing takes abs() of or compares a complex value, so the result is
    analytic in the arguments and a complex step through it gives derivatives
    (calibration/model.py); the iteration count follows the real parts.
    """
    k = kc if np.iscomplexobj(kc) else np.abs(kc)
    if k.size == 0:
        return np.empty(k.shape, dtype=np.result_type(k, p, c, s))
    pp, cc, ss = _positive_p(kc, p, c, s)
    # Bulirsch's first step with em = 1, then the fixed-count loop.
    f = cc
    cc = cc + ss / pp
    g = k / pp
    ss = 2.0 * (ss + f * g)
    pp = g + pp
    em = k + 1.0
    kk = k
    k_re = np.real(k)
    n = max(_agm_iterations(float(k_re.min())), _agm_iterations(float(k_re.max())))
    for _ in range(n):
        k = 2.0 * np.sqrt(kk)
        kk = k * em
        f = cc
        cc = cc + ss / pp
        g = kk / pp
        ss = 2.0 * (ss + f * g)
        pp = g + pp
        em = k + em
    return (0.5 * math.pi) * (ss + cc * em) / (em * (em + pp))


def _positive_p(kc, p, c, s):
    """Bulirsch's start (sqrt p, c, s / sqrt p), for p <= 0 through his
    transformation to an equivalent p > 0 integral (the Cauchy principal
    value for p < 0)."""
    pos = np.real(p) > 0.0
    if pos.all():
        pp = np.sqrt(p)
        return pp, c, s / pp
    pq = np.where(pos, p, 1.0)
    pp = np.sqrt(pq)
    ss = s / pp
    cc = np.broadcast_to(c, pp.shape)
    neg = ~pos
    f = kc[neg] ** 2
    pn, cn, sn = p[neg], cc[neg], s[neg]
    q = (1.0 - f) * (sn - cn * pn)
    g = 1.0 - pn
    ppn = np.sqrt((f - pn) / g)
    ccn = (cn - sn) / g
    pp = pp.copy()
    ss = ss.copy()
    cc = cc.copy()
    pp[neg] = ppn
    cc[neg] = ccn
    ss[neg] = -q / (g * g * ppn) + ccn * ppn
    return pp, cc, ss


def cel(
    kc: npt.ArrayLike, p: npt.ArrayLike, c: npt.ArrayLike, s: npt.ArrayLike
) -> float | complex | npt.NDArray[np.float64] | npt.NDArray[np.complex128]:
    """Generalized complete elliptic integral (paper eq. 2)

        C(kc, p, c, s) = int_0^{pi/2} (c cos^2 t + s sin^2 t) /
                         ((cos^2 t + p sin^2 t) sqrt(cos^2 t + kc^2 sin^2 t)) dt

    by Bulirsch's algorithm (Numer. Math. 13 (1969) 305-315, as printed in
    Derby & Olbert 2010, appendix), vectorized: inputs broadcast, both the
    p > 0 and p <= 0 branches (p < 0 gives the Cauchy principal value).
    Relative accuracy ~1e-15. kc = 0 (a divergent integral) gives NaN.
    Special cases: K(k) = cel(kc, 1, 1, 1), E(k) = cel(kc, 1, 1, kc^2).
    Complex inputs (Re kc > 0, Re p > 0) give the analytic continuation,
    for complex-step derivatives.
    """
    dtype = np.result_type(*(np.asarray(x) for x in (kc, p, c, s)), float)
    arrs = np.broadcast_arrays(*(np.asarray(x, dtype=dtype) for x in (kc, p, c, s)))
    for name, a in zip(('kc', 'p', 'c', 's'), arrs):
        if not np.isfinite(a).all():
            raise ValueError(f'cel: {name} must be finite')
    kc, p, c, s = (np.array(a, dtype=dtype, ndmin=1) for a in arrs)
    shape = arrs[0].shape
    zero = kc == 0.0
    if zero.all():
        return np.full(shape, np.nan, dtype=dtype)[()]
    if zero.any():
        out = np.full(kc.shape, np.nan, dtype=dtype)
        ok = ~zero
        out[ok] = _cel(kc[ok], p[ok], c[ok], s[ok])
        return out.reshape(shape)[()]
    return _cel(kc, p, c, s).reshape(shape)[()]


def _local(rho, z, R, L, b0):
    """Derby & Olbert's B_rho, B_z for float arrays rho >= 0 and z, with
    b0 = mu0 M / pi. Returns (b_rho, b_z); zero on the edge rings."""
    zp = z + L
    zm = z - L
    rp = rho + R
    rm = R - rho
    zp2 = zp * zp
    zm2 = zm * zm
    rp2 = rp * rp
    rm2 = rm * rm
    # The paper's alpha_+- and k_+- (Derby's alpha_+- is R times ours).
    ap = 1.0 / np.sqrt(zp2 + rp2)
    am = 1.0 / np.sqrt(zm2 + rp2)
    kp = np.sqrt(zp2 + rm2) * ap
    km = np.sqrt(zm2 + rm2) * am
    gamma = rm / rp  # Derby's gamma = (R - rho)/(R + rho): NOT the paper's eta
    n = kp.size
    KC = np.concatenate((kp.ravel(), km.ravel()))
    edge = KC == 0.0
    if edge.any():
        KC[edge] = 1.0  # any finite value; the result is zeroed below
    KC = np.concatenate((KC, KC))
    g = gamma.ravel()
    one = np.ones(2 * n)
    P = np.concatenate((one, g * g, g * g))
    S = np.concatenate((-one, g, g))
    # One call for all four integrals: P1(k+), P1(k-), P2(k+), P2(k-).
    C = _cel(KC, P, 1.0, S)
    P1p, P1m, P2p, P2m = (C[i * n : (i + 1) * n].reshape(kp.shape) for i in range(4))
    b_rho = (b0 * R) * (ap * P1p - am * P1m)
    b_z = (b0 * R) / rp * (zp * ap * P2p - zm * am * P2m)
    # On the axis P1(k+-) = 0 analytically, but k+- = 1 - ulp leaves ~1e-18 T.
    b_rho[rho == 0.0] = 0.0
    if edge.any():
        on_edge = (edge[:n] | edge[n:]).reshape(kp.shape)
        b_rho = np.where(on_edge, 0.0, b_rho)
        b_z = np.where(on_edge, 0.0, b_z)
    return b_rho, b_z


def cylinder_field_local(
    rho: npt.ArrayLike, z: npt.ArrayLike, radius: float, half_length: float, magnetization: float
) -> tuple[float | npt.NDArray[np.float64], float | npt.NDArray[np.float64]]:
    """(b_rho, b_z) in T of a cylinder of radius R, length 2L, centred at the
    origin and magnetized along +z with M (A/m; mu0 M = Br), at cylindrical
    coordinates (rho >= 0, z) in m. rho and z broadcast. b_phi = 0.

    Paper eqs. 3-13 (Sec. IV-C-1) with Derby & Olbert's sign
    gamma = (R - rho)/(R + rho) in P_2 = C(k, gamma^2, 1, gamma):

        b_rho = mu0 M R / pi [alpha_+ P_1(k_+) - alpha_- P_1(k_-)],
        b_z   = mu0 M R / (pi (rho + R)) [beta_+ P_2(k_+) - beta_- P_2(k_-)].

    On the axis b_rho = 0 exactly; see the module docstring for the surface.
    """
    R = _positive(radius, 'radius')
    L = _positive(half_length, 'half_length')
    M = _finite(magnetization, 'magnetization')
    rho, z = np.broadcast_arrays(np.asarray(rho, dtype=float), np.asarray(z, dtype=float))
    if not (np.isfinite(rho).all() and np.isfinite(z).all()):
        raise ValueError('rho and z must be finite')
    if (rho < 0.0).any():
        raise ValueError('rho must be >= 0 (a radial distance)')
    shape = rho.shape
    b_rho, b_z = _local(rho.ravel(), z.ravel(), R, L, MU0 * M / math.pi)
    return b_rho.reshape(shape)[()], b_z.reshape(shape)[()]


def cylinder_field(
    sensors: npt.ArrayLike,
    position: npt.ArrayLike,
    axis: npt.ArrayLike,
    radius: float,
    length: float,
    remanence: float,
) -> npt.NDArray[np.float64]:
    """Field B (N, 3) in T at sensors (N, 3) m of a cylinder magnet centred at
    position (3,) m, magnetized along the unit vector axis (3,) (the moment
    direction), of the given radius (m) and total length (m, = 2L), with
    remanence Br (T; M = Br / mu0).

    Derby & Olbert 2010 (paper eqs. 3-13, corrected sign) in the magnet's
    cylindrical frame: z = r.axis, rho = |r - z axis|, then
    B = b_rho rho_hat + b_z axis. Any pose: only the axis matters, the field
    being symmetric about it.
    """
    s = np.asarray(sensors, dtype=float)
    if s.ndim != 2 or s.shape[1] != 3:
        raise ValueError(f'sensors must have shape (N, 3), got {s.shape}')
    if not np.isfinite(s).all():
        raise ValueError('sensors must be finite')
    p = np.asarray(position, dtype=float)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise ValueError(f'position must be a finite (3,) vector, got {position!r}')
    u = np.asarray(axis, dtype=float)
    if u.shape != (3,) or not np.isfinite(u).all():
        raise ValueError(f'axis must be a finite (3,) vector, got {axis!r}')
    nu = math.sqrt(u @ u)
    if nu < 1e-12:
        raise ValueError('axis must be non-zero')
    u = u / nu
    R = _positive(radius, 'radius')
    L = 0.5 * _positive(length, 'length')
    Br = _finite(remanence, 'remanence')
    r = s - p
    z = r @ u
    rv = r - z[:, None] * u
    rho = np.sqrt((rv * rv) @ _ONES3)
    b_rho, b_z = _local(rho, z, R, L, Br / math.pi)
    # rho_hat = rv / rho; on the axis b_rho = 0 and rv = 0, so use 0.
    f = np.divide(b_rho, rho, out=np.zeros_like(rho), where=rho > 0.0)
    return f[:, None] * rv + b_z[:, None] * u
