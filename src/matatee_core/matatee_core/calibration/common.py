"""Steps the sweep fit (calibration/fit.py) and the capsule fit (calibration/capsule.py) share:
read-only data records, the Levenberg-Marquardt solve, and the residual and noise summary
each fit reports per sensor."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.optimize import least_squares

__all__ = ['LMOutcome', 'freeze_arrays', 'solve_lm', 'noise_per_sensor', 'fit_summary']


class LMOutcome(NamedTuple):
    x: np.ndarray
    nfev: int
    success: bool
    message: str


def freeze_arrays(record, arrays):
    """Set the fields of a frozen dataclass `record` to read-only copies of `arrays`
    ((name, array) pairs), so that a checked record cannot change after its checks."""
    for name, a in arrays:
        a = a.copy()
        a.setflags(write=False)
        object.__setattr__(record, name, a)


def solve_lm(fun, jac, x0, x_scale, max_nfev, nothing='nothing to fit'):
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


def noise_per_sensor(sigma, mask):
    """RMS standard error (N,) T of each sensor's used means (what a perfect model leaves);
    NaN for a sensor with none. sigma, mask (K, N)."""
    return np.array(
        [
            math.sqrt(float(np.mean(sigma[mask[:, i], i] ** 2))) if mask[:, i].any() else np.nan
            for i in range(mask.shape[1])
        ]
    )


def fit_summary(data, rms, start, fitted, chi2, dof, lm):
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
