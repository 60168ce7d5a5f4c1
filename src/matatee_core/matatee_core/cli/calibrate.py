"""`matatee calibrate BAG`: offline calibration from a recorded bag.

Sweep mode (default, --fit actuator,base,sensors or any subset / parameter
names of calib_fit.parse_fit): a calibration sweep bag (sim scenario
calibration_sweep, or the real-rig procedure of docs/calibration.md) ->
actuator Br, axis tilt and flange offset, UR5 base in {W}, per-sensor gain
matrices and offsets (calib_fit.fit_sweep).

Capsule mode (--fit capsule): a bag with the probe held by the robot at
known poses (the spiral scenario; poses on --probe-pose-topic, default
/sim/ground_truth), or in a fixture at known points (--probe-points FILE,
calibration/fixed_points.py; the fixed_points scenario) while the actuator
moves -> capsule moment and magnet-axis tilt in the IMU frame
(calib_capsule.fit_capsule), after the sensor correction of the calibration
given, with the actuator's field (its Br, base and flange) subtracted.

The calibration in force when the bag was recorded (the one the driver
used to report /actuator/pose) is read from the bag (calib_file.
CALIBRATION_TOPIC); a bag without it needs --calibration FILE. Sensor
positions and noise come from /array/geometry, the actuator's size from
/rig/magnets, else from config/rig.yaml. The result is written to --out
(default: BAG.calibration.yaml beside the bag; never over an existing file
without --force) with the date and the bag it came from, and a report is
printed: each parameter with its 1-sigma, the residual field per sensor
before and after, the Jacobian's rank and what the data could not determine.

Exit status: 0 done, 2 the bag, the configuration or the data cannot
calibrate (the message says why).
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from matatee_core.bags.read import BagError, array_samples, read_bag, rotations
from matatee_core.bags.read import poses as bag_poses
from matatee_core.bags.recorded_rig import ARRAY_GEOMETRY, RIG_MAGNETS, recorded_rig
from matatee_core.calibration import file as calib_file
from matatee_core.calibration.capsule import (
    capsule_data_from_series,
    fit_capsule,
    format_capsule_report,
)
from matatee_core.calibration.fit import (
    CalibrationError,
    fit_sweep,
    format_sweep_report,
    parse_fit,
    sweep_from_series,
)
from matatee_core.calibration.fixed_points import in_windows, load_points, pose_series
from matatee_core.calibration.model import flange_poses_from_magnet_poses
from matatee_core.cli.options import add_pose_topic
from matatee_core.config import ConfigError, default_config_dir, load_rig
from matatee_core.localization.separation import ActuatorParams, actuator_field
from matatee_core.rotation import matrix_to_rpy

__all__ = ['add_arguments', 'run', 'main', 'register', 'calibrate_bag']

ARRAY_FIELD = '/array/field'
ACTUATOR_POSE = '/actuator/pose'
IMU = '/imu/data'


def _poses(td, prefix='pose'):
    """(t, p (K, 3), R (K, 3, 3)) of a PoseStamped topic; BagError on a bad pose."""
    t, p, q = bag_poses(td, prefix)
    return t, p, rotations(q)


HELP = 'calibrate actuator, base, sensors or capsule from a recorded sweep'

#: --dwell-* option -> (sweep_from_series keyword, metavar, help); defaults: the function's
_DWELL_OPTIONS = {
    '--dwell-position-tolerance': (
        'pos_tol',
        'M',
        'm, spread of a still pose in a noise-free stream',
    ),
    '--dwell-angle-tolerance': ('ang_tol', 'RAD', 'rad, the same for the orientation'),
    '--dwell-min-duration': (
        'min_duration',
        'S',
        's, averaged per dwell at least, after --dwell-settle',
    ),
    '--dwell-settle': ('settle', 'S', 's dropped at the start of each dwell: the arm settling'),
    '--dwell-window': ('window', 'S', 's, window over which the pose spread is taken'),
}

#: error-model option -> (fit_sweep keyword, metavar, help); defaults: fit_sweep's
_MODEL_OPTIONS = {
    '--arm-position-std': (
        'arm_position_std',
        'M',
        "m per axis, {W}: the arm's absolute position accuracy at the magnet",
    ),
    '--arm-rotation-std': ('arm_rotation_std', 'RAD', 'rad per axis, {W}: the same for rotation'),
    '--sensor-position-std': (
        'sensor_position_std',
        'M',
        "m per axis, {W}: prior of each sensor's offset from the geometry, e.g. 0.00015 "
        '(0: the geometry exact)',
    ),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('bag', help='bag folder (rosbag2, MCAP or sqlite3)')
    p.add_argument(
        '--out',
        default=None,
        help='calibration YAML to write (default: BAG.calibration.yaml beside the bag)',
    )
    p.add_argument('--force', action='store_true', help='overwrite --out if it exists')
    p.add_argument(
        '--fit',
        default='actuator,base,sensors',
        help="what to fit: groups actuator, base, sensors and/or parameter names "
        "(e.g. actuator.remanence,base.z); or 'capsule' (default %(default)s)",
    )
    p.add_argument(
        '--calibration',
        default=None,
        help='the calibration in force when the bag was recorded, if the bag does not '
        'carry it (default for bags without it: config/calibration.yaml)',
    )
    p.add_argument('--rig', default=None, help='rig description (default: config/rig.yaml)')
    add_pose_topic(p, '--probe-pose-topic', 'capsule mode: known probe poses')
    p.add_argument(
        '--probe-points',
        default=None,
        metavar='FILE',
        help='capsule mode: the known probe poses from a fixture points file instead of a '
        'topic (calibration/fixed_points.py, docs/calibration.md)',
    )
    p.add_argument(
        '--frame',
        choices=('imu', 'pose'),
        default='imu',
        help="capsule mode: axis relative to the IMU's roll/pitch (imu) or the known "
        'orientation (pose)',
    )
    p.add_argument(
        '--no-gauge',
        action='store_true',
        help='do not fix the array scale: Br is then not determined with the gains',
    )
    p.add_argument('--dry-run', action='store_true', help='report only, write nothing')
    g = p.add_argument_group(
        'dwell detection (sweep mode)',
        'a dwell is where the reported actuator pose is still; the tolerances are floors: a '
        'noisy pose stream is allowed a multiple of its own noise (calibration/dwell.py)',
    )
    _add_options(g, _DWELL_OPTIONS, sweep_from_series)
    a = p.add_argument_group(
        'error model (sweep mode)',
        "priors of each dwell's magnet pose error (the arm's absolute accuracy, "
        'calibration/arm_accuracy.py; both 0: the reported poses are exact) and of the sensor '
        'placement (calibration/placement.py); docs/calibration.md',
    )
    _add_options(a, _MODEL_OPTIONS, fit_sweep)
    return p


def _add_options(group, table, function):
    """Add the float options of table (option -> (keyword, metavar, help)) to group, each
    with function's default for that keyword."""
    defaults = inspect.signature(function).parameters
    for option, (keyword, metavar, text) in table.items():
        group.add_argument(
            option,
            type=float,
            default=defaults[keyword].default,
            metavar=metavar,
            dest=keyword,
            help=text + ' (default %(default)g)',
        )


def _rig(args):
    path = Path(args.rig) if args.rig else default_config_dir() / 'rig.yaml'
    return load_rig(path)


def _calibration_in_force(bag, args, rig, warn, sensor_ids=None):
    """(Calibration, where it came from), resolved with rig for an array of sensor_ids (None:
    the rig file's)."""
    topic = calib_file.CALIBRATION_TOPIC
    if topic in bag:
        texts = bag[topic]['data']
        texts = (
            list(texts) if isinstance(texts, list) else [str(x) for x in np.asarray(texts).ravel()]
        )
        text = texts[-1]
        if len(set(texts)) > 1:
            warn(
                f'warning: the bag carries {len(set(texts))} different calibrations on {topic} '
                '(the nodes of the run were given different files); using the last one'
            )
        if args.calibration:
            warn(
                f'note: the bag carries its calibration on {topic}; --calibration '
                f'{args.calibration} '
                'is used instead'
            )
        else:
            cal = calib_file.parse_calibration_text(text, f'{bag.path}:{topic}')
            return calib_file.resolve_calibration(cal, rig, sensor_ids), f'bag {topic}'
    path = Path(args.calibration) if args.calibration else default_config_dir() / 'calibration.yaml'
    if not args.calibration:
        warn(
            f'warning: the bag has no {topic}; assuming the actuator poses were reported with '
            f'{path} (pass --calibration FILE if not)'
        )
    cal = calib_file.load_calibration(path)
    return calib_file.resolve_calibration(cal, rig, sensor_ids), str(path)


def _actuator_size(rec, rig):
    """(radius, length) m of the actuator cylinder: the recorded rig's, else rig.yaml's."""
    if rec.actuator is not None:
        return float(rec.actuator.radius), float(rec.actuator.length)
    dims = rig.actuator.dimensions
    return 0.5 * float(dims[0]), float(dims[1])


@dataclasses.dataclass(frozen=True)
class _Recording:
    """What both modes read from the bag: the calibration in force (cal, from cal_src), the
    sensor positions (N, 3) and noise std (T), the array samples (t, field (S, N, 3), status
    (S, N)) and the actuator cylinder's radius and length (m)."""

    bag: object
    cal: object
    cal_src: str
    sensors: np.ndarray
    noise: float
    t: np.ndarray
    field: np.ndarray
    status: np.ndarray
    radius: float
    length: float
    reported_with: object = None  # the bag's own calibration when --calibration replaced it


def _recorded_calibration(bag, rig, sensor_ids):
    """The calibration the bag carries on /rig/calibration (its last one), resolved; None
    without one."""
    topic = calib_file.CALIBRATION_TOPIC
    if topic not in bag:
        return None
    texts = bag[topic]['data']
    texts = list(texts) if isinstance(texts, list) else [str(x) for x in np.asarray(texts).ravel()]
    cal = calib_file.parse_calibration_text(texts[-1], f'{bag.path}:{topic}')
    return calib_file.resolve_calibration(cal, rig, sensor_ids)


def _read_recording(args, rig, capsule, warn):
    wanted = [ARRAY_FIELD, ARRAY_GEOMETRY, ACTUATOR_POSE, RIG_MAGNETS, calib_file.CALIBRATION_TOPIC]
    points = capsule and getattr(args, 'probe_points', None)
    if capsule:
        wanted += [IMU] + ([] if points else [args.probe_pose_topic])
    required = [ARRAY_FIELD] + (
        ([] if points else [args.probe_pose_topic]) if capsule else [ACTUATOR_POSE]
    )
    bag = read_bag(args.bag, wanted, required=required)
    described = recorded_rig(bag, rig, index=-1)
    # an array other than the rig file's (a 4x4 one, in /array/geometry) keeps its own ids
    own = described.n_sensors != rig.array.count
    cal, cal_src = _calibration_in_force(
        bag, args, rig, warn, described.sensor_ids if own else None
    )
    warn(f'geometry from {described.geometry_source}')
    warn(f'magnets from {described.magnets_source}')
    for note in described.notes:
        warn(f'note: {note}')
    sensors, noise = described.sensors, described.noise_std
    t_arr, field, status = array_samples(bag[ARRAY_FIELD])
    if field.shape[1] != sensors.shape[0]:
        raise BagError(
            f'{bag.path}: {ARRAY_FIELD} has {field.shape[1]} sensors, the geometry '
            f'{sensors.shape[0]}'
        )
    if len(cal.sensor_ids) != sensors.shape[0]:
        raise ConfigError(
            f'{cal_src}: {len(cal.sensor_ids)} sensors, the bag has {sensors.shape[0]}'
        )
    radius, length = _actuator_size(described, rig)
    reported = None
    if capsule and args.calibration and ACTUATOR_POSE in bag:
        reported = _recorded_calibration(bag, rig, described.sensor_ids if own else None)
    return _Recording(
        bag, cal, cal_src, sensors, noise, t_arr, field, status, radius, length, reported
    )


def _source_bag(args):
    return str(Path(args.bag).resolve())


def _options(args, table):
    """The keywords of an option table (_DWELL_OPTIONS: sweep_from_series', _MODEL_OPTIONS:
    fit_sweep's) from args (the function's own defaults for those a namespace lacks, as from
    an older caller of calibrate_bag)."""
    names = (keyword for keyword, _, _ in table.values())
    return {k: getattr(args, k) for k in names if hasattr(args, k)}


def _calibrate_sweep(args, rec):
    """Sweep mode: (new Calibration, report)."""
    t_p, p_a, R_a = _poses(rec.bag[ACTUATOR_POSE])
    data = sweep_from_series(
        rec.t,
        rec.field,
        rec.status,
        t_p,
        p_a,
        R_a,
        rec.sensors,
        rec.cal.base_transform,
        rec.cal.flange_to_magnet_transform,
        rec.radius,
        rec.length,
        noise_std=rec.noise,
        source=str(rec.bag.path),
        **_options(args, _DWELL_OPTIONS),
    )
    fit = fit_sweep(
        data,
        calib_file.to_calib_params(rec.cal),
        args.fit,
        gauge=None if args.no_gauge else 'array_scale',
        **_options(args, _MODEL_OPTIONS),
    )
    report = format_sweep_report(fit)
    return calib_file.from_sweep_fit(rec.cal, fit, source_bag=_source_bag(args)), report


def _imu_roll_pitch(bag):
    """(t, roll, pitch) of the IMU's orientation samples."""
    bag.require(IMU)
    imu = bag[IMU]
    R_imu = rotations(np.asarray(imu['orientation'], float))
    rp = np.array([matrix_to_rpy(R)[:2] for R in R_imu])
    return imu.stamp, rp[:, 0], rp[:, 1]


def _actuator_field_at_samples(rec):
    """The actuator's field (S, N, 3) at each array sample, from the last reported pose and
    the calibration given (the sweep's: its Br, and its base and flange transform: poses the
    driver reported with the bag's own calibration are moved to it, T_WA' = T_WB' T_WB^-1 T_WA
    T_FA^-1 T_FA'); None without an actuator in the scene."""
    if ACTUATOR_POSE not in rec.bag:
        return None
    ta_p, pa, Ra = _poses(rec.bag[ACTUATOR_POSE])
    if rec.reported_with is not None:
        T_BF = flange_poses_from_magnet_poses(
            pa,
            Ra,
            rec.reported_with.base_transform,
            rec.reported_with.flange_to_magnet_transform,
        )
        T = rec.cal.base_transform @ T_BF @ rec.cal.flange_to_magnet_transform
        pa, Ra = T[:, :3, 3], T[:, :3, :3]
    prm = ActuatorParams(rec.radius, rec.length, rec.cal.actuator_remanence)
    idx = np.clip(np.searchsorted(ta_p, rec.t, side='right') - 1, 0, len(ta_p) - 1)
    return np.array([actuator_field(rec.sensors, pa[k], Ra[k][:, 2], prm) for k in idx])


def _calibrate_capsule(args, rec):
    """Capsule mode: (new Calibration, report)."""
    keep = np.ones(rec.t.shape, bool)
    if getattr(args, 'probe_points', None):  # a fixture: the points' windows only
        pts = load_points(args.probe_points)
        t_p, p_c, R_c = pose_series(pts, float(rec.t[0]))
        keep = in_windows(pts, float(rec.t[0]), rec.t)
    else:
        t_p, p_c, R_c = _poses(rec.bag[args.probe_pose_topic])
    t_imu, roll, pitch = _imu_roll_pitch(rec.bag) if args.frame == 'imu' else (None, None, None)
    act = _actuator_field_at_samples(rec)
    cdata = capsule_data_from_series(
        rec.t[keep],
        rec.field[keep],
        rec.status[keep],
        t_p,
        p_c,
        R_c,
        rec.sensors,
        noise_std=rec.noise,
        t_imu=t_imu,
        roll=roll,
        pitch=pitch,
        frame=args.frame,
        calibration=rec.cal,
        actuator_field=None if act is None else act[keep],
        source=str(rec.bag.path),
    )
    fit = fit_capsule(cdata, rec.cal.capsule_moment, rec.cal.capsule_axis_tilt)
    report = format_capsule_report(fit)
    return calib_file.from_capsule_fit(rec.cal, fit, source_bag=_source_bag(args)), report


def calibrate_bag(
    args: argparse.Namespace,
    out: Callable[[str], object] = print,
    warn: Callable[[str], object] | None = None,
) -> tuple[calib_file.Calibration, str]:
    """Run one calibration; returns (Calibration, report text). Raises
    BagError, CalibrationError, ConfigError, ValueError with a message."""
    warn = warn or (lambda s: print(s, file=sys.stderr))
    rig = _rig(args)
    capsule = args.fit.strip() == 'capsule'
    if not capsule:
        parse_fit(args.fit)  # bad names fail before reading the bag
    rec = _read_recording(args, rig, capsule, warn)
    new, report = (_calibrate_capsule if capsule else _calibrate_sweep)(args, rec)
    return new, f'calibration in force: {rec.cal_src}\n' + report


def _default_out(bag):
    p = Path(bag).resolve()
    return p.with_name(p.name + '.calibration.yaml')


def run(args: argparse.Namespace) -> int:
    """Entry for the dispatcher: returns the exit status."""
    try:
        new, report = calibrate_bag(args)
    except (BagError, CalibrationError, ConfigError) as exc:
        print(f'matatee calibrate: {exc}', file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f'matatee calibrate: {exc}', file=sys.stderr)
        return 2
    print(report)
    if args.dry_run:
        return 0
    out = Path(args.out) if args.out else _default_out(args.bag)
    if out.exists() and not args.force:
        print(
            f'matatee calibrate: {out} exists; use --force to overwrite it, or --out',
            file=sys.stderr,
        )
        return 2
    calib_file.save_calibration(new, out)
    print(f'wrote {out} (schema {new.schema_version}, {new.date}, from {new.source_bag})')
    return 0


configure = add_arguments  # the cli.py dispatcher's name for it


def register(
    subparsers: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """Add the `calibrate` subcommand to an argparse subparsers object."""
    p = subparsers.add_parser(
        'calibrate',
        help='calibrate actuator, base, sensors or capsule from a bag',
        description=__doc__.split('\n\n')[0],
    )
    add_arguments(p)
    p.set_defaults(func=run)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='matatee calibrate', description=__doc__.split('\n\n')[0])
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
