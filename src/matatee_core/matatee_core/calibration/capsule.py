"""Capsule calibration: the capsule magnet's moment magnitude |m_c| and the
tilt of its axis in the probe / IMU frame {C}, from a run with the probe
held by the robot at known poses (the spiral scenario, paper Sec. V-B).

Model (the estimator's, paper eq. 1): the point dipole

    z_ik = b_dip(s_i; p_k, m R_k a(tx, ty)) + c_i,
    a(tx, ty) = R_y(ty) R_x(tx) e_z,

with z_ik the array reading after the sweep's sensor correction
G_i^-1 (b - o_i) (calib_file.Calibration.correct_field), p_k the known
capsule centre, R_k the probe frame and c_i a per-sensor constant (the
background, eliminated by a weighted mean per sensor and axis: the problem
is separable, as in calib_fit). Taking R_k from the IMU's roll and pitch
with the known yaw (frame='imu') makes (tx, ty) the magnet axis relative to
what the IMU reports, which is what localization multiplies by; frame='pose'
uses the robot's full orientation instead.

b_dip is linear in the moment vector m: db/dm = mu0 / (4 pi r^3)
(3 r_hat r_hat^T - I), so the Jacobian is closed form. The dipole misses the
cuboid's higher multipoles near the magnet; pairs closer than min_distance
are left out (the error falls as (size / r)^2).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from matatee_core.calibration.common import fit_summary, freeze_arrays, solve_lm
from matatee_core.calibration.fit import CalibrationError
from matatee_core.magnetics.field_dipole import dipole_field_many
from matatee_core.magnetics.magnets import MU0
from matatee_core.rotation import matrix_to_rpy, rpy_to_matrix

if TYPE_CHECKING:
    from matatee_core.calibration.file import Calibration

__all__ = [
    'CAPSULE_NAMES',
    'CAPSULE_PRIOR',
    'CapsuleData',
    'CapsuleFit',
    'capsule_axis',
    'capsule_model',
    'capsule_data_from_series',
    'fit_capsule',
    'format_capsule_report',
]

CAPSULE_NAMES = ('capsule.moment', 'capsule.axis_tilt_x', 'capsule.axis_tilt_y')
#: A-priori tolerances: |m_c| 2 % (N52 Br 1.43-1.48 T), axis 1 deg.
CAPSULE_PRIOR = (0.02, math.radians(1.0), math.radians(1.0))
_K = MU0 / (4.0 * math.pi)


def capsule_axis(tilt: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """a = R_y(ty) R_x(tx) e_z and da/d(tx, ty) (3, 2)."""
    tx, ty = (float(v) for v in np.asarray(tilt, dtype=float).reshape(2))
    cx, sx, cy, sy = math.cos(tx), math.sin(tx), math.cos(ty), math.sin(ty)
    a = np.array([sy * cx, -sx, cy * cx])
    da = np.array([[-sy * sx, cy * cx], [-cx, 0.0], [-cy * sx, -sy * cx]])
    return a, da


@dataclasses.dataclass(frozen=True)
class CapsuleData:
    """sensors (N, 3) m; positions (K, 3) m and rotations (K, 3, 3) of the
    probe frame in {W}; field (K, N, 3) T corrected readings (background
    included); mask (K, N) usable pairs; sigma (K, N) T per axis."""

    sensors: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray
    field: np.ndarray
    mask: np.ndarray
    sigma: np.ndarray
    source: str = ''

    def __post_init__(self) -> None:
        s = np.asarray(self.sensors, float)
        p = np.asarray(self.positions, float)
        R = np.asarray(self.rotations, float)
        f = np.asarray(self.field, float)
        m = np.asarray(self.mask, bool)
        sg = np.asarray(self.sigma, float)
        if s.ndim != 2 or s.shape[1] != 3 or not np.isfinite(s).all():
            raise ValueError(f'CapsuleData.sensors must be finite (N, 3), got {s.shape}')
        K, N = p.shape[0] if p.ndim == 2 else -1, s.shape[0]
        if (
            p.shape != (K, 3)
            or R.shape != (K, 3, 3)
            or not (np.isfinite(p).all() and np.isfinite(R).all())
        ):
            raise ValueError(
                f'CapsuleData.positions (K, 3) and rotations (K, 3, 3) must be finite, '
                f'got {p.shape} and {R.shape}'
            )
        if f.shape != (K, N, 3) or m.shape != (K, N) or sg.shape != (K, N):
            raise ValueError(
                f'CapsuleData.field must be {(K, N, 3)}, mask and sigma {(K, N)}; got '
                f'{f.shape}, {m.shape}, {sg.shape}'
            )
        m = m & np.isfinite(f).all(axis=2) & np.isfinite(sg) & (sg > 0)
        freeze_arrays(
            self,
            (
                ('sensors', s),
                ('positions', p),
                ('rotations', R),
                ('field', f),
                ('mask', m),
                ('sigma', sg),
            ),
        )

    @property
    def n_poses(self) -> int:
        return int(self.positions.shape[0])


@dataclasses.dataclass(frozen=True)
class CapsuleFit:
    """moment (A m^2) and axis_tilt (2,) rad (None where not determined),
    their 1-sigma, status per CAPSULE_NAMES ('fitted' | 'held' |
    'not_determined'), rank of the Jacobian, residual RMS per sensor
    before (start values) and after (T), noise (N,) T, chi2, dof."""

    moment: float | None
    moment_std: float | None
    axis_tilt: tuple
    axis_tilt_std: tuple
    status: dict
    start: tuple
    rank: int
    n_free: int
    singular_values: np.ndarray
    residual_before: np.ndarray
    residual_after: np.ndarray
    noise: np.ndarray
    chi2: float
    dof: int
    n_poses: int
    nfev: int
    success: bool
    message: str
    not_determined: tuple
    source: str = ''

    def values(self) -> tuple[float, tuple[float, ...]]:
        """(moment, (tx, ty)) to use: fitted where determined, else the start."""
        m = self.moment if self.moment is not None else self.start[0]
        t = tuple(v if v is not None else s for v, s in zip(self.axis_tilt, self.start[1:]))
        return m, t


def capsule_model(
    sensors: npt.ArrayLike,
    positions: npt.ArrayLike,
    rotations: npt.ArrayLike,
    moment: float,
    tilt: npt.ArrayLike,
) -> npt.NDArray[np.float64]:
    """Dipole field (K, N, 3) T for capsule poses and parameters."""
    a, _ = capsule_axis(tilt)
    R = np.asarray(rotations, float)
    m = float(moment) * np.einsum('kij,j->ki', R, a)
    return dipole_field_many(np.asarray(sensors, float), np.asarray(positions, float), m)


def _interp_rows(t_src, values, t):
    """Linear interpolation of rows of values (M, ...) at times t (clamped)."""
    t_src = np.asarray(t_src, float)
    v = np.asarray(values, float)
    idx = (
        np.clip(np.searchsorted(t_src, t) - 1, 0, len(t_src) - 2)
        if len(t_src) > 1
        else np.zeros(len(t), int)
    )
    if len(t_src) == 1:
        return np.repeat(v[:1], len(t), axis=0)
    t0, t1 = t_src[idx], t_src[idx + 1]
    w = np.clip((t - t0) / np.where(t1 > t0, t1 - t0, 1.0), 0.0, 1.0)
    w = w.reshape((-1,) + (1,) * (v.ndim - 1))
    return v[idx] * (1 - w) + v[idx + 1] * w


def capsule_data_from_series(
    t_array: npt.ArrayLike,
    field: npt.ArrayLike,
    status: npt.ArrayLike,
    t_pose: npt.ArrayLike,
    p_c: npt.ArrayLike,
    R_c: npt.ArrayLike,
    sensors: npt.ArrayLike,
    *,
    noise_std: float,
    t_imu: npt.ArrayLike | None = None,
    roll: npt.ArrayLike | None = None,
    pitch: npt.ArrayLike | None = None,
    frame: str = 'imu',
    calibration: Calibration | None = None,
    actuator_field: npt.ArrayLike | None = None,
    sample_interval: float = 0.1,
    min_distance: float = 0.10,
    max_pose_gap: float = 0.05,
    source: str = '',
) -> CapsuleData:
    """CapsuleData from recorded series: array samples (t_array (S,), field
    (S, N, 3), status (S, N)), known probe poses (t_pose (M,), p_c (M, 3),
    R_c (M, 3, 3); e.g. /sim/ground_truth), optionally the IMU's roll and
    pitch (t_imu, roll, pitch) for frame='imu'. calibration: a resolved
    calib_file.Calibration whose sensor correction is applied first.
    actuator_field (S, N, 3) T: a modelled actuator field, subtracted from the corrected
    readings (None: no actuator). Array samples at least sample_interval (s) apart (the
    spiral moves 1 mm in 0.1 s); pairs nearer than min_distance (m) and
    samples more than max_pose_gap (s) from a pose sample are dropped."""
    if frame not in ('imu', 'pose'):
        raise ValueError(f"frame must be 'imu' or 'pose', got {frame!r}")
    ta = np.asarray(t_array, float)
    F = np.asarray(field, float)
    st = np.asarray(status)
    if F.ndim != 3 or F.shape[0] != ta.shape[0] or F.shape[2] != 3 or st.shape != F.shape[:2]:
        raise ValueError(f'field must be (S, N, 3) and status (S, N), got {F.shape} and {st.shape}')
    tp = np.asarray(t_pose, float)
    if tp.size < 2:
        raise CalibrationError(f'{source or "data"}: fewer than 2 known probe poses')
    if not (sample_interval >= 0):
        raise ValueError(f'sample_interval must be >= 0 s, got {sample_interval!r}')
    sel, last = [], -math.inf
    for k, tk in enumerate(ta):
        if tk - last >= sample_interval - 1e-9:
            sel.append(k)
            last = tk
    sel = np.asarray(sel, dtype=int)
    near = np.abs(tp[np.clip(np.searchsorted(tp, ta[sel]), 0, tp.size - 1)] - ta[sel])
    near = np.minimum(
        near, np.abs(tp[np.clip(np.searchsorted(tp, ta[sel]) - 1, 0, tp.size - 1)] - ta[sel])
    )
    sel = sel[(near <= max_pose_gap) & (ta[sel] >= tp[0]) & (ta[sel] <= tp[-1])]
    if sel.size == 0:
        raise CalibrationError(f'{source or "data"}: no array sample lies within the known poses')
    t = ta[sel]
    P = _interp_rows(tp, p_c, t)
    Rk = np.asarray(R_c, float)[np.clip(np.searchsorted(tp, t), 0, tp.size - 1)]
    if frame == 'imu':
        if t_imu is None or roll is None or pitch is None or len(t_imu) == 0:
            raise CalibrationError(
                f'{source or "data"}: frame "imu" needs IMU samples (roll, pitch)'
            )
        ti = np.asarray(t_imu, float)
        rp = _interp_rows(ti, np.column_stack([roll, pitch]), t)
        yaw = np.array([matrix_to_rpy(R)[2] for R in Rk])
        Rk = rpy_to_matrix(rp[:, 0], rp[:, 1], yaw)
    f = F[sel].copy()
    if calibration is not None:  # first: the actuator's field is a field, not a reading
        f = calibration.correct_field(f)
    if actuator_field is not None:
        f = f - np.asarray(actuator_field, float)[sel]
    s = np.asarray(sensors, float)
    dist = np.linalg.norm(s[None, :, :] - P[:, None, :], axis=2)
    mask = (st[sel] == 0) & np.isfinite(f).all(axis=2) & (dist >= min_distance)
    sigma = np.full(mask.shape, float(noise_std))
    return CapsuleData(s, P, Rk, np.where(mask[..., None], f, np.nan), mask, sigma, source)


def _residual_jac(data, x, free, start, want_jac):
    th = np.array(start, float)
    th[free] = x
    m, tilt = th[0], th[1:3]
    a, da = capsule_axis(tilt)
    R = data.rotations
    mv = np.einsum('kij,j->ki', R, a)  # unit moment directions (K, 3)
    r = data.sensors[None, :, :] - data.positions[:, None, :]
    r2 = np.einsum('kni,kni->kn', r, r)
    r2 = np.where(data.mask, r2, 1.0)
    inv3 = 1.0 / (r2 * np.sqrt(r2))
    rh = r / np.sqrt(r2)[..., None]
    # db/dm_vec = K / r^3 (3 rh rh^T - I)
    M = _K * inv3[..., None, None] * (3.0 * np.einsum('kni,knj->knij', rh, rh) - np.eye(3))
    B = m * np.einsum('knij,kj->kni', M, mv)
    w = np.where(data.mask, 1.0 / data.sigma, 0.0)
    # separable per-sensor constant: subtract the weighted mean over used poses
    rr = (B - np.where(data.mask[..., None], data.field, 0.0)) * w[..., None]

    def center(v):
        w2 = w**2
        den = np.maximum(w2.sum(axis=0), 1e-300)
        mean = np.einsum('kn,kn...->n...', w, v) / den.reshape((-1,) + (1,) * (v.ndim - 2))
        return v - w.reshape(w.shape + (1,) * (v.ndim - 2)) * mean[None]

    res = center(rr)[data.mask].ravel()
    if not want_jac:
        return res, None, B
    cols = [B / m if m != 0 else np.einsum('knij,kj->kni', M, mv)]
    for j in range(2):
        dm = m * np.einsum('kij,j->ki', R, da[:, j])
        cols.append(np.einsum('knij,kj->kni', M, dm))
    J = np.stack(cols, axis=-1)[..., free] * w[..., None, None]
    J = center(J)[data.mask].reshape(-1, len(free))
    return res, J, B


def _free_capsule_parameters(fit):
    """Indices into CAPSULE_NAMES of fit's 'moment' and 'axis_tilt' (a list or a
    comma-separated string)."""
    items = fit.split(',') if isinstance(fit, str) else list(fit)
    free = []
    for it in (s.strip() for s in items):
        if it == 'moment':
            free.append(0)
        elif it == 'axis_tilt':
            free += [1, 2]
        elif it:
            raise ValueError(f"fit: unknown capsule parameter {it!r}; use 'moment', 'axis_tilt'")
    return free


def _hold_undetermined(data, start, free, scale, undetermined_std, null_rtol):
    """(free, not determined): parameters in a null direction of the scaled Jacobian at the
    start, or with a 1-sigma above undetermined_std of their tolerance, are held one at a time
    (the one with the largest null share first) until the rest is determined."""
    nd = set()
    while free:
        _, J, _ = _residual_jac(data, start[free], free, start, True)
        Js = J * scale[free]
        sv, V = np.linalg.svd(Js, full_matrices=False)[1:]
        null = sv <= null_rtol * max(sv[0], 1e-300)
        part = (V[null] ** 2).sum(axis=0)
        C = (V[~null].T / sv[~null] ** 2) @ V[~null]
        std = np.where(part > 1e-6, np.inf, np.sqrt(np.maximum(np.diag(C), 0.0)))
        bad = [k for k in range(len(free)) if std[k] > undetermined_std]
        if not bad:
            break
        nd.update(free[k] for k in bad)
        worst = max(bad, key=lambda k: (part[k], std[k]))
        free = [j for k, j in enumerate(free) if k != worst]
    return free, nd


def _capsule_std(J, free, scale, factor, null_rtol):
    """(1-sigma per CAPSULE_NAMES (None if not free), rank, singular values) of the scaled
    Jacobian J at the solution, the std scaled by factor."""
    stds = [None, None, None]
    rank, sv = 0, np.zeros(0)
    if free:
        U, sv, Vt = np.linalg.svd(J * scale[free], full_matrices=False)
        rank = int((sv > null_rtol * max(sv[0], 1e-300)).sum())
        C = (Vt.T / sv**2) @ Vt
        for k, j in enumerate(free):
            stds[j] = float(math.sqrt(C[k, k]) * scale[j] * factor)
    return stds, rank, sv


def _capsule_values(start, th, free, nd):
    """({name: 'fitted' | 'held' | 'not_determined'}, values (None where not determined))."""
    status = {}
    vals = []
    for j, name in enumerate(CAPSULE_NAMES):
        if j in nd:
            status[name] = 'not_determined'
            vals.append(None)
        elif j in free:
            status[name] = 'fitted'
            vals.append(float(th[j]))
        else:
            status[name] = 'held'
            vals.append(float(start[j]))
    return status, vals


def fit_capsule(
    data: CapsuleData,
    moment0: float,
    tilt0: npt.ArrayLike = (0.0, 0.0),
    fit: str | Iterable[str] = ('moment', 'axis_tilt'),
    *,
    undetermined_std: float = 0.5,
    null_rtol: float = 1e-10,
    min_poses: int = 20,
    max_nfev: int = 100,
) -> CapsuleFit:
    """Fit |m_c| and the axis tilt (module docstring). data: CapsuleData;
    moment0 (A m^2), tilt0 (2,) rad: start values (nominal); fit: any of
    'moment', 'axis_tilt'. A parameter the data cannot determine (in a null
    direction of the scaled Jacobian, or 1-sigma above undetermined_std of
    its tolerance CAPSULE_PRIOR) is held and reported not determined."""
    if not isinstance(data, CapsuleData):
        raise ValueError(f'data must be a CapsuleData, got {type(data).__name__}')
    m0 = float(moment0)
    if not (math.isfinite(m0) and m0 > 0):
        raise ValueError(f'moment0 must be positive, got {moment0!r}')
    t0 = np.asarray(tilt0, float).reshape(2)
    free = _free_capsule_parameters(fit)
    src = data.source or 'capsule data'
    n_used = int(data.mask.any(axis=1).sum())
    if n_used < min_poses:
        raise CalibrationError(
            f'{src}: only {n_used} probe poses with usable readings, need at least {min_poses}'
        )
    start = np.r_[m0, t0]
    scale = np.array([CAPSULE_PRIOR[0] * m0, CAPSULE_PRIOR[1], CAPSULE_PRIOR[2]])
    free, nd = _hold_undetermined(data, start, free, scale, undetermined_std, null_rtol)
    lm = solve_lm(
        lambda v: _residual_jac(data, v, free, start, False)[0],
        lambda v: _residual_jac(data, v, free, start, True)[1],
        start[free],
        scale[free],
        max_nfev,
    )
    th = start.copy()
    th[free] = lm.x
    res, J, B = _residual_jac(data, lm.x, free, start, bool(free))
    chi2 = float(res @ res)
    dof = max(res.size - len(free) - 3 * int((data.mask.sum(axis=0) > 0).sum()), 1)
    factor = math.sqrt(max(1.0, chi2 / dof))
    stds, rank, sv = _capsule_std(J, free, scale, factor, null_rtol)
    status, vals = _capsule_values(start, th, free, nd)
    return CapsuleFit(
        moment=vals[0],
        moment_std=stds[0],
        axis_tilt=(vals[1], vals[2]),
        axis_tilt_std=(stds[1], stds[2]),
        status=status,
        start=(m0, float(t0[0]), float(t0[1])),
        rank=rank,
        n_free=len(free),
        singular_values=sv,
        not_determined=tuple(CAPSULE_NAMES[j] for j in sorted(nd)),
        **fit_summary(data, _rms, start, th, chi2, dof, lm),
    )


def _rms(data, th):
    B = capsule_model(data.sensors, data.positions, data.rotations, th[0], th[1:3])
    out = np.full(data.sensors.shape[0], np.nan)
    for i in range(data.sensors.shape[0]):
        rows = data.mask[:, i]
        if rows.any():
            r = data.field[rows, i] - B[rows, i]
            out[i] = math.sqrt(float(np.mean((r - r.mean(axis=0)) ** 2)))
    return out


def format_capsule_report(fit: CapsuleFit) -> str:
    L = [
        f'capsule calibration: {fit.source or "(data)"}: {fit.n_poses} poses, Jacobian rank '
        f'{fit.rank} of {fit.n_free}, chi2/dof = {fit.chi2 / max(fit.dof, 1):.3g} ({fit.message})'
    ]
    rows = [
        ('capsule.moment [A m^2]', fit.start[0], fit.moment, fit.moment_std, 1.0),
        (
            'capsule.axis_tilt_x [deg]',
            fit.start[1],
            fit.axis_tilt[0],
            fit.axis_tilt_std[0],
            180 / math.pi,
        ),
        (
            'capsule.axis_tilt_y [deg]',
            fit.start[2],
            fit.axis_tilt[1],
            fit.axis_tilt_std[1],
            180 / math.pi,
        ),
    ]
    for (label, s, v, e, k), name in zip(rows, CAPSULE_NAMES):
        val = 'NOT DETERMINED' if v is None else f'{v * k:.6g}'
        sd = '' if e is None else f'{e * k:.3g}'
        L.append(f'{label:26s} {s * k:12.6g} {val:>14s} {sd:>10s}  {fit.status[name]}')
    ok = np.isfinite(fit.residual_after)
    if ok.any():
        L.append(
            'residual RMS over sensors: before '
            f'{math.sqrt(np.mean(fit.residual_before[ok] ** 2)) * 1e6:.3f} uT, '
            f'after {math.sqrt(np.mean(fit.residual_after[ok] ** 2)) * 1e6:.3f} uT, '
            f'noise {math.sqrt(np.mean(fit.noise[ok] ** 2)) * 1e6:.3f} uT'
        )
    if fit.not_determined:
        L.append('NOT DETERMINED: ' + ', '.join(fit.not_determined))
    return '\n'.join(L)
