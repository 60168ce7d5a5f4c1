"""Closed loop on the sim, the whole graph as processes (bringup), the paper's experiments.

Each trial is one `bringup` run (sim, localization, controller, trajectory, recorder) with its
own noise seed, recorded and evaluated from the bag: tracking error (estimate against
/probe/target: lateral offset and magnet-axis angle, as the paper measures it), localization
error against /sim/ground_truth, the controller's solve time, and the largest force the
dipole model predicts on the probe. Table + bench/results/closed_loop.json.

    python bench/bench_closed_loop.py [--seeds tuning|report|both] [--report-seeds 100-102]
        [--tuning-seeds 0-2] [--scenarios line,esophagus,...] [--rate 1.0]

Seeds (issue 16 item 2; bench/_common.py): a trial's seed is the sim's noise seed; the rig is
always sim_node's rig_seed 2026 (config/calibration_sim.yaml is its calibration). line and
esophagus run once per seed of a set, the other scenarios on its first seed; a table per set.
Default: both sets, the tuning set's first 3 seeds (0-2; --tuning-seeds 0-9 for all). Before
the seed sets this bench ran seeds 100, 101, ... (--trials), the report set's: the controller's
gains and localization's team.accel_noise / actuator_wait (docs/tuning.md) were chosen on live
line runs of "3-5 seeds", by all signs this bench's: its report-set figures are not independent
of that tuning until it is redone on the tuning set.

--rate is the sim's rate_factor (sim seconds per wall second): every node runs on the sim's
/clock, so on a machine too small for the five processes at real time a lower rate measures
the control law rather than the scheduler (the HOLD column shows the state_stale holds).
"""

import argparse
import math
import tempfile
from pathlib import Path

import _common
import numpy as np

from matatee_core.bags import read as bag_read
from matatee_core.evaluation import run as eval_run
from matatee_core.sim import scenarios as sim_scenarios
from matatee_sim import bringup

PAPER = {k: v['paper'] for k, v in bringup.EVALUATION.items()}
TARGET = {'line': '<= 1.0 mm, 2.0 deg', 'esophagus': '<= 3 mm, 4 deg'}


pooled = _common.pooled_mean_std  # mean and std over trials pooled from per-trial (mean, std)


RECOVERED_MM = 5.0  # mm: a push is recovered when the probe is back within this of the line


def push_recovery(gt_t, gt_p, scenario, line_y=0.0):
    """Per disturbance of the scenario, from the ground truth (the paper timed its pushes on
    video): start (s), peak lateral offset from the line y = line_y (mm), recovery time (s
    from the start until the probe is first back within RECOVERED_MM of the line after the
    push ended; nan if never) and the mean offset from then to the next push (mm). The start
    is found as the sim finds it: the first sample past at_time, or with travel along
    travel_axis from the scenario's start position >= at_travel, after the previous push."""
    out = []
    t_free = gt_t[0]
    lateral = np.abs(gt_p[:, 1] - line_y) * 1e3
    start = np.asarray(scenario.probe.position, float)
    starts = []
    for d in scenario.disturbances:
        if d.at_time is not None:
            hit = (gt_t >= d.at_time) & (gt_t >= t_free)
        else:
            hit = ((gt_p - start) @ np.asarray(d.travel_axis, float) >= d.at_travel) & (
                gt_t >= t_free
            )
        i0 = int(np.argmax(hit)) if hit.any() else None
        starts.append(None if i0 is None else gt_t[i0])
        if i0 is not None:
            t_free = gt_t[i0] + d.duration
    for k, (d, t0) in enumerate(zip(scenario.disturbances, starts)):
        if t0 is None:
            out.append(
                {
                    'start_s': math.nan,
                    'peak_mm': math.nan,
                    'recovery_s': math.nan,
                    'after_mm': math.nan,
                }
            )
            continue
        t_next = next((t for t in starts[k + 1 :] if t is not None), gt_t[-1])
        span = (gt_t >= t0) & (gt_t <= t_next)
        back = np.flatnonzero(span & (gt_t >= t0 + d.duration) & (lateral < RECOVERED_MM))
        rec = float(gt_t[back[0]] - t0) if back.size else math.nan
        after = span & (gt_t >= t0 + rec) if back.size else np.zeros_like(span)
        out.append(
            {
                'start_s': float(t0),
                'peak_mm': float(lateral[span].max()),
                'recovery_s': rec,
                'after_mm': float(lateral[after].mean()) if after.any() else math.nan,
            }
        )
    return out


def line_offset_components(bag, scn, steady_after):
    """Mean |dy|, |dz| (mm) of the estimate from a horizontal line along x (the scenario's
    start y, z) over the steady window: the in-plane offset (the plates hold z) and the
    vertical one, whose root-sum-square the tracking column's 3-D distance combines."""
    st, tg = bag['/probe/state'], bag['/probe/target']
    p = np.asarray(st['pose.position'], float)
    keep = (st.stamp >= tg.stamp[0] + steady_after) & (st.stamp <= tg.stamp[-1])
    y0, z0 = scn.trajectory.start[1], scn.trajectory.start[2]
    if not keep.any():
        return (math.nan, math.nan)
    return (
        float(1e3 * np.abs(p[keep, 1] - y0).mean()),
        float(1e3 * np.abs(p[keep, 2] - z0).mean()),
    )


def trial(name, seed, root, rate=1.0):
    out = Path(root) / f'{name}_{seed}'
    run = bringup.Bringup(name, out_dir=out, seed=seed, rate_factor=rate, log=lambda *_: None)
    ok = run.run(timeout=300)
    spec = bringup.EVALUATION[name]
    try:
        ev = eval_run.evaluate(out, path=spec['path'], steady_after=spec['steady_after'])
    except (ValueError, OSError) as exc:
        print(f'{name} seed {seed}: not evaluated: {exc}', flush=True)
        return {
            'seed': seed,
            'completed': False,
            'error': str(exc),
            'solve_ms': (math.nan, math.nan),
            'max_force_N': math.nan,
            'hold_fraction': math.nan,
        }
    m = ev.metrics
    row = {'seed': seed, 'completed': ok, 'valid_fraction': m['valid_fraction']}
    if 'path' in m:
        ss = m['path']['steady_state']
        row['lateral_mm'] = (ss['lateral_offset_mm']['mean'], ss['lateral_offset_mm']['std'])
        row['axis_deg'] = (ss['axis_error_deg']['mean'], ss['axis_error_deg']['std'])
    if 'truth' in m:
        row['loc_mm'] = (
            m['truth']['position_error_mm']['mean'],
            m['truth']['position_error_mm']['std'],
        )
    bag = bag_read.read_bag(
        out, ['/actuator/command', '/sim/ground_truth', '/probe/state', '/probe/target']
    )
    scn = sim_scenarios.load_scenario(sim_scenarios.scenario_dir() / f'{name}.yaml')
    if scn.disturbances:
        gt = bag['/sim/ground_truth']
        row['pushes'] = push_recovery(gt.stamp, np.asarray(gt['pose.position'], float), scn)
    cmd = bag['/actuator/command']
    st = np.asarray(cmd['solve_time'], float)
    status = np.asarray(cmd['status'])
    f = np.asarray(cmd['predicted_wrench.force'], float)[:, :3]
    solving = status <= 2
    row['solve_ms'] = (
        (float(np.percentile(st[solving], 50) * 1e3), float(np.percentile(st[solving], 99) * 1e3))
        if solving.any()
        else (math.nan, math.nan)
    )
    if 'solve_cpu_time' in cmd.fields and solving.any():
        # the solve's own CPU time: the wall time less what the shared machine's scheduler took
        ct = np.asarray(cmd['solve_cpu_time'], float)[solving]
        row['solve_cpu_ms'] = (
            float(np.percentile(ct, 50) * 1e3),
            float(np.percentile(ct, 99) * 1e3),
        )
    if scn.trajectory.type == 'line' and 'path' in m:
        row['line_offset_mm'] = line_offset_components(bag, scn, spec['steady_after'])
    row['max_force_N'] = (
        float(np.linalg.norm(f[solving], axis=1).max()) if solving.any() else math.nan
    )
    row['hold_fraction'] = float(np.mean(status == 3))
    return row


SEEDED = ('line', 'esophagus')  # the scenarios run once per seed (the issue: 5 seeded trials)


def run_trials(scenarios, seeds, rate):
    """Every scenario's trials, by scenario name: line and esophagus one per seed, the others
    on the first seed only."""
    results = {}
    with tempfile.TemporaryDirectory() as root:
        for name in scenarios:
            sim_scenarios.load_scenario(sim_scenarios.scenario_dir() / f'{name}.yaml')
            rows = [
                trial(name, seed, root, rate) for seed in (seeds if name in SEEDED else seeds[:1])
            ]
            results[name] = rows
            print(f'{name}: {len(rows)} trial(s) done', flush=True)
    return results


def scenario_summary(name, rows, rate):
    """A scenario's trials pooled: tracking, localization, solve times, force, HOLD share."""
    cpu = [r['solve_cpu_ms'] for r in rows if 'solve_cpu_ms' in r]
    comps = [r['line_offset_mm'] for r in rows if 'line_offset_mm' in r]
    summary = dict(
        rate=rate,
        trials=rows,
        lateral_mm=pooled([r['lateral_mm'] for r in rows if 'lateral_mm' in r]),
        axis_deg=pooled([r['axis_deg'] for r in rows if 'axis_deg' in r]),
        localization_mm=pooled([r['loc_mm'] for r in rows if 'loc_mm' in r]),
        solve_ms_p50=float(np.nanmean([r['solve_ms'][0] for r in rows])),
        solve_ms_p99=float(np.nanmax([r['solve_ms'][1] for r in rows])),
        solve_cpu_ms_p50=float(np.nanmean([c[0] for c in cpu])) if cpu else math.nan,
        solve_cpu_ms_p99=float(np.nanmax([c[1] for c in cpu])) if cpu else math.nan,
        max_force_N=float(np.nanmax([r['max_force_N'] for r in rows])),
        hold_fraction=float(np.mean([r['hold_fraction'] for r in rows])),
        target=TARGET.get(name),
        paper=PAPER.get(name),
    )
    if comps:
        summary['line_offset_mm'] = dict(
            in_plane_y=float(np.mean([c[0] for c in comps])),
            vertical_z=float(np.mean([c[1] for c in comps])),
        )
    return summary


def print_summary_row(name, s):
    """One row of the markdown table of main()."""
    lat, ax, loc = s['lateral_mm'], s['axis_deg'], s['localization_mm']
    sp50, sp99 = s['solve_ms_p50'], s['solve_ms_p99']
    cp50, cp99 = s['solve_cpu_ms_p50'], s['solve_cpu_ms_p99']
    fmax, hold = s['max_force_N'], s['hold_fraction']
    n = len(s['trials'])
    print(
        f'| {name} | {n} | {lat[0]:.2f} +- {lat[1]:.2f} mm, {ax[0]:.2f} +- {ax[1]:.2f} '
        'deg '
        f'| {loc[0]:.2f} +- {loc[1]:.2f} mm | {sp50:.2f} / {sp99:.2f} ms ({cp50:.2f} / '
        f'{cp99:.2f}) '
        f'| {fmax:.2f} N | {100 * hold:.0f} % '
        f'| {TARGET.get(name, "-")} | {PAPER.get(name, "-")} |'
    )


def print_set(name, seeds, summary, results):
    """A seed set's markdown table, the line's offset components and the pushes."""
    print(f'\n== {name} seeds {list(seeds)}')
    print(
        '\n| scenario | trials | tracking (lateral, axis) | localization | solve p50/p99 (CPU) | '
        'max |f| '
        '| HOLD | target | paper |'
    )
    print('|---|---|---|---|---|---|---|---|---|')
    for scenario, s in summary.items():
        print_summary_row(scenario, s)
    for scenario, s in summary.items():
        if 'line_offset_mm' in s:
            c = s['line_offset_mm']
            print(
                f'{scenario}: estimate off the line in y (in-plane) {c["in_plane_y"]:.2f} mm, in z '
                '(between '
                f'the plates) {c["vertical_z"]:.2f} mm (mean |dy|, |dz|)'
            )
    for scenario, rows in results.items():
        for r in rows:
            for k, pu in enumerate(r.get('pushes', ())):
                print(
                    f'{scenario} seed {r["seed"]}: push {k + 1} at {pu["start_s"]:.1f} s: peak '
                    f'{pu["peak_mm"]:.1f} mm, '
                    f'back within {RECOVERED_MM:g} mm after {pu["recovery_s"]:.2f} s, then '
                    f'{pu["after_mm"]:.1f} mm mean offset until the next push / the end'
                )


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--scenarios', default='line,line_push,esophagus,rotation_roll,rotation_pitch')
    ap.add_argument('--rate', type=float, default=1.0, help='sim seconds per wall second')
    ap.add_argument(
        '--out', default=None, help='JSON path (default bench/results/closed_loop.json)'
    )
    _common.add_seed_options(ap, tuning=_common.TUNING_SEEDS[:3])
    args = ap.parse_args()
    sets = _common.seed_sets(args)
    by_set = {}
    for name, seeds in sets.items():
        results = run_trials(args.scenarios.split(','), seeds, args.rate)
        summary = {sc: scenario_summary(sc, rows, args.rate) for sc, rows in results.items()}
        by_set[name] = summary
        print_set(name, seeds, summary, results)
    print(f'\nrate {args.rate:g}x real time')
    path = Path(args.out) if args.out else _common.RESULTS_DIR / 'closed_loop.json'
    # The former keys (one per scenario) are the report set's when it ran.
    out = {**by_set[_common.headline_set(sets)], **_common.seed_record(sets), 'by_seed_set': by_set}
    _common.write_results(path, out, newline='', default=float)


if __name__ == '__main__':
    main()
