"""The built-in trackers behind loc_tracker's interface: thin adapters around
loc_filter_team.TeamFilter ('team'), loc_ekf_paper.PaperEKF ('paper', eqs. 14-22) and
loc_least_squares.LeastSquaresTracker ('ls', Sec. V-B). The math is the filters'; here is only
what differs between them in the pipeline (loc_pipeline): how each starts from the global LS
fix, which arguments its update takes, its noise model for the residual checks and its default
NIS limit (docs/validity.md). Registered in loc_tracker.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from matatee_core.localization.ekf_paper import EKFUpdate, PaperEKF
from matatee_core.localization.filter_team import TeamFilter
from matatee_core.localization.least_squares import LeastSquaresTracker, LSResult
from matatee_core.localization.tracker import TrackerContext

__all__ = ['TeamTracker', 'PaperTracker', 'LSTracker']


class _Wrapped:
    """Shared by the adapters: `filter` is the wrapped filter, with initialized and covariance.
    update and noise_variance (loc_tracker.Tracker) are written once here; an adapter says how
    its filter updates in _update and, unless its noise is the constant _noise_std, its noise
    model in _noise_variance."""

    weighted_residual = False
    # (capsule, actuator) moment scales of the field model: the filter's estimates, or 1.
    field_scales = (1.0, 1.0)

    @property
    def initialized(self) -> bool:
        return self.filter.initialized

    @property
    def covariance(self) -> npt.NDArray[np.float64] | None:
        return self.filter.covariance

    def ls_sigma(
        self, z: npt.NDArray[np.float64], actuator_field: npt.NDArray[np.float64] | None
    ) -> npt.NDArray[np.float64] | None:
        return None

    def update(
        self,
        z: npt.NDArray[np.float64],
        roll: float,
        pitch: float,
        mask: npt.NDArray[np.bool_],
        actuator_field: npt.NDArray[np.float64] | None,
    ) -> EKFUpdate:
        return self._update(z, roll, pitch, mask, actuator_field)

    def noise_variance(
        self,
        B: npt.NDArray[np.float64],
        actuator_field: npt.NDArray[np.float64] | None,
        used: npt.NDArray[np.bool_],
        position: npt.NDArray[np.float64],
    ) -> npt.NDArray[np.float64]:
        return self._noise_variance(B, actuator_field, used, position)

    def _noise_variance(self, B, actuator_field, used, position):
        return np.full(B.shape[0], self._noise_std**2)


class _WrappedEKF(_Wrapped):
    """The EKF adapters: state, roll and pitch are the filter's, and it predicts."""

    @property
    def state(self) -> npt.NDArray[np.float64]:
        return self.filter.x[:4].copy()

    @property
    def roll(self) -> float:
        return self.filter.roll

    @property
    def pitch(self) -> float:
        return self.filter.pitch

    def predict(
        self, dt: float, accel: npt.NDArray[np.float64] | None, gyro: npt.NDArray[np.float64] | None
    ) -> None:
        self.filter.predict(dt, accel, gyro)


class TeamTracker(_WrappedEKF):
    """loc_filter_team.TeamFilter. Its sensor noise defaults to the nominal one, raised to the
    background run's measured std where larger; its min_sensors to HealthConfig's (>= 3)."""

    # The model is the real noise: a consistent update gives ~1, 10 is far in the chi-square tail.
    default_nis_per_dof = 10.0
    weighted_residual = True

    def __init__(self, ctx: TrackerContext, **options: Any) -> None:
        n = len(ctx.sensors)
        noise = np.full(n, ctx.sensor_noise)
        if ctx.background_std is not None:
            bg = ctx.background_std
            noise = np.where(np.isfinite(bg), np.maximum(noise, bg), noise)
        options.setdefault('sensor_noise', noise)
        options.setdefault('min_sensors', max(3, min(ctx.min_sensors, n)))
        self.filter = TeamFilter(ctx.sensors, ctx.moment_magnitude, **options)

    def ls_sigma(
        self, z: npt.NDArray[np.float64], actuator_field: npt.NDArray[np.float64] | None
    ) -> npt.NDArray[np.float64]:
        # The noise model without the capsule terms (unknown before the fix): sensors under
        # the actuator count less.
        return np.sqrt(self.filter.measurement_variance(np.zeros_like(z), actuator_field))

    def initialize(self, fix: LSResult, roll: float, pitch: float) -> npt.NDArray[np.float64]:
        # Started from the LS covariance, slightly widened.
        P0 = fix.covariance + np.diag([1e-8, 1e-8, 1e-8, 1e-4])
        self.filter.initialize(fix.x, roll, pitch, P0=P0)
        return P0

    def _update(self, z, roll, pitch, mask, actuator_field):
        return self.filter.update(z, roll, pitch, mask=mask, actuator_field=actuator_field)

    @property
    def field_scales(self) -> tuple[float, float]:
        return self.filter.capsule_moment_scale, self.filter.actuator_moment_scale

    @property
    def imu_tilt_variance(self) -> float | None:
        """rad^2, the IMU roll/pitch as a measurement (None: taken as exact)."""
        f = self.filter
        return f.imu_tilt_noise**2 if f.estimate_tilt else None

    def _noise_variance(self, B, actuator_field, used, position):
        return self.filter.measurement_variance(B, actuator_field, used, position)


class PaperTracker(_WrappedEKF):
    """loc_ekf_paper.PaperEKF (eqs. 14-22), started from the fix with P0 = Q
    (the paper gives none)."""

    # N = (1e-5 T)^2 I is ~1100x the real noise variance, so consistent updates give 0.001-0.05
    # (fixed_points); 1 = innovations as large as its own assumed 10 uT noise (the former 1000,
    # 316 uT RMS, tested nothing: the filter stayed valid metres off).
    default_nis_per_dof = 1.0

    def __init__(self, ctx: TrackerContext, **options: Any) -> None:
        self.filter = PaperEKF(ctx.sensors, ctx.moment_magnitude, **options)

    @property
    def _noise_std(self):
        return self.filter.sigma

    def initialize(self, fix: LSResult, roll: float, pitch: float) -> npt.NDArray[np.float64]:
        self.filter.initialize(fix.x, roll, pitch)
        return fix.covariance

    def _update(self, z, roll, pitch, mask, actuator_field):
        # The paper's model has no actuator term.
        return self.filter.update(z, roll, pitch, mask=mask)


class LSTracker(_Wrapped):
    """loc_least_squares.LeastSquaresTracker: LM per frame from the last solution, no motion
    model (the paper's LS baseline, Sec. V-B); roll and pitch are the IMU's, kept as given."""

    # No prior, hence no innovation test.
    default_nis_per_dof = math.inf

    def __init__(self, ctx: TrackerContext, **options: Any) -> None:
        self.filter = LeastSquaresTracker(ctx.ls, **options)
        self._noise_std = ctx.sensor_noise
        self.roll = self.pitch = math.nan

    @property
    def state(self) -> npt.NDArray[np.float64] | None:
        return self.filter.x

    def initialize(self, fix: LSResult, roll: float, pitch: float) -> npt.NDArray[np.float64]:
        self.filter.reset(fix.x, fix.covariance)
        self.roll, self.pitch = roll, pitch
        return fix.covariance

    def predict(
        self, dt: float, accel: npt.NDArray[np.float64] | None, gyro: npt.NDArray[np.float64] | None
    ) -> None:
        pass

    def _update(self, z, roll, pitch, mask, actuator_field):
        self.roll, self.pitch = roll, pitch
        if mask.sum() < 2:
            return EKFUpdate(
                False, math.nan, math.nan, 0, 0, mask & False, reason='fewer than 2 usable sensors'
            )
        res = self.filter.update(z, roll, pitch, mask=mask)
        return EKFUpdate(
            res.success,
            math.nan,
            math.nan,
            3 * res.sensors_used,
            res.sensors_used,
            mask.copy(),
            reason=res.reason,
        )
