"""Sensor placement in the sweep fit (issue 16, item 5): each sensor's sensing point may sit off
its published /array/geometry position by a small offset, fitted with a Gaussian prior.

Where the offsets come from: the die is placed in its package and the package on its pads
(pick-and-place +-25-60 um, sim/error_profile.py [PnP]: 0.15 mm per sensor and axis as 1
sigma), and the boards on their base plate. Next to the actuator the field changes by ~40 uT
per mm, so 0.15 mm is several uT at the nearest sensors, a hundred times the noise of a dwell
mean: a fit that takes the geometry as exact cannot reach its noise.

Parametrization. The offsets ds (N, 3) m in {W} are restricted to the complement of the
array's rigid motions: a translation of the whole array is exactly a translation of the base
the other way, and a rotation of the whole array about its centroid is a rotation of the base
(the sensors' axes, which such a rotation also turns, are in the fitted gain matrices). Those
6 directions cannot be told from the base by any sweep: they are HELD at zero (the base
absorbs them; the report says so) and

    ds = reshape(Z c),   Z (3N, 3N - 6) orthonormal, Z^T M = 0,

with M (3N, 6) the rigid modes (`rigid_modes`) and c the fitted coordinates with the prior
c ~ N(0, std^2 I) (Z orthonormal: the isotropic prior on ds restricted to that subspace).
The field's derivative with respect to a sensor's position is minus its derivative with
respect to the magnet's (dB/ds_i = -dB/dp). Whether the sweep determines each sensor's offset
is read from the fit's covariance: a sensor whose posterior std exceeds undetermined_std of
the prior on an axis is reported as placed by the prior only.

Opt-in (fit_sweep's sensor_position_std, `--sensor-position-std`, default 0). Measured on the
sim's harsh profile (rig seeds 0-4, 90-pose sweep, with the arm's accuracy modelled): chi2/dof
205-290 -> 11-91 and the residual 0.37-0.44 -> 0.09-0.25 uT (noise 0.027 uT); where little
unmodelled error is left (seeds 0, 3: chi2/dof 11-15) 16 sensors' offsets are determined,
0.03-0.04 mm off the truth (true offsets 0.145 mm RMS); where the bed frame's iron distorts
the actuator's field strongly (seeds 1, 2, 4) the offsets absorb that distortion (4 sensors
determined, ~13 sigma off) and Br moves by up to 0.6 % (within 2.8 of its sigmas). Hence not
the default: localization_node does not apply the offsets yet (matatee evaluate does,
placement_file.py) and an unmodelled distortion is better left visible in the chi-square.

Pure numpy; SI units, {W} = array frame (REP-103).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt

from matatee_core.rotation import skew
from matatee_core.validate import nonneg, points

__all__ = [
    'SENSOR_POSITION_STD',
    'RIGID_HELD',
    'SensorPlacement',
    'rigid_modes',
    'placement_basis',
]

#: Default prior of each sensor's position offset, m per axis, {W}: die-in-package plus
#: package-on-pad tolerance (sim/error_profile.py sensor_position_std, [PnP]).
SENSOR_POSITION_STD = 0.15e-3

#: What the parametrization holds, in words (the report's and the file's).
RIGID_HELD = (
    'array-rigid placement (3 translations, 3 rotations about the centroid) held at zero: '
    'indistinguishable from the base pose (and the gains for the sensor axes)'
)


def rigid_modes(sensors: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(3N, 6) the array's rigid motions, columns translation x, y, z and rotation about the
    centroid's x, y, z (small angle: ds_i = w x (s_i - centroid)), for sensors (N, 3) m."""
    s = points(sensors, 'sensors', min_count=3)
    r = s - s.mean(axis=0)
    n = s.shape[0]
    M = np.zeros((n, 3, 6))
    M[:, :, :3] = np.eye(3)
    M[:, :, 3:] = -np.array([skew(v) for v in r])  # w x r = -[r]x w
    return M.reshape(3 * n, 6)


def placement_basis(sensors: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Z (3N, 3N - 6): an orthonormal basis of the sensor offsets orthogonal to the rigid
    motions (`rigid_modes`). ValueError for sensors on one line (the rotations degenerate)."""
    M = rigid_modes(sensors)
    U, sv, _ = np.linalg.svd(M, full_matrices=True)
    if sv[-1] <= 1e-9 * sv[0]:
        raise ValueError('sensors: placement needs sensors that are not all on one line')
    return U[:, 6:]


@dataclasses.dataclass(frozen=True)
class SensorPlacement:
    """The prior of the sensors' position offsets (std, m per axis, {W}; > 0) and its basis
    for a given array (`for_sensors`)."""

    std: float = SENSOR_POSITION_STD
    basis: np.ndarray | None = None  # (3N, 3N - 6), placement_basis of the sensors

    def __post_init__(self) -> None:
        v = nonneg(self.std, 'sensor position std')
        if v <= 0.0:
            raise ValueError(f'sensor position std must be > 0 (or 0 for none), got {v!r}')
        object.__setattr__(self, 'std', v)

    @classmethod
    def for_sensors(cls, std: float, sensors: npt.ArrayLike) -> SensorPlacement | None:
        """The placement model of std (m) for sensors (N, 3) m; None when std is 0 (the
        geometry taken as exact). ValueError for a negative or non-finite std."""
        if nonneg(std, 'sensor position std') == 0.0:
            return None
        return cls(std, placement_basis(sensors))

    @property
    def n_params(self) -> int:
        return int(self.basis.shape[1])

    def offsets(self, c: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """(N, 3) m: the sensor offsets of coordinates c (3N - 6,)."""
        return (self.basis @ np.asarray(c, dtype=float)).reshape(-1, 3)

    def offset_std(self, cov_c: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """(N, 3) m: the 1-sigma of each offset for the covariance cov_c (M, M) m^2 of c."""
        Z = self.basis
        var = np.einsum('im,mn,in->i', Z, np.asarray(cov_c, dtype=float), Z)
        return np.sqrt(np.maximum(var, 0.0)).reshape(-1, 3)

    def jacobian(self, dB_dp: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """dB/dc (K, N, 3, M) from the field's derivative with respect to the magnet centre
        dB_dp (K, N, 3, 3) (each sensor's field moves with -dB/dp of its own position)."""
        d = np.asarray(dB_dp, dtype=float)
        Zn = self.basis.reshape(d.shape[1], 3, -1)
        return -np.einsum('knij,njm->knim', d, Zn)
