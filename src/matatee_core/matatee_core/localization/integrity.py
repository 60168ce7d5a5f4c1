"""Protection level: a radius around the estimated position that the position error stays
within 99 % of the time (docs/validity.md#protection-level).

For a Gaussian error e with covariance P (3 x 3, m^2), e' P^-1 e >= |e|^2 / lambda_max(P), so

    P(|e| <= k sqrt(lambda_max)) >= P(chi2_3 <= k^2) = 0.99  for  k = sqrt(chi2_3,0.99) = 3.368,

a bound that holds whatever the shape of P (the ellipsoid's longest axis as a sphere's
radius). P is what the filter believes; on a world its model does not describe (a sensor's
placement error, a steel frame's distortion) the innovations are larger than P predicts. The
a posteriori variance factor s = E[NIS / dof] measures that (s = 1 when the model holds; the
same estimate of the unit variance as in least-squares adjustment, e.g. Teunissen, Adjustment
Theory, 2003, ch. 4) and scales P: PL = k sqrt(s lambda_max(P)) + floor, with s an
exponentially weighted mean over the last `tau` seconds of updates, never below 1.
`floor` (m) is a bias the covariance cannot show (e.g. a calibration's residual position
error); the benchmarks measure the share of samples whose error exceeds the level.

Systematic errors. A filter's noise model is white: an error that does not change from one
sample to the next (a sensor's gain or axis error, its placement, a steel part's distortion)
does not average out as the filter assumes, so its covariance shrinks below the error that
error leaves. Treated as a consider parameter (Schmidt; e.g. Tapley, Schutz & Born,
"Statistical Orbit Determination", 2004, Sec. 6.2): a bias beta_i at sensor i, zero-mean with
covariance c_i I_3 and independent between sensors, moves the weighted least-squares estimate
by A beta with A = Y^-1 H' W (Y = H' W H, W = diag(1 / sigma_i^2)), so it adds

    P_sys = Y^-1 (sum_i c_i / sigma_i^4 J_i' J_i) Y^-1,    c_i = (k_sys |b_c,i|)^2,

with k_sys the relative field error that stays (systematic_covariance). A tracking filter at
a slowly moving probe converges to that estimate, so its bias is the same. PL then bounds
s P + P_sys.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from matatee_core.validate import nonneg, positive, positive_array

__all__ = [
    'K99_3D',
    'VarianceFactor',
    'coverage',
    'largest_position_variance',
    'protection_level',
    'systematic_covariance',
]

# sqrt of the 0.99 quantile of chi-square with 3 degrees of freedom (11.3449; scipy.stats.chi2).
K99_3D = math.sqrt(11.344866730144373)
# One NIS/dof above this is clipped: a single gated outlier must not set the level for tau.
_MAX_RATIO = 1e3


class VarianceFactor:
    """s = E[NIS / dof], exponentially weighted with time constant tau (s); 1 (the model's
    own claim) until the first update after a reset, which sets it alone."""

    def __init__(self, tau: float) -> None:
        self.tau = positive(tau, 'tau')
        self.reset()

    def reset(self) -> None:
        self.value = 1.0
        self._t = None

    def update(self, t: float, nis: float, dof: int) -> float:
        """Take one update's NIS and dof at time t (s); returns s. Non-finite or dof <= 0:
        ignored (a fix without a NIS says nothing about the model)."""
        if math.isfinite(nis) and dof > 0 and math.isfinite(t):
            ratio = min(max(nis / dof, 0.0), _MAX_RATIO)
            if self._t is None:  # the first update after a reset speaks for itself
                self.value = ratio
            else:
                alpha = 1.0 - math.exp(-max(t - self._t, 0.0) / self.tau)
                self.value += alpha * (ratio - self.value)
            self._t = t
        return self.value


def largest_position_variance(covariance: npt.ArrayLike) -> float:
    """lambda_max of the 3 x 3 position block (m^2) of a (4, 4) [x y z yaw] or (3, 3)
    covariance: the squared longest axis of its error ellipsoid."""
    P = np.asarray(covariance, dtype=float)[:3, :3]
    return float(np.linalg.eigvalsh(0.5 * (P + P.T)).max())


def coverage(errors: npt.ArrayLike, levels: npt.ArrayLike) -> tuple[float, float]:
    """(share of the position errors (m) above their protection levels (m), median level (m))
    over paired samples; (NaN, NaN) for none. The target share is 1 %."""
    e, pl = np.asarray(errors, dtype=float), np.asarray(levels, dtype=float)
    if e.size == 0:
        return math.nan, math.nan
    return float(np.mean(e > pl)), float(np.median(pl))


def protection_level(
    covariance: npt.ArrayLike,
    variance_factor: float = 1.0,
    floor: float = 0.0,
    k: float = K99_3D,
    systematic: npt.ArrayLike | None = None,
) -> float:
    """k sqrt(lambda_max(max(s, 1) P_pos + P_sys)) + floor (m): the 99 % position error bound
    of an estimate whose covariance (4, 4) of [x y z yaw] (or (3, 3) of the position; m^2) is
    P, whose variance factor is s and whose systematic part (systematic_covariance; None = 0)
    is P_sys. NaN when P is not finite."""
    P = np.asarray(covariance, dtype=float)[:3, :3]
    if not np.isfinite(P).all():
        return math.nan
    P = max(float(variance_factor), 1.0) * P
    if systematic is not None:
        P = P + np.asarray(systematic, dtype=float)[:3, :3]
    lam = largest_position_variance(P)
    return k * math.sqrt(max(lam, 0.0)) + nonneg(floor, 'floor')


def systematic_covariance(
    jacobian: npt.ArrayLike,
    variance: npt.ArrayLike,
    bias_variance: npt.ArrayLike,
    parameter_jacobian: npt.ArrayLike | None = None,
    parameter_variance: npt.ArrayLike | None = None,
    prior_information: npt.ArrayLike | None = None,
    prior_bias_variance: npt.ArrayLike | None = None,
) -> npt.NDArray[np.float64]:
    """P_sys (K, K) of the state the Jacobian (M, 3, K) is taken in (module docstring): the
    covariance of the weighted least-squares estimate's error due to per-sensor biases of
    variance bias_variance (M,) T^2 per axis, for the white variances `variance` (M,) T^2 of
    the weights. Two more kinds of bias, each optional:

    * parameters q the estimate takes as known (roll and pitch from the IMU), with
      parameter_jacobian (M, 3, L) = dh/dq and their biases' variance parameter_variance (L,):
      A H_q C_q (A H_q)', A = Y^-1 H' W;
    * a direct measurement of the state (the IMU's roll and pitch as a measurement), whose
      information prior_information (K,) (diagonal; 0 where none) enters Y and whose bias has
      the variance prior_bias_variance (K,): Y^-1 Lambda C_b Lambda Y^-1.

    A direction nothing observes (the yaw of a vertical magnet axis) gets none (pseudo-inverse,
    after scaling the information to unit diagonal)."""
    J = np.asarray(jacobian, dtype=float)
    var = positive_array(variance, J.shape[0], 'variance')
    H = J.reshape(-1, J.shape[2])  # (3M, K): sensor i's rows 3i..3i+2
    HtW = H.T * np.repeat(1.0 / var, 3)  # H' W
    Y = HtW @ H
    lam = None
    if prior_information is not None:
        lam = np.asarray(prior_information, dtype=float)
        Y = Y + np.diag(lam)
    G = (H.T * np.repeat(np.asarray(bias_variance, dtype=float) / var**2, 3)) @ H
    d = np.sqrt(np.clip(np.diag(Y), 1e-300, None))
    w, V = np.linalg.eigh(Y / np.outer(d, d))
    keep = w > 1e-12 * max(w.max(), 1e-300)  # the pseudo-inverse's cut (pinv's rcond)
    Yn_inv = (V[:, keep] / w[keep]) @ V[:, keep].T
    A = Yn_inv / np.outer(d, d)  # Y^-1 with the unobserved directions left out
    P = A @ G @ A
    if parameter_jacobian is not None:
        Hq = np.asarray(parameter_jacobian, dtype=float).reshape(H.shape[0], -1)
        AHq = A @ (HtW @ Hq)  # (K, L): dx / dq
        P = P + (AHq * np.asarray(parameter_variance, dtype=float)) @ AHq.T
    if lam is not None and prior_bias_variance is not None:
        AL = A * lam  # dx / d(bias of the direct measurement)
        P = P + (AL * np.asarray(prior_bias_variance, dtype=float)) @ AL.T
    return 0.5 * (P + P.T)
