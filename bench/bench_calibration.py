#!/usr/bin/env python3
"""Calibration of the actuator magnet, robot base and sensors from a sweep,
and of the capsule from the spiral, in simulation; localization on the
20-fixed-point protocol before and after.

The simulated rig (bench/calib_bench_sim.py, built on matatee_core.sim.sensors)
has its true parameters drawn away from the nominal ones with the issue's
spreads: actuator Br +-2 %, axis +-1 deg, flange offset +-2 mm, base
+-3 mm / +-0.5 deg (uniform), sensor gains 2 % and misalignment 1 deg
(1-sigma, the sim's Gaussian error model), capsule Br +-2 %; plus the sim's
offsets, Earth field, 3 mG noise, 1.5 mG quantization and clipping, and the
IMU's roll/pitch bias (0.2 deg 1-sigma). The estimator side knows only the
nominal values (rig.yaml, actuator_arm defaults).

1. Sweep (docs/calibration.md): 90 poses (3 x 3 positions x 2 heights x
   5 axes, joint 6 cycling 0 / +-90 deg), 1.5 s dwell, 1 s moves; the driver
   reports poses through the nominal calibration. `sweep_from_series` +
   `fit_sweep` (actuator, base, sensors). Also the scenario grid of
   config/scenarios/calibration_sweep.yaml, for its identifiability.
2. Capsule: held on the spiral path (tilted probe, no actuator), IMU frame;
   `fit_capsule` after the sweep's sensor correction.
3. Fixed points (paper Sec. V-B, Table I): 20 points at 50-200 mm, the
   actuator on an S 250 mm above each, the probe tilted (roll 25, pitch -15,
   yaw 30 deg, so yaw is observable, as in bench_localization_accuracy),
   team filter via LocalizationPipeline, each point its own trial, 50 Hz.
   Before: the nominal calibration. After: the fitted one (reported actuator
   pose through the fitted base and flange transform, fitted Br, sensor
   correction, fitted capsule moment), with the team filter's model-error
   settings of a calibrated rig (capsule 0.6 %, actuator 0.2 %, as
   bench_localization_accuracy's team+cal); also with the defaults.

Targets: residual field after calibration within 1.5x the sensor noise (per
sensor, on the dwell means against their standard error, and per sample
against the per-sample noise); fixed-point error after calibration at or
below Table I at every height (per height, RMS 3D position error against
the paper's sqrt(sum over axes of mean^2 + std^2), same for orientation).

Seeds (issue 16 item 2; bench/_common.py TUNING_SEEDS 0-9, REPORT_SEEDS 100-104): steps 1-3
run on the true rig of each seed of the chosen set(s) (calib_bench_sim.draw_rig(seed): the
drawn parameters and the noise); a table per set, one line per seed and the set's mean +- std
over its seeds (per height: of each seed's RMS error); the full per-seed output when one seed
runs. This bench's former single seed, 7, is a tuning seed.

Writes bench/results/calibration.json: the former keys (seed, sweep, scenario_sweep, capsule,
fixed_points, targets) are the headline set's first seed (the report set's if it ran), whose
calibration file is calibration_bench.yaml; by_seed_set has every seed and each set's summary.
Usage: python bench/bench_calibration.py [--points N] [--seeds tuning|report|both]
    [--tuning-seeds 0-4] [--report-seeds 100-102]
"""

import dataclasses
import math
import sys
import time
from pathlib import Path

import _common  # first: bench_setup pins BLAS to one thread before numpy loads

_common.bench_setup()

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve()
sys.path.insert(0, str(HERE.parent))

import calib_bench_sim as sim  # noqa: E402

from matatee_core.calibration import capsule as calib_capsule  # noqa: E402
from matatee_core.calibration import file as calib_file  # noqa: E402
from matatee_core.calibration import fit as calib_fit  # noqa: E402
from matatee_core.calibration import model as calib_model  # noqa: E402
from matatee_core.config import load_rig  # noqa: E402
from matatee_core.localization.least_squares import CapsuleLeastSquares  # noqa: E402
from matatee_core.localization.pipeline import LocalizationPipeline  # noqa: E402
from matatee_core.localization.separation import ActuatorParams  # noqa: E402
from matatee_core.localization.validity import HealthConfig  # noqa: E402
from matatee_core.rotation import axis_angle_between, rotation_angle  # noqa: E402
from matatee_core.sim.scenarios import load_scenario, scenario_dir  # noqa: E402

RESULTS = HERE.parent / 'results' / 'calibration.json'
CAL_OUT = HERE.parent / 'results' / 'calibration_bench.yaml'
TILT_RPY = tuple(math.radians(a) for a in (25.0, -15.0, 30.0))
NOISE = 3e-7
LSB = 1.5e-7
WARMUP = 0.5  # s after each point's start, not scored
# Global LS retries at most every 0.5 s while not tracking (default 0.1 s): the
# uncalibrated runs spend most of their time re-initializing otherwise.
HEALTH = HealthConfig(reinit_interval=0.5)
# Table I (paper): per height, signed mean +- std per axis (mm; deg).
TABLE_I = {
    50: ([(-2.23, 6.24), (1.86, 6.99), (4.69, 8.50)], [(5.71, 7.57), (0.23, 0.20), (5.72, 7.56)]),
    100: ([(-2.11, 3.78), (1.75, 1.17), (-0.18, 1.15)], [(1.05, 0.81), (0.26, 0.31), (1.12, 0.78)]),
    150: ([(-1.39, 6.18), (2.06, 3.73), (-0.48, 3.31)], [(3.11, 2.10), (0.34, 0.42), (3.14, 2.09)]),
    200: ([(-2.42, 8.10), (3.97, 5.16), (-2.23, 8.12)], [(4.11, 3.35), (0.29, 0.34), (4.13, 3.34)]),
}
POINTS = [
    (x, y, z)
    for z in (0.05, 0.10, 0.15, 0.20)
    for (x, y) in ((-0.18, -0.18), (-0.18, 0.18), (0.0, 0.0), (0.18, -0.18), (0.18, 0.18))
]


def paper_rms(rows):
    return math.sqrt(sum(m * m + s * s for m, s in rows))


def rms(x):
    x = np.asarray(x, float)
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


# ------------------------------------------------------------------ 1. sweep
def parameter_table(rig, fit, R_ref):
    """Fitted vs true, with the gauge-consistent truth for Br (true Br times
    the true mean diagonal gain: the sweep measures their product)."""
    T = rig.truth
    s_true = float(np.mean(np.trace(T.sensor_gain, axis1=1, axis2=2)) / 3.0)
    th_t = calib_model.global_vector(T, R_ref)
    th_n = np.array([fit.estimates[n].start for n in calib_model.GLOBAL_NAMES])
    th_f = calib_model.global_vector(fit.params, R_ref)
    rows = {}
    for j, name in enumerate(calib_model.GLOBAL_NAMES):
        e = fit.estimates[name]
        truth = th_t[j] * (s_true if j == 0 else 1.0)
        rows[name] = dict(
            unit=e.unit,
            nominal=float(th_n[j]),
            true=float(truth),
            true_absolute=float(th_t[j]),
            fitted=e.value,
            std=e.std,
            status=e.status,
            error=None if e.value is None else float(th_f[j] - truth),
            error_over_std=None
            if e.value is None or not e.std
            else float((th_f[j] - truth) / e.std),
            error_before=float(th_n[j] - th_t[j]),
        )
    G_t = T.sensor_gain / s_true
    fitted = [i for i, st in enumerate(fit.gain_status) if st == 'fitted']
    dG = (fit.params.sensor_gain - G_t)[fitted]
    zG = dG / fit.gain_std[fitted]
    dO = (fit.params.sensor_offset - T.sensor_offset)[fitted]
    sensors = dict(
        gain_error_rms=rms(dG),
        gain_error_max=float(np.abs(dG).max()),
        gain_error_before_rms=rms((np.eye(3) - G_t)[fitted]),
        gain_error_over_std_rms=rms(zG),
        offset_error_rms_T=rms(dO),
        offset_error_max_T=float(np.abs(dO).max()),
        sensors_fitted=len(fitted),
        true_mean_gain=s_true,
    )
    return rows, sensors


def per_sample_residual(series, data_poses_t, fit, settle=0.2):
    """RMS per sensor of raw samples minus the calibrated model, over the
    dwells (the per-sample noise is what it should be)."""
    P = fit.params
    dw = calib_fit.find_dwells(series['t_pose'], series['p_a'], series['R_a'], min_duration=0.7)
    B = calib_model.sweep_true_field(sim.grid_positions(), data_poses_t, P, 0.045, 0.090)
    pred = calib_model.apply_sensor_model(B, P.sensor_gain, P.sensor_offset)
    ta, F, st = series['t_array'], series['field'], series['status']
    sq = np.zeros(36)
    n = np.zeros(36)
    for k, (t0, t1, _) in enumerate(dw):
        sel = (ta >= t0 + settle) & (ta <= t1)
        ok = st[sel] == 0
        r = (F[sel] - pred[k]) ** 2
        sq += np.where(ok[..., None], r, 0.0).sum(axis=(0, 2))
        n += 3 * ok.sum(axis=0)
    return np.sqrt(sq / np.maximum(n, 1))


def run_sweep(rig, nominal_cal, q, label):
    P0 = calib_file.to_calib_params(nominal_cal)
    ser = sim.sweep_series(
        rig, q, nominal_cal.base_transform, nominal_cal.flange_to_magnet_transform
    )
    data = calib_fit.sweep_from_series(
        ser['t_array'],
        ser['field'],
        ser['status'],
        ser['t_pose'],
        ser['p_a'],
        ser['R_a'],
        rig.sensors,
        nominal_cal.base_transform,
        nominal_cal.flange_to_magnet_transform,
        0.045,
        0.090,
        noise_std=NOISE,
        source=label,
    )
    t0 = time.perf_counter()
    # this bench's rig has an exact arm and exact sensor positions (calib_bench_sim): the fit's
    # arm-accuracy and placement terms (for a real rig, bench_harsh_rig) are switched off
    fit = calib_fit.fit_sweep(
        data, P0, arm_position_std=0.0, arm_rotation_std=0.0, sensor_position_std=0.0
    )
    return ser, data, fit, time.perf_counter() - t0


# ------------------------------------------------------------------ 3. fixed points
def localize(rig, recording, cal, ls_solver, moment, filter_options=None, use_sensor_cal=True):
    """Replay the fixed-point recording through LocalizationPipeline with a
    calibration (reported poses, Br, sensor correction, capsule moment)."""
    T_WB, T_FA = cal.base_transform, cal.flange_to_magnet_transform
    act = ActuatorParams.from_dimensions(0.090, 0.090, cal.actuator_remanence)
    arr_cal = calib_file.array_calibration(cal) if use_sensor_cal else None
    bg = [rig.array.measure(np.zeros((36, 3)))[0] for _ in range(100)]
    errs = []
    for seg in recording:
        pl = LocalizationPipeline(
            rig.sensors,
            moment,
            filter='team',
            background_samples=100,
            actuator=act,
            full_scale=32767 * LSB,
            sensor_noise=NOISE,
            ls_solver=ls_solver,
            calibration=arr_cal,
            filter_options=filter_options,
            health=HEALTH,
        )
        for b in bg:
            pl.on_array(0.0, b)
        t_start = seg['frames'][0][0]
        p_true, R_true = seg['point'], seg['R_c']
        out = []
        for t, q, f, st, imu in seg['frames']:
            pl.on_imu(t, imu.accel, imu.gyro, imu.roll, imu.pitch)
            p_a, R_a = sim.reported_pose(q, T_WB, T_FA)
            pl.on_actuator_pose(t, p_a, R_a)
            e = pl.on_array(t, f, st)
            if t - t_start < WARMUP:
                continue
            fresh = e.source != 'none' and np.isfinite(e.position).all()
            err = (
                (
                    e.position - p_true,
                    rotation_angle(e.R, R_true),
                    axis_angle_between(e.R[:, 2], R_true[:, 2]),
                )
                if fresh
                else None
            )
            # (tracking?, error of this frame's own estimate or None)
            out.append((e.status == 'TRACKING', err))
        errs.append(out)
    return errs


def summarize(errs):
    by_h = {}
    for seg_err, pt in zip(errs, POINTS):
        h = int(round(pt[2] * 1000))
        d = by_h.setdefault(
            h, dict(dp=[], ori=[], axis=[], lost=0, frames=0, any_dp=[], any_ori=[])
        )
        for tracking, e in seg_err:
            d['frames'] += 1
            if e is not None:
                d['any_dp'].append(e[0] * 1e3)
                d['any_ori'].append(math.degrees(e[1]))
            if not tracking or e is None:
                d['lost'] += 1
                continue
            d['dp'].append(e[0] * 1e3)
            d['ori'].append(math.degrees(e[1]))
            d['axis'].append(math.degrees(e[2]))
    out = {}
    for h, d in sorted(by_h.items()):
        dp = np.array(d['dp']).reshape(-1, 3)
        out[h] = dict(
            signed_pos_mm=[(float(dp[:, i].mean()), float(dp[:, i].std())) for i in range(3)]
            if len(dp)
            else None,
            pos_rms_mm=rms(np.linalg.norm(dp, axis=1)) if len(dp) else math.nan,
            ori_rms_deg=rms(d['ori']),
            axis_rms_deg=rms(d['axis']),
            frames=d['frames'],
            not_tracking=d['lost'],
            # every estimate the pipeline made (LS re-initializations while lost included)
            any_estimates=len(d['any_dp']),
            any_pos_rms_mm=rms(np.linalg.norm(np.reshape(d['any_dp'], (-1, 3)), axis=1))
            if d['any_dp']
            else math.nan,
            any_ori_rms_deg=rms(d['any_ori']),
            tracking_fraction=1.0 - d['lost'] / max(d['frames'], 1),
        )
    return out


def sweep_calibration(rig, nominal, R_ref):
    """1. The recommended sweep (sim.sweep_poses): the fit, its parameters against the true
    rig and its residual field against the noise."""
    q = sim.sweep_poses(geom=rig.nominal)
    ser, data, fit, t_fit = run_sweep(rig, nominal, q, 'sim sweep (90 poses)')
    rows, sensors = parameter_table(rig, fit, R_ref)
    ok = np.isfinite(fit.residual_after)
    ratio_mean = fit.residual_after[ok] / fit.noise[ok]
    sample_noise = math.sqrt(NOISE**2 + LSB**2 / 12.0)
    ps_after = per_sample_residual(ser, data.flange_poses, fit)
    sweep = dict(
        poses=fit.n_poses,
        fit_seconds=t_fit,
        nfev=fit.nfev,
        chi2_per_dof=fit.chi2 / fit.dof,
        jacobian_rank=fit.rank_requested,
        n_requested=fit.n_requested,
        not_determined=list(fit.not_determined),
        gauge=fit.gauge,
        parameters=rows,
        sensors=sensors,
        residual_uT=dict(
            before_rms=rms(fit.residual_before[ok]) * 1e6,
            after_rms=rms(fit.residual_after[ok]) * 1e6,
            noise_of_mean_rms=rms(fit.noise[ok]) * 1e6,
            after_over_noise_max=float(ratio_mean.max()),
            after_over_noise_median=float(np.median(ratio_mean)),
            per_sample_after_rms=rms(ps_after) * 1e6,
            per_sample_noise=sample_noise * 1e6,
            per_sample_after_over_noise_max=float((ps_after / sample_noise).max()),
            per_sensor_before=(fit.residual_before * 1e6).tolist(),
            per_sensor_after=(fit.residual_after * 1e6).tolist(),
        ),
    )
    return sweep, fit, rows, sensors


def scenario_sweep_rank(rig, nominal):
    """The grid of config/scenarios/calibration_sweep.yaml: what its poses determine."""
    scn = load_scenario(scenario_dir() / 'calibration_sweep.yaml')
    q_s = sim.scenario_grid_poses(scn, rig.nominal)
    _, _, fit_s, _ = run_sweep(rig, nominal, q_s, 'calibration_sweep.yaml grid')
    ok_s = np.isfinite(fit_s.residual_after)
    return dict(
        poses=fit_s.n_poses,
        jacobian_rank=fit_s.rank_requested,
        n_requested=fit_s.n_requested,
        not_determined=list(fit_s.not_determined),
        null_directions=list(fit_s.null_directions),
        residual_after_rms_uT=rms(fit_s.residual_after[ok_s]) * 1e6,
    )


def capsule_calibration(rig, cal, m_nom, sensors):
    """2. The capsule's moment and axis tilt fitted on the spiral, after the sweep's `cal`."""
    spi = sim.spiral_series(rig, TILT_RPY)
    cdata = calib_capsule.capsule_data_from_series(
        spi['t'],
        spi['field'],
        spi['status'],
        spi['t'],
        spi['p_c'],
        spi['R_c'],
        rig.sensors,
        noise_std=NOISE,
        t_imu=spi['t'],
        roll=spi['roll'],
        pitch=spi['pitch'],
        frame='imu',
        calibration=cal,
        sample_interval=0.0,
        source='sim spiral',
    )
    cfit = calib_capsule.fit_capsule(cdata, m_nom)
    s_true = sensors['true_mean_gain']
    m_true = rig.capsule_moment * s_true  # in the gauge's units (array mean gain = 1)
    imu_bias = rig.imu.roll_pitch_bias
    # Axis error in {W} over the spiral: the IMU's frame times the axis used.
    R_imu = cdata.rotations
    true_axis = spi['R_c'][0][:, 2]
    ax_fit = calib_capsule.capsule_axis(cfit.values()[1])[0]
    ang_before = [axis_angle_between(R[:, 2], true_axis) for R in R_imu]
    ang_after = [axis_angle_between(R @ ax_fit, true_axis) for R in R_imu]
    capsule = dict(
        poses=cfit.n_poses,
        rank=cfit.rank,
        not_determined=list(cfit.not_determined),
        moment_nominal=m_nom,
        moment_true=m_true,
        moment_true_absolute=rig.capsule_moment,
        moment_fitted=cfit.moment,
        moment_std=cfit.moment_std,
        moment_error_rel=None if cfit.moment is None else cfit.moment / m_true - 1,
        moment_error_rel_before=m_nom / m_true - 1,
        axis_tilt_fitted_deg=[None if v is None else math.degrees(v) for v in cfit.axis_tilt],
        axis_tilt_std_deg=[None if v is None else math.degrees(v) for v in cfit.axis_tilt_std],
        imu_roll_pitch_bias_deg=np.degrees(imu_bias).tolist(),
        axis_error_rms_deg=dict(
            before=math.degrees(rms(ang_before)), after=math.degrees(rms(ang_after))
        ),
        note='true magnet axis = probe z; the fitted tilt is the axis in the IMU frame, '
        'i.e. minus the IMU tilt bias to first order',
        residual_uT=dict(
            before=rms(cfit.residual_before[np.isfinite(cfit.residual_before)]) * 1e6,
            after=rms(cfit.residual_after[np.isfinite(cfit.residual_after)]) * 1e6,
        ),
    )
    return capsule, cfit


def fixed_points(rig, nominal, cal, m_nom, points, stride):
    """3. Localization on the fixed points (Table I) before and after the calibration."""
    pts = POINTS[: max(1, min(points, 20))]
    t0 = time.perf_counter()
    rec = sim.fixed_point_recording(rig, pts, TILT_RPY, stride=stride)
    t_rec = time.perf_counter() - t0
    solver = CapsuleLeastSquares(rig.sensors, m_nom)
    solver_after = CapsuleLeastSquares(rig.sensors, cal.capsule_moment)
    t0 = time.perf_counter()
    before = summarize(localize(rig, rec, nominal, solver, m_nom, use_sensor_cal=False))
    t_before = time.perf_counter() - t0
    after = summarize(
        localize(
            rig,
            rec,
            cal,
            solver_after,
            cal.capsule_moment,
            filter_options=dict(capsule_model_error=0.006, actuator_model_error=0.002),
        )
    )
    t_after = time.perf_counter() - t0 - t_before
    # The same calibration with the filter's default model-error settings (the
    # 'after' run tightens them, which the calibration justifies).
    after_default = summarize(localize(rig, rec, cal, solver_after, cal.capsule_moment))
    table = {}
    for h in sorted(after):
        pos_ref, ori_ref = TABLE_I[h]
        table[h] = dict(
            before=before[h],
            after=after[h],
            after_default_filter=after_default[h],
            paper_pos_rms_mm=paper_rms(pos_ref),
            paper_ori_rms_deg=paper_rms(ori_ref),
            paper_signed_pos_mm=pos_ref,
            paper_signed_ori_deg=ori_ref,
        )
    return dict(
        points=len(pts),
        probe_rpy_deg=[25.0, -15.0, 30.0],
        frame_rate_hz=100.0 / stride,
        by_height_mm=table,
        seconds=dict(record=t_rec, before=t_before, after=t_after),
    )


def targets_met(sweep, table):
    """(residual within 1.5 x the noise, fixed points at or below Table I at every height)."""
    resid_ok = (
        sweep['residual_uT']['after_over_noise_max'] <= 1.5
        and sweep['residual_uT']['per_sample_after_over_noise_max'] <= 1.5
    )
    fp_ok = all(
        v['after']['tracking_fraction'] > 0.9
        and v['after']['pos_rms_mm'] <= v['paper_pos_rms_mm']
        and v['after']['ori_rms_deg'] <= v['paper_ori_rms_deg']
        for v in table.values()
    )
    return bool(resid_ok), bool(fp_ok)


def print_sweep(res, fit, rows, sensors):
    t_fit = res['sweep']['fit_seconds']
    print(
        f'calibration sweep: {fit.n_poses} poses, Jacobian rank {fit.rank_requested} of '
        f'{fit.n_requested} (gauge: array mean gain = 1), chi2/dof {fit.chi2 / fit.dof:.3f}, '
        f'fit {t_fit:.2f} s; not determined: {", ".join(fit.not_determined) or "none"}'
    )
    print(
        f'{"parameter":22s} {"nominal":>11s} {"true":>11s} {"fitted":>11s} {"error":>10s} '
        f'{"1-sigma":>9s} {"err/sig":>7s}   (mm, deg, T)'
    )
    for name, r in rows.items():
        k = 1e3 if r['unit'] == 'm' else (180 / math.pi if r['unit'] == 'rad' else 1.0)
        fv = 'n/d' if r['fitted'] is None else f'{r["fitted"] * k:11.5f}'
        er = '' if r['error'] is None else f'{r["error"] * k:10.2e}'
        sd = '' if r['std'] is None else f'{r["std"] * k:9.2e}'
        z = '' if r['error_over_std'] is None else f'{r["error_over_std"]:7.2f}'
        print(
            f'{name:22s} {r["nominal"] * k:11.5f} {r["true"] * k:11.5f} {fv:>11s} {er:>10s} '
            f'{sd:>9s} {z:>7s}'
        )
    print(
        f'sensor gains: error RMS {sensors["gain_error_rms"]:.2e} (before '
        f'{sensors["gain_error_before_rms"]:.2e}), '
        f'max {sensors["gain_error_max"]:.2e}, err/sigma RMS '
        f'{sensors["gain_error_over_std_rms"]:.2f}; '
        f'offsets error RMS {sensors["offset_error_rms_T"] * 1e9:.2f} nT'
    )
    r = res['sweep']['residual_uT']
    print(
        f'residual field (uT, RMS over sensors): before {r["before_rms"]:.3f}, after '
        f'{r["after_rms"]:.4f}; '
        f'noise of the dwell means {r["noise_of_mean_rms"]:.4f} -> after/noise max '
        f'{r["after_over_noise_max"]:.2f} '
        f'(target <= 1.5); per sample after {r["per_sample_after_rms"]:.3f} vs noise '
        f'{r["per_sample_noise"]:.3f} '
        f'-> max ratio {r["per_sample_after_over_noise_max"]:.2f} (target <= 1.5)'
    )


def print_scenario_and_capsule(res):
    s = res['scenario_sweep']
    print(
        f'scenario calibration_sweep.yaml ({s["poses"]} poses): rank {s["jacobian_rank"]} of '
        f'{s["n_requested"]}, '
        f'not determined: {", ".join(s["not_determined"]) or "none"}'
    )
    c = res['capsule']
    print(
        f'capsule (spiral, {c["poses"]} poses): moment nominal {c["moment_nominal"]:.4f}, true '
        f'{c["moment_true"]:.4f}, '
        f'fitted {c["moment_fitted"]:.4f} +- {c["moment_std"]:.1e} A m^2 (error '
        f'{100 * c["moment_error_rel"]:+.3f} %, '
        f'before {100 * c["moment_error_rel_before"]:+.2f} %); axis tilt '
        f'{c["axis_tilt_fitted_deg"][0]:+.3f}, '
        f'{c["axis_tilt_fitted_deg"][1]:+.3f} deg in the IMU frame; magnet axis error in {{W}} '
        f'{c["axis_error_rms_deg"]["before"]:.3f} -> {c["axis_error_rms_deg"]["after"]:.3f} deg '
        'RMS '
        f'(IMU roll/pitch bias {c["imu_roll_pitch_bias_deg"][0]:+.3f}, '
        f'{c["imu_roll_pitch_bias_deg"][1]:+.3f} deg)'
    )


def print_fixed_points(table, n_points, stride):
    print(f'\nfixed points ({n_points} points, tilted probe, team filter, {100 / stride:.0f} Hz):')
    print(
        f'{"height":>6s} {"before: pos RMS mm":>19s} {"ori deg":>8s} {"after: pos RMS mm":>18s} '
        f'{"ori deg":>8s} '
        f'{"axis deg":>9s} {"Table I: pos mm":>16s} {"ori deg":>8s}'
    )

    def cell(d, key, w):
        if d['tracking_fraction'] == 0:
            return f'{"LOST":>{w}s}'
        return f'{d[key]:{w}.2f}'

    for h, v in table.items():
        b, a = v['before'], v['after']
        print(
            f'{h:6d} {cell(b, "pos_rms_mm", 19)} {cell(b, "ori_rms_deg", 8)} '
            f'{cell(a, "pos_rms_mm", 18)} '
            f'{cell(a, "ori_rms_deg", 8)} {cell(a, "axis_rms_deg", 9)} '
            f'{v["paper_pos_rms_mm"]:16.2f} '
            f'{v["paper_ori_rms_deg"]:8.2f}   tracking {100 * b["tracking_fraction"]:.0f} % -> '
            f'{100 * a["tracking_fraction"]:.0f} %'
        )
    print(
        '  before, every estimate made (global LS fixes while lost included): '
        + ', '.join(
            f'{h} mm {v["before"]["any_pos_rms_mm"]:.1f} mm {v["before"]["any_ori_rms_deg"]:.1f} '
            'deg '
            f'({v["before"]["any_estimates"]} estimates)'
            for h, v in table.items()
        )
    )
    print(
        '  after, with the filter defaults (capsule / actuator model error 1.2 % / 1 %): '
        + ', '.join(
            f'{h} mm {cell(v["after_default_filter"], "pos_rms_mm", 1)} mm '
            f'{cell(v["after_default_filter"], "ori_rms_deg", 1)} deg'
            for h, v in table.items()
        )
    )
    for h, v in table.items():
        a = v['after']['signed_pos_mm']
        if a:
            print(
                f'  {h} mm after, signed per axis: '
                + ' '.join(f'{m:+.2f}+-{s:.2f}' for m, s in a)
                + '   (Table I: '
                + ' '.join(f'{m:+.2f}+-{s:.2f}' for m, s in v['paper_signed_pos_mm'])
                + ')'
            )


def run_seed(seed, rig_cfg, nominal, points, stride, cal_out=None):
    """Steps 1-3 on the true rig of `seed` (sim.draw_rig): its results (the former file's keys)
    and (fit, parameter rows, sensor summary) for print_sweep; the calibration written to
    cal_out if given."""
    t_all = time.perf_counter()
    rig = sim.draw_rig(seed)
    R_ref = nominal.base_transform[:3, :3]
    res = dict(benchmark='calibration', seed=seed, spreads=sim.SPREADS)
    res['sweep'], fit, rows, sensors = sweep_calibration(rig, nominal, R_ref)
    res['scenario_sweep'] = scenario_sweep_rank(rig, nominal)
    cal = calib_file.from_sweep_fit(nominal, fit, source_bag='(bench) sim sweep')
    m_nom = rig_cfg.capsule.moment
    res['capsule'], cfit = capsule_calibration(rig, cal, m_nom, sensors)
    cal = calib_file.from_capsule_fit(cal, cfit, source_bag='(bench) sim spiral')
    if cal_out is not None:
        calib_file.save_calibration(cal, cal_out)
    res['fixed_points'] = fixed_points(rig, nominal, cal, m_nom, points, stride)
    resid_ok, fp_ok = targets_met(res['sweep'], res['fixed_points']['by_height_mm'])
    res['targets'] = dict(
        residual_within_1p5x_noise=resid_ok, fixed_points_at_or_below_table_I=fp_ok
    )
    res['seconds'] = time.perf_counter() - t_all
    return res, (fit, rows, sensors)


def _mean_std(values):
    """(mean, std) over seeds of a figure, nan values left out; (nan, nan) if none is finite."""
    v = np.asarray([x for x in values if x is not None], float)
    v = v[np.isfinite(v)]
    return (float(v.mean()), float(v.std())) if v.size else (math.nan, math.nan)


# The figures a seed set's summary gives as mean +- std over its seeds: (name, path in a seed's
# results). Per height: see set_summary.
SET_FIGURES = (
    ('chi2_per_dof', ('sweep', 'chi2_per_dof')),
    ('residual_after_uT', ('sweep', 'residual_uT', 'after_rms')),
    ('residual_noise_of_mean_uT', ('sweep', 'residual_uT', 'noise_of_mean_rms')),
    ('residual_after_over_noise_max', ('sweep', 'residual_uT', 'after_over_noise_max')),
    (
        'per_sample_after_over_noise_max',
        ('sweep', 'residual_uT', 'per_sample_after_over_noise_max'),
    ),
    ('sensor_gain_error_rms', ('sweep', 'sensors', 'gain_error_rms')),
    ('sensor_gain_error_over_std_rms', ('sweep', 'sensors', 'gain_error_over_std_rms')),
    ('capsule_moment_error_rel', ('capsule', 'moment_error_rel')),
    ('capsule_axis_error_after_deg', ('capsule', 'axis_error_rms_deg', 'after')),
)
HEIGHT_FIGURES = ('pos_rms_mm', 'ori_rms_deg', 'axis_rms_deg', 'tracking_fraction')


def _get(d, path):
    for k in path:
        d = d[k]
    return d


def set_summary(per_seed):
    """A seed set's figures (per_seed: each seed's run_seed results): mean +- std over its seeds
    of SET_FIGURES, of each fitted parameter's error in sigmas (and their RMS) and, per height,
    of the fixed points' RMS errors before / after; the seeds meeting each target."""
    runs = list(per_seed.values())
    out = {name: _mean_std([_get(r, path) for r in runs]) for name, path in SET_FIGURES}
    out['parameter_error_over_std'] = {
        name: _mean_std([r['sweep']['parameters'][name]['error_over_std'] for r in runs])
        for name in runs[0]['sweep']['parameters']
    }
    z = [
        p['error_over_std']
        for r in runs
        for p in r['sweep']['parameters'].values()
        if p['error_over_std'] is not None
    ]
    out['parameter_error_over_std_rms'] = rms(z)
    out['by_height_mm'] = {
        h: {
            when: {
                k: _mean_std([r['fixed_points']['by_height_mm'][h][when][k] for r in runs])
                for k in HEIGHT_FIGURES
            }
            for when in ('before', 'after', 'after_default_filter')
        }
        for h in runs[0]['fixed_points']['by_height_mm']
    }
    out['targets_met'] = {k: sum(bool(r['targets'][k]) for r in runs) for k in runs[0]['targets']}
    out['seeds'] = len(runs)
    return out


def print_set(name, seeds, per_seed, summary):
    """A seed set's table: one line per seed, then the set's mean +- std per height."""
    print(f'\n== {name} seeds {list(seeds)} (true rig = calib_bench_sim.draw_rig(seed))')
    print(
        f'{"seed":>4s} {"chi2/dof":>8s} {"resid/noise":>11s} {"z RMS":>6s} {"capsule m %":>11s} '
        '  after: pos RMS mm / ori deg at 50, 100, 150, 200 mm   targets'
    )
    for seed, r in per_seed.items():
        z = rms(
            [
                p['error_over_std']
                for p in r['sweep']['parameters'].values()
                if p['error_over_std'] is not None
            ]
        )
        fp = r['fixed_points']['by_height_mm']
        cells = ', '.join(
            f'{v["after"]["pos_rms_mm"]:.2f}/{v["after"]["ori_rms_deg"]:.2f}' for v in fp.values()
        )
        t = r['targets']
        print(
            f'{seed:4d} {r["sweep"]["chi2_per_dof"]:8.3f} '
            f'{r["sweep"]["residual_uT"]["after_over_noise_max"]:11.2f} {z:6.2f} '
            f'{100 * r["capsule"]["moment_error_rel"]:+11.3f}   {cells}   '
            f'{"PASS" if t["residual_within_1p5x_noise"] else "FAIL"}/'
            f'{"PASS" if t["fixed_points_at_or_below_table_I"] else "FAIL"}'
        )
    s = summary
    ratio = s['residual_after_over_noise_max']
    print(
        f'mean +- std over the {s["seeds"]} seeds: chi2/dof {s["chi2_per_dof"][0]:.3f} +- '
        f'{s["chi2_per_dof"][1]:.3f}; residual after {s["residual_after_uT"][0]:.4f} +- '
        f'{s["residual_after_uT"][1]:.4f} uT (noise of the dwell means '
        f'{s["residual_noise_of_mean_uT"][0]:.4f}), max/noise '
        f'{ratio[0]:.2f} +- {ratio[1]:.2f}'
        f'; parameter errors in sigmas RMS {s["parameter_error_over_std_rms"]:.2f}; targets met '
        + ', '.join(f'{k} {v}/{s["seeds"]}' for k, v in s['targets_met'].items())
    )
    print(
        f'{"height":>6s} {"before: pos RMS mm":>22s} {"after: pos RMS mm":>20s} '
        f'{"after: ori RMS deg":>20s} {"tracking after":>15s}'
    )
    for h, v in s['by_height_mm'].items():
        b, a = v['before'], v['after']
        print(
            f'{h:>6} {b["pos_rms_mm"][0]:12.2f} +- {b["pos_rms_mm"][1]:5.2f} '
            f'{a["pos_rms_mm"][0]:11.2f} +- {a["pos_rms_mm"][1]:5.2f} '
            f'{a["ori_rms_deg"][0]:11.2f} +- {a["ori_rms_deg"][1]:5.2f} '
            f'{100 * a["tracking_fraction"][0]:14.0f} %'
        )
    print('  (before: nan = lost at that height on every seed; mean over the seeds that tracked)')


def main():
    ap = _common.parser(__doc__)
    ap.add_argument('--points', type=int, default=20, help='fixed points (1-20; 20 = the protocol)')
    ap.add_argument(
        '--stride',
        type=int,
        default=2,
        help='use every n-th 100 Hz array frame of the fixed-point runs (2 = 50 Hz)',
    )
    _common.add_seed_options(ap)
    args = ap.parse_args()
    sets = _common.seed_sets(args)
    t_all = time.perf_counter()
    rig_cfg = load_rig(HERE.parents[1] / 'config' / 'rig.yaml')
    nominal = calib_file.load_calibration(HERE.parents[1] / 'config' / 'calibration.yaml', rig_cfg)
    # The sim's sensors are in sim_sensors.grid_positions order (x-major), not
    # rig.yaml's (y-major): label them by index.
    nominal = dataclasses.replace(nominal, sensor_ids=tuple(f's{i}' for i in range(36)))
    headline = _common.headline_set(sets)
    single = sum(map(len, sets.values())) == 1
    by_set, first = {}, None
    for name, seeds in sets.items():
        per_seed = {}
        for seed in seeds:
            cal_out = CAL_OUT if first is None and name == headline else None
            res, printed = run_seed(seed, rig_cfg, nominal, args.points, args.stride, cal_out)
            per_seed[seed] = res
            if cal_out is not None:
                first = res
            print(f'[{name} seed {seed}: {res["seconds"]:.0f} s]', flush=True)
            if single:
                print_sweep(res, *printed)
                print_scenario_and_capsule(res)
                print_fixed_points(
                    res['fixed_points']['by_height_mm'], res['fixed_points']['points'], args.stride
                )
        by_set[name] = dict(summary=set_summary(per_seed), per_seed=per_seed)
    for name, d in by_set.items():
        print_set(name, sets[name], d['per_seed'], d['summary'])
    # The former keys: the headline set's first seed (its calibration is CAL_OUT).
    out = dict(first)
    out.update(_common.seed_record(sets))
    out['by_seed_set'] = by_set
    out['seconds'] = time.perf_counter() - t_all
    _common.write_results(RESULTS, out, newline='', default=_json_default)
    print(f'wrote {RESULTS} and {CAL_OUT} ({out["seconds"]:.0f} s)')


def _json_default(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, tuple):
        return list(x)
    raise TypeError(type(x))


if __name__ == '__main__':
    main()
