"""The team's tracking filter for the capsule: the paper's measurement model
(dipole, eq. 1; Jacobian J_i of Sec. IV-C-3) with a consistent noise model,
robust gating, and an information-form iterated update.

Differences from the paper's EKF (loc_ekf_paper) and why:

* Process noise in consistent units, scaled by the step dt
  (docs/paper-errata.md E4). Motion model 'constant_velocity' (state [p, yaw, v], white
  acceleration of spectral density q_a m^2/s^3; Bar-Shalom, Li & Kirubarajan,
  "Estimation with Applications to Tracking and Navigation", 2001, Sec. 6.2.2)
  or 'random_walk' (state [p, yaw], q_p m^2/s). The accelerometer is not
  integrated: at 100 Hz 1/2 (R a + g) dt^2 is micrometres, while a 1 deg
  roll/pitch error makes it a 0.17 m/s^2 bias.
* Yaw from the gyro, R_bar = R_c R{omega dt} as in the paper, with angle
  random walk q_yaw rad^2/s; its variance is capped at max_yaw_std^2 so a
  vertical magnet axis (yaw unobservable from the field, docs/paper-errata.md E3)
  leaves yaw to the gyro without the covariance blowing up. Yaw is wrapped
  to (-pi, pi] after every step and in every state difference.
* Measurement covariance per sensor, isotropic:
      sigma_i^2 = sigma_noise,i^2 + (k_c^2 + (s_c / r_i^2)^2) |b_c,i|^2
                  + k_a^2 |b_a,i|^2
  -- the sensor's own noise (IIS2MDC ~3 mG RMS = 3e-7 T; or what the
  background run measured); relative errors k_c, k_a of the capsule and
  actuator fields (sensor gain and misalignment, ~0.5 % and 0.5 deg, and the
  IMU's roll/pitch error for the capsule; an imperfect actuator model, whose
  field is 10-100x the capsule's); and the finite size of the capsule: the
  next multipole term of a magnet of size a falls as r^-5 against the
  dipole's r^-3, so the dipole's relative error grows as (a / r)^2 near the
  magnet (s_c ~ 1e-4 m^2 for the 20 x 15 x 11 mm cuboid: 4 % at 50 mm, 1 %
  at 100 mm, checked against magpylib), with r_i the capsule-sensor distance.
* Sensors dropped by the caller's mask (status flags, saturation) and by a
  per-sensor Mahalanobis gate on the predicted innovation, nu_i' S_i^-1 nu_i
  > chi2_3(p) with S_i = J_i P J_i' + sigma_i^2 I_3 (3 x 3 each); a whole
  update gate on NIS > chi2_3M(p) (update skipped, the prior kept).
* Optionally (estimate_tilt, default) roll and pitch are states too: the
  IMU's angles become a measurement (std imu_tilt_noise, default 1 deg: a
  MEMS IMU's 0.2-0.3 deg includes a slowly varying bias that a white-noise
  model would average into the estimate) instead of being taken as exact
  (the paper's assumption, Sec. IV-C-1). The field pins the magnet axis
  (2 DOF) far better than the IMU, and an axis error biases the position (a
  tilted dipole looks like a displaced one); estimating the tilt removes
  both. The rotation about the magnet axis stays with the IMU and the gyro:
  the field of a dipole does not depend on it. The bound is loc_crlb.crlb(imu_sigma=...).
  State then [p, yaw, roll, pitch (, v)]; all three angles are propagated
  with the gyro by ZYX Euler-angle kinematics.
* Optionally (capsule_moment_std, actuator_moment_std > 0) the magnets' moment scales are
  states too: h = (1 + s_c) B_c(x) + s_a B_a, with B_a the subtracted actuator field. A
  magnet's remanence is known to +-2 % before calibration and drifts -0.12 %/K with the room;
  both fields are linear in the moment, so dh/ds is the field itself and each state costs one
  Jacobian column. Each is a first-order Gauss-Markov process (stationary std the option,
  correlation time moment_time_constant), so an unobserved scale (no actuator) keeps its
  prior's spread, and its estimate is kept across initialize() (the same magnets).
* Optionally (background_offset_std > 0) a background offset b_0 (3 states, T, {W}) the same
  at every sensor: h += b_0, what the background subtracted before the filter misses when
  the room's field drifts (a few nT per minute; a steel cabinet's door). It is observable
  beside the dipole because a dipole's field is not uniform over the array; Gauss-Markov with
  correlation time background_time_constant, kept across initialize().
* Information-form update (Gauss-Newton on the MAP cost, an iterated EKF;
  Bell & Cathey, IEEE TAC 38(2), 1993): Y = P_bar^-1 + H' W H (state-sized),
  never the 3N x 3N innovation covariance; the NIS comes from the Woodbury
  identity nu' S^-1 nu = nu' W nu - g' Y^-1 g, g = H' W nu. Extra iterations
  run only while the step is large (re-acquisition), so tracking costs one
  model evaluation per update without robust weights (with them, see below).
* Optionally (robust 'huber' or 'student_t') per-sensor robust weights, iteratively reweighted
  least squares inside that update (localization.robust_weights: Huber 1964; Zhang 1997): a
  sensor whose normalized residual d_i exceeds robust_threshold c (sigmas) counts with the
  variance sigma_i^2 / w(d_i), w <= 1. The first step weighs the innovation at the prior,
  d_i^2 = nu_i' S_i^-1 nu_i (the per-sensor gate's distance); each further Gauss-Newton step
  the residual at the iterate, d_i^2 = |z_i - h_i(x)|^2 / sigma_i^2. The weights enter Y, so a
  down-weighted sensor adds less information and the covariance grows accordingly; the NIS
  (and the whole-update gate on it) uses the same weights, nu' S_w^-1 nu with
  S_w = H P H' + diag(sigma_i^2 / w_i). Where the per-sensor gate judges the prior wrong, the
  first step keeps unit weights (the prior is off, not the sensors). Each linearization is then
  re-solved with weights from its own linearized residual r - J delta (IRLS on the linear
  regression, as the Huber-based Kalman filters do: Karlgaard & Schaub, J. Guid. Control Dyn.
  30(3), 2007) while a weight changes by more than 0.05, up to max_reweights times: this costs
  no model evaluation, and a further Gauss-Newton step (a new linearization, reweighted from
  the residual at the iterate) runs only when the step is large, as without robust weights.
  'student_t' at c = 2 measured best and is the default (docs/tuning.md#robust-weighting).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.special import (
    chdtri,
)  # inverse chi-square survival function (scipy.stats costs 0.6 s to import)

from matatee_core.localization.ekf_paper import (
    EKFUpdate,
    check_field,
    checked_measurement,
    prior_covariance,
)
from matatee_core.localization.least_squares import pose_state, wrap_angle
from matatee_core.localization.robust_weights import check_robust, robust_weight
from matatee_core.magnetics.field_dipole import capsule_field_and_jacobian
from matatee_core.rotation import matrix_to_rpy, rotvec_to_matrix, rpy_to_matrix
from matatee_core.validate import finite, nonneg, points, positive, positive_array, probability

__all__ = ['TeamFilter']

_YAW, _ROLL, _PITCH = 3, 4, 5
# With robust weights, the weighted step is re-solved while a sensor's weight changed by more
# than this since the last solve (IRLS convergence), at most max_reweights times per
# linearization.
_WEIGHT_TOL = 0.05


class TeamFilter:
    """Capsule tracker; see the module docstring for the model.

    sensors (N, 3) m; moment_magnitude |m_c| A m^2.
    motion_model: 'constant_velocity' (velocity in the state) or
    'random_walk'. estimate_tilt: roll and pitch as states, the IMU's as a
    measurement of std imu_tilt_noise (rad).
    accel_noise q_a (m^2/s^3, constant velocity; 5 follows a floating probe, docs/tuning.md)
    / position_noise q_p (m^2/s, random walk); yaw_noise / tilt_noise (rad^2/s) angle random walk
    with a gyro sample, yaw_noise_no_gyro without; the velocity decays as
    exp(-dt / velocity_time_constant) (s).
    sensor_noise: sigma per axis (T), scalar or (N,); capsule_model_error,
    actuator_model_error: the relative k_c, k_a; capsule_size_error: s_c
    (m^2), 0 for a point dipole. sensor_gate, update_gate: acceptance
    probabilities of the chi-square gates (None = no gate);
    max_rejected_fraction: if the per-sensor gate would drop more than this
    fraction, the prior is judged wrong rather than the sensors and no sensor
    is dropped. max_iterations; another Gauss-Newton iteration runs while the
    last step exceeds iterate_tol (m) in position or iterate_tol_yaw (rad) in
    an angle. max_yaw_std (rad): cap on the yaw std.
    robust: per-sensor robust weighting, 'none', 'huber' or 'student_t'
    (localization.robust_weights); robust_threshold: its c, in sigmas of a sensor's
    normalized 3-axis residual; max_reweights: re-solves of one linearization with weights
    from its own linearized residual (0: the first step keeps the weights of the prior
    innovation). capsule_moment_std, actuator_moment_std (relative) and background_offset_std
    (T): stationary stds of the moment-scale and background-offset states (0 = not
    estimated), with correlation times moment_time_constant and background_time_constant (s).

    State layout: x[0:3] = p, x[3] = yaw, (x[4], x[5] = roll, pitch), then
    the velocity; `covariance` is always the 4 x 4 block of [x y z yaw].
    """

    name = 'team'

    def __init__(
        self,
        sensors: npt.ArrayLike,
        moment_magnitude: float,
        *,
        motion_model: str = 'constant_velocity',
        estimate_tilt: bool = True,
        imu_tilt_noise: float = math.radians(1.0),
        accel_noise: float = 5.0,
        position_noise: float = 1e-5,
        yaw_noise: float = 1e-4,
        tilt_noise: float = 1e-4,
        yaw_noise_no_gyro: float = 0.1,
        velocity_time_constant: float = 1.0,
        sensor_noise: npt.ArrayLike = 3e-7,
        capsule_model_error: float = 0.012,
        capsule_size_error: float = 1e-4,
        actuator_model_error: float = 0.01,
        sensor_gate: float | None = 0.9999,
        update_gate: float | None = 1.0 - 1e-6,
        max_rejected_fraction: float = 0.5,
        max_iterations: int = 3,
        iterate_tol: float = 5e-4,
        iterate_tol_yaw: float = 2e-2,
        max_yaw_std: float = math.pi / 2,
        min_sensors: int = 3,
        robust: str = 'student_t',
        robust_threshold: float = 2.0,
        max_reweights: int = 4,
        capsule_moment_std: float = 0.0,
        actuator_moment_std: float = 0.0,
        moment_time_constant: float = 600.0,
        background_offset_std: float = 0.0,
        background_time_constant: float = 600.0,
    ) -> None:
        self._set_model(sensors, moment_magnitude, motion_model, estimate_tilt)
        self._set_slow_states(
            capsule_moment_std,
            actuator_moment_std,
            moment_time_constant,
            background_offset_std,
            background_time_constant,
        )
        # The motion model's noise (and the IMU tilt's, its prior on roll and pitch).
        self.imu_tilt_noise = nonneg(imu_tilt_noise, 'imu_tilt_noise')
        if self.estimate_tilt and self.imu_tilt_noise <= 0:
            raise ValueError(f'imu_tilt_noise must be > 0, got {imu_tilt_noise!r}')
        self.accel_noise = nonneg(accel_noise, 'accel_noise')
        self.position_noise = nonneg(position_noise, 'position_noise')
        self.yaw_noise = nonneg(yaw_noise, 'yaw_noise')
        self.tilt_noise = nonneg(tilt_noise, 'tilt_noise')
        self.yaw_noise_no_gyro = nonneg(yaw_noise_no_gyro, 'yaw_noise_no_gyro')
        tau = float(velocity_time_constant)
        if not tau > 0:
            raise ValueError(f'velocity_time_constant must be > 0, got {velocity_time_constant!r}')
        self.velocity_time_constant = tau
        self._set_measurement_noise(
            sensor_noise, capsule_model_error, capsule_size_error, actuator_model_error
        )
        self._set_gates(sensor_gate, update_gate, max_rejected_fraction)
        self._set_iterations(max_iterations, iterate_tol, iterate_tol_yaw, max_yaw_std, min_sensors)
        self.robust, self.robust_threshold = check_robust(robust, robust_threshold)
        self.max_reweights = int(max_reweights)
        if self.max_reweights < 0:
            raise ValueError(f'max_reweights must be >= 0, got {max_reweights!r}')
        self.x = None
        self.P = None
        self._roll = 0.0  # IMU angles, when not estimated
        self._pitch = 0.0
        self._fq = None

    def _set_model(self, sensors, moment_magnitude, motion_model, estimate_tilt):
        """The array, the capsule and the state layout."""
        self.sensors = points(sensors, 'sensors')
        self.n_sensors = self.sensors.shape[0]
        self.moment_magnitude = nonneg(moment_magnitude, 'moment_magnitude')
        if self.moment_magnitude <= 0:
            raise ValueError(f'moment_magnitude must be positive, got {moment_magnitude!r}')
        if motion_model not in ('constant_velocity', 'random_walk'):
            raise ValueError(
                f"motion_model must be 'constant_velocity' or 'random_walk', got {motion_model!r}"
            )
        self.motion_model = motion_model
        self.estimate_tilt = bool(estimate_tilt)
        self.n_h = 6 if self.estimate_tilt else 4  # states the field depends on (so far)

    def _set_slow_states(self, capsule_std, actuator_std, tau, background_std, background_tau):
        """The moment-scale and background-offset states (module docstring), inserted after
        the angles: each adds states the field depends on, so n_h grows and the velocity moves
        up. _slow_states: (index, stationary std, correlation time) per state."""
        self.capsule_moment_std = nonneg(capsule_std, 'capsule_moment_std')
        self.actuator_moment_std = nonneg(actuator_std, 'actuator_moment_std')
        self.moment_time_constant = positive(tau, 'moment_time_constant')
        self.background_offset_std = nonneg(background_std, 'background_offset_std')
        self.background_time_constant = positive(background_tau, 'background_time_constant')
        self._isc = self._isa = self._ibg = None
        slow = []
        for name, std, n, t in (
            ('_isc', self.capsule_moment_std, 1, tau),
            ('_isa', self.actuator_moment_std, 1, tau),
            ('_ibg', self.background_offset_std, 3, background_tau),
        ):
            if std > 0:
                setattr(self, name, self.n_h)
                slow += [(self.n_h + k, std, float(t)) for k in range(n)]
                self.n_h += n
        self._slow_states = tuple(slow)
        self._slow_last = {i: 0.0 for i, _, _ in slow}  # kept across initialize()
        self._iv = self.n_h if self.motion_model == 'constant_velocity' else None
        self.dim = self.n_h + (3 if self._iv is not None else 0)

    def _set_measurement_noise(
        self, sensor_noise, capsule_model_error, capsule_size_error, actuator_model_error
    ):
        """sigma_i's terms (measurement_variance)."""
        self.sensor_noise = positive_array(sensor_noise, self.n_sensors, 'sensor_noise')
        self.capsule_model_error = nonneg(capsule_model_error, 'capsule_model_error')
        self.capsule_size_error = nonneg(capsule_size_error, 'capsule_size_error')
        self.actuator_model_error = nonneg(actuator_model_error, 'actuator_model_error')

    def _set_gates(self, sensor_gate, update_gate, max_rejected_fraction):
        """The chi-square gates: per sensor (3 dof) and per update (any dof up to 3 N + 3)."""
        self.sensor_gate = None if sensor_gate is None else probability(sensor_gate, 'sensor_gate')
        self.update_gate = None if update_gate is None else probability(update_gate, 'update_gate')
        self._gate3 = math.inf if sensor_gate is None else float(chdtri(3, 1.0 - self.sensor_gate))
        dofs = np.arange(3 * self.n_sensors + 3)
        self._gate_all = (
            np.full(dofs.size, np.inf)
            if update_gate is None
            else np.r_[np.inf, chdtri(dofs[1:], 1.0 - self.update_gate)]
        )
        self.max_rejected_fraction = nonneg(max_rejected_fraction, 'max_rejected_fraction')

    def _set_iterations(
        self, max_iterations, iterate_tol, iterate_tol_yaw, max_yaw_std, min_sensors
    ):
        """The Gauss-Newton iterations, the yaw cap and the fewest sensors for an update."""
        self.max_iterations = int(max_iterations)
        if self.max_iterations < 1:
            raise ValueError(f'max_iterations must be >= 1, got {max_iterations!r}')
        self.iterate_tol = nonneg(iterate_tol, 'iterate_tol')
        self.iterate_tol_yaw = nonneg(iterate_tol_yaw, 'iterate_tol_yaw')
        self.max_yaw_std = nonneg(max_yaw_std, 'max_yaw_std')
        self.min_sensors = int(min_sensors)
        if self.min_sensors < 2:
            raise ValueError(f'min_sensors must be >= 2, got {min_sensors!r}')

    # --- state ---------------------------------------------------------------

    @property
    def initialized(self) -> bool:
        return self.x is not None

    @property
    def covariance(self) -> npt.NDArray[np.float64]:
        """4 x 4 covariance of [x y z yaw] (m^2, rad^2)."""
        return self.P[:4, :4].copy()

    @property
    def roll(self) -> float:
        """Roll used by the model (rad): the state's, or the last IMU value."""
        return float(self.x[_ROLL]) if self.estimate_tilt and self.x is not None else self._roll

    @property
    def pitch(self) -> float:
        return float(self.x[_PITCH]) if self.estimate_tilt and self.x is not None else self._pitch

    @property
    def capsule_moment_scale(self) -> float:
        """Estimated |m_c| / moment_magnitude (1 when not estimated)."""
        return 1.0 + self._state_or_last(self._isc)

    @property
    def actuator_moment_scale(self) -> float:
        """Estimated |m_a| / the actuator model's (1 when not estimated): the capsule field
        the filter is given still holds (scale - 1) times the subtracted actuator field."""
        return 1.0 + self._state_or_last(self._isa)

    def _state_or_last(self, i):
        if i is None:
            return 0.0
        return float(self.x[i]) if self.x is not None else self._slow_last[i]

    @property
    def background_offset(self) -> npt.NDArray[np.float64]:
        """Estimated uniform background offset b_0 (3,) T in {W} (0 when not estimated): what
        the background subtracted before the filter missed, the same at every sensor."""
        if self._ibg is None:
            return np.zeros(3)
        return np.array([self._state_or_last(self._ibg + k) for k in range(3)])

    @property
    def velocity(self) -> npt.NDArray[np.float64]:
        return self.x[self._iv : self._iv + 3].copy() if self._iv is not None else np.zeros(3)

    def initialize(
        self,
        x0: npt.ArrayLike,
        roll: float,
        pitch: float,
        P0: npt.ArrayLike | None = None,
        velocity: npt.ArrayLike | None = None,
    ) -> None:
        """Start at x0 = [p, yaw] with 4 x 4 covariance P0 (default: 1 mm,
        ~3 deg std; e.g. the LS covariance) and the IMU's roll, pitch;
        velocity (3,) m/s (default 0, std 20 mm/s) for the constant velocity
        model."""
        x0 = pose_state(x0)
        P0 = prior_covariance(P0, np.diag([1e-6, 1e-6, 1e-6, 3e-3]))
        roll, pitch = finite(roll, 'roll'), finite(pitch, 'pitch')
        v = None
        if velocity is not None and self._iv is not None:
            v = np.asarray(velocity, dtype=float)
            if v.shape != (3,) or not np.isfinite(v).all():
                raise ValueError(f'velocity must be a finite 3-vector, got {velocity!r}')
        x = np.zeros(self.dim)
        x[:4] = x0
        x[_YAW] = wrap_angle(x[_YAW])
        P = np.zeros((self.dim, self.dim))
        P[:4, :4] = 0.5 * (P0 + P0.T)
        if self.estimate_tilt:
            x[_ROLL], x[_PITCH] = roll, pitch
            P[_ROLL, _ROLL] = P[_PITCH, _PITCH] = self.imu_tilt_noise**2
        for i, std, _ in self._slow_states:
            # the same magnets and room: the last estimate, with the prior's spread
            x[i], P[i, i] = self._slow_last[i], std**2
        if self._iv is not None:
            if v is not None:
                x[self._iv :] = v
            P[self._iv :, self._iv :] = np.eye(3) * 0.02**2
        self.x, self.P = x, P
        self._roll, self._pitch = roll, pitch
        self._cap_yaw()

    def _require(self):
        if self.x is None:
            raise ValueError('TeamFilter used before initialize()')

    def _cap_yaw(self):
        vmax = self.max_yaw_std**2
        v = self.P[_YAW, _YAW]
        if v > vmax:
            f = math.sqrt(vmax / v)  # scale row and column: stays PSD
            self.P[_YAW, :] *= f
            self.P[:, _YAW] *= f

    # --- prediction ----------------------------------------------------------

    def transition(self, dt: float) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(F, Q) of the motion model for a step dt (s) with a gyro sample
        (copies)."""
        if self._fq is None or self._fq[0] != dt:
            self._fq = (dt,) + self._transition(dt)
        return self._fq[1].copy(), self._fq[2].copy()

    def _transition(self, dt):
        d, iv = self.dim, self._iv
        F = np.eye(d)
        Q = np.zeros((d, d))
        Q[_YAW, _YAW] = self.yaw_noise * dt
        if self.estimate_tilt:
            Q[_ROLL, _ROLL] = Q[_PITCH, _PITCH] = self.tilt_noise * dt
        for i, std, tau in self._slow_states:
            # first-order Gauss-Markov: stationary std `std`, correlation time tau
            a = math.exp(-dt / tau)
            F[i, i] = a
            Q[i, i] = std**2 * (1.0 - a * a)
        if iv is None:
            Q[:3, :3] = np.eye(3) * self.position_noise * dt
        else:
            a = math.exp(-dt / self.velocity_time_constant)
            F[:3, iv:] = np.eye(3) * dt
            F[iv:, iv:] = np.eye(3) * a
            q = self.accel_noise
            Q[:3, :3] = np.eye(3) * q * dt**3 / 3.0
            Q[:3, iv:] = Q[iv:, :3] = np.eye(3) * q * dt**2 / 2.0
            Q[iv:, iv:] = np.eye(3) * q * dt
        return F, Q

    def predict(
        self, dt: float, accel: npt.ArrayLike | None = None, gyro: npt.ArrayLike | None = None
    ) -> None:
        """Advance by dt (s). gyro (3,) rad/s, probe frame (None: no IMU
        sample, the angles held with the larger yaw_noise_no_gyro). accel is
        accepted for interface parity with PaperEKF and not used."""
        self._require()
        dt = nonneg(dt, 'dt')
        if accel is not None:
            a = np.asarray(accel, dtype=float)
            if a.shape != (3,) or not np.isfinite(a).all():
                raise ValueError(f'accel must be a finite 3-vector, got {accel!r}')
        w = None
        if gyro is not None:
            w = np.asarray(gyro, dtype=float)
            if w.shape != (3,) or not np.isfinite(w).all():
                raise ValueError(f'gyro must be a finite 3-vector, got {gyro!r}')
        F, Q = self.transition(dt)
        x = F @ self.x
        if w is not None:
            r, p, y = self._angles_after(w, dt)
            x[_YAW] = y
            if self.estimate_tilt:
                x[_ROLL], x[_PITCH] = wrap_angle(r), p
        else:
            Q[_YAW, _YAW] = self.yaw_noise_no_gyro * dt
            if self.estimate_tilt:
                Q[_ROLL, _ROLL] = Q[_PITCH, _PITCH] = self.yaw_noise_no_gyro * dt
        x[_YAW] = wrap_angle(x[_YAW])
        P = F @ self.P @ F.T + Q
        self.x, self.P = x, 0.5 * (P + P.T)
        self._cap_yaw()

    def _angles_after(self, w, dt):
        """(roll, pitch, yaw) of R_c R{omega dt} (paper eq. 18). ZYX
        Euler-angle kinematics (e.g. Titterton & Weston, "Strapdown Inertial
        Navigation Technology", 2004, eq. 3.52):
            roll_dot  = w_x + (w_y sin r + w_z cos r) tan p
            pitch_dot = w_y cos r - w_z sin r
            yaw_dot   = (w_y sin r + w_z cos r) / cos p
        first order in dt like the composition, and a few scalar operations.
        Near gimbal lock the exact composition is used."""
        r, p, y = self.roll, self.pitch, float(self.x[_YAW])
        cp = math.cos(p)
        if abs(cp) < 0.05:
            R = rpy_to_matrix(r, p, y) @ rotvec_to_matrix(w * dt)
            return matrix_to_rpy(R)
        sr, cr = math.sin(r), math.cos(r)
        u = w[1] * sr + w[2] * cr
        return (
            r + dt * (w[0] + u * math.sin(p) / cp),
            p + dt * (w[1] * cr - w[2] * sr),
            y + dt * u / cp,
        )

    # --- measurement ---------------------------------------------------------

    def measurement_variance(
        self,
        capsule_pred: npt.ArrayLike,
        actuator_field: npt.NDArray[np.float64] | None = None,
        mask: npt.NDArray[np.bool_] | None = None,
        position: npt.ArrayLike | None = None,
    ) -> npt.NDArray[np.float64]:
        """sigma_i^2 (N,) or (M,) (T^2): sensor noise + model error terms.
        capsule_pred: predicted capsule field at the (masked) sensors;
        position: capsule position for the finite-size term (None: skip)."""
        sn = self.sensor_noise if mask is None else self.sensor_noise[mask]
        k2 = np.full(sn.shape, self.capsule_model_error**2)
        if position is not None and self.capsule_size_error > 0:
            s = self.sensors if mask is None else self.sensors[mask]
            d = s - position
            k2 = k2 + (self.capsule_size_error / np.einsum('ni,ni->n', d, d)) ** 2
        var = sn**2 + k2 * np.einsum('ni,ni->n', capsule_pred, capsule_pred)
        if actuator_field is not None and self.actuator_model_error > 0:
            ba = actuator_field if mask is None else actuator_field[mask]
            var = var + (self.actuator_model_error**2) * np.einsum('ni,ni->n', ba, ba)
        return var

    def _model(self, sensors, x, roll, pitch, actuator_field=None):
        """h and d h / d x[:n_h] at state x (roll, pitch: the IMU's when not estimated;
        actuator_field (M, 3) T at these sensors, for the actuator's moment-scale state):
        h = (1 + s_c) B_c(x) + s_a B_a + b_0."""
        mm = self.moment_magnitude
        if self.estimate_tilt:
            B, J = capsule_field_and_jacobian(
                sensors, x[:3], x[_YAW], x[_ROLL], x[_PITCH], mm, tilt=True
            )
        else:
            B, J = capsule_field_and_jacobian(sensors, x[:3], x[_YAW], roll, pitch, mm)
        if not self._slow_states:
            return B, J
        columns = [J]
        if self._isc is not None:
            sc = 1.0 + x[self._isc]
            columns = [J * sc, B[:, :, None]]
            B = B * sc
        if self._isa is not None:
            ba = np.zeros_like(B) if actuator_field is None else actuator_field
            columns.append(ba[:, :, None])
            B = B + x[self._isa] * ba
        if self._ibg is not None:
            columns.append(np.broadcast_to(np.eye(3), (B.shape[0], 3, 3)))
            B = B + x[self._ibg : self._ibg + 3]
        return B, np.concatenate(columns, axis=2)

    def _angle_diff(self, dx):
        dx[_YAW] = wrap_angle(dx[_YAW])
        if self.estimate_tilt:
            dx[_ROLL] = wrap_angle(dx[_ROLL])
        return dx

    def update(
        self,
        field: npt.ArrayLike,
        roll: float,
        pitch: float,
        mask: npt.ArrayLike | None = None,
        actuator_field: npt.ArrayLike | None = None,
    ) -> EKFUpdate:
        """One measurement update. field: capsule field b~_c (N, 3) T;
        roll, pitch: IMU angles now (rad) -- exact, or with estimate_tilt a
        measurement; mask (N,) bool usable sensors; actuator_field (N, 3) T:
        the actuator model field at the sensors (for the model-error term;
        None = no actuator). Returns EKFUpdate, whose mask is the set of
        sensors actually used (nis/dof include the IMU angles if estimated; with robust
        weighting nis is nu' S_w^-1 nu at the first step's weights, S_w's sensor variances
        sigma_i^2 / w_i, and the whole-update gate tests that)."""
        self._require()
        z, roll, pitch, mask = checked_measurement(field, roll, pitch, mask, self.n_sensors)
        if actuator_field is not None:
            actuator_field = check_field(actuator_field, self.n_sensors, 'actuator_field')
            mask &= np.isfinite(actuator_field).all(axis=1)
        idx = np.flatnonzero(mask)
        if idx.size < self.min_sensors:
            self._roll, self._pitch = roll, pitch
            reason = f'only {idx.size} usable sensors (< {self.min_sensors})'
            return EKFUpdate.too_few_sensors(mask, reason)
        x0 = self.x.copy()
        ba = None if actuator_field is None else actuator_field[idx]
        B, J = self._model(self.sensors[idx], x0, roll, pitch, ba)
        nu = z[idx] - B
        var = self.measurement_variance(B, actuator_field, idx, x0[:3])
        idx, nu, J, var, d2, prior_mismatch = self._gate_sensors(idx, nu, J, var)
        ba = None if actuator_field is None else actuator_field[idx]
        used = np.zeros(self.n_sensors, dtype=bool)
        used[idx] = True
        form = _InformationForm(self, x0, var, roll, pitch)
        if self.robust != 'none' and not prior_mismatch:
            form.reweight(np.sqrt(np.maximum(d2, 0.0)))
        Y, g, r_imu = form.at(J, nu, x0, first=True)
        Yinv = np.linalg.inv(Y)
        delta = Yinv @ g
        nis, dof = form.nis(nu, g, delta, r_imu)
        nuf = nu.reshape(-1)
        innov_rms = math.sqrt(float(nuf @ nuf) / nuf.size)
        if nis > self._gate_all[dof]:
            self._roll, self._pitch = roll, pitch
            return EKFUpdate(
                False,
                innov_rms,
                nis,
                dof,
                idx.size,
                used,
                reason=f'update gated: NIS {nis:.3g} > chi2_{dof} threshold '
                f'{self._gate_all[dof]:.3g}' + (' (prior mismatch)' if prior_mismatch else ''),
            )
        if self.robust != 'none' and self.max_reweights:
            delta, Yinv = self._reweighted_step(form, J, nu, x0, delta, first=True)
        x, Yinv, it = self._iterate(form, x0 + delta, delta, Yinv, idx, z, roll, pitch, ba)
        self._angle_diff(x)
        self.x, self.P = x, 0.5 * (Yinv + Yinv.T)
        for i, _, _ in self._slow_states:
            self._slow_last[i] = float(x[i])
        self._roll, self._pitch = roll, pitch
        self._cap_yaw()
        return EKFUpdate(
            True,
            innov_rms,
            nis,
            dof,
            idx.size,
            used,
            reason='prior mismatch: per-sensor gate disabled' if prior_mismatch else '',
            iterations=it,
        )

    def _gate_sensors(self, idx, nu, J, var):
        """The per-sensor chi-square gate: (idx, nu, J, var, d2) of the sensors kept, d2 their
        squared Mahalanobis distances nu_i' S_i^-1 nu_i (None when neither the gate nor the
        robust weights need them), and whether the prior was judged wrong instead (then all
        are kept)."""
        if self.sensor_gate is None and self.robust == 'none':
            return idx, nu, J, var, None, False
        # S_i = J_i P_h J_i' + var_i I (P_h: the states h depends on).
        nh = self.n_h
        S = J @ self.P[:nh, :nh] @ J.transpose(0, 2, 1)
        S[:, [0, 1, 2], [0, 1, 2]] += var[:, None]
        d2 = np.einsum('ni,ni->n', nu, np.linalg.solve(S, nu[:, :, None])[:, :, 0])
        keep = d2 <= self._gate3
        if keep.sum() < max(self.min_sensors, (1.0 - self.max_rejected_fraction) * idx.size):
            return idx, nu, J, var, d2, True  # the prior is off, not most of the sensors
        if not keep.all():
            return idx[keep], nu[keep], J[keep], var[keep], d2[keep], False
        return idx, nu, J, var, d2, False

    def _reweighted_step(self, form, J, r, x, delta, first=False):
        """IRLS on one linearization (Karlgaard & Schaub, "Huber-based divided difference
        filtering", J. Guid. Control Dyn. 30(3), 2007: the robust update re-solves the linear
        regression with weights from its own residual): the weights from the linearized
        residual r - J delta after the step `delta`, the step re-solved with them, while a
        sensor's weight changes by more than _WEIGHT_TOL (at most max_reweights times). No model
        evaluation: the field and its Jacobian stay those at x. Returns (delta, Y^-1)."""
        nh = self.n_h
        Yinv = None
        for _ in range(self.max_reweights):
            r_lin = r - J @ delta[:nh]
            change = form.reweight(np.sqrt(np.einsum('ni,ni->n', r_lin, r_lin) / form.var))
            Y, g, _ = form.at(J, r, x, first=first)
            Yinv = np.linalg.inv(Y)
            delta = Yinv @ g
            if change <= _WEIGHT_TOL:
                break
        return delta, Yinv

    def _iterate(self, form, x, delta, Yinv, idx, z, roll, pitch, ba=None):
        """Further Gauss-Newton steps from x while the last step `delta` exceeds iterate_tol
        (position) or iterate_tol_yaw (angles); with robust weights each step first reweights
        from the residual at its iterate, then by _reweighted_step. Returns (x, Y^-1 at the last
        step, steps)."""
        it = 1
        s_sub, zs = self.sensors[idx], z[idx]
        while it < self.max_iterations and (
            delta[0] ** 2 + delta[1] ** 2 + delta[2] ** 2 > self.iterate_tol**2
            or np.abs(delta[_YAW : self.n_h]).max() > self.iterate_tol_yaw
        ):
            self._angle_diff(x)
            B, J = self._model(s_sub, x, roll, pitch, ba)
            r = zs - B
            if self.robust != 'none':
                form.reweight(np.sqrt(np.einsum('ni,ni->n', r, r) / form.var))
            Y, g, _ = form.at(J, r, x)
            Yinv = np.linalg.inv(Y)
            delta = Yinv @ g
            if self.robust != 'none' and self.max_reweights:
                delta, Yinv = self._reweighted_step(form, J, r, x, delta)
            x = x + delta
            it += 1
        return x, Yinv, it


class _InformationForm:
    """One update of TeamFilter in information form around the prior x0 (P0 = the filter's
    P): the field weighted by W = diag(w_i / sigma_i^2) per component (w_i the robust weights,
    1 until reweight) and, with estimate_tilt, the IMU's roll and pitch a measurement of std
    imu_tilt_noise."""

    def __init__(self, f, x0, var, roll, pitch) -> None:
        self.f, self.x0, self.nh, self.d = f, x0, f.n_h, f.dim
        self.var = var  # sigma_i^2 (T^2) of the sensors used
        self.w = np.ones(var.shape)  # robust weights w_i
        self.w3 = np.repeat(1.0 / var, 3)  # W = diag(w_i / sigma_i^2), per component
        self.Y0 = np.linalg.inv(f.P)
        self.w_imu = 1.0 / f.imu_tilt_noise**2 if f.estimate_tilt else 0.0
        self.z_imu = np.array([roll, pitch])

    def reweight(self, distance):
        """W from the robust weights of the normalized residuals `distance` (sigmas, per
        sensor); returns the largest change of a sensor's weight."""
        f = self.f
        w = robust_weight(distance, f.robust, f.robust_threshold)
        change = float(np.abs(w - self.w).max())
        self.w = w
        self.w3 = np.repeat(w / self.var, 3)
        return change

    def at(self, J, r, x, first=False):
        """Y and g = H' W r + H_imu' R^-1 r_imu + Y0 (x0 - x) at x."""
        nh, w_imu = self.nh, self.w_imu
        Hf = J.reshape(-1, nh)
        HtW = Hf.T * self.w3
        Y = self.Y0.copy()
        Y[:nh, :nh] += HtW @ Hf
        g = np.zeros(self.d) if first else self.Y0 @ self.f._angle_diff(self.x0 - x)
        g[:nh] += HtW @ r.reshape(-1)
        r_imu = None
        if w_imu:
            Y[_ROLL, _ROLL] += w_imu
            Y[_PITCH, _PITCH] += w_imu
            r_imu = self.z_imu - x[_ROLL : _PITCH + 1]
            r_imu[0] = wrap_angle(r_imu[0])
            g[_ROLL : _PITCH + 1] += w_imu * r_imu
        return Y, g, r_imu

    def nis(self, nu, g, delta, r_imu):
        """(NIS, dof) of the innovation nu (field) and r_imu (IMU angles) at the prior."""
        nuf = nu.reshape(-1)
        # Woodbury: nu' S^-1 nu = nu' W nu - g' Y^-1 g (field and IMU together).
        nis = float(nuf @ (self.w3 * nuf) - g @ delta)
        dof = nuf.size
        if self.w_imu:
            nis += float(self.w_imu * (r_imu @ r_imu))
            dof += 2
        return nis, dof
