"""The whole localization pipeline (paper Algorithm 1 plus the bookkeeping a running system
needs).

`LocalizationPipeline` ties together the background (loc_background), the separation of
the capsule field (loc_separation), the global LS initialization (loc_least_squares), the
chosen tracker (loc_tracker: a registered name such as 'team', 'paper' or 'ls') and the
status machine (loc_health). ROS-free: a node calls on_imu / on_actuator_pose / on_array
with numpy arrays. An input stamped more than time_jump_tolerance before its stream's
previous one restarts it on the new timeline (restart_timeline), as robot_localization
resets on a jump back in time.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from matatee_core.calibration.array_affine import ArrayCalibration
from matatee_core.localization import tracker as loc_tracker
from matatee_core.localization.background import (
    SENSOR_OK,
    BackgroundAccumulator,
    check_array_sample,
)
from matatee_core.localization.health import HealthMonitor, Status
from matatee_core.localization.integrity import (
    VarianceFactor,
    protection_level,
    systematic_covariance,
)
from matatee_core.localization.least_squares import (
    DEFAULT_WORKSPACE_HI,
    DEFAULT_WORKSPACE_LO,
    CapsuleLeastSquares,
)
from matatee_core.localization.separation import ActuatorParams, actuator_field, saturated_mask
from matatee_core.localization.validity import (
    HealthConfig,
    UpdateFacts,
    ValidityRules,
    is_valid,
    reported_status,
    time_went_back,
)
from matatee_core.magnetics.field_dipole import capsule_field_and_jacobian
from matatee_core.rotation import magnet_axis, rpy_to_matrix
from matatee_core.validate import finite, points, vec3

__all__ = ['LocalizationEstimate', 'LocalizationPipeline']


@dataclass(frozen=True)
class LocalizationEstimate:
    """One output of the pipeline (what /probe/state carries).

    t (s); status ('INITIALIZING' | 'TRACKING' | 'LOST'); degraded and
    degraded_reasons (stale IMU / actuator pose); valid: loc_validity.is_valid
    (TRACKING, every rule passed, no failure being recovered from); failures:
    the rules this update failed (docs/validity.md).
    position (3,) m, yaw/roll/pitch rad, R (3, 3) = Rz Ry Rx, magnet_axis =
    R[:, 2], heading = R[:, 0] (NaN before the first fix; the last estimate
    while LOST). covariance (4, 4) of [x y z yaw] (m^2, rad^2).
    residual_rms (T): field residual after the update over the used sensors.
    nis, nis_dof: normalized innovation squared and its degrees of freedom.
    sensors_used, sensor_mask (N,) bool. filter: the tracker's name (loc_tracker).
    source: 'filter', 'ls_init' (this frame was a global LS fix) or 'none'.
    reason: why not tracking / why the update was bad, or ''.
    protection_level (m): the 99 % bound of the position error (localization/integrity.py);
    inf for a held estimate (source 'none'), NaN without one.
    """

    t: float
    status: str
    degraded: bool
    degraded_reasons: tuple
    valid: bool
    position: np.ndarray
    yaw: float
    roll: float
    pitch: float
    R: np.ndarray
    magnet_axis: np.ndarray
    heading: np.ndarray
    covariance: np.ndarray
    residual_rms: float
    nis: float
    nis_dof: int
    sensors_used: int
    sensor_mask: np.ndarray
    filter: str
    source: str
    reason: str = ''
    failures: tuple = ()
    protection_level: float = math.nan

    @property
    def reported_status(self) -> str:
        """'INITIALIZING' | 'TRACKING' | 'DEGRADED' | 'LOST': what /probe/state says."""
        return reported_status(self.status, self.valid, self.degraded)


class _Solution(NamedTuple):
    """One solution as an estimate reports it: x [x y z yaw] (m, rad), the roll and pitch
    the model used, cov (4, 4), nis and its dof, the sensors used (N,), the field residual
    RMS (T), its source ('ls_init', 'filter'; 'none': the last estimate, held) and its
    protection level (m)."""

    x: np.ndarray
    roll: float
    pitch: float
    cov: np.ndarray
    nis: float
    dof: int
    used: np.ndarray
    rms: float
    source: str
    protection_level: float


class _Residual(NamedTuple):
    """The field residual of an estimate (LocalizationPipeline._residual): RMS (T), |r| / |z|,
    chi2 and the systematic covariance (4, 4) of [x y z yaw] (m^2, rad^2; None = not
    modelled)."""

    rms: float
    rel: float
    chi2: float
    systematic: np.ndarray | None

    @classmethod
    def none(cls) -> _Residual:
        return cls(math.nan, math.nan, math.nan, None)


class LocalizationPipeline:
    """Background + separation + global LS + tracker + health.

    sensors (N, 3) m; moment_magnitude |m_c| A m^2.
    filter: a tracker name of loc_tracker.names() ('team', 'paper', 'ls', ...).
    background: (N, 3) T array, a ready BackgroundAccumulator, or None to
        collect `background_samples` frames first (no magnet present).
    actuator: ActuatorParams (or mapping radius/diameter, length, remanence),
        or None if there is no actuator in the scene.
    full_scale (T): per-axis saturation; readings within 2 % of it are
        dropped (None: no check). sensor_noise (T): nominal per-axis noise;
        with an accumulated background the tracker also gets the per-sensor
        measured std (the team filter uses it where larger).
    workspace_lo/hi (m): the probe workspace (LS search and health check).
    health: HealthConfig. ls_options / filter_options: extra keyword
        arguments for CapsuleLeastSquares and the tracker's constructor.
    ls_solver: an existing CapsuleLeastSquares for the same array to share
        (its precomputed search grid); ls_options is then ignored.
    calibration: an ArrayCalibration (loc_calibration) of the sensors' gain
        and misalignment, applied as A_i^-1 (reading - background); sensors
        it could not calibrate are dropped. None: the paper's plain
        reading - background.
    """

    def __init__(
        self,
        sensors: npt.ArrayLike,
        moment_magnitude: float,
        *,
        filter: str = 'team',
        background: npt.ArrayLike | BackgroundAccumulator | None = None,
        background_samples: int = 100,
        actuator: object = None,
        full_scale: float | None = 5e-3,
        sensor_noise: float = 3e-7,
        workspace_lo: npt.ArrayLike = DEFAULT_WORKSPACE_LO,
        workspace_hi: npt.ArrayLike = DEFAULT_WORKSPACE_HI,
        health: HealthConfig | None = None,
        ls_options: Mapping[str, Any] | None = None,
        filter_options: Mapping[str, Any] | None = None,
        ls_solver: CapsuleLeastSquares | None = None,
        calibration: ArrayCalibration | None = None,
    ) -> None:
        s = points(sensors, 'sensors', min_count=3)
        self.sensors = s
        self.n_sensors = n = s.shape[0]
        self.filter_name = loc_tracker.check_name(filter)
        self.moment_magnitude = float(moment_magnitude)
        self.actuator = None if actuator is None else ActuatorParams.coerce(actuator)
        self.full_scale = None if full_scale is None else float(full_scale)
        self.sensor_noise = float(sensor_noise)
        self.workspace_lo = np.asarray(workspace_lo, dtype=float)
        self.workspace_hi = np.asarray(workspace_hi, dtype=float)
        self.health_config = HealthConfig() if health is None else health
        self.time_resets = 0  # restarts on a jump back in time (restart_timeline)
        self.last_time_reset = ''
        if ls_solver is not None:
            if (
                not isinstance(ls_solver, CapsuleLeastSquares)
                or ls_solver.sensors.shape != s.shape
                or not np.array_equal(ls_solver.sensors, s)
                or ls_solver.moment_magnitude != self.moment_magnitude
            ):
                raise ValueError(
                    'ls_solver must be a CapsuleLeastSquares for the same sensors '
                    'and moment_magnitude'
                )
            self.ls = ls_solver
        else:
            ls_kw = dict(workspace_lo=self.workspace_lo, workspace_hi=self.workspace_hi)
            ls_kw.update(ls_options or {})
            self.ls = CapsuleLeastSquares(s, self.moment_magnitude, **ls_kw)
        self._filter_options = dict(filter_options or {})
        if calibration is not None:
            if not isinstance(calibration, ArrayCalibration) or calibration.n_sensors != n:
                raise ValueError(
                    f'calibration must be an ArrayCalibration for {n} sensors, got {calibration!r}'
                )
        self.calibration = calibration
        self._background_samples = int(background_samples)
        self._set_background(background)
        self.reset()

    # --- setup ---------------------------------------------------------------

    def _set_background(self, background):
        n = self.n_sensors
        if background is None:
            self._bg_acc = BackgroundAccumulator(n, self._background_samples)
            self.background = None
            self._bg_valid = None
            self._bg_std = None
        elif isinstance(background, BackgroundAccumulator):
            if background.n_sensors != n:
                raise ValueError(f'background has {background.n_sensors} sensors, expected {n}')
            if not background.ready:
                self._bg_acc = background
                self.background = None
            else:
                self._bg_acc = None
                self._use_background(background.mean, background.std)
        else:
            b = np.asarray(background, dtype=float)
            if b.shape != (n, 3):
                raise ValueError(f'background must have shape ({n}, 3), got {b.shape}')
            self._bg_acc = None
            self._use_background(b, None)

    def _use_background(self, mean, std):
        self.background = np.array(mean, dtype=float)
        self._bg_valid = np.isfinite(self.background).all(axis=1)
        self._bg_std = None
        if std is not None:
            sd = np.asarray(std, dtype=float)
            with np.errstate(invalid='ignore'):
                rms = np.sqrt(np.nanmean(sd**2, axis=1))
            self._bg_std = np.where(np.isfinite(rms), rms, np.nan)

    def _make_tracker(self):
        ctx = loc_tracker.TrackerContext(
            self.sensors,
            self.moment_magnitude,
            self.ls,
            self.sensor_noise,
            self._bg_std,
            self.health_config.min_sensors,
        )
        tracker = loc_tracker.make(self.filter_name, ctx, self._filter_options)
        # The default NIS limit is the tracker's own.
        self.rules = ValidityRules(
            self.health_config, self.workspace_lo, self.workspace_hi, tracker.default_nis_per_dof
        )
        return tracker

    def reset(self, clear_inputs: bool = False) -> None:
        """Back to INITIALIZING: a new global LS on the next frame (the
        background is kept if it was given or has been collected). The
        latest IMU sample and actuator pose are kept unless clear_inputs,
        which forgets every input and stamp (all time state)."""
        self.health = HealthMonitor(self.health_config)
        self.variance_factor = VarianceFactor(self.health_config.protection_tau)
        self.tracker = self._make_tracker() if self.background is not None else None
        if clear_inputs or not hasattr(self, '_imu'):
            self._imu = None  # (t, accel, gyro, roll, pitch) latest
            self._actuator = None  # (t, p_a, R_a)
            self._t_array = None
        self._imu_since = []  # samples since the last array frame
        self._t_filter = None
        self.last_estimate = None

    def restart_timeline(self, why: str) -> None:
        """Time went backwards (`why` says how): forget the filter and every input and
        stamp, count it, and take the next inputs as a new timeline."""
        self.time_resets += 1
        self.last_time_reset = why
        self.reset(clear_inputs=True)

    def _check_time(self, stream, t, previous):
        """Restart on a jump back of more than time_jump_tolerance; a smaller step back is
        an out-of-order sample, refused (ValueError, nothing changed)."""
        if time_went_back(t, previous, self.health_config.time_jump_tolerance):
            self.restart_timeline(
                f'{stream} stamp {t:.6f} s is {previous - t:.3f} s before the previous one'
            )
        elif previous is not None and t < previous:
            raise ValueError(f't = {t} is before the previous {stream} at {previous}')

    @property
    def status(self) -> str:
        return self.health.status.value

    # --- inputs --------------------------------------------------------------

    def on_imu(
        self, t: float, accel: npt.ArrayLike, gyro: npt.ArrayLike, roll: float, pitch: float
    ) -> None:
        """IMU sample: accel (3,) m/s^2 specific force and gyro (3,) rad/s in
        the probe frame; roll, pitch (rad) from the IMU's fusion."""
        t = finite(t, 't')
        a = vec3(accel, 'accel')
        w = vec3(gyro, 'gyro')
        r = finite(roll, 'roll')
        p = finite(pitch, 'pitch')
        self._check_time('IMU sample', t, None if self._imu is None else self._imu[0])
        self._imu = (t, a, w, r, p)
        self._imu_since.append((t, a, w))
        if len(self._imu_since) > 1000:  # no array frames for a while
            del self._imu_since[:-1000]

    def on_actuator_pose(self, t: float, p_a: npt.ArrayLike, R_a: npt.ArrayLike) -> None:
        """Actuator magnet pose in {W}: centre p_a (3,) m, orientation R_a
        (3, 3) with the magnet axis R_a[:, 2]."""
        t = finite(t, 't')
        p = vec3(p_a, 'p_a')
        R = np.asarray(R_a, dtype=float)
        if R.shape != (3, 3) or not np.isfinite(R).all():
            raise ValueError(f'R_a must be a finite 3 x 3 matrix, got {R_a!r}')
        err = float(np.abs(R.T @ R - np.eye(3)).max())
        if err > 1e-4 or np.linalg.det(R) < 0:
            raise ValueError(f'R_a is not a rotation matrix (|R^T R - I| = {err:.2e})')
        self._check_time('actuator pose', t, None if self._actuator is None else self._actuator[0])
        self._actuator = (t, p, R)

    def on_array(
        self, t: float, field: npt.ArrayLike, status: npt.ArrayLike | None = None
    ) -> LocalizationEstimate:
        """Array sample: field (N, 3) T (raw, sensor readings), status (N,)
        ints, 0 = OK (None: all OK). Returns a LocalizationEstimate. Raises
        ValueError on malformed input, leaving the pipeline unchanged."""
        t = finite(t, 't')
        f, st = check_array_sample(field, status, self.n_sensors)
        self._check_time('array sample', t, self._t_array)
        # Inputs are valid: from here on state may change.
        self._t_array = t
        if self.background is None:
            done = self._bg_acc.add(f, st)
            if done:
                self._use_background(self._bg_acc.mean, self._bg_acc.std)
                self.tracker = self._make_tracker()
            return self._estimate(
                t,
                None,
                reason=f'collecting background ({self._bg_acc.frames}/{self._bg_acc.n_samples})',
            )
        imu = self._imu
        degraded = []
        if imu is None:
            return self._estimate(t, None, reason='waiting for the first IMU sample (roll, pitch)')
        imu_fresh = t - imu[0] <= self.health_config.imu_timeout
        if not imu_fresh:
            degraded.append(f'IMU stale ({t - imu[0]:.3f} s)')
        b_a = None
        if self.actuator is not None:
            if self._actuator is None:
                degraded.append('no actuator pose: actuator field not subtracted')
            else:
                ta, pa, Ra = self._actuator
                if t - ta > self.health_config.actuator_timeout:
                    degraded.append(f'actuator pose stale ({t - ta:.3f} s)')
                b_a = actuator_field(self.sensors, pa, Ra[:, 2], self.actuator)
        mask = (st == SENSOR_OK) & self._bg_valid & np.isfinite(f).all(axis=1)
        if self.full_scale is not None:
            mask &= ~saturated_mask(f, self.full_scale)
        if self.calibration is not None:
            mask &= self.calibration.valid
            z = self.calibration.correct(np.where(mask[:, None], f, 0.0), self.background)
        else:
            z = f - self.background
        if b_a is not None:
            z = z - b_a
        z = np.where(mask[:, None], z, np.nan)
        roll, pitch = imu[3], imu[4]
        since, self._imu_since = self._imu_since, []
        if self.health.status != Status.TRACKING:
            return self._try_init(t, z, mask, roll, pitch, b_a, degraded)
        return self._track(t, z, mask, roll, pitch, b_a, since if imu_fresh else [], degraded)

    # --- internals -----------------------------------------------------------

    def _try_init(self, t, z, mask, roll, pitch, b_a, degraded):
        if not self.health.reinit_due(t):
            return self._estimate(
                t, None, degraded, reason=self.health.reason or 'waiting to re-initialize'
            )
        if mask.sum() < self.health_config.min_sensors:
            self.health.on_reinit(
                t,
                False,
                f'{int(mask.sum())} usable sensors < min_sensors {self.health_config.min_sensors}',
            )
            return self._estimate(t, None, degraded, reason=self.health.reason)
        # Keep the last yaw if the axis is vertical (yaw unobservable).
        last = self.last_estimate
        yaw_prior = last.yaw if last is not None and math.isfinite(last.yaw) else 0.0
        sigma = self.tracker.ls_sigma(z, b_a)
        res = self.ls.solve(z, roll, pitch, mask=mask, yaw_prior=yaw_prior, sigma=sigma)
        self.health.on_reinit(t, res.success, f'global LS failed: {res.reason}')
        if not res.success:
            return self._estimate(t, None, degraded, reason=self.health.reason)
        # The fix is judged like every update: its covariance is the one the tracker starts
        # from (the LS's own, or widened), its NIS the fit's weighted residual.
        cov = self.tracker.initialize(res, roll, pitch)
        self._t_filter = t
        self._imu_since = []
        fit = self._residual(z, mask, res.x, roll, pitch, b_a)
        dof = 3 * res.sensors_used - 4
        facts = UpdateFacts(
            res.x[:3], cov, res.sensors_used, nis=fit.chi2, dof=dof, relative_residual=fit.rel
        )
        return self._judged(t, facts, degraded, 'ls_init', res.x, roll, pitch, mask.copy(), fit)

    def _track(self, t, z, mask, roll, pitch, b_a, imu_samples, degraded):
        dt = max(t - self._t_filter, 0.0)
        tr = self.tracker
        if imu_samples:
            accel = np.mean([s[1] for s in imu_samples], axis=0)
            gyro = np.mean([s[2] for s in imu_samples], axis=0)
        else:
            accel = gyro = None
        tr.predict(dt, accel, gyro)
        u = tr.update(z, roll, pitch, mask, b_a)
        x = tr.state
        roll, pitch = tr.roll, tr.pitch  # estimated, or the IMU's
        accepted, rejection, used, nis, dof = u.accepted, u.reason, u.mask, u.nis, u.dof
        self._t_filter = t
        fit = self._residual(z, used, x, roll, pitch, b_a)
        cov = tr.covariance
        facts = UpdateFacts(x[:3], cov, int(used.sum()), accepted, rejection, nis, dof, fit.rel)
        return self._judged(t, facts, degraded, 'filter', x, roll, pitch, used, fit)

    def _judged(self, t, facts, degraded, source, x, roll, pitch, used, fit):
        """The estimate of a tracking update (or LS fix), judged by the validity rules; its
        NIS and dof are the facts', its covariance the facts' plus the systematic part
        (integrity.systematic_covariance) of the residual `fit`."""
        s = self.variance_factor.update(t, facts.nis, facts.dof)
        cov = facts.covariance
        if fit.systematic is not None:
            cov = cov + fit.systematic
        floor = self.health_config.protection_floor
        pl = protection_level(facts.covariance, s, floor, systematic=fit.systematic)
        facts = dataclasses.replace(facts, covariance=cov, protection_level=pl)
        failures = self.rules.failures(facts)
        self.health.on_update(t, failures)
        rec = _Solution(x, roll, pitch, cov, facts.nis, facts.dof, used, fit.rms, source, pl)
        return self._estimate(t, rec, degraded, reason=self.health.reason, failures=failures)

    def _residual(self, z, used, x, roll, pitch, b_a=None):
        """The field residual over the used sensors (_Residual): RMS (T), |r| / |z|, chi2 and
        the systematic covariance. The ratio is weighted by the tracker's noise model when
        its weighted_residual (the team filter: sensors under the actuator count less); chi2
        = sum of r^2 over the tracker's assumed variance (noise_variance). The model is the
        tracker's (field_scales: its moment-scale estimates)."""
        if used.sum() == 0:
            return _Residual.none()
        c_scale, a_scale = getattr(self.tracker, 'field_scales', (1.0, 1.0))
        try:
            B, J = capsule_field_and_jacobian(
                self.sensors[used],
                x[:3],
                x[3],
                roll,
                pitch,
                self.moment_magnitude * c_scale,
                tilt=True,
            )
        except ValueError:
            return _Residual.none()
        h = B if b_a is None or a_scale == 1.0 else B + (a_scale - 1.0) * b_a[used]
        r = z[used] - h
        rms = float(np.sqrt(np.mean(r * r)))
        var = self.tracker.noise_variance(B, b_a, used, x[:3])
        sd = np.sqrt(var)[:, None]
        chi2 = float(np.sum((r / sd) ** 2))
        zu = z[used]
        if self.tracker.weighted_residual:
            r, zu = r / sd, zu / sd
        zn = float(np.linalg.norm(zu))
        hc = self.health_config
        bias_var = hc.systematic_field_error**2 * np.einsum('ni,ni->n', B, B)
        if b_a is not None and hc.systematic_actuator_error > 0:
            ba = b_a[used]
            bias_var = bias_var + hc.systematic_actuator_error**2 * np.einsum('ni,ni->n', ba, ba)
        systematic = None
        if bias_var.any() or hc.systematic_tilt_error > 0:
            systematic = self._systematic(J, var, bias_var, hc.systematic_tilt_error**2)
        rel = float(np.linalg.norm(r)) / zn if zn > 0 else math.inf
        return _Residual(rms, rel, chi2, systematic)

    def _systematic(self, J, var, bias_var, tilt_var):
        """P_sys (4, 4) of [x y z yaw] (integrity.systematic_covariance) for J (M, 3, 6) =
        dh / d[p, yaw, roll, pitch]: a tracker that estimates roll and pitch with the IMU's as a
        measurement of variance imu_tilt_variance (rad^2) has their bias through that
        measurement; one that takes them from the IMU, through the model."""
        imu_var = getattr(self.tracker, 'imu_tilt_variance', None)
        if imu_var is None:
            return systematic_covariance(J[:, :, :4], var, bias_var, J[:, :, 4:], [tilt_var] * 2)
        lam = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 1.0]) / imu_var
        b = np.array([0.0, 0.0, 0.0, 0.0, tilt_var, tilt_var])
        P = systematic_covariance(J, var, bias_var, prior_information=lam, prior_bias_variance=b)
        return P[:4, :4]

    def _estimate(self, t, rec, degraded=(), reason='', failures=()):
        n = self.n_sensors
        status = self.health.status.value
        if (
            rec is None
            and self.last_estimate is not None
            and np.isfinite(self.last_estimate.position).all()
        ):
            last = self.last_estimate
            rec = _Solution(
                x=np.r_[last.position, last.yaw],
                roll=last.roll,
                pitch=last.pitch,
                cov=last.covariance,
                nis=math.nan,
                dof=0,
                used=np.zeros(n, bool),
                rms=math.nan,
                source='none',
                protection_level=math.inf,  # nothing bounds a held estimate's error
            )
        common = dict(
            t=t,
            status=status,
            degraded=bool(degraded),
            degraded_reasons=tuple(degraded),
            filter=self.filter_name,
            reason=reason,
        )
        if rec is None:
            nan3 = np.full(3, np.nan)
            est = LocalizationEstimate(
                **common,
                valid=False,
                position=nan3,
                yaw=math.nan,
                roll=math.nan,
                pitch=math.nan,
                R=np.full((3, 3), np.nan),
                magnet_axis=nan3.copy(),
                heading=nan3.copy(),
                covariance=np.full((4, 4), np.nan),
                residual_rms=math.nan,
                nis=math.nan,
                nis_dof=0,
                sensors_used=0,
                sensor_mask=np.zeros(n, bool),
                source='none',
            )
        else:
            x = rec.x
            R = rpy_to_matrix(rec.roll, rec.pitch, x[3])
            valid = rec.source != 'none' and is_valid(status, failures, self.health.recovering)
            est = LocalizationEstimate(
                **common,
                valid=valid,
                position=np.array(x[:3], dtype=float),
                yaw=float(x[3]),
                roll=float(rec.roll),
                pitch=float(rec.pitch),
                R=R,
                magnet_axis=magnet_axis(rec.roll, rec.pitch, x[3]),
                heading=R[:, 0].copy(),
                covariance=np.array(rec.cov, dtype=float),
                residual_rms=float(rec.rms),
                nis=float(rec.nis),
                nis_dof=int(rec.dof),
                sensors_used=int(np.sum(rec.used)),
                sensor_mask=np.array(rec.used, bool),
                source=rec.source,
                failures=tuple(failures),
                protection_level=float(rec.protection_level),
            )
        self.last_estimate = est
        return est
