"""Fitting the calibration sweep: actuator Br, axis tilt and flange offset,
robot base in {W}, and per-sensor gain matrices and offsets, by nonlinear
least squares on the model of calib_model, with uncertainties and an
identifiability report.

Data: the sweep's stationary actuator poses ("dwells"), each with the mean
array reading over the dwell and its standard error (`SweepData`,
`sweep_from_series` cuts them out of recorded time series).

Method. The readings are linear in the sensor parameters (G_i, o_i) once the
field B is known, so the problem is separable (Golub & Pereyra, SIAM J.
Numer. Anal. 10(2), 1973): for given global parameters theta (the 12 of
calib_model.GLOBAL_NAMES) each sensor's (G_i, o_i) is a weighted linear least
squares solve, and scipy.optimize.least_squares (Levenberg-Marquardt)
minimizes the projected residual over theta with Kaufman's Jacobian (BIT
15, 1975): J = P_i W G_i dB/dtheta, P_i the projector off the span of that
sensor's design [B^T 1]. At zero residual it is the exact Jacobian.

Uncertainty: the Fisher information N = J^T W^2 J of every free parameter
(global and per-sensor), W = 1 / sigma; covariance N^-1, scaled by the
reduced chi-square when that exceeds 1 (unmodelled error or noise above
the assumed sigma).

Identifiability. Each parameter has an a-priori tolerance (`PRIOR_SCALE`,
the spread the issue quotes: Br 2 %, axis 1 deg, flange 2 mm, base 3 mm /
0.5 deg, gains 2 %). In units of these, the eigen-decomposition of N gives
(a) numerically null directions (eigenvalue below null_rtol of the largest:
the sweep cannot see that combination at all) and (b) the marginal standard
deviation of every parameter. A parameter in a null direction, or whose
standard deviation exceeds `undetermined_std` (default 0.5) of its
tolerance, is NOT DETERMINED: it is held at its start (nominal) value,
reported as such, and the rest is refitted. The rank is the number of
non-null directions.

Gauge. Scaling every gain G_i by 1/s and Br by s leaves every reading
unchanged: when the gains and Br are fitted together their common scale is
a null direction. With gauge='array_scale' (default) it is fixed by the
sensors' factory sensitivity: the mean diagonal gain is 1 and Br is
determined in those units (status 'gauge'); with gauge=None Br is reported
not determined.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable

import numpy as np
import numpy.typing as npt

from matatee_core.calibration.arm_accuracy import (
    ARM_POSITION_STD,
    ARM_ROTATION_STD,
    ArmAccuracy,
    field_and_jacobians,
    field_with_pose_error,
    pose_error_names,
)
from matatee_core.calibration.common import fit_summary, freeze_arrays, solve_lm
from matatee_core.calibration.dwell import find_dwells, mean_pose, pose_noise
from matatee_core.calibration.limits import arm_and_placement_lines, limits
from matatee_core.calibration.model import (
    GLOBAL_NAMES,
    GLOBAL_UNITS,
    CalibParams,
    apply_sensor_model,
    flange_poses_from_magnet_poses,
    global_vector,
    sweep_true_field,
    sweep_true_field_and_jacobian,
    with_global,
)
from matatee_core.calibration.placement import SensorPlacement
from matatee_core.validate import nonneg

__all__ = [
    'CalibrationError',
    'SweepData',
    'ParameterEstimate',
    'SweepFit',
    'PRIOR_SCALE',
    'FIT_GROUPS',
    'parse_fit',
    'sweep_from_series',
    'find_dwells',
    'fit_sweep',
    'sweep_residuals',
    'format_sweep_report',
]


class CalibrationError(ValueError):
    """Data that cannot calibrate (too few poses, no usable sensors, ...)."""


#: A-priori tolerance of each global parameter (the issue's spreads); the
#: identifiability test measures uncertainties in these units. Remanence is
#: relative (x Br), the others absolute.
PRIOR_SCALE = {
    'actuator.remanence': 0.02,
    'actuator.axis_tilt_x': math.radians(1.0),
    'actuator.axis_tilt_y': math.radians(1.0),
    'actuator.offset_x': 0.002,
    'actuator.offset_y': 0.002,
    'actuator.offset_z': 0.002,
    'base.x': 0.003,
    'base.y': 0.003,
    'base.z': 0.003,
    'base.rot_x': math.radians(0.5),
    'base.rot_y': math.radians(0.5),
    'base.rot_z': math.radians(0.5),
}
GAIN_SCALE = 0.02  # per gain-matrix entry
OFFSET_SCALE = 1e-6  # T per offset component

FIT_GROUPS = {
    'actuator': GLOBAL_NAMES[0:6],
    'base': GLOBAL_NAMES[6:12],
    'sensors': ('sensors',),
}


def parse_fit(fit: str | Iterable[str]) -> tuple[list[int], bool]:
    """Global parameter indices and whether the gain matrices are fitted,
    from group names ('actuator', 'base', 'sensors') and/or parameter names
    (GLOBAL_NAMES), as a list or a comma-separated string."""
    items = fit.split(',') if isinstance(fit, str) else list(fit)
    names = []
    for it in (s.strip() for s in items):
        if not it:
            continue
        if it in FIT_GROUPS:
            names.extend(FIT_GROUPS[it])
        elif it in GLOBAL_NAMES:
            names.append(it)
        else:
            raise ValueError(
                f'fit: unknown group or parameter {it!r}; groups: '
                f'{sorted(FIT_GROUPS)}, parameters: {list(GLOBAL_NAMES)}'
            )
    if not names:
        raise ValueError(f'fit: nothing to fit in {fit!r}')
    idx = sorted({GLOBAL_NAMES.index(n) for n in names if n != 'sensors'})
    return idx, 'sensors' in names


# ------------------------------------------------------------------ data
@dataclasses.dataclass(frozen=True)
class SweepData:
    """The sweep as the fit sees it.

    sensors (N, 3) m, {W}. flange_poses (K, 4, 4): T_BF of each dwell.
    field (K, N, 3) T: mean reading per dwell (NaN where unusable).
    mask (K, N) bool: usable (not saturated / invalid during the dwell).
    sigma (K, N) T: standard error of each mean, per axis.
    radius, length (m): the actuator cylinder. source: where it came from.
    """

    sensors: np.ndarray
    flange_poses: np.ndarray
    field: np.ndarray
    mask: np.ndarray
    sigma: np.ndarray
    radius: float
    length: float
    source: str = ''

    def __post_init__(self) -> None:
        s = np.asarray(self.sensors, float)
        if s.ndim != 2 or s.shape[1] != 3 or not np.isfinite(s).all():
            raise ValueError(f'SweepData.sensors must be finite (N, 3), got shape {s.shape}')
        T = np.asarray(self.flange_poses, float)
        if T.ndim != 3 or T.shape[1:] != (4, 4) or not np.isfinite(T).all():
            raise ValueError(
                f'SweepData.flange_poses must be finite (K, 4, 4), got shape {T.shape}'
            )
        K, N = T.shape[0], s.shape[0]
        f = np.asarray(self.field, float)
        m = np.asarray(self.mask, bool)
        sg = np.asarray(self.sigma, float)
        if f.shape != (K, N, 3):
            raise ValueError(f'SweepData.field must have shape {(K, N, 3)}, got {f.shape}')
        if m.shape != (K, N) or sg.shape != (K, N):
            raise ValueError(
                f'SweepData.mask and sigma must have shape {(K, N)}, got {m.shape} and {sg.shape}'
            )
        m = m & np.isfinite(f).all(axis=2) & np.isfinite(sg) & (sg > 0)
        for name in ('radius', 'length'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f'SweepData.{name} must be a positive number, got {v!r}')
        freeze_arrays(
            self, (('sensors', s), ('flange_poses', T), ('field', f), ('mask', m), ('sigma', sg))
        )

    @property
    def n_poses(self) -> int:
        return int(self.flange_poses.shape[0])

    @property
    def n_sensors(self) -> int:
        return int(self.sensors.shape[0])


def sweep_from_series(
    t_array: npt.ArrayLike,
    field: npt.ArrayLike,
    status: npt.ArrayLike,
    t_pose: npt.ArrayLike,
    p_a: npt.ArrayLike,
    R_a: npt.ArrayLike,
    sensors: npt.ArrayLike,
    base_transform: npt.ArrayLike,
    flange_to_magnet_tf: npt.ArrayLike,
    radius: float,
    length: float,
    *,
    noise_std: float,
    settle: float = 0.2,
    min_duration: float = 0.5,
    min_samples: int = 5,
    source: str = '',
    pos_tol: float = 2e-5,
    ang_tol: float = 1e-4,
    window: float = 0.1,
) -> SweepData:
    """SweepData from recorded series: array samples (t_array (S,), field
    (S, N, 3) T, status (S, N), 0 = OK) and reported actuator poses (t_pose
    (M,), p_a (M, 3), R_a (M, 3, 3)), computed by the driver with
    base_transform T_WB and flange_to_magnet_tf T_FA (4 x 4 each; the
    calibration in force when the bag was recorded).

    Each dwell (find_dwells) loses its first `settle` s (the arm settling,
    the sensors' filters); the array samples inside are averaged per sensor
    over samples with status OK. sigma = max(noise_std, sample std) /
    sqrt(n). A sensor with fewer than min_samples OK samples in a dwell is
    masked there. The dwell's pose is the mean of the reported ones in that
    averaged window (calib_dwell.mean_pose: a noisy pose stream's noise averages
    down with the field's). pos_tol (m), ang_tol (rad), window (s): the dwell
    detection's (calib_dwell.find_dwells).
    """
    ta, F, st = _check_series(t_array, field, status, noise_std)
    settle = nonneg(settle, 'settle')
    min_duration = nonneg(min_duration, 'min_duration')
    tp = np.asarray(t_pose, float)
    pa, Ra = np.asarray(p_a, float), np.asarray(R_a, float)
    dwells = find_dwells(
        tp,
        pa,
        Ra,
        pos_tol=pos_tol,
        ang_tol=ang_tol,
        min_duration=min_duration + settle,
        window=window,
    )
    means, masks, sigmas, poses = [], [], [], []
    for t0, t1, k in dwells:
        sel = (ta >= t0 + settle) & (ta <= t1)
        if sel.sum() < min_samples:
            continue
        mean, good, sigma = _dwell_mean(F[sel], st[sel], noise_std, min_samples)
        means.append(mean)
        masks.append(good)
        sigmas.append(sigma)
        poses.append(_dwell_pose(tp, pa, Ra, t0 + settle, t1, k))
    if not poses:
        raise CalibrationError(
            f'{source or "data"}: no stationary actuator poses of at least '
            f'{min_duration + settle:.2f} s with array samples ({len(dwells)} still interval(s) '
            f'in {tp.size} reported poses; pose noise {_noise_text(pa, Ra)}; tolerances '
            f'{pos_tol:g} m, {ang_tol:g} rad)'
        )
    T = flange_poses_from_magnet_poses(
        np.array([p for p, _ in poses]),
        np.array([R for _, R in poses]),
        base_transform,
        flange_to_magnet_tf,
    )
    return SweepData(
        np.asarray(sensors, float),
        T,
        np.array(means),
        np.array(masks),
        np.array(sigmas),
        float(radius),
        float(length),
        source,
    )


def _check_series(t_array, field, status, noise_std):
    """(t (S,), field (S, N, 3), status (S, N)) as arrays; ValueError for a shape mismatch or
    a noise_std that is not positive."""
    ta = np.asarray(t_array, float)
    F = np.asarray(field, float)
    st = np.asarray(status)
    S = ta.shape[0]
    if F.ndim != 3 or F.shape[0] != S or F.shape[2] != 3 or st.shape != F.shape[:2]:
        raise ValueError(
            f'field must be (S, N, 3) and status (S, N) for S = {S} samples, '
            f'got {F.shape} and {st.shape}'
        )
    if not (math.isfinite(noise_std) and noise_std > 0):
        raise ValueError(f'noise_std must be positive, got {noise_std!r}')
    return ta, F, st


def _dwell_mean(f, st, noise_std, min_samples):
    """One dwell's samples f (S, N, 3), status (S, N) -> per sensor the mean over OK samples
    (NaN with fewer than min_samples), whether it has enough, and its standard error
    max(noise_std, sample std) / sqrt(n)."""
    ok = (st == 0) & np.isfinite(f).all(axis=2)
    n = ok.sum(axis=0)
    fz = np.where(ok[..., None], f, 0.0)
    mean = fz.sum(axis=0) / np.maximum(n, 1)[:, None]
    var = (np.where(ok[..., None], f - mean, 0.0) ** 2).sum(axis=0) / np.maximum(n - 1, 1)[:, None]
    sd = np.sqrt(var.mean(axis=1))
    good = n >= min_samples
    sigma = np.maximum(noise_std, sd) / np.sqrt(np.maximum(n, 1))
    return np.where(good[:, None], mean, np.nan), good, sigma


def _dwell_pose(tp, p, R, t_start, t_end, k):
    """(position, rotation): the mean of the reported poses in the averaged window [t_start,
    t_end] (not the run's first sample: an arm settling within pos_tol still moves up to
    20 um after the run begins, ~1 uT next to the magnet); the one nearest its middle, not
    before the run's first sample k, when the window holds none."""
    sel = (tp >= t_start) & (tp <= t_end)
    if sel.any():
        return mean_pose(p[sel], R[sel])
    t_mid = 0.5 * (t_start + t_end)
    j = min(max(int(np.argmin(np.abs(tp - t_mid))), k), len(tp) - 1)
    return p[j], R[j]


def _noise_text(p, R):
    sp, sa = pose_noise(p, R)
    return f'{sp * 1e3:.3g} mm, {sa:.3g} rad per sample'


# ------------------------------------------------------------------ result
@dataclasses.dataclass(frozen=True)
class ParameterEstimate:
    """One global parameter. value None = not determined (the sweep cannot
    fix it; the calibration keeps `start`). status: 'fitted', 'gauge'
    (fixed by the array-scale gauge), 'held' (not asked for), or
    'not_determined'. std in the parameter's unit (None unless fitted or
    gauge)."""

    name: str
    unit: str
    start: float
    value: float | None
    std: float | None
    status: str

    @property
    def determined(self) -> bool:
        return self.status in ('fitted', 'gauge')


@dataclasses.dataclass(frozen=True)
class SweepFit:
    """Outcome of fit_sweep.

    params: CalibParams to use (not-determined parameters at their start
    values). estimates: {name: ParameterEstimate} for GLOBAL_NAMES.
    gain_std (N, 3, 3), offset_std (N, 3): 1-sigma of the sensor parameters
    (NaN where not determined); gain_status, offset_status (N,): 'fitted' |
    'held' | 'not_determined' | 'unused'. residual_before / residual_after
    (N,) T: RMS of reading minus model over the sensor's dwells and axes,
    with the start and the fitted parameters (offsets refitted in both:
    they carry the background). noise (N,) T: RMS standard error of those
    means (what a perfect model leaves). chi2, dof. rank_requested of
    n_requested: rank of the Jacobian of everything asked for, at the start;
    rank of n_free: after holding what is not determined (the final fit).
    eigenvalues: of the globals' Schur complement (scaled units).
    not_determined: names. null_directions: [{name: weight}] among the
    globals at the start (after the gauge). gauge: '' or a description.
    arm: the prior of the per-dwell pose errors (None: poses taken as exact); pose_error (K, 6)
    and pose_error_std (K, 6): each dwell's fitted magnet pose error (dp m, dw rad, {W};
    calibration/arm_accuracy.py) and its 1-sigma (zeros / empty without arm). placement: the
    prior of the sensor offsets (None: the geometry taken as exact); sensor_position_offset,
    sensor_position_std (N, 3) m, {W}: each sensor's fitted offset from the geometry and its
    1-sigma (calibration/placement.py); placement_status (N,): 'fitted', 'prior_only' (the
    sweep does not determine it: std above undetermined_std of the prior), 'held' (no
    placement model) or 'unused'.
    """

    params: CalibParams
    estimates: dict
    gain_std: np.ndarray
    offset_std: np.ndarray
    gain_status: tuple
    offset_status: tuple
    residual_before: np.ndarray
    residual_after: np.ndarray
    noise: np.ndarray
    chi2: float
    dof: int
    rank: int
    n_free: int
    rank_requested: int
    n_requested: int
    eigenvalues: np.ndarray
    not_determined: tuple
    null_directions: tuple
    gauge: str
    arm: ArmAccuracy | None
    pose_error: np.ndarray
    pose_error_std: np.ndarray
    placement: SensorPlacement | None
    sensor_position_offset: np.ndarray
    sensor_position_std: np.ndarray
    placement_status: tuple
    n_poses: int
    nfev: int
    success: bool
    message: str
    source: str = ''


# ------------------------------------------------------------------ internals
class _Problem:
    """The sweep with a choice of free parameters; evaluates residuals,
    Jacobians and the information matrix."""

    def __init__(
        self, data, start, free_global, free_gain, R_ref, arm=None, placement=None
    ) -> None:
        self.d = data
        self.start = start
        self.R_ref = R_ref
        self.theta0 = global_vector(start, R_ref)
        self.free = list(free_global)
        self.free_gain = np.asarray(free_gain, bool)  # (N,)
        self.used = data.mask.sum(axis=0) > 0  # sensors with any data
        self.scale_g = np.array(
            [
                PRIOR_SCALE[n] * (abs(self.theta0[0]) if i == 0 else 1.0)
                for i, n in enumerate(GLOBAL_NAMES)
            ]
        )
        # after the free globals in x, the parameters with a prior ("nuisance"): the per-dwell
        # pose errors (calibration/arm_accuracy.py), then the sensor placement coordinates
        # (calibration/placement.py)
        self.arm, self.placement = arm, placement
        self.n_err = 0 if arm is None else 6 * data.n_poses
        self.n_pl = 0 if placement is None else placement.n_params
        self.nuis_scale = np.concatenate(
            [
                np.zeros(0) if arm is None else np.tile(arm.scale, data.n_poses),
                np.full(self.n_pl, 0.0 if placement is None else placement.std),
            ]
        )

    @property
    def n_nuis(self):
        return self.n_err + self.n_pl

    @property
    def x0(self):
        return np.concatenate([self.theta0[self.free], np.zeros(self.n_nuis)])

    @property
    def x_scale(self):
        """A-priori tolerance of every entry of x (the free globals, then the nuisance)."""
        return np.concatenate([self.scale_g[self.free], self.nuis_scale])

    @property
    def names(self):
        return (
            [GLOBAL_NAMES[j] for j in self.free]
            + (pose_error_names(self.d.n_poses) if self.arm is not None else [])
            + [f'placement.c{m}' for m in range(self.n_pl)]
        )

    def theta(self, x):
        th = self.theta0.copy()
        th[self.free] = x[: len(self.free)]
        return th

    def pose_error(self, x):
        """(K, 6) per-dwell pose errors of x (zeros without the arm model)."""
        if self.arm is None:
            return np.zeros((self.d.n_poses, 6))
        nf = len(self.free)
        return np.asarray(x[nf : nf + self.n_err], float).reshape(-1, 6)

    def sensor_offsets(self, x):
        """(N, 3) m: the sensors' placement offsets of x (zeros without the placement model)."""
        if self.placement is None:
            return np.zeros((self.d.n_sensors, 3))
        return self.placement.offsets(x[len(self.free) + self.n_err :])

    def data_at(self, x):
        """The sweep with the sensors where x places them."""
        if self.placement is None:
            return self.d
        return dataclasses.replace(self.d, sensors=self.d.sensors + self.sensor_offsets(x))

    def params(self, x):
        return with_global(self.start, self.theta(x), self.R_ref)

    def field_of(self, params, x):
        """The actuator field (K, N, 3) T for params with x's pose errors and placement."""
        d = self.d
        if self.n_nuis == 0:
            return sweep_true_field(d.sensors, d.flange_poses, params, d.radius, d.length)
        return field_with_pose_error(self.data_at(x), params, self.pose_error(x))

    def field(self, x):
        return self.field_of(self.params(x), x)

    def field_and_jacobian(self, x):
        """B (K, N, 3) and dB/dx (K, N, 3, len(x))."""
        d = self.d
        p = self.params(x)
        if self.n_nuis == 0:
            B, J = sweep_true_field_and_jacobian(
                d.sensors, d.flange_poses, p, d.radius, d.length, self.R_ref
            )
            return B, J[..., self.free]
        B, J, Je = field_and_jacobians(self.data_at(x), p, self.R_ref, self.pose_error(x))
        nf, K = len(self.free), d.n_poses
        Jx = np.zeros(B.shape + (nf + self.n_nuis,))
        Jx[..., :nf] = J[..., self.free]
        if self.arm is not None:
            for k in range(K):
                Jx[k, ..., nf + 6 * k : nf + 6 * k + 6] = Je[k]
        if self.placement is not None:
            Jx[..., nf + self.n_err :] = self.placement.jacobian(Je[..., :3])
        return B, Jx

    def prior_residual(self, x):
        """The nuisance in units of their prior std (the prior's rows of the residual)."""
        return np.asarray(x[len(self.free) :], float) / self.nuis_scale

    # per-sensor weighted linear solve on the design [B^T 1] or [1]
    def _sensor_solve(self, i, B, held_gain):
        d = self.d
        rows = d.mask[:, i]
        w = 1.0 / d.sigma[rows, i]
        y = d.field[rows, i, :]
        Bi = B[rows, i, :]
        if self.free_gain[i]:
            X = np.column_stack([Bi, np.ones(Bi.shape[0])])
            fixed = np.zeros_like(y)
        else:
            X = np.ones((Bi.shape[0], 1))
            fixed = Bi @ held_gain[i].T
        Xw = X * w[:, None]
        Q, Rq = np.linalg.qr(Xw)
        rhs = (y - fixed) * w[:, None]
        c = np.linalg.lstsq(Rq, Q.T @ rhs, rcond=None)[0]
        r = rhs - Q @ (Q.T @ rhs)  # whitened data-minus-model residual
        if self.free_gain[i]:
            G, o = c[:3].T, c[3]
        else:
            G, o = held_gain[i], c[0]
        return rows, w, Q, -r, G, o

    def solve_linear(self, B):
        """Per-sensor (G, o) for the field B (K, N, 3); returns (gains,
        offsets, whitened residual vector, per-sensor parts)."""
        N = self.d.n_sensors
        G = np.array(self.start.sensor_gain)
        o = np.array(self.start.sensor_offset)
        parts, res = [], []
        for i in range(N):
            if not self.used[i]:
                parts.append(None)
                continue
            rows, w, Q, r, Gi, oi = self._sensor_solve(i, B, self.start.sensor_gain)
            G[i], o[i] = Gi, oi
            parts.append((rows, w, Q))
            res.append(r.ravel())
        return G, o, np.concatenate(res) if res else np.zeros(0), parts

    def fun(self, x):
        r = self.solve_linear(self.field(x))[2]
        return np.concatenate([r, self.prior_residual(x)]) if self.n_nuis else r

    def jac(self, x):
        B, J = self.field_and_jacobian(x)
        G, _, _, parts = self.solve_linear(B)
        n = J.shape[-1]
        blocks = []
        for i, part in enumerate(parts):
            if part is None:
                continue
            rows, w, Q = part
            Ji = np.einsum('ab,kbj->kaj', G[i], J[rows, i]) * w[:, None, None]
            flat = Ji.reshape(Ji.shape[0], -1)
            flat = flat - Q @ (Q.T @ flat)
            blocks.append(flat.reshape(Ji.shape).reshape(-1, n))
        if self.n_nuis:
            prior = np.zeros((self.n_nuis, n))
            prior[:, len(self.free) :] = np.diag(1.0 / self.nuis_scale)
            blocks.append(prior)
        return np.vstack(blocks)

    def information(self, x):
        """Fisher information J^T W^2 J of the free parameters in scaled units
        (each parameter divided by its a-priori tolerance), in blocks: A
        (nf, nf) global-global; per used sensor (i, D (m, m), C (nf, 3, m)) with
        D the information of one axis' linear parameters [G_a0 G_a1 G_a2 o_a]
        (or [o_a]; the same for the three axes) and C the global-linear cross
        terms per axis. Also the whitened residual r and the solved G, o."""
        d = self.d
        B, J = self.field_and_jacobian(x)
        G, o, r, _ = self.solve_linear(B)
        sg = self.x_scale
        nf = sg.size
        A = np.zeros((nf, nf))
        if self.n_nuis:  # the nuisance's prior: unit information in scaled units
            A[len(self.free) :, len(self.free) :] = np.eye(self.n_nuis)
            r = np.concatenate([r, self.prior_residual(x)])
        blocks = []
        for i in range(d.n_sensors):
            if not self.used[i]:
                continue
            rows = d.mask[:, i]
            w = 1.0 / d.sigma[rows, i]
            Bi = B[rows, i, :]
            Jg = np.einsum('ab,kbj->kaj', G[i], J[rows, i]) * (w[:, None, None] * sg)
            if self.free_gain[i]:
                Xs = np.column_stack([Bi * GAIN_SCALE, np.full(Bi.shape[0], OFFSET_SCALE)])
            else:
                Xs = np.full((Bi.shape[0], 1), OFFSET_SCALE)
            Xs = Xs * w[:, None]
            Jf = Jg.reshape(-1, nf)
            A += Jf.T @ Jf
            C = np.einsum('kaj,km->jam', Jg, Xs)
            blocks.append((i, Xs.T @ Xs, C))
        return A, blocks, r, G, o


@dataclasses.dataclass
class _Analysis:
    ref: float  # largest eigenvalue of A (scale of the problem)
    S: np.ndarray  # Schur complement: information of the globals alone
    lam: np.ndarray  # eigenvalues of S_g (S with the pose errors eliminated)
    V: np.ndarray
    null: np.ndarray  # bool per eigenvalue of S_g
    Sinv: np.ndarray  # covariance of the globals (scaled; on the non-null space)
    std_g: np.ndarray  # scaled marginal std of the globals (inf: in a null direction)
    part_g: np.ndarray  # null-space participation of each global
    Dinv: dict  # sensor i -> (m, m) inverse of D (non-null part)
    std_s: dict  # sensor i -> (3, m) scaled marginal std
    singular: list  # sensors whose D is singular
    rank: int


def _analyse(A, blocks, null_rtol, n_g=None):
    """Identifiability of the free parameters from the information blocks:
    per-sensor blocks first, the Schur complement S = A - sum C D^-1 C^T for
    the globals, marginal standard deviations of everything (scaled units;
    inf for a parameter in a null direction).

    The first n_g parameters (default all) are the globals; the rest are the per-dwell pose
    errors, whose prior makes their block of S invertible: they are eliminated too (S_g =
    S_gg - S_ge S_ee^-1 S_eg), the null directions are those of S_g (what the sweep cannot see
    with the pose errors free within their prior), and Sinv is the covariance of all of them."""
    nf = A.shape[0]
    n_g = nf if n_g is None else int(n_g)
    ref = float(np.linalg.eigvalsh(A[:n_g, :n_g])[-1]) if n_g else 1.0
    S = A.copy()
    Dinv, singular, rank = {}, [], 0
    for i, D, C in blocks:
        lam, V = np.linalg.eigh(D)
        ok = lam > null_rtol * max(lam[-1], 1e-300)
        if not ok.all():
            singular.append(i)
        Di = (V[:, ok] / lam[ok]) @ V[:, ok].T
        Dinv[i] = Di
        rank += 3 * int(ok.sum())
        for a in range(3):
            S -= C[:, a] @ Di @ C[:, a].T
    S = 0.5 * (S + S.T)
    Ee_inv = np.linalg.inv(S[n_g:, n_g:]) if nf > n_g else np.zeros((0, 0))
    Bge = S[:n_g, n_g:]
    Sg = S[:n_g, :n_g] - Bge @ Ee_inv @ Bge.T
    Sg = 0.5 * (Sg + Sg.T)
    rank += nf - n_g
    if n_g:
        lam, V = np.linalg.eigh(Sg)
        null = lam <= null_rtol * max(ref, 1e-300)
        good = ~null
        Sg_inv = (V[:, good] / lam[good]) @ V[:, good].T
        part = (V[:, null] ** 2).sum(axis=1)
        rank += int(good.sum())
    else:
        lam, V, null = np.zeros(0), np.zeros((0, 0)), np.zeros(0, bool)
        Sg_inv, part = np.zeros((0, 0)), np.zeros(0)
    X = Ee_inv @ Bge.T  # (n_e, n_g)
    Sinv = np.block([[Sg_inv, -Sg_inv @ X.T], [-X @ Sg_inv, Ee_inv + X @ Sg_inv @ X.T]])
    part = np.concatenate([part, np.zeros(nf - n_g)])
    std_g = np.where(part > 1e-6, np.inf, np.sqrt(np.maximum(np.diag(Sinv), 0.0)))
    std_s = {}
    for i, D, C in blocks:
        Di = Dinv[i]
        sd = np.empty((3, D.shape[0]))
        for a in range(3):
            X = Di @ C[:, a].T  # (m, nf)
            cov = Di + X @ Sinv @ X.T
            sd[a] = np.sqrt(np.maximum(np.diag(cov), 0.0))
        if i in singular:
            sd[:] = np.inf
        std_s[i] = sd
    return _Analysis(ref, S, lam, V, null, Sinv, std_g, part, Dinv, std_s, singular, rank)


def _rms_per_sensor(data, params, B=None):
    """RMS (N,) of reading minus model with params' gains and the best
    offsets (the offsets carry the background), over each sensor's dwells; B (K, N, 3): the
    actuator field to use (default: params' at the sweep's poses and sensors)."""
    if B is None:
        B = sweep_true_field(data.sensors, data.flange_poses, params, data.radius, data.length)
    pred = apply_sensor_model(B, params.sensor_gain, np.zeros_like(params.sensor_offset))
    out = np.full(data.n_sensors, np.nan)
    for i in range(data.n_sensors):
        rows = data.mask[:, i]
        if not rows.any():
            continue
        w2 = 1.0 / data.sigma[rows, i] ** 2
        r = data.field[rows, i] - pred[rows, i]
        o = (r * w2[:, None]).sum(axis=0) / w2.sum()
        out[i] = math.sqrt(float(np.mean((r - o) ** 2)))
    return out


def sweep_residuals(data: SweepData, params: CalibParams) -> npt.NDArray[np.float64]:
    """(before-style) RMS per sensor (N,) T of data minus model for params,
    offsets refitted per sensor (see SweepFit.residual_before)."""
    return _rms_per_sensor(data, params)


# ------------------------------------------------------------------ the fit
@dataclasses.dataclass
class _Choice:
    """What fit_sweep frees (step 1): held, global indices held at the start value; nd, those
    not (individually) determined; gain_free / gain_nd (N,), sensors whose gain matrix is fitted
    / not determined; gauge_on, Br fixed by the array-scale gauge; null_dirs, rank0 of n0: the
    null directions and the rank at the start, before anything is held."""

    held: set
    nd: set
    gain_free: np.ndarray
    gain_nd: np.ndarray
    gauge_on: bool = False
    null_dirs: tuple | None = None
    rank0: int | None = None
    n0: int | None = None

    def free(self, free_global):
        return [j for j in free_global if j not in self.held]

    def hold_gains(self, sensors):
        """The gains of these sensors are not determined; the gauge goes with the last gain."""
        self.gain_free[sensors] = False
        self.gain_nd[sensors] = True
        if self.gauge_on and not self.gain_free.any():  # no gains left to carry the scale
            self.gauge_on = False
            self.held.discard(0)


def _check_fit_arguments(data, start, gauge, undetermined_std):
    if not isinstance(data, SweepData):
        raise ValueError(f'data must be a SweepData, got {type(data).__name__}')
    if not isinstance(start, CalibParams):
        raise ValueError(f'start must be a CalibParams, got {type(start).__name__}')
    if start.n_sensors != data.n_sensors:
        raise ValueError(f'start has {start.n_sensors} sensors, the data {data.n_sensors}')
    if gauge not in ('array_scale', None):
        raise ValueError(f"gauge must be 'array_scale' or None, got {gauge!r}")
    if not (undetermined_std > 0):
        raise ValueError(f'undetermined_std must be > 0, got {undetermined_std!r}')


def _check_data_can_calibrate(data, min_poses):
    """CalibrationError for too few poses or no usable reading."""
    src = data.source or 'sweep'
    if data.n_poses < min_poses:
        raise CalibrationError(
            f'{src}: only {data.n_poses} stationary actuator poses, need at least {min_poses}'
        )
    if not (data.mask.sum(axis=0) > 0).any():
        raise CalibrationError(
            f'{src}: no sensor has a usable reading in any pose (all saturated or invalid)'
        )


def _n_linear(blocks):
    """Number of free sensor parameters (three axes per block)."""
    return sum(3 * D.shape[0] for _, D, _ in blocks)


def _null_directions(names, an):
    """The null directions of the globals (and pose errors) as {name: weight} (weights above
    0.05)."""
    return tuple(
        {
            names[k]: round(float(an.V[k, j]), 3)
            for k in np.argsort(-np.abs(an.V[:, j]))
            if abs(an.V[k, j]) > 0.05
        }
        for j in np.flatnonzero(an.null)
    )


def _hold_one_more(ch, prob, A, an, gauge, undetermined_std):
    """One step of the identifiability test at the start: hold, in this order, the gains of
    sensors with a singular block, Br when the gains' scale explains it (the gauge), the
    globals above undetermined_std (the one with the largest null share first), the gains
    above it. False when nothing is left to hold."""
    sing = [i for i in an.singular if ch.gain_free[i]]
    if sing:  # too few / too alike poses for a gain matrix
        ch.hold_gains(sing)
        return True
    if gauge == 'array_scale' and not ch.gauge_on and 0 in prob.free and ch.gain_free.any():
        k = prob.free.index(0)
        if an.S[k, k] <= 1e-8 * A[k, k]:  # Br is explained by the gains' scale
            ch.gauge_on = True
            ch.held.add(0)
            return True
    if ch.null_dirs is None:
        ch.null_dirs = _null_directions(prob.names, an)
    bad = [k for k in range(len(prob.free)) if an.std_g[k] > undetermined_std]
    if bad:
        ch.nd.update(prob.free[k] for k in bad)
        worst = max(bad, key=lambda k: (an.part_g[k], an.std_g[k]))
        ch.held.add(prob.free[worst])
        return True
    sbad = [i for i, sd in an.std_s.items() if ch.gain_free[i] and (sd > undetermined_std).any()]
    if sbad:
        ch.hold_gains(sbad)
        return True
    return False


def _choose_free(
    data, start, free_global, fit_gains, gauge, undetermined_std, null_rtol, arm, placement
):
    """Step 1 of fit_sweep: what the sweep determines, from the information at the start."""
    N = data.n_sensors
    used = data.mask.sum(axis=0) > 0
    ch = _Choice(set(), set(), np.full(N, bool(fit_gains)) & used, np.zeros(N, bool))
    for _ in range(4 * N + 30):
        prob = _Problem(
            data, start, ch.free(free_global), ch.gain_free, start.base_rotation, arm, placement
        )
        A, blocks, _, _, _ = prob.information(prob.x0)
        an = _analyse(A, blocks, null_rtol, len(prob.free))
        if ch.rank0 is None:
            ch.rank0 = an.rank
            ch.n0 = prob.x0.size + _n_linear(blocks)
        if not _hold_one_more(ch, prob, A, an, gauge, undetermined_std):
            break
    return ch


@dataclasses.dataclass
class _Solution:
    """Step 3 of fit_sweep: the information at the solution x. gain_std (N, 3, 3), offset_std
    (N, 3) and gstd {global index: std} are 1-sigma scaled by factor = sqrt(max(1, chi2/dof))."""

    an: _Analysis
    blocks: list
    G: np.ndarray
    o: np.ndarray
    chi2: float
    n_free: int
    dof: int
    factor: float
    gain_std: np.ndarray
    offset_std: np.ndarray
    gstd: dict
    pose_error_std: np.ndarray  # (K, 6) or (0, 6) without the arm model
    placement_std: np.ndarray  # (N, 3) m, zeros without the placement model


def _covariance(prob, x, null_rtol):
    A, blocks, r, G, o = prob.information(x)
    an = _analyse(A, blocks, null_rtol, len(prob.free))
    chi2 = float(r @ r)
    n_free = x.size + _n_linear(blocks)
    dof = max(int(r.size) - n_free, 1)
    factor = math.sqrt(max(1.0, chi2 / dof))
    N = prob.d.n_sensors
    gain_std = np.full((N, 3, 3), np.nan)
    offset_std = np.full((N, 3), np.nan)
    for i, D, _ in blocks:
        sd = an.std_s[i] * factor
        if D.shape[0] == 4:
            gain_std[i] = sd[:, :3] * GAIN_SCALE
        offset_std[i] = sd[:, -1] * OFFSET_SCALE
    gstd = {j: float(an.std_g[k] * factor * prob.scale_g[j]) for k, j in enumerate(prob.free)}
    nf = len(prob.free)
    sd = an.std_g[nf:] * factor * prob.nuis_scale
    pe_std = sd[: prob.n_err].reshape(-1, 6)
    pl_std = np.zeros((prob.d.n_sensors, 3))
    if prob.placement is not None:
        k = nf + prob.n_err
        cov = an.Sinv[k:, k:] * factor**2 * prob.placement.std**2
        pl_std = prob.placement.offset_std(cov)
    return _Solution(
        an, blocks, G, o, chi2, n_free, dof, factor, gain_std, offset_std, gstd, pe_std, pl_std
    )


def _fix_array_scale(prob, sol, theta):
    """The array-scale gauge: mean diagonal gain = 1, so G /= s and Br *= s, with var(s) from
    the gains' covariance (Sum_i c^T D_i^-1 c + u^T S^-1 u, u = Sum_i C_i D_i^-1 c; scaled
    units). Updates sol's gains and their std, theta[0] and its std; returns the description."""
    an = sol.an
    fg = [(i, D, C) for i, D, C in sol.blocks if D.shape[0] == 4]
    n_g = len(fg)
    s = float(np.mean([np.trace(sol.G[i]) / 3.0 for i, _, _ in fg]))
    var, u = 0.0, np.zeros(prob.x0.size)
    for i, D, C in fg:
        Di = an.Dinv[i]
        for a_ in range(3):
            c = np.zeros(4)
            c[a_] = GAIN_SCALE / (3.0 * n_g)
            var += float(c @ Di @ c)
            u += C[:, a_] @ (Di @ c)
    var += float(u @ an.Sinv @ u)
    idx = [i for i, _, _ in fg]
    sol.G[idx] = sol.G[idx] / s
    sol.gain_std[idx] = sol.gain_std[idx] / s
    theta[0] = theta[0] * s
    sol.gstd[0] = abs(prob.theta0[0]) * math.sqrt(max(var, 0.0)) * sol.factor
    return f'array_scale (mean diagonal gain = 1; raw scale s = {s:.6f})'


def _estimates(prob, theta, ch, gstd):
    """{name: ParameterEstimate} for GLOBAL_NAMES."""
    estimates = {}
    for j, name in enumerate(GLOBAL_NAMES):
        if j in ch.nd:
            status, val, e = 'not_determined', None, None
        elif j == 0 and ch.gauge_on:
            status, val, e = 'gauge', float(theta[0]), gstd[0]
        elif j in prob.free:
            status, val, e = 'fitted', float(theta[j]), gstd[j]
        else:
            status, val, e = 'held', float(prob.theta0[j]), None
        estimates[name] = ParameterEstimate(
            name, GLOBAL_UNITS[j], float(prob.theta0[j]), val, e, status
        )
    return estimates


def _sensor_statuses(used, ch, free_gain):
    """(gain_status, offset_status) per sensor."""
    unused = ~used
    gstat = tuple(
        'unused'
        if unused[i]
        else 'not_determined'
        if ch.gain_nd[i]
        else 'fitted'
        if free_gain[i]
        else 'held'
        for i in range(used.size)
    )
    ostat = tuple('unused' if unused[i] else 'fitted' for i in range(used.size))
    return gstat, ostat


def _placement_status(used, placement, std, undetermined_std):
    """Per sensor: 'unused', 'held' (no placement model), 'prior_only' or 'fitted'."""
    if placement is None:
        return tuple('unused' if not u else 'held' for u in used)
    weak = (std > undetermined_std * placement.std).any(axis=1)
    return tuple(
        'unused' if not used[i] else 'prior_only' if weak[i] else 'fitted' for i in range(used.size)
    )


def _not_determined_names(used, ch):
    names = [GLOBAL_NAMES[j] for j in sorted(ch.nd)]
    names += [f'sensor[{i}].gain' for i in range(used.size) if ch.gain_nd[i]]
    names += [f'sensor[{i}].offset' for i in range(used.size) if not used[i]]
    return names


def fit_sweep(
    data: SweepData,
    start: CalibParams,
    fit: str | Iterable[str] = ('actuator', 'base', 'sensors'),
    *,
    gauge: str | None = 'array_scale',
    undetermined_std: float = 0.5,
    null_rtol: float = 1e-10,
    min_poses: int = 8,
    max_nfev: int = 50,
    arm_position_std: float = ARM_POSITION_STD,
    arm_rotation_std: float = ARM_ROTATION_STD,
    sensor_position_std: float = 0.0,
) -> SweepFit:
    """Calibrate from a sweep. data: SweepData; start: CalibParams (the
    nominal calibration, or the one in force); fit: groups / names (see
    parse_fit). Offsets are always fitted (they carry the background).

    Parameters the sweep cannot determine (module docstring) are reported
    'not_determined' with no value. Of a set that only a combination of
    determines (a null direction), the one with the largest share is held
    at its start value and the others absorb the combination, so the
    returned params still reproduce the sweep.

    arm_position_std (m) and arm_rotation_std (rad), per axis in {W}: the prior of each
    dwell's magnet pose error, the arm's absolute accuracy (calibration/arm_accuracy.py); both
    0: the reported poses are taken as exact (no pose-error parameters).
    sensor_position_std (m, per axis in {W}): the prior of each sensor's position offset from
    the geometry (calibration/placement.py; the array-rigid part held); 0 (default): the
    geometry exact. placement.SENSOR_POSITION_STD (0.15 mm) is a board's placement tolerance:
    opt in where the residual is not dominated by unmodelled distortion (see placement.py).

    Returns a SweepFit; raises CalibrationError when the data cannot
    calibrate at all (fewer than min_poses dwells, no usable sensor)."""
    _check_fit_arguments(data, start, gauge, undetermined_std)
    arm = ArmAccuracy.from_stds(arm_position_std, arm_rotation_std)
    placement = SensorPlacement.for_sensors(sensor_position_std, data.sensors)
    free_global, fit_gains = parse_fit(fit)
    _check_data_can_calibrate(data, min_poses)
    R_ref = start.base_rotation
    used = data.mask.sum(axis=0) > 0
    # 1) identifiability at the start point.
    ch = _choose_free(
        data, start, free_global, fit_gains, gauge, undetermined_std, null_rtol, arm, placement
    )
    prob = _Problem(data, start, ch.free(free_global), ch.gain_free, R_ref, arm, placement)
    # 2) the fit over the free global parameters (sensors by linear solves inside).
    # (hundreds of parameters with the pose errors: LM on the normal equations, MINPACK's QR
    # of a 10^4 x 500 Jacobian per iteration would dominate)
    lm = solve_lm(
        prob.fun,
        prob.jac,
        prob.x0,
        prob.x_scale,
        max_nfev,
        nothing='linear solve only',
        normal_equations=prob.n_nuis > 0,
    )
    # 3) covariance at the solution, scaled by the reduced chi-square if > 1.
    sol = _covariance(prob, lm.x, null_rtol)
    theta = prob.theta(lm.x)
    gauge_txt = _fix_array_scale(prob, sol, theta) if ch.gauge_on else ''
    params = with_global(start, theta, R_ref).replace(sensor_gain=sol.G, sensor_offset=sol.o)
    gstat, ostat = _sensor_statuses(used, ch, prob.free_gain)
    B_fit = prob.field_of(params, lm.x)  # with the fitted pose errors and placement

    def rms(d, p):
        return _rms_per_sensor(d, p, B_fit if p is params else None)

    return SweepFit(
        params=params,
        estimates=_estimates(prob, theta, ch, sol.gstd),
        gain_std=sol.gain_std,
        offset_std=sol.offset_std,
        gain_status=gstat,
        offset_status=ostat,
        rank=sol.an.rank,
        n_free=sol.n_free,
        rank_requested=ch.rank0,
        n_requested=ch.n0,
        eigenvalues=sol.an.lam,
        not_determined=tuple(_not_determined_names(used, ch)),
        null_directions=ch.null_dirs or (),
        gauge=gauge_txt,
        arm=arm,
        pose_error=prob.pose_error(lm.x),
        pose_error_std=sol.pose_error_std,
        placement=placement,
        sensor_position_offset=prob.sensor_offsets(lm.x),
        sensor_position_std=sol.placement_std,
        placement_status=_placement_status(used, placement, sol.placement_std, undetermined_std),
        **fit_summary(data, rms, start, params, sol.chi2, sol.dof, lm),
    )


# ------------------------------------------------------------------ report
def _nuisance_text(fit):
    n = fit.pose_error.size if fit.arm is not None else 0
    m = 0 if fit.placement is None else fit.placement.n_params
    parts = ([f'{n} per-dwell pose errors'] if n else []) + (
        [f'{m} sensor placement coordinates'] if m else []
    )
    return '; incl. ' + ' and '.join(parts) if parts else ''


def format_sweep_report(fit: SweepFit) -> str:
    """Human-readable report: parameters with 1-sigma, residuals, rank."""
    lines = [
        f'calibration sweep: {fit.source or "(data)"}: {fit.n_poses} poses, '
        f'Jacobian rank {fit.rank_requested} of {fit.n_requested} requested parameters '
        f'({fit.rank} of {fit.n_free} after holding the undetermined{_nuisance_text(fit)}), '
        'chi2/dof = '
        f'{fit.chi2 / max(fit.dof, 1):.3g}, {fit.nfev} evaluations ({fit.message})'
    ]
    if fit.gauge:
        lines.append(f'gauge: {fit.gauge}')
    lines.append(f'{"parameter":24s} {"start":>14s} {"fitted":>14s} {"1-sigma":>12s}  status')
    for name, e in fit.estimates.items():
        k = 1e3 if e.unit == 'm' else (180 / math.pi if e.unit == 'rad' else 1.0)
        u = {'m': 'mm', 'rad': 'deg', 'T': 'T'}[e.unit]
        val = 'NOT DETERMINED' if e.status == 'not_determined' else f'{e.value * k:.6g}'
        sd = '' if e.std is None or not math.isfinite(e.std) else f'{e.std * k:.3g}'
        lines.append(
            f'{name + " [" + u + "]":24s} {e.start * k:14.6g} {val:>14s} {sd:>12s}  {e.status}'
        )
    fg = [i for i, s in enumerate(fit.gain_status) if s == 'fitted']
    if fg:
        dev = np.array([np.abs(fit.params.sensor_gain[i] - np.eye(3)).max() for i in fg])
        gsd = np.nanmax(fit.gain_std[fg])
        lines.append(
            f'sensor gains: {len(fg)} fitted, max |G - I| = {dev.max():.4f}, '
            f'max 1-sigma = {gsd:.2g}'
        )
    lines.append(f'{"sensor":>6s} {"before uT":>10s} {"after uT":>10s} {"noise uT":>10s}')
    for i in range(len(fit.residual_before)):
        lines.append(
            f'{i:6d} {fit.residual_before[i] * 1e6:10.3f} {fit.residual_after[i] * 1e6:10.3f} '
            f'{fit.noise[i] * 1e6:10.3f}'
        )
    ok = np.isfinite(fit.residual_after)
    if ok.any():
        lines.append(
            f'{"RMS":>6s} {math.sqrt(np.mean(fit.residual_before[ok] ** 2)) * 1e6:10.3f} '
            f'{math.sqrt(np.mean(fit.residual_after[ok] ** 2)) * 1e6:10.3f} '
            f'{math.sqrt(np.mean(fit.noise[ok] ** 2)) * 1e6:10.3f}'
        )
    lines += arm_and_placement_lines(fit)
    cannot = limits(fit)
    if cannot:
        lines.append('what this sweep cannot determine:')
        lines += ['  - ' + t for t in cannot]
    return '\n'.join(lines)
