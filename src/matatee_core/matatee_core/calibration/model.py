"""Forward model of the calibration sweep and its analytic derivatives.

The robot moves the actuator magnet through known flange poses T_BF (UR5
base frame {B}, from the joint angles by forward kinematics, or recovered
from a recorded /actuator/pose); the array reads the field. The model is

    T_WA = T_WB T_BF T_FA                                        (pose chain)
    p_a  = R_WB (R_BF d + t_BF) + t_WB,   m_a = R_WB R_BF a(tilt)
    b_i  = G_i B_cyl(p_i; p_a, m_a, Br) + o_i                    (sensor i)

with the parameters the paper takes as exact (docs/design.md#hardware, paper Sec. V-A):

* actuator: remanence Br (T; |m_a| = Br V / mu0), axis misalignment
  a(tx, ty) = R_y(ty) R_x(tx) e_z = (sin ty cos tx, -sin tx, cos ty cos tx)
  (magnet axis in the flange frame; nominal e_z = tool z), and the magnet
  centre d in the flange frame (nominal (0, 0, 0.100) m);
* base: T_WB, the UR5 base {B} in {W} (6 DOF), varied as
  R_WB = Exp(w) R_ref (w a rotation vector in {W}) and t_WB;
* sensors: per sensor a 3 x 3 gain / misalignment / cross-axis matrix G_i
  and an offset o_i (T) on the published /array/field reading (which is
  already corrected by config/array_calibration.yaml: G_i and o_i are what
  is left). o_i also absorbs G_i times the environmental field present
  during the sweep: a constant per sensor cannot tell the two apart.

B_cyl is the estimator's actuator model (Derby & Olbert 2010, paper
eqs. 2-13 with the corrected sign, field_cylinder). Its derivatives are
not in field_cylinder, so they are here: the local components
b_rho(rho, z), b_z(rho, z) are differentiated by complex-step
differentiation (Squire & Trapp, SIAM Rev. 40(1), 1998:
f'(x) = Im f(x + i h) / h, exact to rounding since nothing is subtracted)
through field_cylinder's Bulirsch cel, which is analytic in complex
arguments (no abs() or comparison of complex values); the Cartesian
Jacobians then follow from B = (b_rho / rho) r_perp + b_z u in closed form
(see `cylinder_field_derivatives`).

Pure numpy. SI units, {W} = array frame (REP-103).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from matatee_core.arm.ur5_kinematics import ur5_fk
from matatee_core.magnetics.field_cylinder import cel, cylinder_field_local
from matatee_core.magnetics.magnets import MU0
from matatee_core.rotation import matrix_to_rotvec, rot_x, rot_y, rotvec_to_matrix, skew
from matatee_core.validate import points

__all__ = [
    'GLOBAL_NAMES',
    'GLOBAL_UNITS',
    'CalibParams',
    'nominal_params',
    'axis_in_flange',
    'axis_in_flange_derivatives',
    'flange_to_magnet_transform',
    'left_jacobian',
    'magnet_poses',
    'magnet_pose_derivatives',
    'flange_poses_from_joints',
    'flange_poses_from_magnet_poses',
    'LocalDerivatives',
    'cylinder_local_derivatives',
    'cylinder_field_derivatives',
    'sweep_true_field',
    'sweep_true_field_and_jacobian',
    'chained_field_jacobian',
    'apply_sensor_model',
    'correct_readings',
    'global_vector',
    'with_global',
]

#: Order of the 12 global parameters (everything but the sensors).
GLOBAL_NAMES = (
    'actuator.remanence',
    'actuator.axis_tilt_x',
    'actuator.axis_tilt_y',
    'actuator.offset_x',
    'actuator.offset_y',
    'actuator.offset_z',
    'base.x',
    'base.y',
    'base.z',
    'base.rot_x',
    'base.rot_y',
    'base.rot_z',
)
GLOBAL_UNITS = ('T', 'rad', 'rad', 'm', 'm', 'm', 'm', 'm', 'm', 'rad', 'rad', 'rad')

# Complex step in units of the magnet radius: anything tiny works (no
# subtraction), this keeps Im parts far from underflow.
_CS_STEP = 1e-20


# --------------------------------------------------------------- parameters
@dataclasses.dataclass(frozen=True)
class CalibParams:
    """Every parameter the sweep calibrates (module docstring).

    remanence: actuator Br (T). axis_tilt (2,): (tx, ty) rad. magnet_offset
    (3,): magnet centre in the flange frame (m). base_position (3,): t_WB (m).
    base_rotation (3, 3): R_WB. sensor_gain (N, 3, 3), sensor_offset (N, 3) T.
    """

    remanence: float
    axis_tilt: np.ndarray
    magnet_offset: np.ndarray
    base_position: np.ndarray
    base_rotation: np.ndarray
    sensor_gain: np.ndarray
    sensor_offset: np.ndarray

    def __post_init__(self) -> None:
        def arr(name, shape):
            a = np.array(getattr(self, name), dtype=float)
            if a.shape != shape or not np.isfinite(a).all():
                raise ValueError(
                    f'CalibParams.{name} must be a finite array of shape {shape}, '
                    f'got {np.shape(getattr(self, name))}'
                )
            a.setflags(write=False)
            object.__setattr__(self, name, a)

        br = self.remanence
        if (
            isinstance(br, bool)
            or not isinstance(br, (int, float, np.floating))
            or not math.isfinite(float(br))
            or float(br) == 0.0
        ):
            raise ValueError(f'CalibParams.remanence must be finite and non-zero, got {br!r}')
        object.__setattr__(self, 'remanence', float(br))
        arr('axis_tilt', (2,))
        arr('magnet_offset', (3,))
        arr('base_position', (3,))
        arr('base_rotation', (3, 3))
        R = self.base_rotation
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-9 or np.linalg.det(R) < 0:
            raise ValueError('CalibParams.base_rotation must be a rotation matrix')
        g = np.asarray(self.sensor_gain)
        if g.ndim != 3 or g.shape[1:] != (3, 3):
            raise ValueError(f'CalibParams.sensor_gain must have shape (N, 3, 3), got {g.shape}')
        arr('sensor_gain', g.shape)
        arr('sensor_offset', (g.shape[0], 3))

    @property
    def n_sensors(self) -> int:
        return int(self.sensor_gain.shape[0])

    @property
    def base_transform(self) -> npt.NDArray[np.float64]:
        """T_WB (4, 4)."""
        T = np.eye(4)
        T[:3, :3] = self.base_rotation
        T[:3, 3] = self.base_position
        return T

    def replace(self, **kw: Any) -> CalibParams:
        return dataclasses.replace(self, **kw)


def nominal_params(
    n_sensors: int, remanence: float, base_transform: npt.ArrayLike, flange_to_magnet: float = 0.100
) -> CalibParams:
    """The nominal (as-designed) parameters: axis = tool z, magnet centre
    flange_to_magnet m along tool z, base at base_transform (4, 4), sensors
    G_i = I, o_i = 0."""
    T = np.asarray(base_transform, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f'base_transform must be 4 x 4, got shape {T.shape}')
    n = int(n_sensors)
    if n < 1:
        raise ValueError(f'n_sensors must be >= 1, got {n_sensors!r}')
    return CalibParams(
        remanence,
        np.zeros(2),
        np.array([0.0, 0.0, float(flange_to_magnet)]),
        T[:3, 3],
        T[:3, :3],
        np.tile(np.eye(3), (n, 1, 1)),
        np.zeros((n, 3)),
    )


def global_vector(
    params: CalibParams, R_ref: npt.ArrayLike | None = None
) -> npt.NDArray[np.float64]:
    """The 12 global parameters (GLOBAL_NAMES) of params, with the base
    rotation as w, R_WB = Exp(w) R_ref (R_ref defaults to R_WB: w = 0)."""
    R_ref = params.base_rotation if R_ref is None else np.asarray(R_ref, float)
    w = matrix_to_rotvec(params.base_rotation @ R_ref.T)
    return np.concatenate(
        [[params.remanence], params.axis_tilt, params.magnet_offset, params.base_position, w]
    )


def with_global(params: CalibParams, theta: npt.ArrayLike, R_ref: npt.ArrayLike) -> CalibParams:
    """params with the 12 global parameters theta (see global_vector)."""
    th = np.asarray(theta, dtype=float)
    if th.shape != (12,) or not np.isfinite(th).all():
        raise ValueError(f'theta must be 12 finite values, got {theta!r}')
    return params.replace(
        remanence=th[0],
        axis_tilt=th[1:3],
        magnet_offset=th[3:6],
        base_position=th[6:9],
        base_rotation=rotvec_to_matrix(th[9:12]) @ np.asarray(R_ref, float),
    )


# --------------------------------------------------------------- pose chain
def axis_in_flange(tilt: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """a = R_y(ty) R_x(tx) e_z: the magnet axis in the flange frame."""
    tx, ty = (float(v) for v in np.asarray(tilt, dtype=float).reshape(2))
    return np.array([math.sin(ty) * math.cos(tx), -math.sin(tx), math.cos(ty) * math.cos(tx)])


def axis_in_flange_derivatives(tilt: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(3, 2): [da/dtx, da/dty] of axis_in_flange."""
    tx, ty = (float(v) for v in np.asarray(tilt, dtype=float).reshape(2))
    cx, sx, cy, sy = math.cos(tx), math.sin(tx), math.cos(ty), math.sin(ty)
    return np.array([[-sy * sx, cy * cx], [-cx, 0.0], [-cy * sx, -sy * cx]])


def flange_to_magnet_matrix(
    axis_tilt: npt.ArrayLike, magnet_offset: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """T_FA (4, 4) in the flange frame: rotation R_y(ty) R_x(tx) (z -> the magnet
    axis), origin magnet_offset (3,) m, the magnet centre. axis_tilt (tx, ty) rad."""
    t = np.asarray(axis_tilt, dtype=float)
    o = np.asarray(magnet_offset, dtype=float)
    if t.shape != (2,) or not np.all(np.isfinite(t)):
        raise ValueError(f'axis_tilt must be 2 finite angles (rad), got {axis_tilt!r}')
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        raise ValueError(f'magnet_offset must be a finite 3-vector (m), got {magnet_offset!r}')
    T = np.eye(4)
    T[:3, :3] = rot_y(t[1]) @ rot_x(t[0])
    T[:3, 3] = o
    return T


def flange_to_magnet_transform(params: CalibParams) -> npt.NDArray[np.float64]:
    """T_FA (4, 4) of CalibParams (flange_to_magnet_matrix)."""
    return flange_to_magnet_matrix(params.axis_tilt, params.magnet_offset)


def left_jacobian(w: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Left Jacobian of SO(3), Exp(w + dw) = Exp(J_l(w) dw) Exp(w) to first
    order (Barfoot, State Estimation for Robotics, 2017, eq. 7.77a):
    J_l = I + (1 - cos t)/t^2 [w]x + (t - sin t)/t^3 [w]x^2."""
    w = np.asarray(w, dtype=float).reshape(3)
    t2 = float(w @ w)
    t = math.sqrt(t2)
    W = skew(w)
    if t < 1e-4:
        a, b = 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    else:
        a, b = (1.0 - math.cos(t)) / t2, (t - math.sin(t)) / (t2 * t)
    return np.eye(3) + a * W + b * (W @ W)


def _flange_stack(flange_poses):
    T = np.asarray(flange_poses, dtype=float)
    if T.ndim == 2:
        T = T[None]
    if T.ndim != 3 or T.shape[1:] != (4, 4) or not np.isfinite(T).all():
        raise ValueError(
            f'flange_poses must be finite (K, 4, 4), got shape {np.shape(flange_poses)}'
        )
    return T


def magnet_poses(
    flange_poses: npt.ArrayLike, params: CalibParams
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Actuator magnet centres p_a (K, 3) and axes m_a (K, 3) in {W} for
    flange poses T_BF (K, 4, 4) in the base frame."""
    T = _flange_stack(flange_poses)
    R_WB, t_WB = params.base_rotation, params.base_position
    q = np.einsum('kij,j->ki', T[:, :3, :3], params.magnet_offset) + T[:, :3, 3]
    p = q @ R_WB.T + t_WB
    u = np.einsum('kij,j->ki', T[:, :3, :3], axis_in_flange(params.axis_tilt)) @ R_WB.T
    return p, u


def magnet_pose_derivatives(
    flange_poses: npt.ArrayLike, params: CalibParams, R_ref: npt.ArrayLike
) -> tuple[
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
]:
    """Derivatives of (p_a, m_a) with respect to the 12 global parameters
    (GLOBAL_NAMES, base rotation as w with R_WB = Exp(w) R_ref).

    Returns p (K, 3), u (K, 3), dp (K, 3, 12), du (K, 3, 12); column 0
    (remanence) is zero: Br does not move the magnet.
    """
    T = _flange_stack(flange_poses)
    K = T.shape[0]
    R_WB, t_WB = params.base_rotation, params.base_position
    w = matrix_to_rotvec(R_WB @ np.asarray(R_ref, float).T)
    Jl = left_jacobian(w)
    RB = T[:, :3, :3]
    q = np.einsum('kij,j->ki', RB, params.magnet_offset) + T[:, :3, 3]
    v = q @ R_WB.T  # p - t_WB
    p = v + t_WB
    a = axis_in_flange(params.axis_tilt)
    da = axis_in_flange_derivatives(params.axis_tilt)
    RWF = np.einsum('ij,kjl->kil', R_WB, RB)  # R_WB R_BF
    u = np.einsum('kij,j->ki', RWF, a)
    dp = np.zeros((K, 3, 12))
    du = np.zeros((K, 3, 12))
    dp[:, :, 3:6] = RWF
    dp[:, :, 6:9] = np.eye(3)
    # d(Exp(w) x)/dw = -[Exp(w) x]_x J_l(w)
    dp[:, :, 9:12] = -np.einsum('kij,jl->kil', _skew_stack(v), Jl)
    du[:, :, 1:3] = np.einsum('kij,jl->kil', RWF, da)
    du[:, :, 9:12] = -np.einsum('kij,jl->kil', _skew_stack(u), Jl)
    return p, u, dp, du


def _skew_stack(v):
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def flange_poses_from_joints(q: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Flange poses T_BF (K, 4, 4) in the UR5 base frame from joint angles
    q (K, 6) (ur5_kinematics.ur5_fk, standard DH)."""
    q = np.asarray(q, dtype=float)
    return ur5_fk(q.reshape(-1, 6))


def flange_poses_from_magnet_poses(
    p_a: npt.ArrayLike,
    R_a: npt.ArrayLike,
    base_transform: npt.ArrayLike,
    flange_to_magnet_tf: npt.ArrayLike,
) -> npt.NDArray[np.float64]:
    """Invert the pose chain: T_BF = T_WB^-1 T_WA T_FA^-1 for reported actuator
    poses (p_a (K, 3), R_a (K, 3, 3)) computed by a driver with the given
    base_transform T_WB and flange-to-magnet transform T_FA (both 4 x 4:
    the calibration that driver used)."""
    p = np.asarray(p_a, dtype=float).reshape(-1, 3)
    R = np.asarray(R_a, dtype=float).reshape(-1, 3, 3)
    if p.shape[0] != R.shape[0]:
        raise ValueError(
            f'p_a and R_a must have the same length, got {p.shape[0]} and {R.shape[0]}'
        )
    TWA = np.tile(np.eye(4), (p.shape[0], 1, 1))
    TWA[:, :3, :3], TWA[:, :3, 3] = R, p
    return (
        np.linalg.inv(np.asarray(base_transform, float))
        @ TWA
        @ np.linalg.inv(np.asarray(flange_to_magnet_tf, float))
    )


# --------------------------------------------------------------- field and derivatives
def _local_complex(rho, z, R, L, b0):
    """Derby & Olbert's (b_rho, b_z) for complex rho, z (same formulas as
    field_cylinder._local; gamma = (R - rho)/(R + rho), docs/paper-errata.md E1)."""
    zp, zm = z + L, z - L
    rp, rm = rho + R, R - rho
    ap = 1.0 / np.sqrt(zp * zp + rp * rp)
    am = 1.0 / np.sqrt(zm * zm + rp * rp)
    kp = np.sqrt(zp * zp + rm * rm) * ap
    km = np.sqrt(zm * zm + rm * rm) * am
    gam = rm / rp
    one = np.ones_like(kp)
    P1p = cel(kp, one, 1.0, -one)
    P1m = cel(km, one, 1.0, -one)
    P2p = cel(kp, gam * gam, 1.0, gam)
    P2m = cel(km, gam * gam, 1.0, gam)
    b_rho = (b0 * R) * (ap * P1p - am * P1m)
    b_z = (b0 * R) / rp * (zp * ap * P2p - zm * am * P2m)
    return b_rho, b_z


class LocalDerivatives(NamedTuple):
    """A cylinder's local field (T) and its derivatives (T/m) in its cylindrical frame
    (arrays of one shape)."""

    b_rho: npt.NDArray[np.float64]
    b_z: npt.NDArray[np.float64]
    d_rho_b_rho: npt.NDArray[np.float64]
    d_z_b_rho: npt.NDArray[np.float64]
    d_rho_b_z: npt.NDArray[np.float64]
    d_z_b_z: npt.NDArray[np.float64]


def cylinder_local_derivatives(
    rho: npt.ArrayLike, z: npt.ArrayLike, radius: float, half_length: float, remanence: float
) -> LocalDerivatives:
    """Local field and its derivatives for an axially magnetized cylinder
    (radius R, length 2L, remanence Br) at (rho >= 0, z) off the magnet's
    surface:

    returns LocalDerivatives b_rho, b_z, d b_rho/d rho, d b_rho/d z, d b_z/d rho,
    d b_z/d z (arrays of the broadcast shape).

    One complex step in z gives d_z b_rho and d_z b_z; the other two follow
    from Maxwell's equations for an axisymmetric field away from the
    magnetized surface (curl B = 0 and div B = 0 in cylindrical coordinates):

        d_rho b_z = d_z b_rho,      d_rho b_rho = -d_z b_z - b_rho / rho,

    with b_rho / rho -> d_rho b_rho = -d_z b_z / 2 on the axis. (A complex
    step in rho is avoided: near rho = R it runs Bulirsch's recursion with
    p = gamma^2 ~ 0 and loses up to 1e-4 of the derivative.) Exactly on the
    cylinder rho = R (|z| > L) the step is taken at rho = R (1 + 1e-9)
    (relative error ~1e-9), the value from field_cylinder.
    """
    R, L = float(radius), float(half_length)
    rho, z = np.broadcast_arrays(np.asarray(rho, dtype=float), np.asarray(z, dtype=float))
    shape = rho.shape
    rho = rho.ravel()
    z = z.ravel()
    near = np.abs(rho - R) < 1e-10 * R
    rho_d = np.where(near, R * (1.0 + 1e-9), rho)
    h = _CS_STEP * R
    br, bz = _local_complex(rho_d + 0j, z + 1j * h, R, L, float(remanence) / math.pi)
    b_rho, b_z = np.real(br).copy(), np.real(bz).copy()
    brz, bzz = np.imag(br) / h, np.imag(bz) / h
    if near.any():
        b_rho[near], b_z[near] = cylinder_field_local(
            rho[near], z[near], R, L, float(remanence) / MU0
        )
    _, f = _rho_over(rho, b_rho, bzz, R)
    brr = -bzz - f
    out = (b_rho, b_z, brr, brz, brz.copy(), bzz)
    return LocalDerivatives(*(o.reshape(shape) for o in out))


def _rho_over(rho, b_rho, d_z_b_z, radius):
    """(on the axis, f = b_rho / rho with the axis limit -d_z b_z / 2)."""
    # b_rho carries ~1e-18 T of rounding near the axis, so below 1e-7 R the axis limit
    # (error O(rho^2)) is the better value.
    axis = rho < 1e-7 * radius
    return axis, np.where(axis, -0.5 * d_z_b_z, b_rho / np.where(axis, 1.0, rho))


def cylinder_field_derivatives(
    sensors: npt.ArrayLike,
    position: npt.ArrayLike,
    axis: npt.ArrayLike,
    radius: float,
    length: float,
    remanence: float,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """B (M, 3) T and its Jacobians dB/dp (M, 3, 3) with respect to the magnet
    centre and dB/du (M, 3, 3) with respect to the axis u, for an axially
    magnetized cylinder (Derby & Olbert, as field_cylinder.cylinder_field).

    sensors (M, 3) m; position (3,) or (M, 3); axis (3,) or (M, 3) unit
    vectors (pairs row by row when (M, 3): one magnet pose per row). radius,
    length (total) m; remanence Br T. dB/du is the derivative of B(r; u) as a
    function of u unconstrained, through z = r.u, r_perp = r - z u,
    rho = |r_perp|; only its action on directions tangent to the unit sphere
    is meaningful. With r = s - p, rho_hat = r_perp / rho and f = b_rho / rho:

        dB/dr = f (I - u u^T) + (d_rho b_rho - f) rho_hat rho_hat^T
                + d_z b_rho rho_hat u^T + d_rho b_z u rho_hat^T + d_z b_z u u^T,
        dB/dp = -dB/dr,
        dB/du = -z (d_rho b_rho - f) rho_hat rho_hat^T + d_z b_rho rho_hat r^T
                - f (u r^T + z I) - z d_rho b_z u rho_hat^T + d_z b_z u r^T
                + b_z I.

    On the axis (rho = 0) f = d_rho b_rho and every rho_hat term vanishes.
    """
    s = np.asarray(sensors, dtype=float).reshape(-1, 3)
    M = s.shape[0]
    p = np.broadcast_to(np.asarray(position, dtype=float), (M, 3))
    u = np.broadcast_to(np.asarray(axis, dtype=float), (M, 3))
    r = s - p
    z = np.einsum('mi,mi->m', r, u)
    rv = r - z[:, None] * u
    rho = np.sqrt(np.einsum('mi,mi->m', rv, rv))
    br, bz, brr, brz, bzr, bzz = cylinder_local_derivatives(rho, z, radius, 0.5 * length, remanence)
    on_axis, f = _rho_over(rho, br, bzz, radius)
    rh = np.where(on_axis[:, None], 0.0, rv / np.where(on_axis, 1.0, rho)[:, None])
    B = f[:, None] * rv + bz[:, None] * u
    I3 = np.eye(3)
    uu = np.einsum('mi,mj->mij', u, u)
    hh = np.einsum('mi,mj->mij', rh, rh)
    hu = np.einsum('mi,mj->mij', rh, u)
    uh = np.einsum('mi,mj->mij', u, rh)
    g = brr - f
    dBdr = (
        f[:, None, None] * (I3 - uu)
        + g[:, None, None] * hh
        + brz[:, None, None] * hu
        + bzr[:, None, None] * uh
        + bzz[:, None, None] * uu
    )
    hr = np.einsum('mi,mj->mij', rh, r)
    ur = np.einsum('mi,mj->mij', u, r)
    dBdu = (
        -(z * g)[:, None, None] * hh
        + brz[:, None, None] * hr
        - f[:, None, None] * ur
        - (f * z)[:, None, None] * I3
        - (z * bzr)[:, None, None] * uh
        + bzz[:, None, None] * ur
        + bz[:, None, None] * I3
    )
    return B, -dBdr, dBdu


def _true_field_flat(sensors, p, u, radius, length, remanence):
    """B (K, N, 3) at N sensors for K magnet poses, with field_cylinder's
    kernel (the estimator's model, identical numbers)."""
    K, N = p.shape[0], sensors.shape[0]
    r = sensors[None, :, :] - p[:, None, :]
    uu = np.broadcast_to(u[:, None, :], (K, N, 3))
    z = np.einsum('kni,kni->kn', r, uu)
    rv = r - z[..., None] * uu
    rho = np.sqrt(np.einsum('kni,kni->kn', rv, rv))
    br, bz = cylinder_field_local(rho, z, radius, 0.5 * length, remanence / MU0)
    f = np.divide(br, rho, out=np.zeros_like(rho), where=rho > 0.0)
    return f[..., None] * rv + bz[..., None] * uu


def sweep_true_field(
    sensors: npt.ArrayLike,
    flange_poses: npt.ArrayLike,
    params: CalibParams,
    radius: float,
    length: float,
) -> npt.NDArray[np.float64]:
    """Actuator field B (K, N, 3) T in {W} at the sensors (N, 3) for flange
    poses T_BF (K, 4, 4), before the sensor model. radius, length: the
    cylinder's (m)."""
    s = points(sensors, 'sensors')
    p, u = magnet_poses(flange_poses, params)
    return _true_field_flat(s, p, u, float(radius), float(length), params.remanence)


def sweep_true_field_and_jacobian(
    sensors: npt.ArrayLike,
    flange_poses: npt.ArrayLike,
    params: CalibParams,
    radius: float,
    length: float,
    R_ref: npt.ArrayLike,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """B (K, N, 3) and dB/dtheta (K, N, 3, 12) with respect to the global
    parameters (GLOBAL_NAMES; base rotation w about R_ref)."""
    s = points(sensors, 'sensors')
    p, u, dp, du = magnet_pose_derivatives(flange_poses, params, R_ref)
    B, J, _, _ = chained_field_jacobian(s, p, u, dp, du, radius, length, params.remanence)
    return B, J


def chained_field_jacobian(
    sensors: npt.ArrayLike,
    p: npt.ArrayLike,
    u: npt.ArrayLike,
    dp: npt.ArrayLike,
    du: npt.ArrayLike,
    radius: float,
    length: float,
    remanence: float,
) -> tuple[
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
]:
    """The field of K magnet poses (centres p (K, 3) m, axes u (K, 3)) at sensors (N, 3) m
    and its chain rule through the poses' derivatives dp, du (K, 3, P) with respect to P
    parameters, column 0 the remanence (zero in dp, du): B (K, N, 3) T, dB/dparameters
    (K, N, 3, P), and the field's own dB/dp, dB/du (K, N, 3, 3) (cylinder_field_derivatives)."""
    s = np.asarray(sensors, dtype=float).reshape(-1, 3)
    p, u = np.asarray(p, dtype=float), np.asarray(u, dtype=float)
    K, N = p.shape[0], s.shape[0]
    S = np.broadcast_to(s[None], (K, N, 3)).reshape(-1, 3)
    P = np.broadcast_to(p[:, None], (K, N, 3)).reshape(-1, 3)
    U = np.broadcast_to(u[:, None], (K, N, 3)).reshape(-1, 3)
    B, dBdp, dBdu = cylinder_field_derivatives(S, P, U, float(radius), float(length), remanence)
    B = B.reshape(K, N, 3)
    dBdp = dBdp.reshape(K, N, 3, 3)
    dBdu = dBdu.reshape(K, N, 3, 3)
    J = np.einsum('knij,kjl->knil', dBdp, dp) + np.einsum('knij,kjl->knil', dBdu, du)
    J[..., 0] = B / remanence
    return B, J, dBdp, dBdu


def apply_sensor_model(
    B: npt.ArrayLike, gain: npt.ArrayLike, offset: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Readings b = G_i B + o_i: B (..., N, 3) T, gain (N, 3, 3), offset (N, 3)."""
    return np.einsum(
        'nij,...nj->...ni', np.asarray(gain, float), np.asarray(B, float)
    ) + np.asarray(offset, float)


def correct_readings(
    b: npt.ArrayLike, gain: npt.ArrayLike, offset: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """The field G_i^-1 (b - o_i) from readings b (..., N, 3): what a consumer
    of a calibration applies to every /array/field sample."""
    Ginv = np.linalg.inv(np.asarray(gain, float))
    return np.einsum('nij,...nj->...ni', Ginv, np.asarray(b, float) - np.asarray(offset, float))
