"""The calibration protocol on the harsh simulated rig (issue 16), for the benches: record the
sweep and the capsule spiral on the project's sim with error_profile 'harsh', fit them with
the library calls and defaults of `matatee calibrate`, re-report recorded actuator poses
through a calibration, and the hidden truth (sim.harsh_rig.HarshRig and the world's sensor
and IMU draws) put in the fit's terms.

The estimator side knows only the nominal values: config/rig.yaml, config/calibration.yaml
(every section nominal) and the nominal array geometry (/array/geometry). The sim's believed
arm geometry (what it commands through and reports /actuator/pose with) is the nominal one,
the same base as config/rig.yaml's arm_base (checked in `nominal_calibration`).

Frames and units: {W} = array frame (REP-103), SI units (m, rad, T, A m^2) unless a key says
otherwise (_mm, _deg, _uT).
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import _common
import bench_localization_accuracy as acc
import numpy as np

from matatee_core.arm.ur5_kinematics import ur5_fk
from matatee_core.calibration import file as calib_file
from matatee_core.calibration.arm import magnet_pose_from_flange
from matatee_core.calibration.capsule import capsule_axis, capsule_data_from_series, fit_capsule
from matatee_core.calibration.fit import fit_sweep, sweep_from_series
from matatee_core.calibration.model import GLOBAL_NAMES, global_vector
from matatee_core.calibration.sweep import sweep_joints
from matatee_core.cli import calibrate as cli_calibrate
from matatee_core.config import load_rig
from matatee_core.rotation import matrix_to_rotvec, matrix_to_rpy, rotvec_to_matrix, rpy_to_matrix
from matatee_core.sim.error_profile import HARSH
from matatee_core.sim.world import SimConfig, SimWorld

#: Noise seeds of the calibration recordings: seed = offset + rig seed (their own sensor noise
#: and IMU draw, the rig seed's hardware), so a calibration is never fitted on the noise of the
#: run it is evaluated on.
SWEEP_SEED_OFFSET = 5000
CAPSULE_SEED_OFFSET = 6000
#: Tag of the known-pose offset's generator (SeedSequence([rig seed, tag])): its own stream.
KNOWN_POSE_TAG = 1616
SWEEP_DWELL = 2.0  # s the arm stays still at each sweep pose (docs/calibration.md: "wait 2 s")


def nominal_calibration():
    """(RigConfig, the nominal Calibration) the estimator starts from: config/calibration.yaml
    resolved with config/rig.yaml, its sensors labelled s0..s35 in the sim's order
    (sim_sensors.grid_positions, x-major; rig.yaml's is y-major). ValueError if the sim's
    believed arm base differs from it (the sweep would be undone with the wrong chain)."""
    rig = load_rig(_common.ROOT / 'config' / 'rig.yaml')
    cal = calib_file.load_calibration(_common.ROOT / 'config' / 'calibration.yaml', rig)
    cal = dataclasses.replace(cal, sensor_ids=tuple(f's{i}' for i in range(rig.array.count)))
    (bel_B, bel_A), _ = SimConfig().arm_chain(always=True)
    if not (
        np.allclose(bel_B, cal.base_transform, atol=1e-12)
        and np.allclose(bel_A, cal.flange_to_magnet_transform, atol=1e-12)
    ):
        raise ValueError('the sim believes another arm base / flange than config/calibration.yaml')
    return rig, cal


def _cli_defaults():
    """The namespace of `matatee calibrate BAG` with every option at its default."""
    ap = argparse.ArgumentParser()
    cli_calibrate.add_arguments(ap)
    return ap.parse_args(['bag'])


# ------------------------------------------------------------------ 1. the sweep
@dataclasses.dataclass
class SweepRecording:
    """A recorded sweep: array samples t_array (S,) s, field (S, N, 3) T, status (S, N); the
    reported actuator poses t_pose (M,) s, p_a (M, 3) m, R_a (M, 3, 3) in {W}; the joint
    targets q (K, 6) rad; the world (its hidden truth)."""

    t_array: np.ndarray
    field: np.ndarray
    status: np.ndarray
    t_pose: np.ndarray
    p_a: np.ndarray
    R_a: np.ndarray
    q: np.ndarray
    world: SimWorld


def record_sweep(rig_seed, seed=None, q=None, dwell=SWEEP_DWELL, max_move=10.0):
    """The recommended sweep (calibration/sweep.py, docs/calibration.md: 90 poses, joint 6
    cycling) on the harsh sim of rig_seed, no capsule: each joint target commanded as the
    robot program does (movej), the arm settles, then stays `dwell` s. The driver's
    /actuator/pose (through the believed geometry) is taken with every array sample (100 Hz).
    seed: the noise seed (default SWEEP_SEED_OFFSET + rig_seed)."""
    seed = SWEEP_SEED_OFFSET + rig_seed if seed is None else seed
    cfg = SimConfig(seed=seed, rig_seed=rig_seed, error_profile='harsh', contact='absent')
    world = SimWorld(cfg)
    q = sweep_joints(geom=world.arm.geometry) if q is None else np.asarray(q, float)
    ta, F, S, tp, P, R = [], [], [], [], [], []

    def run_until(t_end, stop=None):
        while world.t < t_end - 1e-9 and not (stop and stop()):
            world.step()
            samples = world.read_array()
            if samples:
                p, Rm = world.actuator_pose()
                tp.append(world.t)
                P.append(p)
                R.append(Rm)
            for s in samples:
                ta.append(s.stamp)
                F.append(s.field)
                S.append(s.status)

    for qk in q:
        world.arm.set_target_joints(qk)
        run_until(world.t + max_move, world.arm.at_target)
        run_until(world.t + dwell)
    return SweepRecording(
        np.array(ta), np.array(F), np.array(S), np.array(tp), np.array(P), np.array(R), q, world
    )


def fit_sweep_like_cli(sweep, cal, noise_std):
    """`matatee calibrate --fit sweep` (its default --fit actuator,base,sensors and gauge; its
    dwell options default to sweep_from_series' own, so none is passed) on a SweepRecording
    reported with the calibration in force `cal`: (SweepData, SweepFit, the new Calibration)."""
    args = _cli_defaults()
    data = sweep_from_series(
        sweep.t_array,
        sweep.field,
        sweep.status,
        sweep.t_pose,
        sweep.p_a,
        sweep.R_a,
        sweep.world.array.positions,
        cal.base_transform,
        cal.flange_to_magnet_transform,
        0.5 * sweep.world.config.actuator_diameter,
        sweep.world.config.actuator_length,
        noise_std=noise_std,
        source='harsh sim sweep',
    )
    fit = fit_sweep(
        data,
        calib_file.to_calib_params(cal),
        args.fit,
        gauge=None if args.no_gauge else 'array_scale',
    )
    return data, fit, calib_file.from_sweep_fit(cal, fit, source_bag='(bench) harsh sim sweep')


# ------------------------------------------------------------------ 2. the capsule
def record_capsule_spiral(rig_seed, seed=None, seconds=None):
    """The spiral (config/scenarios/spiral.yaml, tilted probe TILT_RPY_DEG, no actuator) on the
    harsh sim of rig_seed, the probe held at known poses: a Recording with its world.
    seed: the noise seed (default CAPSULE_SEED_OFFSET + rig_seed); seconds: the first s."""
    seed = CAPSULE_SEED_OFFSET + rig_seed if seed is None else seed
    return acc._sim_recording(
        'capsule spiral',
        'spiral',
        True,
        max_time=seconds,
        keep_world=True,
        seed=seed,
        rig_seed=rig_seed,
        error_profile='harsh',
    )


def known_pose_offset(rig_seed, profile=HARSH):
    """(R (3, 3), t (3,) m): the rigid error of the robot-given probe poses, a motion in {W}
    drawn per rig seed from its own generator with the profile's base registration spreads
    (base_rotation_std per axis, base_position_std per axis): on a real rig the probe's known
    pose comes from the arm holding it, so it carries the arm's absolute error."""
    rng = np.random.default_rng(np.random.SeedSequence([int(rig_seed), KNOWN_POSE_TAG]))
    R = rotvec_to_matrix(rng.normal(0.0, profile.base_rotation_std, 3))
    return R, rng.normal(0.0, profile.base_position_std, 3)


def capsule_series(rec, offset):
    """The arrays `matatee calibrate --fit capsule` reads from a bag, from a Recording: array
    (t, field, status), known poses (t, p, R: the truth moved by offset = (R_off, t_off)) and
    the IMU's (t, roll, pitch)."""
    arr = [(t, d) for t, kind, d in rec.events if kind == 'array']
    imu = [(t, d) for t, kind, d in rec.events if kind == 'imu']
    R_off, t_off = offset
    t = np.array([a[0] for a in arr])
    p_true = np.array([a[1][2] for a in arr])
    R_true = np.array([a[1][3] for a in arr])
    return dict(
        t=t,
        field=np.array([a[1][0] for a in arr]),
        status=np.array([a[1][1] for a in arr]),
        p_known=p_true @ R_off.T + t_off,
        R_known=np.einsum('ij,kjl->kil', R_off, R_true),
        R_true=R_true,
        t_imu=np.array([i[0] for i in imu]),
        roll=np.array([i[1][2] for i in imu]),
        pitch=np.array([i[1][3] for i in imu]),
    )


def fit_capsule_like_cli(series, cal, sensors, noise_std):
    """`matatee calibrate --fit capsule` (IMU frame, its defaults) after the sweep's
    calibration `cal`: (CapsuleData, CapsuleFit, the new Calibration)."""
    args = _cli_defaults()
    imu = args.frame == 'imu'
    data = capsule_data_from_series(
        series['t'],
        series['field'],
        series['status'],
        series['t'],
        series['p_known'],
        series['R_known'],
        sensors,
        noise_std=noise_std,
        t_imu=series['t_imu'] if imu else None,
        roll=series['roll'] if imu else None,
        pitch=series['pitch'] if imu else None,
        frame=args.frame,
        calibration=cal,
        source='harsh sim spiral',
    )
    fit = fit_capsule(data, cal.capsule_moment, cal.capsule_axis_tilt)
    return data, fit, calib_file.from_capsule_fit(cal, fit, source_bag='(bench) harsh sim spiral')


# ------------------------------------------------------------------ re-reporting
def reported_through(rec, cal):
    """rec (a Recording with keep_world) as localization sees it with the calibration `cal` in
    force, as `matatee evaluate --relocalize` and localization_node apply one: the actuator
    poses reported through cal's base and flange transforms (from the recorded joints), the
    capsule moment and actuator Br of cal; plus its sensor correction (ArrayCalibration or
    None for nominal sensors) for the pipeline. The arm was commanded through the nominal
    geometry (a rig commanded through cal would move the actuator by the calibration's
    correction, ~1 mm)."""
    n = rec.sensors.shape[0]
    moment, br, sensors, resolved = calib_file.localization_terms(cal, None, n, 'bench')
    events, k = [], 0
    for e in rec.events:
        if e[1] == 'act':
            T_BF = _ur5_fk(rec.joints[k])
            k += 1
            e = (
                e[0],
                'act',
                magnet_pose_from_flange(T_BF, cal.base_transform, cal.flange_to_magnet_transform),
            )
        events.append(e)
    actuator = None if rec.actuator is None else rec.actuator._replace(remanence=br)
    return dataclasses.replace(rec, events=events, moment=moment, actuator=actuator), sensors


def _ur5_fk(q):
    return ur5_fk(np.asarray(q, float))


# ------------------------------------------------------------------ the hidden truth
def true_sensor_gains(world):
    """G_i (N, 3, 3) of the harsh sim at t = 0: reading = G_i B + o_i for a field B in {W}
    (harsh_rig: diag(g_i) (I + X_i) M_i^T, M_i the sensor's axes with the array's rotation)."""
    arr = world.array
    MT = (np.eye(3) + world.rig.cross_axis) @ np.transpose(arr.misalignment, (0, 2, 1))
    return arr.gain[:, :, None] * MT


def true_chain(world, q):
    """The physical magnet poses (p (K, 3), R (K, 3, 3)) at joints q (K, 6): the drawn base
    error, the arm's drawn DH errors and the (unchanged) flange."""
    (_, _), (tru_B, tru_A) = world.config.arm_chain(always=True)
    T_B = world.rig.true_base(tru_B)
    T_BF = np.array([world.rig.arm_fk(qk) for qk in q])
    return magnet_pose_from_flange(T_BF, T_B, tru_A)


def _pose_error(p, R, p_ref, R_ref):
    """RMS position (mm) and axis-angle (deg) differences over poses."""
    dp = 1e3 * np.linalg.norm(p - p_ref, axis=1)
    ang = np.degrees(
        np.arccos(np.clip(np.einsum('ki,ki->k', R[:, :, 2], R_ref[:, :, 2]), -1.0, 1.0))
    )
    return dict(
        pos_rms_mm=float(np.sqrt(np.mean(dp**2))),
        pos_max_mm=float(dp.max()),
        axis_rms_deg=float(np.sqrt(np.mean(ang**2))),
    )


def sweep_against_truth(sweep, fit, cal_before, cal_after):
    """Each sweep parameter minus its hidden value, in the fit's 1-sigma, and what the fit's
    model cannot represent.

    Compared (gauge: the fit measures Br in units of the array's mean diagonal gain s, so its
    truth is Br_true s_true, and the gains' truth is G_true / s_true):
    * actuator.remanence: Br_nominal x actuator_remanence_factor x s_true;
    * actuator axis tilt and offset: the harsh rig leaves the flange-to-magnet transform at its
      nominal value (tilt 0, offset (0, 0, 100) mm), so any fitted deviation is an error;
    * base: the true base is HarshRig.base_error @ T_WB (a rigid motion left-multiplied in {W});
      the fit's base is t_WB and w with R_WB = Exp(w) R_nominal: compared as the true base's
      t and w = rotvec(R_true R_nominal^T), i.e. in the fit's own parameterization;
    * the arm's DH errors (joint offsets, link lengths) have no counterpart in the fit: the base
      and flange absorb what they can. What is left is reported as the magnet-pose error of
      the fitted chain against the physical one over the sweep's poses (before: the nominal
      chain), in mm and deg: the part of the arm's absolute error the model cannot represent;
    * sensor gains: error RMS of G_fit - G_true / s_true over the fitted sensors, before
      (identity) and after, and the errors in their 1-sigma.
    Not representable by the fit at all (so they load the residual): sensor placement (fit
    uses the nominal positions), the bed frame's induced fields (move with the actuator), the
    temperature drift of Br, gains and offsets over the sweep, the background's drift."""
    world = sweep.world
    rig = world.rig
    G_true = true_sensor_gains(world)
    s_true = float(np.mean(np.trace(G_true, axis1=1, axis2=2)) / 3.0)
    R_ref = cal_before.base_transform[:3, :3]
    (_, _), (tru_B, _) = world.config.arm_chain(always=True)
    T_B = rig.true_base(tru_B)
    truth = np.concatenate(
        [
            [world.config.actuator_remanence * rig.actuator_remanence_factor * s_true],
            [0.0, 0.0],
            cal_before.flange_to_magnet_transform[:3, 3],
            T_B[:3, 3],
            matrix_to_rotvec(T_B[:3, :3] @ R_ref.T),
        ]
    )
    fitted = global_vector(fit.params, R_ref)
    nominal = global_vector(calib_file.to_calib_params(cal_before), R_ref)
    rows = {}
    for j, name in enumerate(GLOBAL_NAMES):
        e = fit.estimates[name]
        err = None if e.value is None else float(fitted[j] - truth[j])
        rows[name] = dict(
            unit=e.unit,
            status=e.status,
            nominal=float(nominal[j]),
            true=float(truth[j]),
            fitted=e.value,
            std=e.std,
            error=err,
            error_before=float(nominal[j] - truth[j]),
            sigmas=None if err is None or not e.std else err / e.std,
        )
    used = [i for i, st in enumerate(fit.gain_status) if st == 'fitted']
    dG = (fit.params.sensor_gain - G_true / s_true)[used]
    z = dG / fit.gain_std[used]
    gains = dict(
        sensors_fitted=len(used),
        true_mean_gain=s_true,
        error_rms=_rms(dG),
        error_before_rms=_rms((np.eye(3) - G_true / s_true)[used]),
        error_max=float(np.abs(dG).max()) if len(used) else math.nan,
        sigmas_rms=_rms(z),
        sigmas_max=float(np.abs(z).max()) if len(used) else math.nan,
    )
    p_true, R_true = true_chain(world, sweep.q)
    T_BF = _ur5_fk(sweep.q)
    chain = {}
    for label, cal in (('before', cal_before), ('after', cal_after)):
        p, R = magnet_pose_from_flange(T_BF, cal.base_transform, cal.flange_to_magnet_transform)
        chain[label] = _pose_error(p, R, p_true, R_true)
    ok = np.isfinite(fit.residual_after)
    return dict(
        poses=fit.n_poses,
        chi2_per_dof=fit.chi2 / max(fit.dof, 1),
        rank=f'{fit.rank_requested} of {fit.n_requested}',
        not_determined=list(fit.not_determined),
        residual_uT=dict(
            before_rms=1e6 * _rms(fit.residual_before[ok]),
            after_rms=1e6 * _rms(fit.residual_after[ok]),
            noise_rms=1e6 * _rms(fit.noise[ok]),
        ),
        parameters=rows,
        gains=gains,
        magnet_pose_vs_physical=chain,
        unrepresented=dict(
            dh_joint_offset_deg=np.degrees(rig.joint_offset).tolist(),
            dh_d_error_mm=(1e3 * rig.d_error).tolist(),
            dh_a_error_mm=(1e3 * rig.a_error).tolist(),
            sensor_position_error_rms_mm=1e3 * _rms(rig.sensor_positions - world.array.positions),
            temperature_amplitude_K=rig.temperature_amplitude,
            temperature_period_s=rig.temperature_period,
        ),
    )


def capsule_against_truth(rec, series, fit, s_true):
    """The capsule fit against the hidden values.
    * moment: the sim's true moment (nominal N52 cuboid x capsule_remanence_factor) times the
      array gauge s_true (the sweep's sensor correction puts readings in those units);
    * axis tilt: the fit gives the magnetization axis in the frame rebuilt from the IMU's
      roll/pitch and the known yaw (--frame imu), so its truth is the true axis
      R_true tilt e_z expressed in that frame, R_imu^T R_true tilt e_z, averaged over the run
      (the probe's orientation is constant on the spiral), as (tx, ty) of
      a = (sin ty cos tx, -sin tx, cos ty cos tx). It absorbs the IMU's roll/pitch bias and
      the known poses' rotation error. Also reported: the tilt in the probe frame itself."""
    world = rec.world
    m_true = rec.moment * world.rig.capsule_remanence_factor * s_true
    a_c = world.rig.capsule_axis_tilt[:, 2]
    yaw = np.array([matrix_to_rpy(R)[2] for R in series['R_known']])
    roll = np.interp(series['t'], series['t_imu'], series['roll'])
    pitch = np.interp(series['t'], series['t_imu'], series['pitch'])
    R_imu = rpy_to_matrix(roll, pitch, yaw)
    a = np.einsum('kji,kjl,l->ki', R_imu, series['R_true'], a_c).mean(axis=0)
    a /= np.linalg.norm(a)
    tilt_true = np.array([-math.asin(a[1]), math.atan2(a[0], a[2])])
    tilt_probe = np.array([-math.asin(a_c[1]), math.atan2(a_c[0], a_c[2])])
    m_fit, t_fit = fit.values()
    rows = {
        'capsule.moment': (fit.moment, fit.moment_std, m_true, 'A m^2'),
        'capsule.axis_tilt_x': (fit.axis_tilt[0], fit.axis_tilt_std[0], tilt_true[0], 'rad'),
        'capsule.axis_tilt_y': (fit.axis_tilt[1], fit.axis_tilt_std[1], tilt_true[1], 'rad'),
    }
    out = {}
    for name, (v, sd, tr, unit) in rows.items():
        err = None if v is None else float(v - tr)
        out[name] = dict(
            unit=unit,
            status=fit.status[name],
            fitted=v,
            std=sd,
            true=float(tr),
            error=err,
            sigmas=None if err is None or not sd else err / sd,
        )
    ok = np.isfinite(fit.residual_after)
    ax_fit = capsule_axis(t_fit)[0]
    return dict(
        poses=fit.n_poses,
        chi2_per_dof=fit.chi2 / max(fit.dof, 1),
        residual_uT=dict(
            before_rms=1e6 * _rms(fit.residual_before[ok]),
            after_rms=1e6 * _rms(fit.residual_after[ok]),
            noise_rms=1e6 * _rms(fit.noise[ok]),
        ),
        parameters=out,
        moment_factor=dict(
            fitted=m_fit / rec.moment,
            true=m_true / rec.moment,
            true_without_gauge=world.rig.capsule_remanence_factor,
        ),
        axis_tilt_in_probe_frame_deg=np.degrees(tilt_probe).tolist(),
        imu_roll_pitch_bias_deg=np.degrees(world.imu.roll_pitch_bias).tolist(),
        axis_error_deg=dict(
            before=math.degrees(math.acos(min(1.0, float(a[2])))),
            after=math.degrees(math.acos(min(1.0, float(a @ ax_fit)))),
        ),
    )


def _rms(x):
    x = np.asarray(x, float)
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


__all__ = [
    'SweepRecording',
    'nominal_calibration',
    'record_sweep',
    'fit_sweep_like_cli',
    'record_capsule_spiral',
    'known_pose_offset',
    'capsule_series',
    'fit_capsule_like_cli',
    'reported_through',
    'true_sensor_gains',
    'true_chain',
    'sweep_against_truth',
    'capsule_against_truth',
]
