"""A tracker written outside matatee_core, for test_loc_tracker (not a test module): what a new
filter takes is this one module and one loc_tracker.register line.

Constant-position Kalman filter on [p, yaw] whose measurement is the frame's LS solution
(loc_least_squares, refined from the estimate, Sec. V-B) with the LS covariance: predict
P += Q dt (x unchanged), update K = P (P + R)^-1, x += K nu, P = (I - K) P, NIS = nu' (P + R)^-1 nu
with 4 dof.
"""

import math

import numpy as np

from matatee_core.localization.ekf_paper import EKFUpdate
from matatee_core.localization.least_squares import wrap_angle


class ConstantPositionTracker:
    """position_noise (m^2/s), yaw_noise (rad^2/s): random-walk densities of Q."""

    default_nis_per_dof = 10.0
    weighted_residual = False

    def __init__(self, ctx, position_noise=1e-4, yaw_noise=1e-2, max_nfev=30):
        self.ls = ctx.ls
        self.sensor_noise = ctx.sensor_noise
        self.q = np.array([position_noise] * 3 + [yaw_noise], dtype=float)
        self.max_nfev = int(max_nfev)
        self.x = self.P = None
        self.roll = self.pitch = math.nan
        self.updates = 0

    @property
    def initialized(self):
        return self.x is not None

    @property
    def state(self):
        return self.x.copy()

    @property
    def covariance(self):
        return self.P.copy()

    def ls_sigma(self, z, actuator_field):
        return None

    def initialize(self, fix, roll, pitch):
        self.x, self.P = fix.x.copy(), np.array(fix.covariance, dtype=float)
        self.roll, self.pitch = roll, pitch
        return self.P.copy()

    def predict(self, dt, accel, gyro):
        self.P = self.P + np.diag(self.q * dt)

    def update(self, z, roll, pitch, mask, actuator_field):
        self.roll, self.pitch = roll, pitch
        n = int(mask.sum())
        if n < 2:
            return EKFUpdate(
                False, math.nan, math.nan, 0, 0, mask & False, reason='fewer than 2 sensors'
            )
        res = self.ls.refine(z, roll, pitch, self.x, mask=mask, max_nfev=self.max_nfev)
        if not res.success:
            return EKFUpdate(False, math.nan, math.nan, 4, n, mask.copy(), reason=res.reason)
        nu = res.x - self.x
        nu[3] = wrap_angle(nu[3])
        S = self.P + res.covariance
        K = np.linalg.solve(S.T, self.P.T).T  # P S^-1
        self.x = self.x + K @ nu
        self.x[3] = wrap_angle(self.x[3])
        P = (np.eye(4) - K) @ self.P
        self.P = 0.5 * (P + P.T)
        self.updates += 1
        return EKFUpdate(True, math.nan, float(nu @ np.linalg.solve(S, nu)), 4, n, mask.copy())

    def noise_variance(self, B, actuator_field, used, position):
        return np.full(B.shape[0], self.sensor_noise**2)
