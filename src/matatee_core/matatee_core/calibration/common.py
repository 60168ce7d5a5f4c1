"""Steps the sweep fit (calibration/fit.py) and the capsule fit (calibration/capsule.py) share:
read-only data records, the Levenberg-Marquardt solve, and the residual and noise summary
each fit reports per sensor."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

if TYPE_CHECKING:
    from matatee_core.calibration.capsule import CapsuleData
    from matatee_core.calibration.fit import SweepData
    from matatee_core.calibration.model import CalibParams

__all__ = ['LMOutcome', 'freeze_arrays', 'solve_lm', 'noise_per_sensor', 'fit_summary']


class LMOutcome(NamedTuple):
    x: np.ndarray
    nfev: int
    success: bool
    message: str


def freeze_arrays(record: object, arrays: Iterable[tuple[str, np.ndarray]]) -> None:
    """Set the fields of a frozen dataclass `record` to read-only copies of `arrays`
    ((name, array) pairs), so that a checked record cannot change after its checks."""
    for name, a in arrays:
        a = a.copy()
        a.setflags(write=False)
        object.__setattr__(record, name, a)


def solve_lm(
    fun: Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]],
    jac: Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]],
    x0: npt.NDArray[np.float64],
    x_scale: npt.NDArray[np.float64],
    max_nfev: int,
    nothing: str = 'nothing to fit',
) -> LMOutcome:
    """Levenberg-Marquardt (scipy's MINPACK) from x0 to the tightest tolerances, with x_scale
    the parameters' a-priori tolerances and max_nfev evaluations per parameter and one; no
    parameters: x0 unchanged, reported as `nothing`."""
    if not len(x0):
        return LMOutcome(x0, 0, True, nothing)
    sol = least_squares(
        fun,
        x0,
        jac=jac,
        method='lm',
        x_scale=x_scale,
        xtol=1e-14,
        ftol=1e-14,
        gtol=1e-14,
        max_nfev=max_nfev * (len(x0) + 1),
    )
    return LMOutcome(sol.x, int(sol.nfev), bool(sol.success), str(sol.message))


def noise_per_sensor(
    sigma: npt.NDArray[np.float64], mask: npt.NDArray[np.bool_]
) -> npt.NDArray[np.float64]:
    """RMS standard error (N,) T of each sensor's used means (what a perfect model leaves);
    NaN for a sensor with none. sigma, mask (K, N)."""
    return np.array(
        [
            math.sqrt(float(np.mean(sigma[mask[:, i], i] ** 2))) if mask[:, i].any() else np.nan
            for i in range(mask.shape[1])
        ]
    )


def fit_summary(
    data: SweepData | CapsuleData,
    rms: Callable[[Any, Any], npt.NDArray[np.float64]],
    start: CalibParams | npt.NDArray[np.float64],
    fitted: CalibParams | npt.NDArray[np.float64],
    chi2: float,
    dof: int,
    lm: LMOutcome,
) -> dict[str, Any]:
    """The fields a SweepFit and a CapsuleFit share: residual RMS per sensor (rms(data, p))
    with the start and the fitted parameters, the noise, chi2, dof, the poses, the LM outcome
    and the data's source."""
    return dict(
        residual_before=rms(data, start),
        residual_after=rms(data, fitted),
        noise=noise_per_sensor(data.sigma, data.mask),
        chi2=chi2,
        dof=dof,
        n_poses=data.n_poses,
        nfev=lm.nfev,
        success=lm.success,
        message=lm.message,
        source=data.source,
    )
