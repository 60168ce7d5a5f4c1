"""Offline closed loop of the `line` (paper Sec. V-C, Fig. 9), `esophagus` (Sec. V-D) or
`rotation_roll` / `rotation_pitch` (the +15 / -15 deg turns of Sec. V-D) scenario, no ROS:
sim_world.SimWorld (config/rig.yaml, config/scenarios/<scenario>.yaml) + the controller node's
whole cycle (matatee_core.control.loop.ControlLoop, parameters from
config/controller_node.yaml), the estimate = ground truth + an error at 100 Hz, the actuator
commanded with SimWorld.command_actuator and measured with actuator_pose.

Two estimate-error models, each a row of the table:
  - white: independent Gaussian errors each sample (--noise m on the position, --noise / 50 mm
    rad on each magnet-axis component), the idealized estimator;
  - correlated: a first-order Gauss-Markov error of std --live-noise m and --live-angle rad with
    correlation time --live-tau s, the figures measured on the live loop's /probe/state against
    /sim/ground_truth (bringup line, team filter: 0.66-0.81 mm and 0.010-0.013 rad per axis,
    sample-to-sample steps 0.13 mm and 0.0025 rad, i.e. tau ~0.5 s). This row predicted the
    closed loop through DDS (bench_closed_loop.py) in session 3; the gap between the rows is
    what slowly wandering estimates cost this loop. Neither has the filter's lag or the
    transport's latency (the live line rocks between its plates on that latency).

Metrics as bench_closed_loop.py evaluates the bags (and the paper its runs): the ESTIMATE's
distance to the target path (the line's after 9 s of travel, the esophagus' over the whole run,
a rotation's from the point it holds) and its magnet-axis angle to m_d (a rotation: also the
final one); beside them the same for the ground truth (what the estimate error adds).

Seeds (issue 16 item 2; bench/_common.py TUNING_SEEDS 0-9, REPORT_SEEDS 100-104): a run's seed
is that of its estimate error, the only random stream here (the world's physics is
deterministic, its sensors are not read). The gains of docs/tuning.md were chosen offline on
seeds 0-2 (the former --seeds 3), tuning seeds. Per set: the runs' steady samples pooled (mean
+- std) and each seed's line.

Prints a table per seed set with the paper's figures and our targets; writes
bench/results/closed_loop_offline[_<scenario>].json ("models": the report set's, the tuning
set's if only it ran; "by_seed_set": both). Options: --scenario, --duration s, --noise m,
--seeds tuning|report|both, --tuning-seeds / --report-seeds (subsets, e.g. 0-2), --set
name=value (override a controller_node.yaml parameter, repeatable), --models.
"""

from __future__ import annotations

import math
import time

import _common
import numpy as np
import yaml

ROOT = _common.ROOT
_common.add_import_paths('src/matatee_core', 'matatee_control')

from matatee_core import config as core_config  # noqa: E402
from matatee_core.control.loop import ControlLoop, loop_config  # noqa: E402
from matatee_core.control.trajectory import (  # noqa: E402 - after the sys.path edit above
    CentrelinePath,
    LinePath,
    RotationPath,
    crop_centreline,
    load_centreline_csv,
)
from matatee_core.evaluation.metrics import lateral_offset  # noqa: E402
from matatee_core.sim import scenarios as sim_scenarios  # noqa: E402 - after the sys.path edit above
from matatee_core.sim import world as sim_world  # noqa: E402 - after the sys.path edit above

_NONE = {'lateral_mm': (math.nan, math.nan), 'angle_deg': (math.nan, math.nan)}
PAPER = {
    'line': {'lateral_mm': (1.97, 2.97), 'angle_deg': (3.63, 1.75)},
    'esophagus': {'lateral_mm': (5.40, 3.21), 'angle_deg': (7.84, 4.73)},
    'rotation_roll': _NONE,
    'rotation_pitch': _NONE,
}  # qualitative in the paper
_FREE = {'lateral_mm': math.nan, 'angle_deg': math.nan}
TARGET = {
    'line': {'lateral_mm': 1.0, 'angle_deg': 2.0},
    'esophagus': {'lateral_mm': 3.0, 'angle_deg': 4.0},
    'rotation_roll': _FREE,
    'rotation_pitch': _FREE,
}
# s of travel before the error counts (the paper's 9 s on the line)
STEADY_AFTER = {'line': 9.0, 'esophagus': 0.0, 'rotation_roll': 0.0, 'rotation_pitch': 0.0}


def load_params(overrides):
    p = yaml.safe_load((ROOT / 'config' / 'controller_node.yaml').read_text())
    p = p['controller_node']['ros__parameters']
    for kv in overrides:
        k, v = kv.split('=', 1)
        if k not in p:
            raise ValueError(f'--set: unknown parameter {k!r}')
        value = yaml.safe_load(v)
        # a gain may be given per axis ([x, y, z], {W}) where the file has one number
        p[k] = value if isinstance(p[k], list) or isinstance(value, list) else type(p[k])(value)
    return p


def make_loop(p, rig):
    """The node's loop from its config file's values (control_loop.loop_config)."""
    return ControlLoop(loop_config(p, rig, rig.capsule.moment, rig.actuator.moment))


class EstimateError:
    """Position (m) and magnet-axis (rad per component) error of the estimate: white when
    tau = 0, else first-order Gauss-Markov with correlation time tau (s), stationary std."""

    def __init__(self, rng, pos_std, axis_std, tau, dt):
        self.rng, self.pos_std, self.axis_std = rng, pos_std, axis_std
        self.a = math.exp(-dt / tau) if tau > 0 else 0.0
        self.b = math.sqrt(1.0 - self.a**2)
        self.e_p = rng.normal(0.0, pos_std, 3) if tau > 0 else np.zeros(3)
        self.e_m = rng.normal(0.0, axis_std, 3) if tau > 0 else np.zeros(3)

    def __call__(self):
        self.e_p = self.a * self.e_p + self.b * self.rng.normal(0.0, self.pos_std, 3)
        self.e_m = self.a * self.e_m + self.b * self.rng.normal(0.0, self.axis_std, 3)
        return self.e_p, self.e_m


def target_path(scn, start_delay, world):
    """(path object, (M, 3) polyline of it) of a line, esophagus or rotation scenario, as
    bringup gives them to trajectory_node (a rotation from the probe's pose in `world`)."""
    tr = scn.trajectory
    if tr.type == 'rotation':
        p_c, R_c = world.ground_truth()
        angle = math.radians(tr.angle_deg)
        return RotationPath(
            p_c,
            R_c[:, 2],
            R_c[:, 0],
            tr.axis,
            angle,
            abs(angle) / tr.duration,
            t0=tr.start_time or 0.0,
        ), p_c[None, :].copy()
    if tr.type == 'line':
        return LinePath(tr.start, tr.end, tr.speed, tr.moment, t0=start_delay), np.array(
            [tr.start, tr.end], dtype=float
        )
    if tr.type == 'esophagus':
        pts = crop_centreline(load_centreline_csv(tr.centreline), tr.s_start, tr.s_end)
        return CentrelinePath(pts, (tr.s_end - tr.s_start) / tr.duration, t0=start_delay), pts
    raise ValueError(f'scenario {scn.name!r}: trajectory {tr.type!r} has no offline bench')


def _angle_deg(axis, m_d):
    """Angle (deg) between two unit vectors, the cosine clipped to [-1, 1]."""
    return math.degrees(math.acos(min(1.0, max(-1.0, float(axis @ m_d)))))


def simulate(world, loop, path, error, duration, rate, control_start, verbose):
    """The controller's cycle on `world` at `rate` until `duration`: per cycle a log row (t,
    p_c, p_d, truth angle, p_a, |v|, command status or -1, estimate, estimate angle) as an
    array, and the count of commands the world refused."""
    log = []
    refused = 0
    dt = 1.0 / rate
    while world.t < duration - 1e-9:
        t = world.t
        p_a, R_a = world.actuator_pose()
        loop.on_actuator_pose(t, p_a, R_a[:, 2])
        tgt = path.target(t)
        loop.on_target(t, tgt.p_d, tgt.m_d)
        p_c, R_c = world.ground_truth()
        e_p, e_m = error()
        m_c = R_c[:, 2] + e_m
        cmd = (
            loop.on_state(t, t, p_c + e_p, m_c / np.linalg.norm(m_c), 'TRACKING')
            if t >= control_start
            else None
        )
        if cmd is not None and not cmd.holding:
            try:
                world.command_actuator(cmd.p_a, cmd.m_a)
            except ValueError:
                refused += 1
        v, _ = world.probe_velocity()
        ang = _angle_deg(R_c[:, 2], tgt.m_d)
        ang_est = _angle_deg(m_c / np.linalg.norm(m_c), tgt.m_d)
        log.append(
            (
                t,
                *p_c,
                *tgt.p_d,
                ang,
                *p_a,
                np.linalg.norm(v),
                -1 if cmd is None else int(cmd.status),
                *(p_c + e_p),
                ang_est,
            )
        )
        if verbose and int(round(t * rate)) % 50 == 0:
            print(
                f't={t:5.2f} p=({p_c[0]:+.4f},{p_c[1]:+.4f},{p_c[2]:.4f}) '
                f'target=({tgt.p_d[0]:+.4f},{tgt.p_d[1]:+.4f}) ang={ang:5.1f} '
                f'pa=({p_a[0]:+.3f},{p_a[1]:+.3f},{p_a[2]:.3f}) |v|={np.linalg.norm(v):.3f} '
                f'{"-" if cmd is None else cmd.status.name}'
            )
        world.advance(t + dt)
    return np.array(log), refused


def run_metrics(a, refused, seed, polyline, start_delay, scenario):
    """One run's figures from simulate()'s log: tracking error over the steady part, extremes."""
    t = a[:, 0]
    lateral = lateral_offset(a[:, 13:16], polyline)  # the estimate's, as the paper and the bags
    lateral_truth = lateral_offset(a[:, 1:4], polyline)
    along = (
        a[:, 1] - a[:, 4] if scenario == 'line' else np.linalg.norm(a[:, 1:4] - a[:, 4:7], axis=1)
    )
    ss = t >= start_delay + STEADY_AFTER[scenario]
    if not np.any(ss):  # a short run: its last quarter
        ss = t >= 0.75 * t[-1]
    res = {
        'seed': seed,
        'lateral_mm_mean': float(1e3 * lateral[ss].mean()),
        'lateral_mm_std': float(1e3 * lateral[ss].std()),
        'lateral_mm_max': float(1e3 * lateral[ss].max()),
        'along_mm_mean': float(1e3 * np.abs(along[ss]).mean()),
        'angle_deg_mean': float(a[ss, 16].mean()),
        'angle_deg_std': float(a[ss, 16].std()),
        'truth_lateral_mm_mean': float(1e3 * lateral_truth[ss].mean()),
        'final_angle_deg': float(a[-1, 16]),
        'truth_angle_deg_mean': float(a[ss, 7].mean()),
        'probe_speed_max': float(a[:, 11].max()),
        'actuator_z_min': float(a[:, 10].min()),
        'commands_refused': refused,
        'status_counts': {int(k): int(v) for k, v in zip(*np.unique(a[:, 12], return_counts=True))},
        'final_position': a[-1, 1:4].tolist(),
    }
    return res


def run(
    p,
    seed,
    duration,
    noise,
    start_delay=1.0,
    rate=100.0,
    verbose=False,
    axis_noise=None,
    tau=0.0,
    scenario='line',
    control_start=0.0,
):
    """One seeded run; the controller gets its first state at control_start (s): before it the
    actuator stays where the scenario puts it, as in bringup while localization initializes."""
    rig = core_config.load_rig(str(ROOT / 'config' / 'rig.yaml'))
    scn = sim_scenarios.load_scenario(str(ROOT / 'config' / 'scenarios' / f'{scenario}.yaml'))
    cfg = sim_world.sim_config_from_rig(rig, use_rig_arm_base=True)
    world = sim_scenarios.build_world(scn, config=cfg)
    path, polyline = target_path(scn, start_delay, world)
    loop = make_loop(p, rig)
    rng = np.random.default_rng(seed)
    error = EstimateError(
        rng, noise, noise / 0.05 if axis_noise is None else axis_noise, tau, 1.0 / rate
    )
    a, refused = simulate(world, loop, path, error, duration, rate, control_start, verbose)
    return run_metrics(a, refused, seed, polyline, start_delay, scenario)


def summarize_model(m, kw, runs, target, paper):
    """Print one estimate-error model's row and its seeds' lines; its summary for the JSON: the
    steady samples of every seed pooled (equal counts: the runs are equally long), and the std of
    the seeds' means."""
    lat = np.array([r['lateral_mm_mean'] for r in runs])
    ang = np.array([r['angle_deg_mean'] for r in runs])
    _, lat_sd = _common.pooled_mean_std([(r['lateral_mm_mean'], r['lateral_mm_std']) for r in runs])
    _, ang_sd = _common.pooled_mean_std([(r['angle_deg_mean'], r['angle_deg_std']) for r in runs])
    label = f'{m}: {kw["noise"] * 1e3:g} mm, {math.degrees(kw["axis_noise"]):.2f} deg' + (
        f', tau {kw["tau"]:g} s' if kw['tau'] > 0 else ''
    )
    print(
        f'{label:44s} {lat.mean():7.2f} +- {lat_sd:5.2f} {ang.mean():6.2f} +- {ang_sd:4.2f} '
        f'{target["lateral_mm"]:5.1f} mm {target["angle_deg"]:3.1f} deg '
        f'{paper["lateral_mm"][0]:5.2f} +- {paper["lateral_mm"][1]:.2f} mm, '
        f'{paper["angle_deg"][0]:.2f} deg '
        f'{np.mean([r["truth_lateral_mm_mean"] for r in runs]):9.2f} mm '
        f'{np.mean([r["truth_angle_deg_mean"] for r in runs]):5.2f} deg'
    )
    for r in runs:
        print(
            f'  seed {r["seed"]}: lateral {r["lateral_mm_mean"]:.2f} mm (max '
            f'{r["lateral_mm_max"]:.2f}), '
            f'along {r["along_mm_mean"]:.1f} mm, angle {r["angle_deg_mean"]:.2f} deg '
            f'(final {r["final_angle_deg"]:.2f}), '
            f'max probe speed {r["probe_speed_max"]:.2f} m/s, actuator z min '
            f'{r["actuator_z_min"]:.3f} m, '
            f'refused {r["commands_refused"]}, statuses {r["status_counts"]}'
        )
    return {
        'error_model': kw,
        'runs': runs,
        'lateral_mm_mean': float(lat.mean()),
        'lateral_mm_std': lat_sd,
        'angle_deg_mean': float(ang.mean()),
        'angle_deg_std': ang_sd,
        'lateral_mm_seed_std': float(lat.std()),
        'angle_deg_seed_std': float(ang.std()),
        'truth_lateral_mm_mean': float(np.mean([r['truth_lateral_mm_mean'] for r in runs])),
        'truth_angle_deg_mean': float(np.mean([r['truth_angle_deg_mean'] for r in runs])),
    }


def argument_parser():
    ap = _common.parser(__doc__)
    ap.add_argument('--scenario', default='line', choices=sorted(PAPER))
    ap.add_argument('--duration', type=float, default=None, help="s (default: the scenario's)")
    ap.add_argument('--noise', type=float, default=3e-4, help='m, std of the white position error')
    ap.add_argument(
        '--live-noise', type=float, default=7e-4, help='m, std of the correlated position error'
    )
    ap.add_argument(
        '--live-angle', type=float, default=0.011, help='rad, std of the correlated axis error'
    )
    ap.add_argument(
        '--live-tau', type=float, default=0.5, help='s, correlation time of the correlated error'
    )
    ap.add_argument('--models', default='white,correlated', help='estimate-error models to run')
    _common.add_seed_options(ap)
    ap.add_argument('--set', action='append', default=[], metavar='NAME=VALUE')
    ap.add_argument(
        '--control-start',
        type=float,
        default=0.0,
        help='s of sim time before the controller starts (bringup: ~1 s of initialization)',
    )
    ap.add_argument('--verbose', action='store_true')
    ap.add_argument('--no-json', action='store_true')
    return ap


def main(argv=None):
    ap = argument_parser()
    a = ap.parse_args(argv)
    p = load_params(a.set)
    scn = sim_scenarios.load_scenario(str(ROOT / 'config' / 'scenarios' / f'{a.scenario}.yaml'))
    duration = a.duration or scn.duration
    paper, target = PAPER[a.scenario], TARGET[a.scenario]
    models = {
        'white': dict(noise=a.noise, axis_noise=a.noise / 0.05, tau=0.0),
        'correlated': dict(noise=a.live_noise, axis_noise=a.live_angle, tau=a.live_tau),
    }
    chosen = [m.strip() for m in a.models.split(',') if m.strip()]
    for m in chosen:
        if m not in models:
            ap.error(f'--models: unknown model {m!r} (known: {", ".join(models)})')
    sets = _common.seed_sets(a)
    by_set = {}
    for name, seeds in sets.items():
        t0 = time.time()
        results = {}
        for m in chosen:
            kw = models[m]
            results[m] = [
                run(
                    p,
                    s,
                    duration,
                    kw['noise'],
                    verbose=a.verbose,
                    axis_noise=kw['axis_noise'],
                    tau=kw['tau'],
                    scenario=a.scenario,
                    control_start=a.control_start,
                )
                for s in seeds
            ]
        print(
            f'\n== {name} seeds {list(seeds)}: offline closed loop, {a.scenario} scenario, '
            f'{duration:g} s, overrides {a.set or "none"}, {time.time() - t0:.0f} s wall'
        )
        print(
            f'{"estimate error model":44s} {"lateral, mm":>16s} {"axis, deg":>14s} '
            f'{"target":>12s} {"paper":>26s} {"truth: lateral, axis":>22s}'
        )
        by_set[name] = {m: summarize_model(m, models[m], results[m], target, paper) for m in chosen}
    if not a.no_json:
        out = {
            'scenario': a.scenario,
            'duration': duration,
            **_common.seed_record(sets),
            'overrides': a.set,
            'paper': paper,
            'target': target,
            'models': by_set[_common.headline_set(sets)],  # the report set's when it ran
            'by_seed_set': by_set,
        }
        name = 'closed_loop_offline' + ('' if a.scenario == 'line' else f'_{a.scenario}') + '.json'
        _common.write_results(_common.RESULTS_DIR / name, out, newline='')


if __name__ == '__main__':
    main()
