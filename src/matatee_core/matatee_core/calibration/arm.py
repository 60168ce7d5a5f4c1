"""The calibrated pose chain of the actuator on the UR5 (docs/calibration.md, "The model"):

    T_WA = T_WB  T_BF(q)  T_FA

T_WB: the UR5 base {B} in {W} (calibration base.xyz / base.rpy); T_BF(q): the flange (tool0)
in {B}, ur5_kinematics.ur5_fk; T_FA: the actuator frame {A} in the flange frame, rotation
R_y(ty) R_x(tx) (z_A = the magnet axis) and origin the magnet centre (calibration
actuator.axis_tilt / actuator.magnet_offset; calib_file.Calibration.flange_to_magnet_transform).

With T_FA a pure offset along tool z (the nominal rig) this is actuator_arm's chain, and the
free rotation about the magnet axis is joint 6 alone (actuator_arm.joints_for_magnet keeps
joint 6 where it is). With a tilted or laterally offset magnet, turning about the magnet axis
moves every joint; `joints_for_magnet_calibrated` keeps the same rule - joint 6 stays where it
is - by solving for the rotation psi about the magnet axis at which the inverse kinematics
(on the branch nearest the current joints) returns joint 6 unchanged. The magnet pose is exact
for every psi; psi only picks which of the equivalent arm poses is taken.

Used by the UR5 driver (matatee_drivers.ur5_tcp) and the sim (sim_world), so that the sim
converts a magnet command to a flange target exactly as the driver does.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from matatee_core.arm.ur5_kinematics import (
    UnreachableError,
    UR5Limits,
    select_closest,
    ur5_fk,
    ur5_ik,
)
from matatee_core.rotation import frame_from_axis, rotvec_to_matrix
from matatee_core.validate import vec3 as _vec3

__all__ = [
    'rigid_transform',
    'axial_offset',
    'magnet_pose_from_flange',
    'magnet_pose_from_joints_calibrated',
    'flange_pose_for_magnet',
    'joints_for_magnet_calibrated',
]

_TWO_PI = 2.0 * math.pi


def rigid_transform(T: npt.ArrayLike, name: str = 'T') -> npt.NDArray[np.float64]:
    """T as a float (4, 4) array after checking it is a finite rigid transform
    (|R^T R - I| <= 1e-9, det R > 0, last row [0 0 0 1]); ValueError naming `name`."""
    a = np.asarray(T, dtype=float)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must be a finite 4x4 transform, got {T!r}')
    R = a[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > 1e-9 or np.linalg.det(R) <= 0.0 or np.abs(a[3] - [0.0, 0.0, 0.0, 1.0]).max() > 0.0:
        raise ValueError(
            f'{name} must be a rigid transform (|R^T R - I| = {err:.1e}, last row {a[3].tolist()})'
        )
    return a.copy()


def axial_offset(T_FA: npt.ArrayLike) -> float | None:
    """The offset f (m) when T_FA is exactly a translation (0, 0, f >= 0) along tool z -
    actuator_arm's nominal model - else None."""
    T = np.asarray(T_FA, dtype=float)
    if (
        np.array_equal(T[:3, :3], np.eye(3))
        and T[0, 3] == 0.0
        and T[1, 3] == 0.0
        and T[2, 3] >= 0.0
    ):
        return float(T[2, 3])
    return None


def magnet_pose_from_flange(
    T_BF: npt.ArrayLike, T_WB: npt.ArrayLike, T_FA: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Actuator frame in {W} for flange poses T_BF (..., 4, 4) in {B}: (p_a (..., 3),
    R_a (..., 3, 3)) of T_WB T_BF T_FA; R_a[..., :, 2] is the magnet axis m_a."""
    T = (
        np.asarray(T_WB, dtype=float)
        @ np.asarray(T_BF, dtype=float)
        @ np.asarray(T_FA, dtype=float)
    )
    return T[..., :3, 3].copy(), T[..., :3, :3].copy()


def magnet_pose_from_joints_calibrated(
    q: npt.ArrayLike, T_WB: npt.ArrayLike, T_FA: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(p_a, R_a) in {W} at joints q (..., 6): T_WB ur5_fk(q) T_FA."""
    return magnet_pose_from_flange(ur5_fk(q), T_WB, T_FA)


def flange_pose_for_magnet(
    p_a: npt.ArrayLike, m_a: npt.ArrayLike, psi: float, T_WB: npt.ArrayLike, T_FA: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """The flange pose T_BF (4, 4) in {B} that puts the magnet centre at p_a (3,) m and its
    axis along m_a (3,; normalized here) in {W}, the free rotation being psi (rad) about m_a:
    T_BA = [Rot(m_b, psi) F(m_b), p_b] with F = rotation.frame_from_axis, and
    T_BF = T_BA T_FA^-1, so that T_WB T_BF T_FA = T_WA."""
    p = _vec3(p_a, 'p_a')
    m = _vec3(m_a, 'm_a')
    n = float(np.linalg.norm(m))
    if n < 1e-9:
        raise ValueError(f'm_a must be a non-zero 3-vector, got {m_a!r}')
    TWB = np.asarray(T_WB, dtype=float)
    TFA = np.asarray(T_FA, dtype=float)
    R_BW = TWB[:3, :3].T
    m_b = R_BW @ (m / n)
    p_b = R_BW @ (p - TWB[:3, 3])
    return _flange_pose(p_b, m_b, frame_from_axis(m_b), float(psi), TFA)


def _flange_pose(p_b, m_b, R0, psi, TFA):
    R_BA = rotvec_to_matrix(psi * m_b) @ R0
    R_BF = R_BA @ TFA[:3, :3].T
    T = np.eye(4)
    T[:3, :3] = R_BF
    T[:3, 3] = p_b - R_BF @ TFA[:3, 3]
    return T


def joints_for_magnet_calibrated(
    p_a: npt.ArrayLike,
    m_a: npt.ArrayLike,
    q_current: npt.ArrayLike,
    T_WB: npt.ArrayLike,
    T_FA: npt.ArrayLike,
    limits: UR5Limits | None = None,
    weights: npt.ArrayLike | None = None,
    max_iter: int = 30,
    tol: float = 1e-12,
) -> npt.NDArray[np.float64]:
    """Joints (6,) putting the magnet centre at p_a (3,) and its axis along m_a (3,) in {W}
    through T_WB T_BF(q) T_FA, with joint 6 kept at q_current[5] (the driver's rule,
    actuator_arm.joints_for_magnet, for any T_FA; module docstring).

    For each rotation psi about m_a (flange_pose_for_magnet), ur5_ik's branch nearest
    q_current in joints 1-5 (select_closest, weights) gives q6(psi); psi is solved from
    q6(psi) = q_current[5] by the secant method (dq6/dpsi = 1 for a magnet on the tool axis,
    close to 1 for a tilt of degrees), to `tol` rad or `max_iter` steps, after which the best
    psi found is taken (at the wrist singularity q6 is ur5_ik's q6_singular and the step is
    not needed). Raises UnreachableError (a ValueError) when no configuration within the
    limits reaches the pose.
    """
    limits = limits or UR5Limits()
    p = _vec3(p_a, 'p_a')
    m = _vec3(m_a, 'm_a')
    n = float(np.linalg.norm(m))
    if n < 1e-9:
        raise ValueError(f'm_a must be a non-zero 3-vector, got {m_a!r}')
    m = m / n
    qc = np.asarray(q_current, dtype=float)
    if qc.shape != (6,) or not np.all(np.isfinite(qc)):
        raise ValueError(f'q_current must be 6 finite joint angles, got {q_current!r}')
    TWB = rigid_transform(T_WB, 'T_WB')
    TFA = rigid_transform(T_FA, 'T_FA')
    R_BW = TWB[:3, :3].T
    m_b = R_BW @ m
    p_b = R_BW @ (p - TWB[:3, 3])
    R0 = frame_from_axis(m_b)
    lo, hi = float(limits.q_min[5]), float(limits.q_max[5])

    def solve(psi):
        sols = ur5_ik(_flange_pose(p_b, m_b, R0, psi, TFA), limits, q6_singular=qc[5])
        if len(sols) == 0:
            raise UnreachableError(
                f'actuator pose p_a={p.tolist()}, m_a={m.tolist()} is out of the UR5 workspace'
            )
        s = sols.copy()
        s[:, 5] = qc[5]
        q = select_closest(s, qc, weights, limits)  # the branch: by joints 1-5
        d = np.abs(np.angle(np.exp(1j * (sols[:, :5] - q[:5])))).max(axis=1)
        q6 = float(sols[int(np.argmin(d)), 5])
        q6 += _TWO_PI * round((qc[5] - q6) / _TWO_PI)  # the 2 pi equivalent nearest q6_current
        if q6 > hi:
            q6 -= _TWO_PI
        if q6 < lo:
            q6 += _TWO_PI
        q[5] = q6
        return q, q6 - qc[5]

    psi0 = 0.0
    q, f0 = solve(psi0)
    best = (abs(f0), q)
    if abs(f0) <= tol:
        return q
    psi1 = psi0 - f0  # slope 1: exact for an axial magnet
    for _ in range(max_iter):
        q, f1 = solve(psi1)
        if abs(f1) < best[0]:
            best = (abs(f1), q)
        if abs(f1) <= tol:
            break
        slope = (f1 - f0) / (psi1 - psi0) if psi1 != psi0 else 1.0
        if not math.isfinite(slope) or abs(slope) < 0.1:
            slope = 1.0  # a branch jump: fall back to slope 1
        psi0, f0, psi1 = psi1, f1, psi1 - f1 / slope
    return best[1]
