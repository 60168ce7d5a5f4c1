"""Calibration of the magnetometer array against the actuator's known field
(a team addition; the paper subtracts only a background).

Each sensor i is modelled as affine in the field (the standard "soft-iron /
scale / misalignment + hard-iron" magnetometer model; e.g. Renaudin,
Afzal & Lachapelle, "Complete triaxis magnetometer calibration in the
magnetic domain", J. Sensors 2010):

    reading_i = A_i B_i + c_i,

A_i (3 x 3) combining per-axis gain and misalignment, c_i the offset plus the
constant environmental field seen through A_i (= the background of
loc_background). With the capsule absent and the actuator moved through
poses whose field at the sensors is computed by the estimator's model
(Derby-Olbert, loc_separation.actuator_field), A_i and c_i follow by linear
least squares per sensor, [b_model, 1] theta = reading. Then
A_i^-1 (reading - c_i) is the magnets' field, free of the gain and
misalignment errors that otherwise turn a 1-5 mT actuator field into
10-50 uT of model error (as large as the capsule's field at 150-200 mm).
A current background can replace c_i at use time (the Earth's field seen by
the sensors drifts; A_i does not).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

__all__ = ['ArrayCalibration', 'fit_array_calibration']


@dataclass
class ArrayCalibration:
    """gain (N, 3, 3) A_i; offset (N, 3) c_i (T); residual_rms (N,) T of the
    fit; samples (N,) used; valid (N,) bool: fitted with enough, well
    spread samples (invalid sensors keep A = I, c = their mean reading)."""

    gain: np.ndarray
    offset: np.ndarray
    residual_rms: np.ndarray
    samples: np.ndarray
    valid: np.ndarray

    @property
    def n_sensors(self) -> int:
        return int(self.gain.shape[0])

    def correct(
        self, measured: npt.ArrayLike, background: npt.ArrayLike | None = None
    ) -> npt.NDArray[np.float64]:
        """A_i^-1 (reading_i - c_i) (N, 3) T: the magnets' field at each
        sensor. background (N, 3): a current raw background to use as c_i."""
        m = np.asarray(measured, dtype=float)
        n = self.n_sensors
        if m.shape != (n, 3):
            raise ValueError(f'measured must have shape ({n}, 3), got {m.shape}')
        c = self.offset
        if background is not None:
            c = np.asarray(background, dtype=float)
            if c.shape != (n, 3):
                raise ValueError(f'background must have shape ({n}, 3), got {c.shape}')
        return np.einsum('nij,nj->ni', self._inverse, m - c)

    @property
    def _inverse(self):
        inv = getattr(self, '_inv_cache', None)
        if inv is None:
            inv = np.linalg.inv(self.gain)
            self._inv_cache = inv
        return inv

    def save(self, path: str | os.PathLike[str]) -> None:
        path = Path(path)
        if path.suffix != '.npz':
            raise ValueError(f'path must end in .npz, got {str(path)!r}')
        np.savez(
            path,
            gain=self.gain,
            offset=self.offset,
            residual_rms=self.residual_rms,
            samples=self.samples,
            valid=self.valid,
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str], n_sensors: int | None = None) -> ArrayCalibration:
        with np.load(path) as d:
            cal = cls(
                gain=d['gain'].astype(float),
                offset=d['offset'].astype(float),
                residual_rms=d['residual_rms'].astype(float),
                samples=d['samples'].astype(np.int64),
                valid=d['valid'].astype(bool),
            )
        n = cal.n_sensors
        if cal.gain.shape != (n, 3, 3) or cal.offset.shape != (n, 3):
            raise ValueError(f'{path}: inconsistent calibration arrays')
        if n_sensors is not None and int(n_sensors) != n:
            raise ValueError(f'{path}: calibration has {n} sensors, expected n_sensors={n_sensors}')
        return cal


def fit_array_calibration(
    measured: npt.ArrayLike,
    model_field: npt.ArrayLike,
    status: npt.ArrayLike | None = None,
    min_samples: int = 30,
    max_condition: float = 1e4,
) -> ArrayCalibration:
    """Fit A_i, c_i from K samples without the capsule.

    measured (K, N, 3) raw readings (T); model_field (K, N, 3) the
    actuator's model field at the sensors for each sample; status (K, N)
    ints, 0 = OK (flagged samples, e.g. saturated, are skipped; None = all
    OK). A sensor needs min_samples good samples whose model fields span all
    three directions (condition number of their centred second moment <=
    max_condition); otherwise it is returned invalid with A = I.
    """
    M = np.asarray(measured, dtype=float)
    F = np.asarray(model_field, dtype=float)
    if M.ndim != 3 or M.shape[2] != 3 or F.shape != M.shape:
        raise ValueError(
            f'measured and model_field must both have shape (K, N, 3), got {M.shape} and {F.shape}'
        )
    K, N, _ = M.shape
    ok = np.isfinite(M).all(axis=2) & np.isfinite(F).all(axis=2)
    if status is not None:
        st = np.asarray(status)
        if st.shape != (K, N):
            raise ValueError(f'status must have shape ({K}, {N}), got {st.shape}')
        ok &= st == 0
    gain = np.tile(np.eye(3), (N, 1, 1))
    offset = np.full((N, 3), np.nan)
    rms = np.full(N, np.nan)
    valid = np.zeros(N, dtype=bool)
    counts = ok.sum(axis=0)
    for i in range(N):
        k = ok[:, i]
        if counts[i] > 0:
            offset[i] = M[k, i].mean(axis=0)
        if counts[i] < max(min_samples, 5):
            continue
        X = F[k, i]
        Xc = X - X.mean(axis=0)
        ev = np.linalg.eigvalsh(Xc.T @ Xc)
        if ev[0] <= 0 or ev[-1] / ev[0] > max_condition:
            continue
        D = np.c_[X, np.ones(X.shape[0])]
        theta, *_ = np.linalg.lstsq(D, M[k, i], rcond=None)
        gain[i] = theta[:3].T
        offset[i] = theta[3]
        rms[i] = float(math.sqrt(np.mean((D @ theta - M[k, i]) ** 2)))
        valid[i] = True
    return ArrayCalibration(gain=gain, offset=offset, residual_rms=rms, samples=counts, valid=valid)
