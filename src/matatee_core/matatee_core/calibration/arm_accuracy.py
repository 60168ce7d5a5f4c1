"""The arm's absolute accuracy in the sweep fit (issue 16, item 5): per-dwell pose errors of the
actuator magnet as nuisance parameters with a Gaussian prior.

A UR arm repeats a pose to +-0.1 mm but reaches it only to its absolute accuracy: the pose
its forward kinematics reports differs from the physical one by ~0.5-2 mm and ~0.05-0.1 deg,
a fixed function of the joints (joint zero offsets, link lengths: sim/error_profile.py's
joint_offset_std, link_length_std and its sources [UR], ISO 9283). The calibration model
(calibration/model.py) puts the magnet at the reported chain T_WB T_BF(q) T_FA; here each
dwell k gets its own error of the magnet's pose in {W},

    p_k' = p_k + dp_k,        u_k' = Exp(dw_k) u_k,

dp_k (3,) m and dw_k (3,) rad (a rotation vector in {W}) with the prior dp_k ~ N(0,
position_std^2 I), dw_k ~ N(0, rotation_std^2 I), independent between dwells. Marginalizing
them is the same (to first order) as adding J_k P J_k^T, of rank 6, to dwell k's 3N x 3N
measurement covariance (J_k = dB/d(dp_k, dw_k), P the prior): the fit keeps them as
parameters instead, because that keeps the per-sensor linear solves of the separable fit
(calibration/fit.py) and the prior rows make its chi-square the full-covariance one (Bayes:
the minimum over the nuisance of |r|^2 + |x/sigma|^2 is r^T (C + J P J^T)^-1 r).

What it does to the other parameters: a pose error common to every dwell is a change of the
base and the flange transform, so those are determined by the data only through how the
per-dwell errors differ, and by the prior through their mean: their uncertainties now include
the arm's accuracy (about position_std / sqrt(K)). The rotation of the magnet about its own
axis does not change its field: that component of dw_k is determined by the prior alone (it
is reported, never held). Treating the errors as independent between dwells is conservative
for a sweep whose dwells are far apart in joint space; a sweep that revisits a joint
configuration sees the same error twice (repeatability) and is treated as if it saw two.

Pure numpy; SI units, {W} = array frame (REP-103).
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from matatee_core.calibration.model import (
    CalibParams,
    _skew_stack,
    _true_field_flat,
    chained_field_jacobian,
    left_jacobian,
    magnet_pose_derivatives,
    magnet_poses,
)
from matatee_core.rotation import rotvec_to_matrix
from matatee_core.validate import nonneg

if TYPE_CHECKING:
    from matatee_core.calibration.fit import SweepData

__all__ = [
    'ARM_POSITION_STD',
    'ARM_ROTATION_STD',
    'POSE_ERROR_NAMES',
    'ArmAccuracy',
    'pose_error_names',
    'field_and_jacobians',
    'field_with_pose_error',
]

#: Default prior of the per-dwell magnet position error, m per axis, {W}: a UR5's absolute
#: accuracy before kinematic calibration, 0.5-2 mm ([UR] in sim/error_profile.py; ISO 9283).
ARM_POSITION_STD = 1.0e-3
#: Default prior of the per-dwell magnet rotation error, rad per axis, {W}: 0.05-0.1 deg
#: (joint zero offsets of ~0.05 deg on six joints, sim/error_profile.py joint_offset_std).
ARM_ROTATION_STD = math.radians(0.1)

#: The six pose-error components of one dwell, in their order (m, m, m, rad, rad, rad).
POSE_ERROR_NAMES = ('x', 'y', 'z', 'rot_x', 'rot_y', 'rot_z')


@dataclasses.dataclass(frozen=True)
class ArmAccuracy:
    """The prior of the per-dwell pose errors: position_std (m, per axis, {W}) and
    rotation_std (rad, per axis, {W}); both > 0 (use None for no arm error model)."""

    position_std: float = ARM_POSITION_STD
    rotation_std: float = ARM_ROTATION_STD

    def __post_init__(self) -> None:
        for name in ('position_std', 'rotation_std'):
            v = nonneg(getattr(self, name), name)
            if v <= 0.0:
                raise ValueError(f'{name} must be > 0 (or no arm accuracy model), got {v!r}')
            object.__setattr__(self, name, v)

    @property
    def scale(self) -> npt.NDArray[np.float64]:
        """(6,) prior std of one dwell's (dp, dw), m and rad."""
        return np.array([self.position_std] * 3 + [self.rotation_std] * 3)

    @classmethod
    def from_stds(cls, position_std: float, rotation_std: float) -> ArmAccuracy | None:
        """ArmAccuracy, or None when both stds are 0 (the arm's pose taken as exact); ValueError
        for a negative or non-finite std, or only one of them 0."""
        p = nonneg(position_std, 'arm position std')
        r = nonneg(rotation_std, 'arm rotation std')
        if p == 0.0 and r == 0.0:
            return None
        if p == 0.0 or r == 0.0:
            raise ValueError(
                'arm position std and arm rotation std must both be > 0, or both 0 (the '
                f'reported poses exact), got {p!r} m and {r!r} rad'
            )
        return cls(p, r)


def pose_error_names(n_poses: int) -> list[str]:
    """Parameter names of the pose errors of n_poses dwells: 'pose[k].x', ..."""
    return [f'pose[{k}].{c}' for k in range(int(n_poses)) for c in POSE_ERROR_NAMES]


def _perturbed(p, u, pose_error):
    """(p', u', Exp(dw) per dwell (K, 3, 3), dw (K, 3)) for magnet poses p, u (K, 3)."""
    K = p.shape[0]
    e = np.asarray(pose_error, dtype=float)
    if e.shape != (K, 6) or not np.isfinite(e).all():
        raise ValueError(f'pose_error must be finite ({K}, 6), got shape {e.shape}')
    Rk = np.array([rotvec_to_matrix(w) for w in e[:, 3:]]).reshape(K, 3, 3)
    return p + e[:, :3], np.einsum('kij,kj->ki', Rk, u), Rk, e[:, 3:]


def field_with_pose_error(
    data: SweepData, params: CalibParams, pose_error: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """The actuator field B (K, N, 3) T at the sweep's sensors for its flange poses with
    per-dwell pose errors pose_error (K, 6) (dp m, dw rad, {W}; module docstring)."""
    p, u = magnet_poses(data.flange_poses, params)
    p2, u2, _, _ = _perturbed(p, u, pose_error)
    return _true_field_flat(data.sensors, p2, u2, data.radius, data.length, params.remanence)


def field_and_jacobians(
    data: SweepData, params: CalibParams, R_ref: npt.ArrayLike, pose_error: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The actuator field with per-dwell pose errors and its Jacobians.

    data: the sweep (its sensors, flange poses T_BF and cylinder); params, R_ref as in
    model.sweep_true_field_and_jacobian; pose_error (K, 6): (dp m, dw rad) per dwell, {W}.
    Returns B (K, N, 3) T, dB/dtheta (K, N, 3, 12) for the global parameters
    (model.GLOBAL_NAMES) and dB/d(pose error of the same dwell) (K, N, 3, 6)."""
    s = data.sensors
    radius, length = data.radius, data.length
    p, u, dp, du = magnet_pose_derivatives(data.flange_poses, params, R_ref)
    K = p.shape[0]
    p2, u2, Rk, dw = _perturbed(p, u, pose_error)
    du2 = np.einsum('kij,kjl->kil', Rk, du)
    B, J, dBdp, dBdu = chained_field_jacobian(s, p2, u2, dp, du2, radius, length, params.remanence)
    # d(Exp(dw) u)/d(dw) = -[Exp(dw) u]x J_l(dw) (model.left_jacobian)
    Jl = np.array([left_jacobian(w) for w in dw]).reshape(K, 3, 3)
    du_dw = -np.einsum('kij,kjl->kil', _skew_stack(u2), Jl)
    Je = np.concatenate([dBdp, np.einsum('knij,kjl->knil', dBdu, du_dw)], -1)
    return B, J, Je
