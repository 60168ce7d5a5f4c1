"""Offline evaluation of a recorded run: take the estimates the bag holds (/probe/state) or
re-run localization (loc_pipeline.LocalizationPipeline with a tracker of loc_tracker.names())
on the bag's raw fields, IMU and actuator poses, and compare them with the ground truth
(/sim/ground_truth) or the desired path (/probe/target) with the paper's metrics
(eval_metrics).

The bag alone is enough (docs/design.md#bags): the array geometry, background field and magnet
parameters come from its latched topics. Inputs are fed in header-stamp order (at equal
stamps the actuator pose and the IMU sample first), so a bag's evaluation depends on its
content only; the actuator pose is interpolated to each array stamp as localization_node
does, and the probe workspace comes from the rig description (config/rig.yaml or rig_file).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from matatee_core.bags import read as bag_read
from matatee_core.bags.read import BagError
from matatee_core.bags.recorded_rig import recorded_rig
from matatee_core.calibration.placement_file import sensor_positions
from matatee_core.evaluation import metrics as eval_metrics
from matatee_core.localization import tracker as loc_tracker
from matatee_core.localization.actuator_track import (
    WAIT as ACTUATOR_WAIT,
)  # shared with localization_node
from matatee_core.localization.actuator_track import (
    ActuatorTrack,
    array_turns,
)
from matatee_core.localization.integrity import coverage
from matatee_core.localization.validity import HealthConfig

if TYPE_CHECKING:
    from matatee_core.config import RigConfig
    from matatee_core.localization.separation import ActuatorParams

# The topic contract (docs/design.md#topics; the nodes take these from matatee_common.topics).
ARRAY_FIELD = '/array/field'
ARRAY_GEOMETRY = '/array/geometry'
ARRAY_BACKGROUND = '/array/background'
RIG_MAGNETS = '/rig/magnets'
RIG_CALIBRATION = '/rig/calibration'
IMU = '/imu/data'
ACTUATOR_POSE = '/actuator/pose'
PROBE_STATE = '/probe/state'
PROBE_TARGET = '/probe/target'
GROUND_TRUTH = '/sim/ground_truth'

RELOCALIZE_INPUTS = (ARRAY_FIELD, IMU)  # required; the rest is optional:
# the geometry and magnets a bag lacks come from the rig file (bags.recorded_rig), the
# background from background_file (load_params), a calibration from /rig/calibration or a file
RELOCALIZE_OPTIONAL = (
    ARRAY_GEOMETRY,
    ARRAY_BACKGROUND,
    RIG_MAGNETS,
    RIG_CALIBRATION,
    ACTUATOR_POSE,
)
PATH_MODES = ('line', 'bag')
_TRACKING, _DEGRADED = 1, 3  # ProbeState.STATUS_*


# ------------------------------------------------------------------ parameters

_PIPELINE_KEYS = (
    'background_samples',
    'full_scale',
    'sensor_noise',
    'workspace_lo',
    'workspace_hi',
)
_NESTED_KEYS = ('health', 'filter_options', 'ls_options')
# localization_node's own parameter names (config/localization_node.yaml) that map here.
_HEALTH_KEYS = tuple(f.name for f in fields(HealthConfig))  # all of them, by name
_NODE_KEYS = (
    'subtract_actuator',
    'rig_file',
    'calibration_file',
    'actuator_wait',
    'background_source',
    'background_file',
)


def load_params(path: str | os.PathLike[str]) -> tuple[dict[str, Any], list[str]]:
    """Pipeline options from a YAML file: a flat mapping or a ROS parameter file
    (`<node>: ros__parameters: ...`, dotted names for nested keys).

    Known keys: filter, background_samples, full_scale, sensor_noise, workspace_lo,
    workspace_hi, the mappings health (HealthConfig fields), filter_options, ls_options, and
    localization_node's parameters: the HealthConfig fields by name, subtract_actuator,
    rig_file (the probe workspace), calibration_file (as the node applies it) and team.* (the
    team filter's noise model, as team_options; used only by the team filter), so the
    node's own YAML reproduces its run. Returns (options, ignored keys).
    """
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ValueError(f'--params {path}: cannot read: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise ValueError(f'--params {path}: invalid YAML: {exc}') from None
    if data is None:
        return {}, []
    if not isinstance(data, dict):
        raise ValueError(f'--params {path}: expected a mapping, got {type(data).__name__}')
    if len(data) == 1:
        (only,) = data.values()
        if isinstance(only, dict) and 'ros__parameters' in only:
            data = only['ros__parameters'] or {}
    flat = {}
    for k, v in data.items():
        if isinstance(v, dict) and (k in _NESTED_KEYS or k == 'team'):
            for kk, vv in v.items():
                flat[f'{k}.{kk}'] = vv
        else:
            flat[str(k)] = v
    options, ignored = {}, []
    for k, v in flat.items():
        head, _, tail = k.partition('.')
        if k == 'filter':
            try:
                options['filter'] = loc_tracker.check_name(v)
            except ValueError as exc:
                raise ValueError(f'--params {path}: {exc}') from None
        elif k in _PIPELINE_KEYS or k in _NODE_KEYS:
            options[k] = v
        elif k in _HEALTH_KEYS:
            options.setdefault('health', {})[k] = v
        elif head in _NESTED_KEYS and tail:
            options.setdefault(head, {})[tail] = v
        elif head == 'team' and tail:
            # localization_node's team.* parameters: the team filter's keywords
            options.setdefault('team_options', {})[tail] = v
        else:
            ignored.append(k)
    return options, sorted(ignored)


# ------------------------------------------------------------------ estimates


@dataclass
class Estimates:
    """One estimate per array sample (relocalized) or per /probe/state message."""

    source: str  # 'bag' or 'relocalized'
    filter: str
    t: np.ndarray  # (K,) s, stamp of the array sample
    position: np.ndarray  # (K, 3) m
    R: np.ndarray  # (K, 3, 3)
    magnet_axis: np.ndarray  # (K, 3)
    valid: np.ndarray  # (K,) bool: valid (docs/validity.md)
    status: list  # (K,) status names
    compute_time: np.ndarray  # (K,) s per update (NaN if unknown)
    rejected: dict = field(default_factory=dict)  # topic -> inputs the pipeline refused
    notes: list = field(default_factory=list)
    wall_time: float = 0.0  # s spent relocalizing
    sources: dict = field(default_factory=dict)  # part (geometry, magnets, ...) -> its origin
    nis: np.ndarray | None = None  # (K,) normalized innovation squared (NaN: none)
    nis_dof: np.ndarray | None = None  # (K,) its degrees of freedom (0: none)
    protection_level: np.ndarray | None = None  # (K,) m, the 99 % position bound (inf: none)

    def __len__(self) -> int:
        return int(self.t.shape[0])


def bag_estimates(bag: bag_read.BagData) -> Estimates:
    """The live run's estimates, from /probe/state. Valid: the message's valid flag (docs/
    validity.md); a bag recorded before ProbeState had one: status TRACKING or DEGRADED."""
    td = bag[PROBE_STATE]
    t, p, q = _poses_lenient(td)
    status = np.asarray(td['status']).astype(int)
    names = {0: 'INITIALIZING', 1: 'TRACKING', 2: 'LOST', 3: 'DEGRADED'}
    filt = td['filter'][0] if len(td) and isinstance(td['filter'], list) else ''
    if 'valid' in td:
        valid = np.asarray(td['valid']).astype(bool)
    else:
        valid = (status == _TRACKING) | (status == _DEGRADED)
    valid &= np.isfinite(p).all(axis=1)
    R = np.full((len(td), 3, 3), np.nan)
    ok = np.isfinite(q).all(axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
    if ok.any():
        R[ok] = bag_read.rotations(q[ok])
    valid &= ok
    ct = (
        np.asarray(td['compute_time'], dtype=float)
        if 'compute_time' in td
        else np.full(len(td), np.nan)
    )
    return Estimates(
        'bag',
        str(filt),
        t,
        p,
        R,
        np.asarray(td['magnet_axis'], dtype=float),
        valid,
        [names.get(int(s), str(s)) for s in status],
        ct,
        nis=np.asarray(td['nis'], dtype=float) if 'nis' in td else None,
        protection_level=(
            np.asarray(td['protection_level'], dtype=float) if 'protection_level' in td else None
        ),
    )


def _poses_lenient(td, prefix='pose'):
    return (
        td.stamp,
        np.asarray(td[f'{prefix}.position'], dtype=float),
        np.asarray(td[f'{prefix}.orientation'], dtype=float),
    )


def _latched(bag, topic):
    td = bag[topic]
    if len(td) == 0:
        raise BagError(f'{bag.path}: topic {topic} has no message')
    return td


def pipeline_inputs(
    bag: bag_read.BagData,
    rig: RigConfig | None = None,
) -> tuple[
    npt.NDArray[np.float64],
    float,
    ActuatorParams | None,
    npt.NDArray[np.float64],
    float,
    float,
    list[str],
]:
    """(sensors (N,3), moment, actuator params or None, background (N,3), full_scale,
    noise_std, notes) from the bag's latched rig description; the geometry and magnets the
    bag lacks (a real-rig bag has no /rig/magnets) from rig (bags.recorded_rig)."""
    sensors, moment, actuator, full_scale, noise, notes, _ = _rig_parts(bag, rig)
    return (
        sensors,
        moment,
        actuator,
        _recorded_background(bag, len(sensors), notes),
        full_scale,
        noise,
        notes,
    )


def _rig_parts(bag, rig):
    """(sensors, moment, actuator, full_scale, noise_std, notes, sources) of recorded_rig."""
    rec = recorded_rig(bag, rig)
    sources = {'geometry': rec.geometry_source, 'magnets': rec.magnets_source}
    return (
        rec.sensors,
        rec.capsule_moment,
        rec.actuator,
        rec.full_scale,
        rec.noise_std,
        list(rec.notes),
        sources,
    )


def _recorded_background(bag, n, notes):
    """The background (n, 3) T latched on /array/background (its first message)."""
    bg = _latched(bag, ARRAY_BACKGROUND)
    background = np.asarray(bg['field'][0], dtype=float)
    if background.size != 3 * n:
        raise BagError(
            f'{bag.path}: {ARRAY_BACKGROUND} has {background.size} values for '
            f'{n} sensors (need {3 * n})'
        )
    if len(bg) > 1:
        notes.append(f'{ARRAY_BACKGROUND} has {len(bg)} messages; the first is used')
    return background.reshape(n, 3)


def _background(bag, opts, n, notes):
    """(background for LocalizationPipeline, where it came from), as localization_node takes
    it (background_source): the bag's /array/background ("topic", the default), a file
    ("file": background_file) or the first background_samples frames ("collect")."""
    source = opts.get('background_source', 'topic')
    if source == 'file':
        from matatee_core.localization.background import BackgroundAccumulator

        path = opts.get('background_file') or ''
        if not path:
            raise ValueError('parameters: background_source "file" needs background_file')
        try:
            return BackgroundAccumulator.load(path, n_sensors=n), f'file {path}'
        except (OSError, KeyError) as exc:
            raise ValueError(f'background_file {path}: cannot read: {exc}') from None
    if source == 'collect':
        k = int(opts.get('background_samples', 100))
        return None, f'collected from the first {k} array samples (background_source collect)'
    if source != 'topic':
        raise ValueError(
            f'parameters: background_source must be topic, file or collect, got {source!r}'
        )
    if ARRAY_BACKGROUND not in bag:
        raise BagError(
            f'{bag.path}: no {ARRAY_BACKGROUND} in the bag (the background came from a file or '
            'was collected in the live run): give --params with background_source: file and '
            'background_file: FILE, or background_source: collect (no magnet near the array '
            'at the start)'
        )
    return _recorded_background(bag, n, notes), f'bag {ARRAY_BACKGROUND}'


def _rig(path, notes):
    """The rig description for what the bag does not carry (the probe workspace)."""
    from matatee_core import config as core_config

    try:
        p = Path(path) if path else core_config.default_config_dir() / 'rig.yaml'
        if path and not p.is_absolute() and not p.is_file():
            p = core_config.default_config_dir() / path
        return core_config.load_rig(p)
    except core_config.ConfigError as exc:
        if path:
            raise ValueError(f'rig_file: {exc}') from None
        notes.append(f'no rig.yaml found ({exc}): the pipeline\'s default workspace is used')
        return None


def _calibration(path, rig, n):
    """(capsule moment, actuator Br, ArrayCalibration or None, resolved Calibration), as
    localization_node reads a calibration file."""
    from matatee_core.calibration import file as calib_file

    if rig is None:
        raise ValueError('calibration_file needs the rig description (rig_file)')
    p = calib_file.calibration_path(path)
    return calib_file.localization_terms(calib_file.load_calibration(p), rig, n, str(p))


def _recorded_calibration_terms(recorded, rig, n):
    """(capsule moment, actuator Br, ArrayCalibration, Calibration) of the calibration the live
    run used, latched in the bag (recorded: its /rig/calibration messages); "nominal" sections
    are resolved with rig (ConfigError without one)."""
    from matatee_core.calibration import file as calib_file

    text = str(np.asarray(recorded['data']).ravel()[-1])
    raw = calib_file.parse_calibration_text(text, f'{RIG_CALIBRATION} in the bag')
    return calib_file.localization_terms(raw, rig, n, RIG_CALIBRATION)


def _pipeline_setup(bag, filter, opts):
    """(sensors, moment, actuator, LocalizationPipeline keywords, notes, sources): the bag's
    rig description (the rig file's for what the bag lacks) with what opts (load_params) and a
    calibration change in it; sources: part -> where it came from."""
    from matatee_core.localization.validity import HealthConfig

    notes = []
    rig = _rig(opts.get('rig_file') or '', notes)
    sensors, moment, actuator, full_scale, noise, more, sources = _rig_parts(bag, rig)
    notes += more
    background, sources['background'] = _background(bag, opts, len(sensors), notes)
    if opts.get('subtract_actuator', True) is False:
        actuator = None
    kw = dict(
        filter=filter,
        background=background,
        actuator=actuator,
        full_scale=full_scale,
        sensor_noise=noise,
    )
    if rig is not None:
        kw['workspace_lo'], kw['workspace_hi'] = rig.probe_workspace.lo, rig.probe_workspace.hi
    recorded = _latched(bag, RIG_CALIBRATION) if RIG_CALIBRATION in bag else None
    # a calibration file given beats the one recorded in the bag
    if opts.get('calibration_file'):
        terms = _calibration(opts['calibration_file'], rig, len(sensors))
        sources['calibration'] = f'file {opts["calibration_file"]}'
    elif recorded is not None:
        terms = _recorded_calibration_terms(recorded, rig, len(sensors))
        notes.append(f'calibration from the bag ({RIG_CALIBRATION})')
        sources['calibration'] = f'bag {RIG_CALIBRATION}'
    else:
        terms = None
        sources['calibration'] = 'none (the magnets above, identity sensors)'
    if terms is not None:
        moment, actuator_br, kw['calibration'], cal = terms
        if cal.sensor_position_offset is not None:  # the sweep's placement fit
            sensors = sensor_positions(cal, sensors)
            sources['geometry'] += " + the calibration's sensor_positions offsets"
        if actuator is not None:
            actuator = actuator._replace(remanence=actuator_br)
            kw['actuator'] = actuator
    for k in _PIPELINE_KEYS:
        if k in opts:
            kw[k] = opts[k]
    if 'health' in opts:
        try:
            kw['health'] = HealthConfig(**opts['health'])
        except TypeError as exc:
            raise ValueError(f'parameters: health: {exc}') from None
    for k in ('filter_options', 'ls_options'):
        if k in opts:
            kw[k] = dict(opts[k])
    if filter == 'team' and opts.get('team_options'):
        kw['filter_options'] = {**opts['team_options'], **kw.get('filter_options', {})}
    return sensors, moment, actuator, kw, notes, sources


# Input kinds of the replay, in their order at equal stamps.
_POSE, _IMU, _ARRAY = 0, 1, 2
_KIND_TOPICS = (ACTUATOR_POSE, IMU, ARRAY_FIELD)


def _replay_order(t_act, t_imu, t_run):
    """(kinds, index, order): every input's kind and index in its topic, and the header-stamp
    order to feed them in (an array sample at its turn, t_run)."""
    times = np.concatenate([t_act, t_imu, t_run])
    kinds = np.concatenate(
        [np.full(len(t_act), _POSE), np.full(len(t_imu), _IMU), np.full(len(t_run), _ARRAY)]
    )
    index = np.concatenate([np.arange(len(t_act)), np.arange(len(t_imu)), np.arange(len(t_run))])
    return kinds, index, np.lexsort((kinds, times))


class _Replay:
    """The bag's inputs fed to the pipeline one at a time, as localization_node takes them,
    and the estimates collected per array sample."""

    def __init__(self, bag, pipe, t_arr, fields, status, actuator_poses) -> None:
        from matatee_core.rotation import matrix_from_quat, matrix_to_rpy

        self._quat_matrix, self._rpy = matrix_from_quat, matrix_to_rpy
        self.pipe = pipe
        self.t_arr, self.fields, self.status = t_arr, fields, status
        imu = bag[IMU]
        self.t_imu = imu.stamp
        self.q_imu = np.asarray(imu['orientation'], dtype=float)
        self.acc = np.asarray(imu['linear_acceleration'], dtype=float)
        self.gyr = np.asarray(imu['angular_velocity'], dtype=float)
        self.cov0 = np.asarray(imu['orientation_covariance'], dtype=float)[:, 0]
        self.t_act, self.p_act, self.q_act = actuator_poses
        K = len(t_arr)
        self.position = np.full((K, 3), np.nan)
        self.R = np.full((K, 3, 3), np.nan)
        self.axis = np.full((K, 3), np.nan)
        self.valid = np.zeros(K, bool)
        self.names = [''] * K
        self.compute_time = np.full(K, np.nan)
        self.nis = np.full(K, np.nan)
        self.nis_dof = np.zeros(K, np.int64)
        self.protection_level = np.full(K, np.inf)
        self.rejected = {ARRAY_FIELD: 0, IMU: 0, ACTUATOR_POSE: 0}
        self.reasons = {}
        self.track = ActuatorTrack(pipe.health_config.actuator_timeout)
        self._last_pose_t = None

    def array(self, i):
        c0 = time.perf_counter()
        # the actuator pose interpolated to the array stamp, each one once (localization_node)
        pose = self.track.at(self.t_arr[i])
        if pose is not None and (self._last_pose_t is None or pose[0] > self._last_pose_t):
            self.pipe.on_actuator_pose(*pose)
            self._last_pose_t = pose[0]
        est = self.pipe.on_array(self.t_arr[i], self.fields[i], self.status[i])
        self.compute_time[i] = time.perf_counter() - c0
        self.names[i] = est.status
        self.nis[i], self.nis_dof[i] = est.nis, est.nis_dof
        self.protection_level[i] = est.protection_level
        if est.valid:
            self.valid[i] = True
            self.position[i], self.R[i], self.axis[i] = est.position, est.R, est.magnet_axis

    def imu(self, i):
        if not self.cov0[i] >= 0.0:
            raise ValueError('IMU has no orientation (orientation_covariance[0] = -1)')
        roll, pitch, _ = self._rpy(self._quat_matrix(self.q_imu[i]))
        self.pipe.on_imu(self.t_imu[i], self.acc[i], self.gyr[i], roll, pitch)

    def actuator_pose(self, i):
        self.track.add(self.t_act[i], self.p_act[i], self._quat_matrix(self.q_act[i]))

    def refused(self, kind, i, exc):
        """An input the pipeline refused: counted, the first reason kept."""
        topic = _KIND_TOPICS[kind]
        self.rejected[topic] += 1
        self.reasons.setdefault(topic, str(exc))
        if kind == _ARRAY:
            self.names[i] = 'REJECTED'

    def run(self, kinds, index, order, progress):
        K = len(self.t_arr)
        feed = (self.actuator_pose, self.imu, self.array)
        done = 0
        step = max(K // 200, 1)
        for j in order:
            kind, i = kinds[j], index[j]
            try:
                feed[kind](i)
            except ValueError as exc:
                self.refused(kind, i, exc)
                if kind == _ARRAY:
                    done += 1
                continue
            if kind == _ARRAY:
                done += 1
                if progress is not None and done % step == 0:
                    progress(done, K)
        if progress is not None:
            progress(K, K)

    def rejection_notes(self):
        return [
            f'{n} {topic} input(s) rejected by the pipeline, first: {self.reasons[topic]}'
            for topic, n in self.rejected.items()
            if n
        ]


def _actuator_poses(bag, actuator, notes):
    """(t, p, q) of /actuator/pose; empty when the bag has none."""
    if ACTUATOR_POSE in bag:
        return _poses_lenient(bag[ACTUATOR_POSE])
    if actuator is not None:
        notes.append(f'no {ACTUATOR_POSE} in the bag: actuator field not subtracted')
    return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4))


def relocalize(
    bag: bag_read.BagData,
    filter: str = 'team',
    options: Mapping[str, Any] | None = None,
    progress: Callable[[int, int], object] | None = None,
) -> Estimates:
    """Run LocalizationPipeline over the bag's inputs; one estimate per array sample."""
    from matatee_core.localization.pipeline import LocalizationPipeline

    loc_tracker.check_name(filter)
    bag.require(*RELOCALIZE_INPUTS)
    opts = dict(options or {})
    opts.pop('filter', None)
    sensors, moment, actuator, kw, notes, sources = _pipeline_setup(bag, filter, opts)
    try:
        pipe = LocalizationPipeline(sensors, moment, **kw)
    except TypeError as exc:
        raise ValueError(f'parameters: {exc}') from None

    t_arr, fields, status = bag_read.array_samples(bag[ARRAY_FIELD])
    if fields.shape[1] != len(sensors):
        raise BagError(
            f'{bag.path}: {ARRAY_FIELD} has {fields.shape[1]} sensors, '
            f'{ARRAY_GEOMETRY} {len(sensors)}'
        )
    replay = _Replay(bag, pipe, t_arr, fields, status, _actuator_poses(bag, actuator, notes))
    # Header-stamp order, so the result depends on the bag's content only (not on how DDS
    # interleaved the topics on the way to the recorder); at equal stamps the actuator pose
    # and the IMU sample go before the array sample. An array sample waits, as in the node
    # (actuator_wait), for the first pose at or after its stamp.
    t_run = array_turns(
        t_arr,
        replay.t_act if actuator is not None else np.zeros(0),
        float(opts.get('actuator_wait', ACTUATOR_WAIT)),
        pipe.health_config.actuator_timeout,
    )
    wall0 = time.perf_counter()
    replay.run(*_replay_order(replay.t_act, replay.t_imu, t_run), progress)
    wall = time.perf_counter() - wall0
    notes += replay.rejection_notes()
    return Estimates(
        'relocalized',
        filter,
        t_arr,
        replay.position,
        replay.R,
        replay.axis,
        replay.valid,
        replay.names,
        replay.compute_time,
        {k: v for k, v in replay.rejected.items() if v},
        notes,
        wall,
        sources,
        replay.nis,
        replay.nis_dof,
        replay.protection_level,
    )


# ------------------------------------------------------------------ evaluation


@dataclass
class Evaluation:
    bag: Path
    estimates: Estimates
    duration: float  # s of recorded array samples
    steady_after: float
    metrics: dict  # JSON-ready numbers (see evaluate)
    series: dict  # arrays for plots: t, errors, truth, path
    notes: list
    wall_time: float = 0.0

    @property
    def speed(self) -> float:
        """Recorded seconds evaluated per wall second."""
        return self.duration / self.wall_time if self.wall_time > 0 else math.inf


def _deg(s):
    return s.scaled(180.0 / math.pi).as_dict()


def _mm(s):
    return s.scaled(1e3).as_dict()


def _check_evaluate_args(relocalize_with, path, steady_after):
    if relocalize_with is not None:
        loc_tracker.check_name(relocalize_with, '--relocalize')
    if path is not None and path not in PATH_MODES:
        raise ValueError(f'--path must be one of {PATH_MODES}, got {path!r}')
    if not (math.isfinite(steady_after) and steady_after >= 0.0):
        raise ValueError(f'--steady-after must be >= 0 s, got {steady_after!r}')


def _topics(truth_topic, relocalize_with, path):
    """(topics to read, topics the bag must have) for the estimates and references asked."""
    wanted = {truth_topic, PROBE_TARGET}
    if relocalize_with:
        wanted |= set(RELOCALIZE_INPUTS) | set(RELOCALIZE_OPTIONAL)
        required = list(RELOCALIZE_INPUTS)
    else:
        wanted.add(PROBE_STATE)
        required = [PROBE_STATE]
    if path is not None:
        required.append(PROBE_TARGET)
    return wanted, required


def _stage(progress, label):
    """progress(label, done, total) as a (done, total) callback; None without progress."""
    return (lambda d, n: progress(label, d, n)) if progress else None


def _run_metrics(bag_path, est, params_file, steady_after):
    """The metrics of the estimates themselves: count, validity, rate, update time."""
    t = est.t
    duration = float(t[-1] - t[0])
    metrics = {
        'bag': str(bag_path),
        'estimates': est.source,
        'filter': est.filter,
        'params_file': str(params_file) if params_file else None,
        'samples': len(est),
        'valid': int(est.valid.sum()),
        'valid_fraction': float(est.valid.mean()),
        'duration_s': duration,
        'estimate_rate_hz': float(est.valid.sum() / duration) if duration > 0 else math.nan,
        'steady_after_s': float(steady_after),
        'first_valid_s': float(t[est.valid][0] - t[0]) if est.valid.any() else None,
        'rejected_inputs': est.rejected,
    }
    ct = est.compute_time[np.isfinite(est.compute_time)]
    if ct.size:
        metrics['update_time_ms'] = {'mean': float(ct.mean() * 1e3), 'max': float(ct.max() * 1e3)}
    return metrics


def consistency_metrics(est: Estimates) -> dict[str, Any]:
    """What needs no reference: the count of each status, and over the valid estimates with
    an innovation the NIS (normalized innovation squared): its mean per degree of freedom
    (1 for a consistent filter) and the share of samples above the chi2 99 % quantile of
    their dof (0.01 for a consistent filter). Estimates read from /probe/state carry no dof:
    only the NIS mean then."""
    names, counts = np.unique(np.asarray(est.status, dtype=str), return_counts=True)
    out: dict[str, Any] = {'status_counts': {str(k): int(c) for k, c in zip(names, counts)}}
    if est.nis is None:
        return out
    nis = np.asarray(est.nis, dtype=float)
    use = est.valid & np.isfinite(nis)
    if est.nis_dof is None:
        use &= nis > 0.0  # /probe/state carries 0 for "none"
        out['nis_mean'] = float(nis[use].mean()) if use.any() else None
        out['nis_samples'] = int(use.sum())
        return out
    from scipy.stats import chi2

    dof = np.asarray(est.nis_dof, dtype=float)
    use &= dof > 0
    out['nis_samples'] = int(use.sum())
    if use.any():
        out['nis_per_dof_mean'] = float(np.mean(nis[use] / dof[use]))
        out['nis_above_chi2_99_fraction'] = float(np.mean(nis[use] > chi2.ppf(0.99, dof[use])))
    return out


def _steady_state(ts, errors, steady_after, t_start, unit):
    """Summary of the errors after steady_after s (unit: _mm or _deg)."""
    return unit(eval_metrics.steady_state(ts, errors, steady_after, t_start))


def _protection(est, use, e_p):
    """The protection level's coverage over the valid estimates matched to truth: the share
    whose position error e_p (m) exceeds the level (target 1 %) and the median level (mm);
    None for estimates that carry no level (a bag recorded before ProbeState had one)."""
    if est.protection_level is None:
        return None
    exceeded, median = coverage(e_p, est.protection_level[use])
    return {'exceeded_fraction': exceeded, 'median_level_mm': 1e3 * median}


def _truth_metrics(bag, est, truth_topic, steady_after, series, notes):
    """Position and rotation error against the ground truth, per axis as Table I, and in
    steady state; None when no valid estimate matches a truth sample."""
    t, t_start = est.t, float(est.t[0])
    tt, pt, qt = _poses_lenient(bag[truth_topic])
    dt = np.diff(tt)
    tol = max(0.6 * float(np.median(dt)) if dt.size else 0.01, 1e-3)
    idx = eval_metrics.match_nearest(t, tt, tol)
    use = est.valid & (idx >= 0)
    series['truth_position'] = pt
    series['truth_t'] = tt - t_start
    if not use.any():
        notes.append(f'no valid estimate within {tol:.3g} s of a {truth_topic} sample')
        return None
    Rt = bag_read.rotations(qt[idx[use]])
    e_p = eval_metrics.position_error(est.position[use], pt[idx[use]])
    e_r = eval_metrics.rotation_error(est.R[use], Rt)
    d_p, d_rpy = eval_metrics.per_axis_errors(est.position[use], pt[idx[use]], est.R[use], Rt)
    ts = t[use]
    pm, ps = eval_metrics.mean_std(d_p * 1e3)
    rm, rs = eval_metrics.mean_std(np.degrees(d_rpy))
    series.update(
        err_t=ts - t_start,
        position_error=e_p,
        rotation_error=e_r,
        per_axis_position=d_p,
        per_axis_rpy=d_rpy,
    )
    return {
        'topic': truth_topic,
        'matched': int(use.sum()),
        'tolerance_s': tol,
        'protection': _protection(est, use, e_p),
        'position_error_mm': _mm(eval_metrics.summarize(e_p)),
        'rotation_error_deg': _deg(eval_metrics.summarize(e_r)),
        'per_axis': {
            'position_mm': {a: [float(pm[k]), float(ps[k])] for k, a in enumerate('xyz')},
            'orientation_deg': {
                a: [float(rm[k]), float(rs[k])] for k, a in enumerate(('roll', 'pitch', 'yaw'))
            },
        },
        'steady_state': {
            'position_error_mm': _steady_state(ts, e_p, steady_after, t_start, _mm),
            'rotation_error_deg': _steady_state(ts, e_r, steady_after, t_start, _deg),
        },
    }


def _lateral_offset(bag_path, path, p_d, series):
    """The distance from the desired path (path 'bag': the targets' polyline; 'line': the
    line fitted to them) as a function of positions; the path drawn goes into series."""
    if path == 'bag':
        poly = eval_metrics.simplify_path(p_d)
        series['path'] = poly
        return lambda pts: eval_metrics.lateral_offset(pts, poly)
    try:
        origin, direction = eval_metrics.fit_line(p_d)
    except ValueError as exc:
        raise BagError(
            f'{bag_path}: --path line: {PROBE_TARGET} targets do not define a line ({exc})'
        ) from None
    s = (p_d - origin) @ direction
    series['path'] = origin + np.outer([s.min(), s.max()], direction)
    return lambda pts: eval_metrics.line_offset(pts, origin, direction)


def _path_metrics(bag, bag_path, est, path, steady_after, series, notes):
    """Lateral offset from the desired path and magnet-axis angle to the target's, and in
    steady state; None when no valid estimate follows a target."""
    t, t_start = est.t, float(est.t[0])
    tg = bag[PROBE_TARGET]
    p_d = np.asarray(tg['position'], dtype=float)
    m_d = np.asarray(tg['magnet_axis'], dtype=float)
    offset = _lateral_offset(bag_path, path, p_d, series)
    j = eval_metrics.match_previous(t, tg.stamp)
    use = est.valid & (j >= 0)
    if not use.any():
        notes.append(f'no valid estimate at or after the first {PROBE_TARGET}')
        return None
    lat = offset(est.position[use])
    ang = eval_metrics.axis_error(est.magnet_axis[use], m_d[j[use]])
    ts = t[use]
    series.update(path_t=ts - t_start, lateral_offset=lat, axis_error=ang)
    return {
        'mode': path,
        'targets': len(tg),
        'matched': int(use.sum()),
        'lateral_offset_mm': _mm(eval_metrics.summarize(lat)),
        'axis_error_deg': _deg(eval_metrics.summarize(ang)),
        'steady_state': {
            'lateral_offset_mm': _steady_state(ts, lat, steady_after, t_start, _mm),
            'axis_error_deg': _steady_state(ts, ang, steady_after, t_start, _deg),
        },
    }


def evaluate(
    bag_path: str | os.PathLike[str],
    relocalize_with: str | None = None,
    *,
    params_file: str | os.PathLike[str] | None = None,
    steady_after: float = 0.0,
    path: str | None = None,
    progress: Callable[[str, int, int], object] | None = None,
    truth_topic: str = GROUND_TRUTH,
) -> Evaluation:
    """Read the bag, take or recompute the estimates, and compute every metric that the
    bag's reference data allows: against the ground truth (position and rotation error,
    Table I per axis, steady state) and, with path='line' | 'bag', against /probe/target
    (lateral offset and magnet-axis angle, steady state)."""
    wall0 = time.perf_counter()
    _check_evaluate_args(relocalize_with, path, steady_after)
    options, ignored = load_params(params_file) if params_file else ({}, [])
    notes = [f'parameters ignored (not pipeline options): {", ".join(ignored)}'] if ignored else []
    if relocalize_with is None and options.get('filter'):
        relocalize_with = options['filter']
    wanted, required = _topics(truth_topic, relocalize_with, path)
    bag = bag_read.read_bag(
        bag_path, sorted(wanted), required=required, progress=_stage(progress, 'reading')
    )
    if relocalize_with:
        stage = _stage(progress, f'relocalizing ({relocalize_with})')
        est = relocalize(bag, relocalize_with, options, stage)
    else:
        est = bag_estimates(bag)
    notes += est.notes
    if len(est) == 0:
        raise BagError(f'{bag_path}: no estimates to evaluate')
    metrics = _run_metrics(bag_path, est, params_file, steady_after)
    series = {'t': est.t - float(est.t[0]), 'valid': est.valid, 'position': est.position}
    metrics['sources'] = dict(est.sources)
    metrics['consistency'] = consistency_metrics(est)
    if truth_topic in bag:
        truth = _truth_metrics(bag, est, truth_topic, steady_after, series, notes)
        if truth is not None:
            metrics['truth'] = truth
    else:
        notes.append(
            f'no {truth_topic} in the bag (a real-rig run): the error against the truth is not '
            'available; reported: the estimates, their status and consistency'
            + ('' if path else ' (--path adds the error against /probe/target)')
        )
    if path is not None:
        tracking = _path_metrics(bag, bag_path, est, path, steady_after, series, notes)
        if tracking is not None:
            metrics['path'] = tracking
    wall = time.perf_counter() - wall0
    duration = metrics['duration_s']
    metrics['wall_time_s'] = wall
    metrics['relocalize_wall_time_s'] = est.wall_time
    metrics['speed_x_realtime'] = duration / wall if wall > 0 else None
    metrics['notes'] = notes
    return Evaluation(
        Path(bag_path), est, duration, float(steady_after), metrics, series, notes, wall
    )
