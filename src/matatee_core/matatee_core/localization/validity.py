"""What makes a localization estimate valid: the one definition (docs/validity.md).

An estimate is valid when the pipeline is TRACKING and every rule below passes for this
update, and no failure is still being recovered from (`recovery_time`). Each rule is a small
function returning '' when it passes, else why not in words (what /probe/state's
status_message and /diagnostics carry):

- sensors_rule: at least min_sensors sensors went into the update;
- update_rule: the filter accepted the update (not gated, innovation covariance usable);
- workspace_rule: the position lies inside the probe workspace (rig.yaml probe_workspace),
  no margin;
- covariance_rule: the covariance is finite, symmetric and positive definite, and its
  position block's largest standard deviation is at most max_position_std;
- residual_rule: |z - h(x)| / |z| <= max_relative_residual (the dipole explains the field);
- nis_rule: NIS / dof <= max_nis_per_dof (the innovation is consistent with the filter's
  own uncertainty);
- protection_rule: the protection level (localization/integrity.py: the 99 % bound of the
  position error) is at most max_protection_level.

`HealthConfig` holds every threshold; `ValidityRules` applies them to one update's
`UpdateFacts`; `reported_status` is the status a consumer sees. ROS-free and pure: the
pipeline (loc_pipeline) gathers the facts, this module judges them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from matatee_core.localization.integrity import largest_position_variance
from matatee_core.param_spec import param
from matatee_core.validate import config_fields, nonneg, positive

__all__ = [
    'HealthConfig',
    'UpdateFacts',
    'ValidityRules',
    'sensors_rule',
    'update_rule',
    'workspace_rule',
    'covariance_rule',
    'residual_rule',
    'nis_rule',
    'protection_rule',
    'UNCALIBRATED_SYSTEMATIC',
    'is_valid',
    'reported_status',
    'time_went_back',
]


#: HealthConfig's systematic-error terms for a rig without calibration (docs/validity.md
#: #protection-level): 2 % sensor gain and axis errors, 2 % actuator field, 1.5 deg of IMU
#: bias and magnet-axis tilt together. The defaults are a calibrated rig's.
UNCALIBRATED_SYSTEMATIC = {
    'systematic_field_error': 0.02,
    'systematic_actuator_error': 0.02,
    'systematic_tilt_error': 0.026,
}


@dataclass(frozen=True)
class HealthConfig:
    """Thresholds of the validity rules and of the status machine (docs/validity.md).

    lost_timeout (s): how long the estimate may stay not valid (failing, or recovering from
        a failure) while TRACKING before LOST.
    recovery_time (s): after a failure, how long every update must pass before the estimate
        is valid again (and the failure run that counts toward LOST ends).
    max_nis_per_dof: NIS / dof limit (None or 0 = the tracker's default_nis_per_dof, loc_tracker).
    max_relative_residual: |z - h(x)| / |z| limit after the update.
    max_position_std (m): limit on the largest position standard deviation of the
        covariance (sqrt of the largest eigenvalue of its 3 x 3 position block).
    min_sensors: fewer sensors in an update is a failure.
    imu_timeout, actuator_timeout (s): older inputs mark the state DEGRADED (still valid
        when every rule passes: the rules measure what the stale input does to the fit).
    reinit_interval (s): minimum time between global LS attempts while not tracking.
    time_jump_tolerance (s): an input stamp more than this before its stream's previous one
        means time went backwards (the pipeline restarts on the new timeline); less is an
        out-of-order sample, refused.
    max_protection_level (m): limit on the protection level (None or 0 = no limit);
    protection_tau (s): time constant of its variance factor; protection_floor (m): a bias
        added to it that the covariance cannot show.
    """

    lost_timeout: float = param(
        0.3,
        's',
        'an estimate may stay not valid (failing or recovering) this long before LOST',
        lo=0.0,
        hi=10.0,
    )
    recovery_time: float = param(
        0.1,
        's',
        'of passing updates after a failure before the estimate is valid again',
        lo=0.0,
        hi=10.0,
    )
    max_nis_per_dof: float = param(
        None,
        '',
        "NIS / dof above this is a failed update; 0 = the filter's "
        'default (team 10, paper 1: loc_tracker default_nis_per_dof)',
        lo=0.0,
        hi=1e6,
        zero_is=None,
    )
    max_relative_residual: float = param(
        0.7, '', '|z - h(x)| / |z| above this is a failed update', lo=1e-3, hi=10.0
    )
    max_position_std: float = param(
        0.02, 'm', 'a covariance with a larger position std is not valid', lo=1e-5, hi=10.0
    )
    min_sensors: int = param(
        8, '', 'fewer usable sensors than this is a failed update', lo=3, hi=1000
    )
    imu_timeout: float = param(
        0.1, 's', 'an older IMU sample marks the state DEGRADED', lo=0.0, hi=10.0
    )
    actuator_timeout: float = param(
        0.2, 's', 'an older actuator pose marks the state DEGRADED', lo=0.0, hi=10.0
    )
    reinit_interval: float = param(
        0.1, 's', 'between global LS attempts while not tracking', lo=0.0, hi=10.0
    )
    time_jump_tolerance: float = param(
        0.1,
        's',
        'an input stamp or the clock jumping back more than this '
        'restarts localization on the new timeline (less: the sample is '
        'refused)',
        lo=0.0,
        hi=3600.0,
    )

    # None: the team filter's covariance is conservative (protection levels of ~8 mm where the
    # error is 0.3 mm, test_eval_run's bag), so a limit would refuse good estimates; the
    # benches measure the level's coverage first (docs/validity.md#protection-level).
    max_protection_level: float = param(
        None,
        'm',
        'a protection level (99 % bound of the position error) above this is not valid; '
        '0 = no limit',
        lo=0.0,
        hi=10.0,
        zero_is=None,
    )
    protection_tau: float = param(
        1.0,
        's',
        'time constant of the variance factor E[NIS/dof] that scales the protection level',
        lo=1e-3,
        hi=3600.0,
    )
    protection_floor: float = param(
        0.0,
        'm',
        'added to the protection level: a position bias the covariance cannot show',
        lo=0.0,
        hi=1.0,
    )
    # The relative field error at a sensor that stays from sample to sample (gain, axis and
    # placement errors after the calibration in use, a steel part's distortion): its effect on
    # the estimate is added to the covariance and the protection level
    # (integrity.systematic_covariance; docs/validity.md#protection-level). The defaults are a
    # calibrated rig's (1 %, 0.5 % and 0.3 deg); an uncalibrated one needs 0.02, 0.02 and
    # 1.5 deg (docs/validity.md#protection-level).
    systematic_field_error: float = param(
        0.01,
        '',
        'relative field error at a sensor that does not average out over time; its effect '
        'on the position is added to the covariance and the protection level (0 = none)',
        lo=0.0,
        hi=1.0,
    )
    systematic_actuator_error: float = param(
        0.005,
        '',
        'relative error of the subtracted actuator field at a sensor that does not average '
        'out over time (its pose and moment errors); added like systematic_field_error',
        lo=0.0,
        hi=1.0,
    )
    systematic_tilt_error: float = param(
        0.005,
        'rad',
        'std of a roll/pitch error that does not average out (the IMU bias, the magnet axis '
        'in the probe); its effect on the position and yaw is added like '
        'systematic_field_error',
        lo=0.0,
        hi=0.5,
    )

    def __post_init__(self) -> None:
        times = (
            'lost_timeout',
            'recovery_time',
            'imu_timeout',
            'actuator_timeout',
            'reinit_interval',
            'time_jump_tolerance',
        )
        config_fields(self, nonneg, times, prefix='HealthConfig.')
        limits = ('max_relative_residual', 'max_position_std', 'protection_tau')
        config_fields(self, positive, limits, prefix='HealthConfig.')
        config_fields(
            self,
            nonneg,
            (
                'protection_floor',
                'systematic_field_error',
                'systematic_actuator_error',
                'systematic_tilt_error',
            ),
            prefix='HealthConfig.',
        )
        if self.max_protection_level:
            positive(self.max_protection_level, 'HealthConfig.max_protection_level')
        elif self.max_protection_level is not None:
            nonneg(self.max_protection_level, 'HealthConfig.max_protection_level')
        if self.max_nis_per_dof:
            positive(self.max_nis_per_dof, 'HealthConfig.max_nis_per_dof', allow_inf=True)
        elif self.max_nis_per_dof is not None:
            nonneg(self.max_nis_per_dof, 'HealthConfig.max_nis_per_dof')
        if int(self.min_sensors) < 3:
            raise ValueError(f'HealthConfig.min_sensors must be >= 3, got {self.min_sensors!r}')


@dataclass(frozen=True)
class UpdateFacts:
    """What one update (a filter step or a global LS fix) produced, for the rules.

    position (3,) m in {W}; covariance (4, 4) of [x y z yaw] (m^2, rad^2); sensors_used;
    accepted / rejection: the filter's verdict and its reason; nis, dof: normalized
    innovation squared (NaN when the filter has none) and its degrees of freedom;
    relative_residual: |z - h(x)| / |z| after the update (NaN when not computable);
    protection_level (m): the 99 % bound of the position error (integrity.py; NaN: none).
    """

    position: np.ndarray
    covariance: np.ndarray
    sensors_used: int
    accepted: bool = True
    rejection: str = ''
    nis: float = math.nan
    dof: int = 0
    relative_residual: float = math.nan
    protection_level: float = math.nan


def sensors_rule(sensors_used: int, min_sensors: int) -> str:
    if sensors_used < min_sensors:
        return f'{sensors_used} usable sensors < min_sensors {min_sensors}'
    return ''


def update_rule(accepted: bool, rejection: str = '') -> str:
    if not accepted:
        return 'update rejected' + (f': {rejection}' if rejection else '')
    return ''


def workspace_rule(position: npt.ArrayLike, lo: npt.ArrayLike, hi: npt.ArrayLike) -> str:
    """The position (m, {W}) must lie in the box [lo, hi] (m) on every axis."""
    p = np.asarray(position, dtype=float)
    if not np.isfinite(p).all():
        return 'position not finite'
    below, above = p < np.asarray(lo, float), p > np.asarray(hi, float)
    if below.any() or above.any():
        axes = ', '.join(f'{"xyz"[i]} = {1e3 * p[i]:.0f} mm' for i in np.flatnonzero(below | above))
        return f'outside the probe workspace ({axes})'
    return ''


def covariance_rule(covariance: npt.ArrayLike, max_position_std: float) -> str:
    """Finite, symmetric, positive definite (Cholesky of the correlation matrix, so the
    test does not depend on m vs rad scales), position std at most max_position_std (m).
    The yaw variance is not bounded: yaw is unobservable when the magnet axis is vertical."""
    P = np.asarray(covariance, dtype=float)
    if P.shape != (4, 4) or not np.isfinite(P).all():
        return 'covariance not finite'
    d = np.diag(P)
    if not np.all(d > 0) or not np.allclose(P, P.T, rtol=1e-6, atol=0.0):
        return 'covariance not positive definite'
    s = np.sqrt(d)
    try:
        np.linalg.cholesky(P / np.outer(s, s))
    except np.linalg.LinAlgError:
        return 'covariance not positive definite'
    std = math.sqrt(max(largest_position_variance(P), 0.0))
    if std > max_position_std:
        return f'position std {1e3 * std:.3g} mm > max_position_std {1e3 * max_position_std:.3g} mm'
    return ''


def residual_rule(relative_residual: float, max_relative_residual: float) -> str:
    if not math.isfinite(relative_residual):
        return 'relative residual not finite'
    if relative_residual > max_relative_residual:
        return f'relative residual {relative_residual:.3g} > {max_relative_residual:.3g}'
    return ''


def nis_rule(nis: float, dof: int, max_nis_per_dof: float) -> str:
    if not math.isfinite(max_nis_per_dof):
        return ''
    if not math.isfinite(nis) or dof <= 0:
        return 'NIS not finite'
    if nis / dof > max_nis_per_dof:
        return f'NIS/dof {nis / dof:.3g} > {max_nis_per_dof:.3g}'
    return ''


def protection_rule(protection_level: float, max_protection_level: float | None) -> str:
    """The protection level (m) must be finite and at most max_protection_level (m; None:
    no limit)."""
    if max_protection_level is None:
        return ''
    if not math.isfinite(protection_level):
        return 'protection level not finite'
    if protection_level > max_protection_level:
        return (
            f'protection level {1e3 * protection_level:.3g} mm > max_protection_level '
            f'{1e3 * max_protection_level:.3g} mm'
        )
    return ''


class ValidityRules:
    """The rules with their thresholds: config (HealthConfig), the probe workspace
    lo/hi (m, {W}) and the NIS / dof limit when config has none (the tracker's
    default_nis_per_dof, each relative to its own noise model)."""

    def __init__(
        self,
        config: HealthConfig,
        workspace_lo: npt.ArrayLike,
        workspace_hi: npt.ArrayLike,
        default_nis_per_dof: float,
    ) -> None:
        self.config = config
        self.workspace_lo = np.asarray(workspace_lo, dtype=float)
        self.workspace_hi = np.asarray(workspace_hi, dtype=float)
        self.max_nis_per_dof = config.max_nis_per_dof or float(default_nis_per_dof)

    def failures(self, facts: UpdateFacts) -> tuple[str, ...]:
        """The failed rules' reasons, in the order of the module docstring; () = passes."""
        c = self.config
        found = (
            sensors_rule(facts.sensors_used, c.min_sensors),
            update_rule(facts.accepted, facts.rejection),
            workspace_rule(facts.position, self.workspace_lo, self.workspace_hi),
            covariance_rule(facts.covariance, c.max_position_std),
            residual_rule(facts.relative_residual, c.max_relative_residual),
            nis_rule(facts.nis, facts.dof, self.max_nis_per_dof),
            protection_rule(facts.protection_level, c.max_protection_level or None),
        )
        return tuple(r for r in found if r)


def is_valid(status: str, failures: Sequence[str], recovering: bool) -> bool:
    """Valid: TRACKING, no rule failed on this update, no failure still being recovered from."""
    return status == 'TRACKING' and not failures and not recovering


def reported_status(status: str, valid: bool, degraded: bool) -> str:
    """The status a consumer sees (ProbeState.STATUS_*): TRACKING only when valid and no
    input is stale; a TRACKING estimate that is not valid or has a stale input is DEGRADED."""
    if status == 'TRACKING' and (not valid or degraded):
        return 'DEGRADED'
    return status


def time_went_back(t: float, previous: float | None, tolerance: float) -> bool:
    """Whether stamp t (s) is more than tolerance (s) before the previous stamp of its stream
    (None: none yet): time went backwards (a restarted /clock, a replayed bag, another
    publisher), and the filter must start again on the new timeline."""
    return previous is not None and t < previous - tolerance
