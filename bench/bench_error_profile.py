#!/usr/bin/env python3
"""Localization accuracy on the nominal vs the harsh simulated rig (issue 16 item 1).

The spiral of bench_localization_accuracy (config/scenarios/spiral.yaml, probe tilted roll 25,
pitch -15, yaw 30 deg, no actuator; first SPIRAL_SECONDS s) is recorded by the sim with
error_profile 'nominal' (the sim's own error sources) and 'harsh' (a real rig's on top:
matatee_core/sim/error_profile.py), and run offline through the project's localization
pipeline exactly as bench_localization_accuracy does (its recording, replay and scoring
helpers): the paper's LS baseline, the team filter configured as localization_node runs it
(config/localization_node.yaml team.*: Student-t robust weights) and the same without robust
weights (team.robust none, docs/tuning.md#robust-weighting), with the nominal rig description
(the estimator is never told the harsh truth). No calibration: the spiral has no actuator to
calibrate with, so the protection level's systematic terms are an uncalibrated rig's
(validity.UNCALIBRATED_SYSTEMATIC, docs/validity.md#protection-level). Beside the errors: the
protection level's coverage (the share of valid frames whose error exceeds the level published
with the state; target 1 %), the largest valid error, and the consistency of the published
covariance: NEES per dof of the position (3 dof) and of the yaw (1 dof) over the valid frames
(1 if consistent).

Seed discipline (issue 16 item 2): each run uses seed = rig_seed = s. Tuning seeds are 0-9
(TUNING_SEEDS: the only ones a filter or calibration change may be tuned on); this bench
reports on REPORT_SEEDS 100-104, never used for tuning (both defined in bench/_common.py).
--seeds tuning runs the tuning set, --seeds both the two (a table each), --tuning-seeds /
--report-seeds a subset.

Errors (bench_localization_accuracy._errors): position = Euclidean distance (mm), orientation =
minimum rotation angle (deg), over the TRACKING frames after the first 0.5 s; per seed, then
mean +- std over the frames of all seeds pooled.

Writes bench/results/error_profile.json. Usage:
    python bench/bench_error_profile.py [--seeds report|tuning|both] [--seconds 30]
"""

import time

import _common  # first: bench_setup pins BLAS to one thread before numpy loads

_common.bench_setup()

import bench_localization_accuracy as acc  # noqa: E402 - after bench_setup
import numpy as np  # noqa: E402

from matatee_core.localization.least_squares import CapsuleLeastSquares  # noqa: E402
from matatee_core.localization.validity import (  # noqa: E402
    UNCALIBRATED_SYSTEMATIC,
    HealthConfig,
)

RESULTS = _common.RESULTS_DIR / 'error_profile.json'
TUNING_SEEDS = _common.TUNING_SEEDS  # the seed sets' one definition is bench/_common.py
REPORT_SEEDS = _common.REPORT_SEEDS
PROFILES = ('nominal', 'harsh')
TRACKERS = ('ls', 'team', 'team no robust')
NO_ROBUST = {'robust': 'none'}  # on top of the node's team options
#: No calibration here: the protection level's terms of an uncalibrated rig.
HEALTH = HealthConfig(**UNCALIBRATED_SYSTEMATIC)
SPIRAL_SECONDS = 20.0  # s of the spiral per run (heights 50 -> ~70 mm): 10 runs in < 3 min


def _run(profile, seed, seconds, team_options):
    """Errors of each tracker on one recorded spiral: (pos mm, ori deg) arrays, the frames not
    tracking, and the valid frames' (errors, protection levels) in m."""
    rec = acc._sim_recording(
        'spiral',
        'spiral',
        True,
        max_time=seconds,
        seed=seed,
        rig_seed=seed,
        error_profile=profile,
    )
    solver = CapsuleLeastSquares(rec.sensors, rec.moment)
    options = {'ls': None, 'team': team_options, 'team no robust': {**team_options, **NO_ROBUST}}
    out = {}
    for name in TRACKERS:
        frames, _ = acc.replay(
            rec, name.split()[0], solver, filter_options=options[name], health=HEALTH
        )
        pos, ori, _, _, _, lost = acc._errors(frames, rec.segments)
        err, pl = acc.valid_errors_and_levels(frames, rec.segments)
        nees_pos, nees_yaw = acc.valid_nees(frames, rec.segments)
        out[name] = dict(pos=pos, ori=ori, lost=lost, err=err, pl=pl, nees=nees_pos, nyaw=nees_yaw)
    return out


def _summary(r):
    """The figures of one tracker's (pooled) arrays `r` (_run's)."""
    pos, nees, nyaw = r['pos'], r['nees'], r['nyaw']
    return dict(
        pos_mm=acc._stats(pos),
        ori_deg=acc._stats(r['ori']),
        pos_p95_mm=float(np.percentile(pos, 95)) if len(pos) else float('nan'),
        pos_max_mm=float(np.max(pos)) if len(pos) else float('nan'),
        frames_scored=int(len(pos)),
        not_tracking=int(r['lost']),
        protection=acc.protection_summary(r['err'], r['pl']),
        nees_per_dof=float(np.mean(nees) / 3.0) if len(nees) else float('nan'),
        yaw_nees=float(np.mean(nyaw)) if len(nyaw) else float('nan'),
    )


def run_set(seeds, seconds, team_options):
    """Every profile over `seeds`: per profile its summary (frames of all seeds pooled) and each
    seed's figures."""
    results = {}
    for profile in PROFILES:
        runs, per_seed = [], {}
        for seed in seeds:
            ts = time.perf_counter()
            run = _run(profile, seed, seconds, team_options)
            runs.append(run)
            per_seed[seed] = {name: _summary(r) for name, r in run.items()}
            line = '  '.join(
                f'{n} {r["pos_mm"][0]:.2f} mm {r["ori_deg"][0]:.2f} deg'
                for n, r in per_seed[seed].items()
            )
            print(
                f'  {profile:7s} seed {seed:3d}: {line}  [{time.perf_counter() - ts:.0f} s]',
                flush=True,
            )
        summary = {}
        for name in TRACKERS:
            pooled = {
                k: (
                    sum(r[name][k] for r in runs)
                    if k == 'lost'
                    else np.concatenate([r[name][k] for r in runs])
                )
                for k in runs[0][name]
            }
            summary[name] = _summary(pooled)
        results[profile] = dict(summary=summary, per_seed=per_seed)
    return results


def print_set(name, seeds, results):
    print(f'\n== {name} seeds {list(seeds)}: frames of every seed pooled')
    print(
        f'{"profile":8s} {"estimator":14s} {"position mm":>16s} {"orientation deg":>16s} '
        f'{"p95 mm":>7s} {"max mm":>7s} {"not trk":>7s} {"PL mm":>6s} {">PL %":>6s} '
        f'{"max valid mm":>12s} {"NEES/dof":>8s} {"yaw NEES":>8s}'
    )
    for profile in PROFILES:
        for tracker in TRACKERS:
            s = results[profile]['summary'][tracker]
            print(
                f'{profile:8s} {tracker:14s} {s["pos_mm"][0]:7.3f} +- {s["pos_mm"][1]:5.3f} '
                f'{s["ori_deg"][0]:7.3f} +- {s["ori_deg"][1]:5.3f} {s["pos_p95_mm"]:7.3f} '
                f'{s["pos_max_mm"]:7.2f} {s["not_tracking"]:7d} '
                f'{s["protection"]["median_level_mm"]:6.2f} {100 * s["protection"]["exceed"]:6.2f} '
                f'{s["protection"]["max_valid_error_mm"]:12.2f} {s["nees_per_dof"]:8.2f} '
                f'{s["yaw_nees"]:8.2f}'
            )


def main():
    ap = _common.parser(__doc__, seconds=SPIRAL_SECONDS, seconds_help='s of spiral per run')
    _common.add_seed_options(ap, default='report')
    args = ap.parse_args()
    sets = _common.seed_sets(args)
    team_options = acc.node_team_options()
    t0 = time.perf_counter()
    by_set = {}
    for name, seeds in sets.items():
        print(
            f'spiral, first {args.seconds:g} s, tilted probe; {name} seeds {list(seeds)} '
            f'(tuning seeds: {list(TUNING_SEEDS)}, report seeds: {list(REPORT_SEEDS)})',
            flush=True,
        )
        by_set[name] = run_set(seeds, args.seconds, team_options)
    for name, results in by_set.items():
        print_set(name, sets[name], results)
    record = {
        'benchmark': 'error_profile',
        'scenario': f'spiral, tilted probe rpy {list(acc.TILT_RPY_DEG)} deg',
        'seconds_of_spiral': args.seconds,
        **_common.seed_record(sets),
        'warmup_s': acc.WARMUP,
        'team_options': team_options,
        'health': {k: getattr(HEALTH, k) for k in UNCALIBRATED_SYSTEMATIC},
        'profiles': by_set[_common.headline_set(sets)],  # the report set's when it ran
        'by_seed_set': by_set,
        'seconds': time.perf_counter() - t0,
    }
    _common.write_results(RESULTS, record)
    print(f'\nwrote {RESULTS} ({record["seconds"]:.0f} s)')


if __name__ == '__main__':
    main()
