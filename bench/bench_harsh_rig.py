#!/usr/bin/env python3
"""The harsh-rig protocol benchmark (issue 16, "Measured, by benchmarks"): calibration and
localization on a simulated rig with a real rig's error sources, against its hidden truth.

Per rig seed s, on the project's sim with error_profile 'harsh' (sim/error_profile.py,
sim/harsh_rig.py), the estimator knowing only the nominal values (config/rig.yaml,
config/calibration.yaml, the nominal array geometry); helpers in bench/harsh_protocol.py:

1. Sweep calibration: the recommended 90-pose sweep (docs/calibration.md, calibration/sweep.py;
   joint 6 cycling, 2 s still per pose), no capsule, /actuator/pose as the driver reports it
   (through the believed, nominal geometry), fitted as `matatee calibrate` does by default
   (--fit actuator,base,sensors, array-scale gauge, default dwell options).
2. Capsule step: the whole spiral (config/scenarios/spiral.yaml, probe tilted TILT_RPY_DEG, no
   actuator), fitted as `matatee calibrate --fit capsule` does (IMU frame), after the sweep's
   calibration. The known probe poses are the true ones moved by a rigid error drawn per rig
   seed from its own generator with the harsh profile's base_position_std / base_rotation_std
   (harsh_protocol.known_pose_offset): on a real rig they come from the arm holding the probe,
   so they carry its absolute error. A diagnostic refit with the exact poses separates that
   error from the rest. Both calibration recordings have their own noise seeds (5000 + s,
   6000 + s; the same rig seed s): a calibration is never fitted on the evaluation's noise.
3. Evaluation, SimConfig seed = rig_seed = s, each with the nominal calibration ("before") and
   the fitted one ("after": moment, Br, sensor correction as `matatee evaluate --relocalize`
   and localization_node take them, the actuator poses re-reported through the fitted base
   and flange from the recorded joints; the arm itself was commanded through the nominal
   geometry): (a) the first --seconds s of the spiral (default 20, as bench_error_profile),
   tilted probe; (b) the fixed points of config/scenarios/fixed_points.yaml (actuator on an S
   250 mm above each, tilted probe): by default (--points rotate, for time) one point per
   height per seed, the i-th seed of a set running point i mod 5 of each height, so the five
   report seeds run the 20 points once; --points all runs the 20 on every seed;
   each point its own trial (pipeline reset), scored per height. Trackers: 'ls' (paper's LS),
   'paper' (paper's EKF), 'team' (config/localization_node.yaml team.*: Student-t robust
   weights), 'team no robust' (the same with team.robust none), 'team moments' (the same with the
   moment-scale states, MOMENTS). The protection level's systematic terms: an uncalibrated rig's
   before (validity.UNCALIBRATED_SYSTEMATIC), the defaults after. Errors as
   bench_localization_accuracy (TRACKING frames after the first 0.5 s of each trial; position
   Euclidean mm, orientation minimum rotation angle deg; signed per axis x, y, z mm and roll,
   pitch, yaw deg as the paper's Table I); frames not tracking; the largest error of a valid
   estimate; the protection level's exceedance share and median; NEES of the position (e^T P^-1 e
   / 3 with the estimate's own covariance, valid frames), its mean and the share above chi2_3's
   99 % quantile; the single-frame CRLB at the same truth poses
   (bench_localization_accuracy._crlb_at).
4. Calibration against the hidden truth: each fitted parameter minus its hidden HarshRig value
   in the fit's 1-sigma, chi2/dof, residual RMS against the noise; what is compared where the
   parameterizations differ: harsh_protocol.sweep_against_truth, capsule_against_truth.

Seed sets (issue 16 item 2): TUNING_SEEDS and REPORT_SEEDS of bench_error_profile; --seeds
both (default: both printed, the report set is the one quoted), report or tuning; the tuning
set runs --tuning-seeds (default 0,1,2 of 0-9, for time). Pooled figures: over the frames of
all seeds of a set. --quick: 1 seed per set, at most 20 s of spiral, a 24-pose sweep, the
capsule's first 60 s. --jobs N: seeds in N processes (default 2: the machine's two cores).

Targets (issue 16), judged on the team filter after calibration: spiral mean error <= 1.0 mm
and <= 1.0 deg; every height's mean <= 1.5 mm and <= 3.0 deg; no valid estimate > 10 mm off;
team beats LS by >= 25 % in position and orientation (means) on each protocol; the protection
level exceeded by <= 1 % of valid frames.

Writes bench/results/harsh_rig.json. Usage:
    python bench/bench_harsh_rig.py [--seeds both|report|tuning] [--tuning-seeds 0,1,2]
        [--seconds 20] [--points rotate|all] [--quick] [--jobs 2]
"""

import dataclasses
import math
import time

import _common  # first: bench_setup pins BLAS to one thread before numpy loads

_common.bench_setup()

import bench_calibration as bcal  # noqa: E402 - after bench_setup
import bench_localization_accuracy as acc  # noqa: E402
import harsh_protocol as hp  # noqa: E402
import numpy as np  # noqa: E402
from bench_error_profile import NO_ROBUST, REPORT_SEEDS, TUNING_SEEDS  # noqa: E402

from matatee_core.calibration.sweep import sweep_joints  # noqa: E402
from matatee_core.localization.least_squares import CapsuleLeastSquares  # noqa: E402
from matatee_core.localization.validity import UNCALIBRATED_SYSTEMATIC, HealthConfig  # noqa: E402
from matatee_core.rotation import matrix_to_rotvec  # noqa: E402

RESULTS = _common.RESULTS_DIR / 'harsh_rig.json'
TRACKERS = ('ls', 'paper', 'team', 'team no robust', 'team moments')
#: 'team moments': the team filter with its moment-scale states (docs/tuning.md), which can
#: absorb a calibration's moment errors online.
MOMENTS = {'capsule_moment_std': 0.03, 'actuator_moment_std': 0.02}
CALS = ('before', 'after')
SPIRAL_SECONDS = 20.0  # s of the spiral evaluated (heights 50 -> ~70 mm), as bench_error_profile
NEES_99 = 11.345  # chi2 99 % quantile, 3 dof
PAPER = dict(
    spiral=dict(pos_mm=3.06, ori_deg=0.69),
    table1_rms={h: (bcal.paper_rms(p), bcal.paper_rms(o)) for h, (p, o) in bcal.TABLE_I.items()},
    table1_signed=bcal.TABLE_I,
    table1_mean_yaw_deg=acc.PAPER['fixed_points_table1']['ori_deg'][2][0],
)
#: Issue 16's targets, judged on the team filter after calibration (`targets`).
TARGETS = {
    'spiral_pos_mm': 1.0,  # mm, mean position error on the spiral, at most
    'spiral_ori_deg': 1.0,  # deg, mean orientation error on the spiral, at most
    'height_pos_mm': 1.5,  # mm, mean position error at every fixed-point height, at most
    'height_ori_deg': 3.0,  # deg, the same for the orientation
    'max_valid_mm': 10.0,  # mm, largest error of a valid estimate on any protocol
    'team_vs_ls': 0.25,  # relative, team's mean error below LS's by at least this share
    'pl_exceed': 0.01,  # share of valid frames whose error exceeds the protection level, at most
}


# ------------------------------------------------------------------ scoring
def _order(g):
    return (isinstance(g, str), g)


def _group_of(seg):
    """Height in mm of a fixed point's segment, 'path' for the spiral."""
    return 'path' if seg[2] == 'path' else int(round(1e3 * seg[2][2]))


def score(frames, segments):
    """Per group (height mm or 'path'): the frame-level arrays pooled later (positions mm,
    orientations deg, signed per axis, frames not tracking, valid errors and levels m, NEES)."""
    out = {}
    for g in sorted({_group_of(s) for s in segments}, key=_order):
        segs = [s for s in segments if _group_of(s) == g]
        fr = [f for f in frames if any(s[0] - 1e-9 <= f[0] < s[1] + 1e-9 for s in segs)]
        pos, ori, _, dpos, drpy, lost = acc._errors(fr, segs)
        err, pl = acc.valid_errors_and_levels(fr, segs)
        out[g] = dict(
            pos=pos,
            ori=ori,
            dpos=dpos.reshape(-1, 3),
            drpy=drpy.reshape(-1, 3),
            lost=lost,
            err=err,
            pl=pl,
            nees=acc.valid_nees(fr, segs)[0],
        )
    return out


def crlb_by_group(rec):
    """Single-frame CRLB (position RMS mm, yaw std deg) per group at the truth poses."""
    out = {}
    for g in sorted({_group_of(s) for s in rec.segments}, key=_order):
        segs = [s for s in rec.segments if _group_of(s) == g]
        ev = [e for e in rec.events if any(s[0] - 1e-9 <= e[0] < s[1] + 1e-9 for s in segs)]
        cp, cy, _ = acc._crlb_at(dataclasses.replace(rec, events=ev))
        out[g] = (cp, cy)
    return out


def summarize(parts):
    """Pooled statistics of a list of score() groups (any seeds, any heights)."""
    cat = {k: np.concatenate([p[k] for p in parts]) for k in ('pos', 'ori', 'err', 'pl', 'nees')}
    dpos = np.concatenate([p['dpos'] for p in parts])
    drpy = np.concatenate([p['drpy'] for p in parts])
    pos, ori, nees = cat['pos'], cat['ori'], cat['nees']
    return dict(
        pos_mm=acc._stats(pos),
        ori_deg=acc._stats(ori),
        pos_rms_mm=float(np.sqrt(np.mean(pos**2))) if len(pos) else math.nan,
        ori_rms_deg=float(np.sqrt(np.mean(ori**2))) if len(ori) else math.nan,
        signed_pos_mm=[acc._stats(dpos[:, i]) for i in range(3)],
        signed_rpy_deg=[acc._stats(drpy[:, i]) for i in range(3)],
        frames_scored=int(len(pos)),
        not_tracking=int(sum(p['lost'] for p in parts)),
        protection=acc.protection_summary(cat['err'], cat['pl']),
        nees_per_dof=float(np.mean(nees) / 3.0) if len(nees) else math.nan,
        nees_above_99=float(np.mean(nees > NEES_99)) if len(nees) else math.nan,
        nees_frames=int(len(nees)),
    )


# ------------------------------------------------------------------ one rig seed
def evaluate(rec, cal, team_options):
    """Every tracker on a recording with the calibration `cal` in force (None: the nominal,
    as recorded): {tracker: score()}."""
    sensors = None
    if cal is not None:
        rec, sensors = hp.reported_through(rec, cal)
    solver = CapsuleLeastSquares(rec.sensors, rec.moment)
    options = {'ls': None, 'paper': None, 'team': team_options}
    options['team no robust'] = {**team_options, **NO_ROBUST}
    options['team moments'] = {**team_options, **MOMENTS}
    # the protection level's systematic terms: an uncalibrated rig's before, the defaults (a
    # calibrated rig's) after (docs/validity.md#protection-level)
    health = HealthConfig(**UNCALIBRATED_SYSTEMATIC) if cal is None else HealthConfig()
    out = {}
    for name in TRACKERS:
        frames, _ = acc.replay(rec, name.split()[0], solver, sensors, options[name], health)
        out[name] = score(frames, rec.segments)
    return out


def points_of(index, mode):
    """The fixed points (indices into fixed_points.yaml's 20) run by the index-th seed of a set:
    mode 'rotate' = one per height, point index mod 5 of each height's five (so five seeds
    cover all 20 once); 'all' = the 20."""
    if mode == 'all':
        return list(range(20))
    return [index % 5 + 5 * h for h in range(4)]


def run_seed(seed, cfg, points):
    """Steps 1-4 of the module docstring for one rig seed (`points`: the fixed points run):
    per-seed results (calibration against truth, summaries) and the raw score groups for
    pooling."""
    ts = time.perf_counter()
    rig, nominal = hp.nominal_calibration()
    team_options = cfg['team_options']
    sweep = hp.record_sweep(seed, q=cfg['sweep_q'])
    noise = sweep.world.config.array.noise_std
    _, fit, cal_sweep = hp.fit_sweep_like_cli(sweep, nominal, noise)
    sweep_truth = hp.sweep_against_truth(sweep, fit, nominal, cal_sweep)
    s_true = sweep_truth['gains']['true_mean_gain']
    t_sweep = time.perf_counter() - ts
    cap = hp.record_capsule_spiral(seed, seconds=cfg['capsule_seconds'])
    offset = hp.known_pose_offset(seed)
    series = hp.capsule_series(cap, offset)
    _, cfit, cal = hp.fit_capsule_like_cli(series, cal_sweep, cap.sensors, cap.noise_std)
    capsule_truth = hp.capsule_against_truth(cap, series, cfit, s_true)
    exact = hp.capsule_series(cap, (np.eye(3), np.zeros(3)))
    _, cfit0, _ = hp.fit_capsule_like_cli(exact, cal_sweep, cap.sensors, cap.noise_std)
    capsule_truth['exact_known_poses'] = hp.capsule_against_truth(cap, exact, cfit0, s_true)
    capsule_truth['known_pose_offset'] = dict(
        translation_mm=(1e3 * offset[1]).tolist(),
        rotation_deg=np.degrees(matrix_to_rotvec(offset[0])).tolist(),
    )
    t_cal = time.perf_counter() - ts
    recs = {
        'spiral': acc._sim_recording(
            'spiral',
            'spiral',
            True,
            max_time=cfg['seconds'],
            keep_world=True,
            seed=seed,
            rig_seed=seed,
            error_profile='harsh',
        ),
        'fixed_points': acc._sim_recording(
            'fixed_points',
            'fixed_points',
            True,
            points=points,
            keep_world=True,
            seed=seed,
            rig_seed=seed,
            error_profile='harsh',
        ),
    }
    raw, crlb = {}, {}
    for proto, rec in recs.items():
        crlb[proto] = crlb_by_group(rec)
        raw[proto] = {c: evaluate(rec, None if c == 'before' else cal, team_options) for c in CALS}
        rec.world = None  # not needed any more (and not picklable cheaply)
    per_seed = dict(
        sweep=sweep_truth,
        capsule=capsule_truth,
        summary={
            p: {c: {n: summarize(list(raw[p][c][n].values())) for n in TRACKERS} for c in CALS}
            for p in raw
        },
        fixed_points=points,
        seconds=dict(
            sweep=t_sweep,
            calibration=t_cal,
            total=time.perf_counter() - ts,
            sweep_poses=fit.n_poses,
        ),
    )
    return seed, per_seed, raw, crlb


# ------------------------------------------------------------------ pooling and targets
def pool(runs):
    """Pooled summaries over the seeds of a set: {protocol: {cal: {tracker: {'all': ...,
    group: ...}}}} and the CRLB per group (RMS over seeds)."""
    out, crlb = {}, {}
    for proto in ('spiral', 'fixed_points'):
        groups = sorted(
            {g for _, _, raw, _ in runs for g in raw[proto]['after']['team']}, key=_order
        )
        out[proto] = {}
        for c in CALS:
            out[proto][c] = {}
            for n in TRACKERS:
                parts = {g: [raw[proto][c][n][g] for _, _, raw, _ in runs] for g in groups}
                d = {'all': summarize([x for g in groups for x in parts[g]])}
                if proto == 'fixed_points':
                    d.update({str(g): summarize(parts[g]) for g in groups})
                out[proto][c][n] = d
        crlb[proto] = {
            str(g): [
                float(np.sqrt(np.mean([cr[proto][g][k] ** 2 for _, _, _, cr in runs])))
                for k in (0, 1)
            ]
            for g in groups
        }
        crlb[proto]['all'] = [
            float(np.sqrt(np.mean([cr[proto][g][k] ** 2 for _, _, _, cr in runs for g in groups])))
            for k in (0, 1)
        ]
    return out, crlb


def targets(pooled):
    """Each issue-16 target: (measured, target, met) for the team filter after calibration."""
    sp = pooled['spiral']['after']
    fp = pooled['fixed_points']['after']
    t = {}
    t['spiral_pos_mm'] = (sp['team']['all']['pos_mm'][0], TARGETS['spiral_pos_mm'])
    t['spiral_ori_deg'] = (sp['team']['all']['ori_deg'][0], TARGETS['spiral_ori_deg'])
    heights = [k for k in fp['team'] if k != 'all']
    t['worst_height_pos_mm'] = (
        max(fp['team'][h]['pos_mm'][0] for h in heights),
        TARGETS['height_pos_mm'],
    )
    t['worst_height_ori_deg'] = (
        max(fp['team'][h]['ori_deg'][0] for h in heights),
        TARGETS['height_ori_deg'],
    )
    protection = [pooled[p]['after']['team']['all']['protection'] for p in pooled]
    t['max_valid_error_mm'] = (
        float(np.nanmax([pr['max_valid_error_mm'] for pr in protection])),
        TARGETS['max_valid_mm'],
    )
    t['pl_exceed'] = (float(np.nanmax([pr['exceed'] for pr in protection])), TARGETS['pl_exceed'])
    out = {k: dict(measured=v, target=tg, met=bool(v <= tg)) for k, (v, tg) in t.items()}
    for p in pooled:
        for q, key in (('pos', 'pos_mm'), ('ori', 'ori_deg')):
            ls = pooled[p]['after']['ls']['all'][key][0]
            team = pooled[p]['after']['team']['all'][key][0]
            gain = 1.0 - team / ls if ls > 0 else math.nan
            out[f'team_vs_ls_{p}_{q}'] = dict(
                measured=gain, target=TARGETS['team_vs_ls'], met=bool(gain >= TARGETS['team_vs_ls'])
            )
    return out


# ------------------------------------------------------------------ printing
def _ms(s, k=1.0):
    return f'{s[0] * k:6.2f} +- {s[1] * k:5.2f}'


def print_localization(name, pooled, crlb):
    print(f'\n== {name}: localization (pooled over the seeds; mean +- std) ==')
    print(
        f'{"protocol":13s} {"cal":6s} {"tracker":11s} {"position mm":>15s} {"orient. deg":>15s} '
        f'{"not trk":>7s} {"max valid":>9s} {">PL %":>6s} {"PL mm":>6s} {"NEES/dof":>8s} '
        f'{">99% %":>6s}'
    )
    for proto in pooled:
        for c in CALS:
            for n in TRACKERS:
                s = pooled[proto][c][n]['all']
                pr = s['protection']
                print(
                    f'{proto:13s} {c:6s} {n:11s} {_ms(s["pos_mm"])} {_ms(s["ori_deg"])} '
                    f'{s["not_tracking"]:7d} {pr["max_valid_error_mm"]:9.2f} '
                    f'{100 * pr["exceed"]:6.2f} {pr["median_level_mm"]:6.2f} '
                    f'{s["nees_per_dof"]:8.2f} {100 * s["nees_above_99"]:6.2f}'
                )
        cp, cy = crlb[proto]['all']
        ref = (
            f'paper EKF {PAPER["spiral"]["pos_mm"]} mm, {PAPER["spiral"]["ori_deg"]} deg'
            if proto == 'spiral'
            else f'Table I {min(v[0] for v in PAPER["table1_rms"].values()):.2f}-'
            f'{max(v[0] for v in PAPER["table1_rms"].values()):.2f} mm RMS per height, '
            f'{PAPER["table1_mean_yaw_deg"]} deg mean yaw'
        )
        print(f'{proto:13s} CRLB {cp:.3f} mm RMS, yaw {cy:.3f} deg; {ref}')


def print_heights(name, pooled, crlb):
    fp = pooled['fixed_points']
    heights = [k for k in fp['after']['team'] if k != 'all']
    print(f'\n== {name}: fixed points per height (Table I layout; mean +- std per axis) ==')
    for c in CALS:
        for n in TRACKERS:
            for h in heights:
                s = fp[c][n][h]
                sp = ' '.join(f'{m:+6.2f}+-{sd:5.2f}' for m, sd in s['signed_pos_mm'])
                so = ' '.join(f'{m:+6.2f}+-{sd:5.2f}' for m, sd in s['signed_rpy_deg'])
                print(
                    f'{c:6s} {n:11s} {h:>3s} mm: |e| {_ms(s["pos_mm"])} mm (RMS '
                    f'{s["pos_rms_mm"]:5.2f}), {_ms(s["ori_deg"])} deg; x y z mm {sp}; '
                    f'roll pitch yaw deg {so}; not trk {s["not_tracking"]}'
                )
    for h in heights:
        pos, ori = bcal.TABLE_I[int(h)]
        rp, ro = PAPER['table1_rms'][int(h)]
        print(
            f'Table I {h:>3s} mm: x y z mm '
            + ' '.join(f'{m:+6.2f}+-{sd:5.2f}' for m, sd in pos)
            + '; deg '
            + ' '.join(f'{m:+6.2f}+-{sd:5.2f}' for m, sd in ori)
            + f'; RMS {rp:.2f} mm, {ro:.2f} deg; CRLB {crlb["fixed_points"][h][0]:.3f} mm, yaw '
            f'{crlb["fixed_points"][h][1]:.3f} deg'
        )


def _param_line(name, r, k, unit):
    f = 'n/d' if r['fitted'] is None else f'{r["fitted"] * k:+10.4f}'
    e = '' if r['error'] is None else f'{r["error"] * k:+10.4f}'
    z = '' if r['sigmas'] is None else f'{r["sigmas"]:+9.1f}'
    return f'  {name:22s} {r["true"] * k:+10.4f} {f:>10s} {e:>10s} {z:>9s}  {unit}'


def _scale(unit):
    return {'m': (1e3, 'mm'), 'rad': (180 / math.pi, 'deg')}.get(unit, (1.0, unit))


def print_calibration(name, per_seed):
    print(f'\n== {name}: calibration against the hidden truth (per seed) ==')
    for seed, r in per_seed.items():
        sw, cp = r['sweep'], r['capsule']
        res = sw['residual_uT']
        print(
            f'seed {seed}: sweep {sw["poses"]} poses, chi2/dof {sw["chi2_per_dof"]:.1f}, '
            f'residual {res["before_rms"]:.2f} -> {res["after_rms"]:.3f} uT (noise of the means '
            f'{res["noise_rms"]:.3f}), rank {sw["rank"]}, not determined: '
            f'{", ".join(sw["not_determined"]) or "none"}'
        )
        print(f'  {"parameter":22s} {"true":>10s} {"fitted":>10s} {"error":>10s} {"sigmas":>9s}')
        for pname, row in sw['parameters'].items():
            k, unit = _scale(row['unit'])
            print(_param_line(pname, row, k, unit))
        g = sw['gains']
        print(
            f'  sensor gains ({g["sensors_fitted"]} fitted): error RMS {g["error_before_rms"]:.4f}'
            f' -> {g["error_rms"]:.4f} (max {g["error_max"]:.4f}), in sigmas RMS '
            f'{g["sigmas_rms"]:.1f} (max {g["sigmas_max"]:.1f})'
        )
        ch = sw['magnet_pose_vs_physical']
        print(
            '  actuator pose vs the physical one over the sweep (DH errors not representable): '
            f'before {ch["before"]["pos_rms_mm"]:.2f} mm / {ch["before"]["axis_rms_deg"]:.3f} deg,'
            f' after {ch["after"]["pos_rms_mm"]:.2f} mm / {ch["after"]["axis_rms_deg"]:.3f} deg '
            'RMS'
        )
        for label, c in (('known poses (arm error)', cp), ('exact poses', cp['exact_known_poses'])):
            res = c['residual_uT']
            print(
                f'  capsule, {label}: chi2/dof {c["chi2_per_dof"]:.2f}, residual '
                f'{res["before_rms"]:.3f} -> {res["after_rms"]:.3f} uT (noise '
                f'{res["noise_rms"]:.3f}); moment factor true {c["moment_factor"]["true"]:.4f} '
                f'fitted {c["moment_factor"]["fitted"]:.4f}; axis error '
                f'{c["axis_error_deg"]["before"]:.2f} -> {c["axis_error_deg"]["after"]:.2f} deg'
            )
            for pname, row in c['parameters'].items():
                k, unit = _scale(row['unit'])
                print('  ' + _param_line(pname, row, k, unit))
        ko = cp['known_pose_offset']
        print(
            '  known-pose offset: '
            + ' '.join(f'{v:+.2f}' for v in ko['translation_mm'])
            + ' mm, '
            + ' '.join(f'{v:+.3f}' for v in ko['rotation_deg'])
            + f' deg; IMU roll/pitch bias {cp["imu_roll_pitch_bias_deg"][0]:+.2f} '
            f'{cp["imu_roll_pitch_bias_deg"][1]:+.2f} deg (the calibration run\'s)'
        )


def print_targets(name, t):
    print(f'\n== {name}: targets (team filter after calibration) ==')
    for k, v in t.items():
        print(
            f'  {k:28s} {v["measured"]:8.3f}  target {v["target"]:g}  '
            f'{"PASS" if v["met"] else "FAIL"}'
        )


# ------------------------------------------------------------------ main
def _seed_sets(args):
    tuning = tuple(int(s) for s in args.tuning_seeds.split(',') if s.strip())
    bad = [s for s in tuning if s not in TUNING_SEEDS]
    if bad:
        raise SystemExit(f'--tuning-seeds must be within {list(TUNING_SEEDS)}, got {bad}')
    sets = {'report': REPORT_SEEDS, 'tuning': tuning}
    if args.quick:
        sets = {k: v[:1] for k, v in sets.items()}
    return {k: v for k, v in sets.items() if args.seeds in (k, 'both')}


def _run_all(seeds, cfg, jobs):
    work = [(s, cfg, points_of(i, cfg['points'])) for i, s in enumerate(seeds)]
    if jobs <= 1:
        out = []
        for w in work:
            out.append(run_seed(*w))
            print(f'  seed {w[0]}: {out[-1][1]["seconds"]["total"]:.0f} s', flush=True)
        return out
    import multiprocessing

    with multiprocessing.get_context('fork').Pool(jobs) as p:
        out = p.starmap(run_seed, work)
    for s, r, _, _ in out:
        print(f'  seed {s}: {r["seconds"]["total"]:.0f} s', flush=True)
    return out


def main():
    ap = _common.parser(__doc__, seconds=SPIRAL_SECONDS, seconds_help='s of spiral evaluated')
    ap.add_argument('--seeds', choices=('both', 'report', 'tuning'), default='both')
    ap.add_argument('--tuning-seeds', default='0,1,2', help='tuning seeds run (of 0-9)')
    ap.add_argument(
        '--points',
        choices=('rotate', 'all'),
        default='rotate',
        help='fixed points per seed: one per height, rotating over the seeds (5 seeds = the 20 '
        'once), or all 20 for every seed',
    )
    ap.add_argument('--quick', action='store_true', help='1 seed per set, 20 s, a 24-pose sweep')
    ap.add_argument('--jobs', type=int, default=2, help='seeds run in parallel processes')
    ap.add_argument('--save-raw', default=None, help='also pickle the per-frame scores to FILE')
    args = ap.parse_args()
    if args.seconds <= 0 or args.jobs < 1:
        raise SystemExit('--seconds must be > 0 and --jobs >= 1')
    t0 = time.perf_counter()
    sweep_q = None
    if args.quick:
        args.seconds = min(args.seconds, 20.0)
        sweep_q = sweep_joints(
            xs=(-0.2, 0.2), ys=(-0.2, 0.2), zs=(0.30, 0.42), directions=((1, 0), (0, 1))
        )
    cfg = dict(
        team_options=acc.node_team_options(),
        seconds=args.seconds,
        points=args.points,
        capsule_seconds=60.0 if args.quick else None,
        sweep_q=sweep_q,
    )
    sets = _seed_sets(args)
    record = dict(
        benchmark='harsh_rig',
        quick=args.quick,
        spiral_seconds=args.seconds,
        fixed_points_mode=args.points,
        tilt_rpy_deg=list(acc.TILT_RPY_DEG),
        warmup_s=acc.WARMUP,
        team_options=cfg['team_options'],
        no_robust=NO_ROBUST,
        moments=MOMENTS,
        trackers=list(TRACKERS),
        tuning_seeds_all=list(TUNING_SEEDS),
        report_seeds=list(REPORT_SEEDS),
        paper=dict(
            spiral=PAPER['spiral'],
            table1_rms={str(h): v for h, v in PAPER['table1_rms'].items()},
            table1_signed={str(h): v for h, v in PAPER['table1_signed'].items()},
            table1_mean_yaw_deg=PAPER['table1_mean_yaw_deg'],
        ),
        targets_spec=TARGETS,
        machine=_common.machine('python', 'numpy', 'machine', 'processor', 'cpu_count'),
        sets={},
    )
    for name, seeds in sets.items():
        print(f'{name} seeds {list(seeds)}:', flush=True)
        runs = _run_all(seeds, cfg, args.jobs)
        if args.save_raw:
            import pickle

            with open(f'{args.save_raw}.{name}', 'wb') as f:
                pickle.dump(runs, f)
        pooled, crlb = pool(runs)
        per_seed = {s: r for s, r, _, _ in runs}
        tg = targets(pooled)
        record['sets'][name] = dict(
            seeds=list(seeds), pooled=pooled, crlb=crlb, targets=tg, per_seed=per_seed
        )
        print_calibration(name, per_seed)
        print_localization(name, pooled, crlb)
        print_heights(name, pooled, crlb)
        print_targets(name, tg)
    record['seconds'] = time.perf_counter() - t0
    record['machine'].update(_common.machine('load_average_1min'))
    _common.write_results(RESULTS, record, default=_json_default)
    print(f'\nwrote {RESULTS} ({record["seconds"]:.0f} s)')


def _json_default(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    raise TypeError(type(x))


if __name__ == '__main__':
    main()
