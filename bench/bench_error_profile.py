#!/usr/bin/env python3
"""Localization accuracy on the nominal vs the harsh simulated rig (issue 16 item 1).

The spiral of bench_localization_accuracy (config/scenarios/spiral.yaml, probe tilted roll 25,
pitch -15, yaw 30 deg, no actuator; first SPIRAL_SECONDS s) is recorded by the sim with
error_profile 'nominal' (the sim's own error sources) and 'harsh' (a real rig's on top:
matatee_core/sim/error_profile.py), and run offline through the project's localization
pipeline exactly as bench_localization_accuracy does (its recording, replay and scoring
helpers): the paper's LS baseline, the team filter configured as localization_node runs it
(config/localization_node.yaml team.*) and the same with robust weights (team.robust
student_t, docs/tuning.md#robust-weighting), with the nominal rig description (the estimator
is never told the harsh truth). No calibration: the spiral has no actuator to calibrate with.
Beside the errors: the protection level's coverage (the share of valid frames whose error
exceeds the level published with the state; target 1 %) and the largest valid error.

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

RESULTS = _common.RESULTS_DIR / 'error_profile.json'
TUNING_SEEDS = _common.TUNING_SEEDS  # the seed sets' one definition is bench/_common.py
REPORT_SEEDS = _common.REPORT_SEEDS
PROFILES = ('nominal', 'harsh')
TRACKERS = ('ls', 'team', 'team robust')
ROBUST = {'robust': 'student_t'}  # on top of the node's team options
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
    out = {}
    for name in TRACKERS:
        options = {'ls': None, 'team': team_options, 'team robust': {**team_options, **ROBUST}}
        frames, _ = acc.replay(rec, name.split()[0], solver, filter_options=options[name])
        pos, ori, _, _, _, lost = acc._errors(frames, rec.segments)
        out[name] = (pos, ori, lost, acc.valid_errors_and_levels(frames, rec.segments))
    return out


def run_set(seeds, seconds, team_options):
    """Every profile over `seeds`: per profile its summary (frames of all seeds pooled) and each
    seed's figures."""
    results = {}
    for profile in PROFILES:
        pooled = {n: ([], [], 0, [], []) for n in TRACKERS}
        per_seed = {}
        for seed in seeds:
            ts = time.perf_counter()
            run = _run(profile, seed, seconds, team_options)
            per_seed[seed] = {}
            for name, (pos, ori, lost, (err, pl)) in run.items():
                p, o, n_lost, e, levels = pooled[name]
                pooled[name] = (p + [pos], o + [ori], n_lost + lost, e + [err], levels + [pl])
                per_seed[seed][name] = dict(
                    pos_mm=acc._stats(pos),
                    ori_deg=acc._stats(ori),
                    not_tracking=lost,
                    protection=acc.protection_summary(err, pl),
                )
            line = '  '.join(
                f'{n} {r["pos_mm"][0]:.2f} mm {r["ori_deg"][0]:.2f} deg'
                for n, r in per_seed[seed].items()
            )
            print(
                f'  {profile:7s} seed {seed:3d}: {line}  [{time.perf_counter() - ts:.0f} s]',
                flush=True,
            )
        summary = {}
        for name, (p, o, lost, e, levels) in pooled.items():
            pos, ori = np.concatenate(p), np.concatenate(o)
            protection = acc.protection_summary(np.concatenate(e), np.concatenate(levels))
            summary[name] = dict(
                pos_mm=acc._stats(pos),
                ori_deg=acc._stats(ori),
                pos_p95_mm=float(np.percentile(pos, 95)) if len(pos) else float('nan'),
                pos_max_mm=float(np.max(pos)) if len(pos) else float('nan'),
                frames_scored=int(len(pos)),
                not_tracking=int(lost),
                protection=protection,
            )
        results[profile] = dict(summary=summary, per_seed=per_seed)
    return results


def print_set(name, seeds, results):
    print(f'\n== {name} seeds {list(seeds)}: frames of every seed pooled')
    print(
        f'{"profile":8s} {"estimator":11s} {"position mm":>16s} {"orientation deg":>16s} '
        f'{"p95 mm":>7s} {"max mm":>7s} {"not trk":>7s} {"PL mm":>6s} {">PL %":>6s} '
        f'{"max valid mm":>12s}'
    )
    for profile in PROFILES:
        for tracker in TRACKERS:
            s = results[profile]['summary'][tracker]
            print(
                f'{profile:8s} {tracker:11s} {s["pos_mm"][0]:7.3f} +- {s["pos_mm"][1]:5.3f} '
                f'{s["ori_deg"][0]:7.3f} +- {s["ori_deg"][1]:5.3f} {s["pos_p95_mm"]:7.3f} '
                f'{s["pos_max_mm"]:7.2f} {s["not_tracking"]:7d} '
                f'{s["protection"]["median_level_mm"]:6.2f} {100 * s["protection"]["exceed"]:6.2f} '
                f'{s["protection"]["max_valid_error_mm"]:12.2f}'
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
        'profiles': by_set[_common.headline_set(sets)],  # the report set's when it ran
        'by_seed_set': by_set,
        'seconds': time.perf_counter() - t0,
    }
    _common.write_results(RESULTS, record)
    print(f'\nwrote {RESULTS} ({record["seconds"]:.0f} s)')


if __name__ == '__main__':
    main()
