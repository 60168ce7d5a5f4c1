"""Bring up the whole graph for one scenario, run it to its end, record it, evaluate it.

Each node is a separate process started from its installed executable, as `ros2 run` would,
with its config/<node>.yaml parameters, on a domain id of its own and loopback-only DDS
(launch is not available from PyPI, so this is the launch file). The recorder starts first,
the sim last (the others wait for its /clock); the sim's first step waits until the recorder is
matched on each of its streams (sim_node start_after_subscriber), and bringup until the graph
shows the recorder subscribed to every topic of every node (or fails the run loudly after
RECORDER_TIMEOUT), so the bag has each topic from its first message. The sim ends the run: it
exits when the scenario's duration has passed. Ctrl-C (SIGINT) or SIGTERM stops every node
in reverse order, the recorder last so the bag is closed with everything in it, and nothing
is left running.

    bringup esophagus                  # the paper's esophagus experiment, recorded + evaluated
    bringup line --filter paper        # same graph, the paper's EKF in the loop
    bringup spiral --no-evaluate
"""

from __future__ import annotations

import argparse
import datetime
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

from matatee_common.processes import NodeProcess, claim_domain_id, unsubscribed_topics
from matatee_core import config as core_config
from matatee_core.localization import tracker as loc_tracker
from matatee_core.sim import scenarios as sim_scenarios


def _repo_bags_dir(config_dir: Path) -> Path:
    return config_dir.parent / 'bags'


def trajectory_params(scn) -> dict | None:
    """trajectory_node parameters for a scenario's target path; None when it has none."""
    tr = scn.trajectory
    if tr.type == 'none':
        return None
    params = {'wait_for_tracking': True, 'exit_on_end': False}
    if tr.type == 'line':
        params.update(
            path='line',
            line_start=list(tr.start),
            line_end=list(tr.end),
            speed=float(tr.speed),
            magnet_axis=list(tr.moment),
        )
    elif tr.type == 'esophagus':
        speed = float((tr.s_end - tr.s_start) / tr.duration)  # the stretch in its duration
        params.update(
            path='centreline',
            centreline_file=str(tr.centreline),
            centreline_s_start=float(tr.s_start),
            centreline_s_end=float(tr.s_end),
            speed=speed,
        )
    elif tr.type == 'rotation':
        angle = math.radians(tr.angle_deg)
        params.update(
            path='rotation',
            rotation_axis=tr.axis,
            rotation_angle=angle,
            rotation_rate=abs(angle) / tr.duration,
            start_delay=float(tr.start_time or 0.0),
        )
    return params


#: The calibration of the simulated rig (config/), given to every node of a run.
SIM_CALIBRATION = 'calibration_sim.yaml'
#: s (wall) the recorder may take to subscribe to every topic before the run fails.
RECORDER_TIMEOUT = 60.0
#: Topics the recorder never records (config/recorder_node.yaml exclude): not waited for.
RECORDER_EXCLUDE = ('/rosout', '/parameter_events')


class StartError(RuntimeError):
    """The graph could not be brought up (the message says which node and why)."""


class Bringup:
    """The processes of one run; `run()` blocks until the scenario ends or a signal stops it."""

    def __init__(
        self,
        scenario: str,
        *,
        filter_name='team',
        domain_id=None,
        out_dir=None,
        record=True,
        rate_factor=1.0,
        seed=-1,
        log=print,
        truth_calibration='',
    ):
        self.config_dir = core_config.default_config_dir()
        path = sim_scenarios.scenario_path(scenario)
        self.scenario = sim_scenarios.load_scenario(path)
        self.scenario_path = path
        self.filter = filter_name
        self.domain_id = domain_id if domain_id is not None else claim_domain_id()
        stamp = datetime.datetime.now().strftime('%Y%m%d-%H%M%S')
        self.bag_dir = (
            Path(out_dir)
            if out_dir
            else _repo_bags_dir(self.config_dir) / f'{stamp}_{self.scenario.name}'
        )
        self.log_dir = self.bag_dir.with_name(self.bag_dir.name + '_logs')
        self.record = record
        self.rate_factor = float(rate_factor)
        self.seed = int(seed)
        self.truth_calibration = str(truth_calibration or '')
        self.log = log
        self.nodes: list[NodeProcess] = []
        self._stopping = False

    def _start(self, package, name, params=None):
        # Every node runs on the sim's /clock: a sim slower than real time (a loaded machine)
        # then slows the whole graph down instead of making its data look stale.
        params = dict(params or {})
        if name != 'sim_node':
            params.setdefault('use_sim_time', True)
        params_file = self.config_dir / f'{name}.yaml'
        node = NodeProcess(
            package,
            name,
            self.domain_id,
            params_file=params_file if params_file.is_file() else None,
            params=params,
            log_dir=self.log_dir,
        )
        self.nodes.append(node)
        self.log(f'  started {package}/{name} (pid {node.proc.pid}, log {node.log_path})')
        return node

    def start(self):
        scn = self.scenario
        self.log(
            f'bringup: scenario {scn.name!r} ({scn.description}); domain {self.domain_id}, '
            'loopback DDS'
        )
        if self.record:
            self.recorder = self._start(
                'matatee_drivers',
                'recorder_node',
                {'bag_path': str(self.bag_dir), 'scenario': scn.name},
            )
        # One calibration for every node, as on a real rig; the sim rig's sensors carry fixed
        # errors (sim_node rig_seed) and this file is their calibration. The sim's physical truth
        # is nominal unless truth_calibration names a miscalibrated rig.
        cal = {'calibration_file': SIM_CALIBRATION}
        if scn.probe.contact != 'absent':
            self._start('matatee_localization', 'localization_node', {'filter': self.filter, **cal})
        if scn.actuator.drive == 'controller':
            self._start('matatee_control', 'controller_node', cal)
        traj = trajectory_params(scn)
        if traj is not None and scn.actuator.drive == 'controller':
            self._start('matatee_control', 'trajectory_node', traj)
        # The sim last: the others wait for its /clock. Its first step waits for the recorder's
        # match on its streams, so its first sample is the bag's.
        start = {'start_after_subscriber': 'recorder_node'} if self.record else {}
        self.sim = self._start(
            'matatee_sim',
            'sim_node',
            {
                'scenario': str(self.scenario_path),
                'exit_on_end': True,
                'publish_clock': True,
                'rate_factor': self.rate_factor,
                'seed': self.seed,
                'truth_calibration_file': self.truth_calibration,
                **cal,
                **start,
            },
        )
        if self.record:
            self._wait_for_recorder()

    def _wait_for_recorder(self):
        """Until the graph shows the recorder subscribed to every topic the other nodes publish
        (it subscribes once it sees a publisher: then it has every message sent after the
        publisher saw it too); StartError naming what is missing otherwise."""
        t0 = time.monotonic()
        names = [n.name for n in self.nodes if n is not self.recorder]
        missing = unsubscribed_topics(
            self.domain_id,
            'recorder_node',
            names,
            RECORDER_TIMEOUT,
            alive=lambda: all(n.alive() for n in self.nodes),
            exclude=RECORDER_EXCLUDE,
        )
        dead = [f'{n.name} (exit {n.proc.returncode})' for n in self.nodes if not n.alive()]
        if missing or dead:
            raise StartError(
                f'the recorder is not subscribed to {missing}'
                + (f'; exited: {dead}' if dead else f' after {RECORDER_TIMEOUT:g} s')
                + f'; last lines of {self.recorder.log_path}:\n'
                + _tail(self.recorder.log_path)
            )
        self.log(
            f'  recorder_node subscribed to every topic of {names} in {time.monotonic() - t0:.1f} s'
        )

    def wait(self, timeout=None) -> bool:
        """Until the sim exits (scenario over) or any node dies; True when the run completed."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._stopping:
            if self.sim.proc.poll() is not None:
                return self.sim.proc.returncode == 0
            for node in self.nodes:
                if node.proc.poll() is not None and node is not self.sim:
                    self.log(
                        f'bringup: {node.name} exited with {node.proc.returncode}; '
                        f'last lines of {node.log_path}:\n' + _tail(node.log_path)
                    )
                    return False
            if deadline is not None and time.monotonic() > deadline:
                self.log('bringup: timed out')
                return False
            time.sleep(0.1)
        return False

    def stop(self):
        """Stop every node, the recorder last; then make sure no process of the run remains."""
        self._stopping = True
        for node in reversed(self.nodes[1:] if self.record else self.nodes):
            node.stop(timeout=10.0)
        if self.record:
            self.recorder.stop(timeout=20.0)
        leftovers = [n.name for n in self.nodes if n.proc.poll() is None]
        if leftovers:
            self.log(f'bringup: could not stop {leftovers}')

    def run(self, timeout=None) -> bool:
        previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

        def on_signal(signum, _frame):
            self.log(f'bringup: {signal.Signals(signum).name}: stopping the graph')
            self._stopping = True
            self.interrupted = True

        self.interrupted = False
        for s in previous:
            signal.signal(s, on_signal)
        try:
            self.start()
            ok = self.wait(timeout)
        except StartError as exc:
            self.log(f'bringup: {exc}')
            ok = False
        finally:
            self.stop()
            for s, h in previous.items():
                signal.signal(s, h)
        return ok and not self.interrupted


def _tail(path, lines=15) -> str:
    try:
        return '\n'.join(Path(path).read_text().splitlines()[-lines:])
    except OSError:
        return '(no log)'


# What each scenario is measured by, and the paper's figure for it (docs/design.md#results, Sec. V).
# metric 'path': the estimate against /probe/target (lateral offset, magnet-axis angle), as the
# paper measures tracking; 'truth': the estimate against /sim/ground_truth (localization).
# scenario: (metric, path, steady_after s), as `matatee evaluate` takes them
_MEASURED_BY = {
    'line': ('path', 'line', 9.0),
    'line_push': ('path', 'line', 0.0),
    'esophagus': ('path', 'bag', 0.0),
    'spiral': ('truth', None, 0.0),
    'fixed_points': ('truth', None, 0.0),
    'rotation_roll': ('path', 'bag', 0.0),
    'rotation_pitch': ('path', 'bag', 0.0),
}
# scenario: what is measured, and the paper's figure for it
_PAPER = {
    'line': ('steady-state tracking error after 9 s', '1.97 +- 2.97 mm, 3.63 +- 1.75 deg'),
    'line_push': ('tracking error around two 100 mm pushes', '3.23 +- 4.80 mm, 3.86 +- 2.40 deg'),
    'esophagus': ('tracking error along the esophagus', '5.40 +- 3.21 mm, 7.84 +- 4.73 deg'),
    'spiral': (
        'localization error on the 10 mm/s spiral (EKF)',
        '3.06 +- 1.33 mm, 0.69 +- 0.29 deg',
    ),
    'fixed_points': (
        'localization error, actuator moving above',
        'Table I: mean per axis -2.03 / 2.47 / 0.06 mm, 3.29 / 0.28 / 3.33 deg',
    ),
    'rotation_roll': ('orientation error during the +15 deg roll', '(qualitative: +15 deg turn)'),
    'rotation_pitch': (
        'orientation error during the -15 deg pitch',
        '(qualitative: -15 deg anteflex)',
    ),
}


def _evaluation(name):
    metric, path, steady_after = _MEASURED_BY[name]
    what, paper = _PAPER[name]
    return dict(metric=metric, path=path, steady_after=steady_after, paper=paper, what=what)


EVALUATION = {name: _evaluation(name) for name in _MEASURED_BY}


def results_table(scenario_name, evaluation) -> str:
    """Markdown table of one run beside the paper."""
    spec = EVALUATION.get(scenario_name)
    m = evaluation.metrics
    rows = ['| scenario | measured | ours | paper |', '|---|---|---|---|']

    def ms(d):
        return f"{d['mean']:.2f} +- {d['std']:.2f}"

    if spec and spec['metric'] == 'path' and 'path' in m:
        ss = m['path']['steady_state']
        rows.append(
            f"| {scenario_name} | {spec['what']} | {ms(ss['lateral_offset_mm'])} mm, "
            f"{ms(ss['axis_error_deg'])} deg | {spec['paper']} |"
        )
    if 'truth' in m:
        tr = m['truth']
        rows.append(
            f"| {scenario_name} | localization error vs ground truth | "
            f"{ms(tr['position_error_mm'])} mm, "
            f"{ms(tr['rotation_error_deg'])} deg | "
            f"{spec['paper'] if spec and spec['metric'] == 'truth' else '-'} |"
        )
    rows.append(
        f"| {scenario_name} | valid estimates | {100 * m['valid_fraction']:.1f} % at "
        f"{m['estimate_rate_hz']:.0f} Hz | 80-90 Hz (EKF) |"
    )
    return '\n'.join(rows)


def evaluate(bag_dir: Path, scenario, log=print) -> int:
    """Evaluate the run's bag: report + plots beside it (matatee evaluate), table on stdout."""
    spec = EVALUATION.get(scenario.name, dict(path=None, steady_after=0.0))
    out = bag_dir.with_name(bag_dir.name + '_report')
    cmd = [
        'matatee',
        'evaluate',
        str(bag_dir),
        '--out',
        str(out),
        '--quiet',
        '--steady-after',
        str(spec['steady_after']),
    ]
    if spec.get('path'):
        cmd += ['--path', spec['path']]
    log('bringup: ' + ' '.join(cmd))
    code = subprocess.call(cmd, stdout=subprocess.DEVNULL)
    if code != 0:
        return code
    from matatee_core.evaluation import run as eval_run

    ev = eval_run.evaluate(bag_dir, path=spec.get('path'), steady_after=spec['steady_after'])
    print('\n' + results_table(scenario.name, ev) + '\n')
    log(f'bringup: report and plots in {out}')
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='bringup', description=__doc__.split('\n\n')[0])
    parser.add_argument('scenario', help='scenario name under config/scenarios/ or a YAML path')
    parser.add_argument(
        '--filter',
        default='team',
        choices=loc_tracker.names(),
        help='localization filter in the loop (default: team): ' + loc_tracker.describe(),
    )
    parser.add_argument(
        '--domain-id', type=int, default=None, help='ROS_DOMAIN_ID (default: per run)'
    )
    parser.add_argument(
        '--out', default=None, help='bag directory (default: bags/<date-time>_<scenario>)'
    )
    parser.add_argument('--no-record', action='store_true', help='do not record a bag')
    parser.add_argument('--no-evaluate', action='store_true', help='do not evaluate the bag')
    parser.add_argument(
        '--seed', type=int, default=-1, help="sim noise seed (default: the scenario's)"
    )
    parser.add_argument(
        '--rate',
        type=float,
        default=1.0,
        help='sim seconds per wall second (default 1: real time; the graph runs on /clock)',
    )
    parser.add_argument('--timeout', type=float, default=None, help='wall seconds before giving up')
    parser.add_argument(
        '--truth-calibration',
        default='',
        help='calibration YAML of the simulated physical rig (actuator Br, axis tilt, '
        'magnet offset, base); the nodes keep believing config/' + SIM_CALIBRATION,
    )
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.truth_calibration and not Path(args.truth_calibration).is_file():
            raise FileNotFoundError(f'--truth-calibration: no such file: {args.truth_calibration}')
        run = Bringup(
            args.scenario,
            filter_name=args.filter,
            domain_id=args.domain_id,
            out_dir=args.out,
            record=not args.no_record,
            rate_factor=args.rate,
            seed=args.seed,
            truth_calibration=str(Path(args.truth_calibration).resolve())
            if args.truth_calibration
            else '',
        )
    except (core_config.ConfigError, ValueError, FileNotFoundError) as exc:
        print(f'bringup: {exc}', file=sys.stderr)
        return 2
    ok = run.run(timeout=args.timeout)
    if not ok:
        print('bringup: the run did not complete', file=sys.stderr)
        return 1
    print(f'bringup: bag at {run.bag_dir}')
    if run.record and not args.no_evaluate:
        return evaluate(run.bag_dir, run.scenario)
    return 0


if __name__ == '__main__':
    sys.exit(main())
