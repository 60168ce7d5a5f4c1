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

__all__ = [
    'LMOutcome',
    'freeze_arrays',
    'solve_lm',
    'noise_per_sensor',
    'fit_summary',
]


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
    normal_equations: bool = False,
) -> LMOutcome:
    """Levenberg-Marquardt (scipy's MINPACK) from x0 to the tightest tolerances, with x_scale
    the parameters' a-priori tolerances and max_nfev evaluations per parameter and one; no
    parameters: x0 unchanged, reported as `nothing`. normal_equations: LM on the normal
    equations instead (_lm_normal; max_nfev iterations), for hundreds of parameters."""
    if not len(x0):
        return LMOutcome(x0, 0, True, nothing)
    if normal_equations:
        return _lm_normal(fun, jac, np.asarray(x0, float), np.asarray(x_scale, float), max_nfev)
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


def _lm_normal(fun, jac, x0, sc, max_iter, xtol=1e-10, ftol=1e-14):
    """Levenberg-Marquardt on the normal equations, for problems with hundreds of parameters
    (the sweep with its per-dwell pose errors) where MINPACK's unblocked QR of the Jacobian
    dominates: per iteration one Jacobian, J^T J by BLAS and a Cholesky solve of
    (J^T J + mu diag(J^T J)) dx = -J^T r in the parameters scaled by sc (their a-priori
    tolerances; Marquardt's scaling, mu halved on success, x4 on failure; Madsen, Nielsen &
    Tingleff, "Methods for non-linear least squares problems", 2004, Sec. 3.2). Stops when
    the scaled step is below xtol (1 + |x|), the relative decrease of |r|^2 below ftol, or after
    max_iter iterations. The normal equations square the condition number: with the
    parameters scaled to their tolerances it stays far from double precision's limit here."""
    from scipy.linalg import cho_factor, cho_solve

    x = x0.copy()
    r = fun(x)
    cost, nfev = float(r @ r), 1
    J = jac(x) * sc
    mu, message, success = 1e-4, f'{max_iter} iterations reached', False
    for _ in range(int(max_iter)):
        H, g = J.T @ J, J.T @ r
        d = np.maximum(np.diag(H), 1e-300)
        while True:
            try:
                step = -cho_solve(cho_factor(H + mu * np.diag(d)), g)
            except np.linalg.LinAlgError:
                mu *= 4.0
                continue
            x_new = x + step * sc
            r_new = fun(x_new)
            nfev += 1
            c_new = float(r_new @ r_new)
            if c_new <= cost or mu > 1e12:
                break
            mu *= 4.0
        if c_new > cost:
            message = 'no decrease of the residual'
            success = True
            break
        small = np.abs(step).max() <= xtol * (1.0 + np.abs(x / sc).max())
        flat = cost - c_new <= ftol * cost
        x, r, cost = x_new, r_new, c_new
        mu = max(mu * 0.5, 1e-12)
        if small or flat:
            message, success = 'step below xtol' if small else 'decrease below ftol', True
            break
        J = jac(x) * sc
    return LMOutcome(x, nfev, success, message)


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
