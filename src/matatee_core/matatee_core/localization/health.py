"""Localization health: the status machine of the localization pipeline (loc_pipeline).

`HealthMonitor` is the status machine

    INITIALIZING --(global LS succeeds)--> TRACKING --(not valid for lost_timeout)--> LOST
    LOST --(global LS succeeds)--> TRACKING

Every update while TRACKING, the global LS fix that starts it included, is judged by the
validity rules of loc_validity (docs/validity.md: usable sensors, accepted update, inside
the probe workspace, covariance, relative residual, NIS); an estimate is valid only when
they all pass and no earlier failure is still being recovered from. DEGRADED (what
/probe/state reports for a TRACKING estimate that is not valid, or whose IMU or actuator
pose is stale) is `LocalizationEstimate.reported_status` (loc_pipeline).
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum

from matatee_core.localization.validity import HealthConfig

__all__ = ['Status', 'HealthConfig', 'HealthMonitor']


class Status(str, Enum):
    INITIALIZING = 'INITIALIZING'
    TRACKING = 'TRACKING'
    LOST = 'LOST'


class HealthMonitor:
    """Status machine; see the module docstring and docs/validity.md. Times in seconds.

    While TRACKING, each update brings the reasons its validity rules failed (() = all
    passed). A failure starts a run (bad_since) that only ends after recovery_time of
    passing updates (so a few good updates between failures do not restart the clock);
    while the run lasts the estimate is not valid ('recovering'), and once it has lasted
    lost_timeout the status is LOST."""

    def __init__(self, config: HealthConfig | None = None) -> None:
        self.config = HealthConfig() if config is None else config
        self.reset()

    def reset(self) -> None:
        self.status = Status.INITIALIZING
        self.bad_since = None  # s, first failure of the current run; None = none
        self.good_since = None  # s, first passing update since the run's last failure
        self.last_failure = ''
        self.last_reinit_attempt = None
        self.reason = ''

    @property
    def recovering(self) -> bool:
        """Whether a failure run is still open (the estimate is not valid)."""
        return self.bad_since is not None

    def on_update(self, t: float, failures: Sequence[str]) -> Status:
        """Record a tracking update at time t with its failed rules; returns the status."""
        if self.status != Status.TRACKING:
            return self.status
        cfg = self.config
        if failures:
            if self.bad_since is None:
                self.bad_since = t
            self.good_since = None
            self.last_failure = '; '.join(failures)
            self.reason = self.last_failure
        elif self.bad_since is not None:
            if self.good_since is None:
                self.good_since = t
            if t - self.good_since >= cfg.recovery_time:
                self.bad_since = self.good_since = None
                self.last_failure = self.reason = ''
            else:
                self.reason = (
                    f'recovering from "{self.last_failure}" ({t - self.good_since:.3f} of '
                    f'{cfg.recovery_time:.3g} s passing)'
                )
        else:
            self.reason = ''
        if self.bad_since is not None and t - self.bad_since >= cfg.lost_timeout:
            self.status = Status.LOST
            self.reason = f'LOST: not valid for {t - self.bad_since:.3f} s ({self.last_failure})'
        return self.status

    def reinit_due(self, t: float) -> bool:
        return (
            self.last_reinit_attempt is None
            or t - self.last_reinit_attempt >= self.config.reinit_interval
        )

    def on_reinit(self, t: float, success: bool, reason: str = '') -> Status:
        self.last_reinit_attempt = t
        if success:
            self.status = Status.TRACKING
            self.bad_since = self.good_since = None
            self.last_failure = self.reason = ''
        else:
            self.reason = reason
        return self.status
