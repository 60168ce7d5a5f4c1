"""localization_node: the probe's 6-DOF pose from the array and the IMU (paper Algorithm 1).

Subscribes /array/field, /imu/data, /actuator/pose, the latched /array/geometry (the sensor
positions, full scale and noise of the array in use: sensor_array_node and sim_node publish
it, so a 4x4 or irregular array needs no edit of the rig file; until it comes, and without
it, the rig file's array is used; a sensor count other than the rig file's is said on
/diagnostics) and the latched /array/background when `background_source` is "topic";
publishes /probe/state (with `valid`, docs/validity.md),
/probe/pose (valid estimates only) and /diagnostics.
Services: <calibrate_background> averages /array/field with no magnets present and, when the
result is a plausible background (loc_background.implausible_background), adopts it, saves it
and publishes it latched; <reset> forgets the filter and all time state and restarts from a
global least-squares fix. An input stamp (or the node's clock) jumping back more than
time_jump_tolerance does the same, counted on /diagnostics (robot_localization's
reset-on-time-jump). The math is matatee_core.localization.pipeline.LocalizationPipeline; this node
converts and reports.
"""

from __future__ import annotations

import inspect
import math
import time
from collections import deque
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import JumpThreshold
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import Imu
from std_msgs.msg import String
from std_srvs.srv import Trigger

from matatee_common import conversions as cv
from matatee_common import diagnostics as diag
from matatee_common import qos, topics
from matatee_common.params import (
    Parameters,
    config_file,
    config_from,
    declare_from,
    read_file,
    run_node,
)
from matatee_core import config as core_config
from matatee_core.localization import tracker as loc_tracker
from matatee_core.localization.actuator_track import WAIT as ACTUATOR_WAIT
from matatee_core.localization.actuator_track import ActuatorTrack
from matatee_core.localization.background import (
    BackgroundAccumulator,
    BackgroundLimits,
    check_array_sample,
    implausible_background,
)
from matatee_core.localization.filter_team import TeamFilter
from matatee_core.localization.pipeline import LocalizationPipeline
from matatee_core.localization.robust_weights import ROBUST_KINDS
from matatee_core.localization.separation import ActuatorParams
from matatee_core.localization.validity import HealthConfig, time_went_back
from matatee_msgs.msg import ArrayGeometry, BackgroundField, ProbeState, SensorArrayField
from matatee_msgs.srv import CalibrateBackground

_STATUS = {
    'INITIALIZING': ProbeState.STATUS_INITIALIZING,
    'TRACKING': ProbeState.STATUS_TRACKING,
    'DEGRADED': ProbeState.STATUS_DEGRADED,
    'LOST': ProbeState.STATUS_LOST,
}
_INPUTS = ('array', 'imu', 'actuator_pose')  # the stamped input streams
BACKGROUND_PREFIX = 'background_'  # BackgroundLimits' parameters


# team.<name> parameters: TeamFilter keyword -> (default, min, max, description, choices); the
# defaults are TeamFilter's own; a number has a range, a string its choices.
_TEAM_DEFAULTS = inspect.signature(TeamFilter).parameters
TEAM_FILTER_PARAMETERS = {
    name: (
        float(_TEAM_DEFAULTS[name].default) if choices is None else _TEAM_DEFAULTS[name].default,
        lo,
        hi,
        text,
        choices,
    )
    for name, lo, hi, text, choices in (
        (
            'accel_noise',
            0.0,
            1e3,
            'm^2/s^3, white-acceleration spectral density of the constant-velocity '
            'model (larger: less lag, more noise)',
            None,
        ),
        ('velocity_time_constant', 1e-3, 1e3, 's, decay of the velocity state toward zero', None),
        ('imu_tilt_noise', 1e-6, 1.0, 'rad, std of the IMU roll/pitch as a measurement', None),
        (
            'capsule_model_error',
            0.0,
            1.0,
            'relative error of the capsule dipole model at a sensor',
            None,
        ),
        (
            'actuator_model_error',
            0.0,
            1.0,
            'relative error of the subtracted actuator field at a sensor',
            None,
        ),
        (
            'robust',
            None,
            None,
            'per-sensor robust weighting of the update (loc_robust_weights): "none", "huber" '
            'or "student_t"',
            ROBUST_KINDS,
        ),
        (
            'robust_threshold',
            1e-3,
            1e2,
            "sigmas, the robust weighting's threshold c on a sensor's normalized residual",
            None,
        ),
        (
            'capsule_moment_std',
            0.0,
            0.5,
            'relative, prior std of the capsule moment-scale state; 0 = not estimated',
            None,
        ),
        (
            'actuator_moment_std',
            0.0,
            0.5,
            'relative, prior std of the actuator moment-scale state; 0 = not estimated',
            None,
        ),
        (
            'moment_time_constant',
            1.0,
            1e5,
            's, correlation time of the moment-scale states (temperature drift)',
            None,
        ),
        (
            'background_offset_std',
            0.0,
            1e-4,
            'T, prior std of the uniform background-offset states; 0 = not estimated',
            None,
        ),
        (
            'background_time_constant',
            1.0,
            1e5,
            's, correlation time of the background-offset states',
            None,
        ),
    )
}


class LocalizationNode(Node):
    def __init__(self):
        super().__init__('localization_node')
        P = self.params = Parameters(self)
        self._declare_parameters(P)
        self._load_rig_and_background(P)
        self._create_interfaces(P)
        self._init_counters(P)
        self._watch_clock(P)
        self.last_estimate = None
        self.calibration = None  # (accumulator, Future, deadline) while the service runs
        self.create_timer(0.5, self._calibration_watchdog)
        self.diagnostics = diag.DiagnosticsPublisher(self, self.collect_diagnostics)
        self.get_logger().info(f'filter {P.filter!r}, background from {P.background_source}')

    def _declare_parameters(self, P):
        """Every parameter, documented (config/localization_node.yaml holds the values)."""
        P.declare(
            'filter',
            'team',
            'tracker (loc_tracker): ' + loc_tracker.describe(),
            choices=loc_tracker.names(),
            read_only=True,
        )
        P.declare('rig_file', '', 'rig description YAML; empty = config/rig.yaml', read_only=True)
        P.declare(
            'background_source',
            'topic',
            '"topic": latched /array/background; "file": background_file; "collect": average '
            'background_samples frames at start (no magnets present)',
            choices=('topic', 'file', 'collect'),
            read_only=True,
        )
        P.declare(
            'background_file',
            '',
            'background .npz/.yaml (background_source "file"; calibration output)',
            read_only=True,
        )
        P.declare(
            'background_samples',
            200,
            'frames averaged by "collect" and by the calibration service',
            lo=1,
            hi=100000,
            read_only=True,
        )
        P.declare(
            'background_save_path',
            'bags/background.npz',
            'where the calibration service writes the background (relative: to the working dir)',
        )
        P.declare(
            'calibration_file',
            '',
            'rig calibration (matatee calibrate): sensor gains/misalignment, actuator '
            'Br, capsule moment; empty = none (the nominal rig.yaml values)',
            read_only=True,
        )
        P.declare(
            'subtract_actuator',
            True,
            'subtract the actuator field (cylinder model) from each sample',
            read_only=True,
        )
        # validity thresholds (docs/validity.md) and background checks: from the core dataclasses
        declare_from(P, HealthConfig)
        declare_from(P, BackgroundLimits, BACKGROUND_PREFIX)
        P.declare(
            'actuator_wait',
            ACTUATOR_WAIT,
            's; an array sample newer than the newest actuator pose waits up to '
            'this (in array time) for a pose at or after its stamp; 0 = extrapolate at once',
            lo=0.0,
            hi=0.5,
            read_only=True,
        )
        P.declare(
            'frame_id', topics.WORLD_FRAME, 'frame of the published pose ({W})', read_only=True
        )
        P.declare(
            'queue_size',
            qos.SENSOR.depth,
            'samples each input subscription queues while the node is busy '
            '(a first global LS takes ~0.1-1 s); a full queue drops its oldest',
            lo=1,
            hi=100000,
            read_only=True,
        )
        # The team filter's noise model (loc_filter_team.TeamFilter; ignored by "paper" and "ls").
        for name, (default, lo, hi, text, choices) in TEAM_FILTER_PARAMETERS.items():
            P.declare(f'team.{name}', default, text, lo=lo, hi=hi, choices=choices, read_only=True)

    def _load_rig_and_background(self, P):
        """The rig, its calibration, the health and background limits, and the pipeline when
        the background comes from a file or is collected here."""
        self.rig = core_config.load_rig(config_file(P.rig_file, 'rig.yaml'))
        self._use_geometry(
            self.rig.array.positions,
            self.rig.array.full_scale,
            self.rig.array.noise_std,
            f'rig file {self.rig.source}',
        )
        self._background_msg = None  # the latest /array/background, for a geometry to come
        self.pipeline = None
        self._last_pose_t = None
        self._background_from_file = None  # published latched once the publisher exists
        self._load_calibration(P.calibration_file)
        self.health = config_from(P, HealthConfig)
        self.background_limits = config_from(P, BackgroundLimits, BACKGROUND_PREFIX)
        # A calibration of another array than the rig file's (a 4x4 one): no pipeline until
        # its /array/geometry comes.
        cal = self.sensor_calibration
        need = self.n if cal is None else cal.n_sensors
        self.waiting_for = (
            'waiting for /array/background'
            if need == self.n
            else f'waiting for a {topics.ARRAY_GEOMETRY} of {need} sensors (calibration_file '
            f'has {need}, the rig file {self.n})'
        )
        if P.background_source == 'file':
            acc = read_file(
                'background_file', P.background_file, BackgroundAccumulator.load, n_sensors=need
            )
            self._background_from_file = acc
            if need == self.n:
                self._make_pipeline(acc, f'file {P.background_file}')
        elif P.background_source == 'collect' and need == self.n:
            self._make_pipeline(None, 'collecting')

    def _create_interfaces(self, P):
        """Publishers (the calibration in force latched), subscriptions and services."""
        self.pub_state = self.create_publisher(ProbeState, topics.PROBE_STATE, qos.STATE)
        self.pub_pose = self.create_publisher(
            PoseWithCovarianceStamped, topics.PROBE_POSE, qos.STATE
        )
        self.pub_background = self.create_publisher(
            BackgroundField, topics.ARRAY_BACKGROUND, qos.LATCHED
        )
        acc = self._background_from_file
        if acc is not None:
            # Latched, so a bag of the run carries the background its estimates used.
            self.pub_background.publish(
                cv.background_msg(
                    time.time(), acc.mean, acc.std, acc.frames, f'file {P.background_file}'
                )
            )
        if self.calibration_text is not None:
            # Latched, so every bag of the run carries the calibration its estimates used.
            self.pub_calibration = self.create_publisher(
                String, topics.RIG_CALIBRATION, qos.LATCHED
            )
            self.pub_calibration.publish(String(data=self.calibration_text))
        inputs = qos.sensor(P.queue_size)
        self.create_subscription(SensorArrayField, topics.ARRAY_FIELD, self.on_array, inputs)
        self.create_subscription(Imu, topics.IMU, self.on_imu, inputs)
        self.create_subscription(PoseStamped, topics.ACTUATOR_POSE, self.on_actuator, inputs)
        if P.background_source == 'topic':
            self.create_subscription(
                BackgroundField, topics.ARRAY_BACKGROUND, self.on_background, qos.LATCHED
            )
        self.create_subscription(
            ArrayGeometry, topics.ARRAY_GEOMETRY, self.on_geometry, qos.LATCHED
        )
        # Its own callback group: while the service coroutine waits for frames, the default
        # (mutually exclusive) group must stay free to deliver them.
        self.create_service(
            CalibrateBackground,
            topics.CALIBRATE_BACKGROUND,
            self.on_calibrate,
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        self.create_service(Trigger, topics.RESET_LOCALIZATION, self.on_reset)

    def _init_counters(self, P):
        """Queues, counters and the actuator track the callbacks and diagnostics share."""
        self.throttle = diag.Throttle(2.0)
        self.rejected = {
            'array': 0,
            'imu': 0,
            'actuator_pose': 0,
            'background': 0,
            'geometry': 0,
        }
        self.last_rejection = ''
        self.latency = deque(maxlen=2000)
        # Poses interpolated to each array stamp: at 0.25 m/s an 8 ms old pose is 2 mm off.
        self.actuator_track = ActuatorTrack(P.actuator_timeout)
        # Array samples waiting for the actuator pose of their instant (arrival order kept):
        # extrapolating the pose 8 ms at 0.1 m/s is 1 mm of actuator, percent of its field.
        self._waiting = deque()
        self.waited = {'samples': 0, 'timed_out': 0, 'max_wait_s': 0.0}
        self.compute = deque(maxlen=2000)
        self.status_counts = {k: 0 for k in _STATUS}
        self.invalid_states = 0
        # Time going backwards: the newest stamp of each input stream, restarts so far.
        self._newest = dict.fromkeys(_INPUTS)
        self.time_resets = 0
        self.last_time_reset = ''
        self.refused_backgrounds = 0

    def _watch_clock(self, P):
        """A jump back of the clock (a bag replayed again, a sim restart) restarts the timeline."""
        self._clock_jumps = self.get_clock().create_jump_callback(
            JumpThreshold(
                min_forward=None,
                on_clock_change=False,
                min_backward=Duration(nanoseconds=-max(int(P.time_jump_tolerance * 1e9), 1)),
            ),
            post_callback=self._on_clock_jump,
        )

    # ---------------------------------------------------------------- setup
    def _load_calibration(self, path):
        """Sensor correction, actuator remanence and capsule moment from a calibration file."""
        self.sensor_calibration = None
        self.calibration_text = None
        self.actuator_remanence = self.rig.actuator.remanence
        self.capsule_moment = self.rig.capsule.moment
        if not path:
            return
        from matatee_core.calibration import file as calib_file

        cal_path = calib_file.calibration_path(path)
        raw = calib_file.load_calibration(cal_path)
        # its own sensor count: the array in use may be another than the rig file's
        n = self.n if 'sensors' in raw.nominal else len(raw.sensor_ids)
        self.capsule_moment, self.actuator_remanence, self.sensor_calibration, cal = (
            calib_file.localization_terms(raw, self.rig, n, str(cal_path))
        )
        self.calibration_text = calib_file.calibration_text(cal)
        self.get_logger().info(
            f'calibration {cal_path} ({cal.date}, from {cal.source_bag or "design values"}): '
            f'sensors {"fitted" if self.sensor_calibration is not None else "nominal"}, '
            f'actuator Br {self.actuator_remanence:.4f} T, |m_c| {self.capsule_moment:.3f} A m^2'
        )

    def _make_pipeline(self, background, source):
        P = self.params
        actuator = None
        if P.subtract_actuator:
            a = self.rig.actuator
            actuator = ActuatorParams.from_dimensions(
                a.dimensions[0], a.dimensions[1], self.actuator_remanence
            )
        self.pipeline = LocalizationPipeline(
            self.sensors,
            self.capsule_moment,
            filter=P.filter,
            background=background,
            calibration=self.sensor_calibration,
            background_samples=P.background_samples,
            actuator=actuator,
            full_scale=self.full_scale,
            sensor_noise=self.noise_std,
            workspace_lo=self.rig.probe_workspace.lo,
            workspace_hi=self.rig.probe_workspace.hi,
            health=self.health,
            filter_options=self.team_options() if P.filter == 'team' else None,
        )
        self.background_source = source
        self._last_pose_t = None  # the new pipeline has seen no actuator pose yet

    def team_options(self):
        """TeamFilter keyword arguments from the team.* parameters."""
        return {name: getattr(self.params, f'team.{name}') for name in TEAM_FILTER_PARAMETERS}

    def _reject(self, kind, exc):
        self.rejected[kind] += 1
        self.last_rejection = f'{kind}: {exc}'
        if self.throttle(kind):
            self.get_logger().error(
                f'rejected {kind} message: {exc} ({self.rejected[kind]} so far)'
            )

    # ---------------------------------------------------------------- time
    def _clear_time_state(self):
        """Forget the filter and every queue and stamp: the pipeline (filter, IMU history,
        latest inputs), the actuator poses, the samples waiting for theirs."""
        if self.pipeline is not None:
            self.pipeline.reset(clear_inputs=True)
        self.actuator_track.clear()
        self._waiting.clear()
        self._last_pose_t = None
        self._newest = dict.fromkeys(_INPUTS)

    def _restart_timeline(self, why):
        """Time went backwards: restart on the new timeline, count it, say so (WARN, once per
        jump; throttled if jumps keep coming, e.g. two publishers with different clocks)."""
        self.time_resets += 1
        self.last_time_reset = why
        self._clear_time_state()
        if self.throttle('time_reset'):
            self.get_logger().warn(
                f'time went backwards: {why}; filter and queues reset, localization '
                f'restarts on the new timeline ({self.time_resets} so far)'
            )

    def _stamp_seen(self, stream, t):
        """Check an input stamp against its stream's newest: a jump back restarts."""
        newest = self._newest[stream]
        if time_went_back(t, newest, self.health.time_jump_tolerance):
            self._restart_timeline(
                f'{stream} stamp {t:.6f} s is {newest - t:.3f} s before the previous one'
            )
            newest = None
        self._newest[stream] = t if newest is None else max(newest, t)

    def _on_clock_jump(self, jump):
        self._restart_timeline(f'the node clock jumped back {-jump.delta.nanoseconds * 1e-9:.3f} s')

    # ---------------------------------------------------------------- geometry
    def _use_geometry(self, sensors, full_scale, noise_std, source):
        """The array the node localizes with: sensor positions (N, 3) m in {W}, full scale T,
        per-axis noise std T, and where they came from; a count other than the rig file's is
        kept as the note /diagnostics shows."""
        self.sensors = np.array(sensors, dtype=float)
        self.n = int(self.sensors.shape[0])
        self.full_scale, self.noise_std = float(full_scale), float(noise_std)
        self.geometry_source = source
        rig_n = self.rig.array.count
        self.geometry_note = (
            ''
            if self.n == rig_n
            else f'{topics.ARRAY_GEOMETRY} has {self.n} sensors, the rig file {rig_n}: '
            'the message is used'
        )

    def on_geometry(self, msg: ArrayGeometry):
        try:
            sensors = cv.geometry_positions(msg)
        except cv.MessageError as exc:
            return self._reject('geometry', exc)
        # 0 (unset) full scale or noise: the rig file's
        full_scale = msg.full_scale if msg.full_scale > 0.0 else self.rig.array.full_scale
        noise = msg.noise_std if msg.noise_std > 0.0 else self.rig.array.noise_std
        same = (
            sensors.shape == self.sensors.shape
            and np.array_equal(sensors, self.sensors)
            and (full_scale, noise) == (self.full_scale, self.noise_std)
        )
        if same:
            self.geometry_source = f'{topics.ARRAY_GEOMETRY} (as the rig file)'
            return
        cal = self.sensor_calibration
        if cal is not None and cal.n_sensors != len(sensors):
            return self._reject(
                'geometry',
                f'{len(sensors)} sensors, calibration_file has {cal.n_sensors}: '
                'geometry not adopted',
            )
        if self.params.background_source == 'file':
            try:
                acc = BackgroundAccumulator.load(
                    self.params.background_file, n_sensors=len(sensors)
                )
            except (OSError, ValueError) as exc:
                return self._reject('geometry', f'background_file: {exc}; geometry not adopted')
        self._use_geometry(sensors, full_scale, noise, topics.ARRAY_GEOMETRY)
        self.waiting_for = 'waiting for /array/background'
        self._clear_time_state()
        self.last_estimate = None
        if self.params.background_source == 'file':
            self._make_pipeline(acc, f'file {self.params.background_file}')
        elif self.params.background_source == 'collect':
            self._make_pipeline(None, 'collecting')
        else:
            self.pipeline = None  # a background of this array's sensor count is needed
            if self._background_msg is not None:
                self.on_background(self._background_msg)
        level = self.get_logger().warn if self.geometry_note else self.get_logger().info
        level(
            f'array geometry from {topics.ARRAY_GEOMETRY}: {self.n} sensors'
            + (f' ({self.geometry_note})' if self.geometry_note else '')
        )

    # ---------------------------------------------------------------- inputs
    def on_background(self, msg: BackgroundField):
        self._background_msg = msg
        try:
            field = cv.background_to_numpy(msg, expected_count=self.n)
        except cv.MessageError as exc:
            return self._reject('background', exc)
        self._make_pipeline(field, f'topic ({msg.source})')
        self.get_logger().info(f'background adopted from {topics.ARRAY_BACKGROUND} ({msg.source})')

    def on_imu(self, msg: Imu):
        if self.pipeline is None:
            return
        try:
            t, accel, gyro, roll, pitch = cv.imu_to_numpy(msg)
        except ValueError as exc:
            return self._reject('imu', exc)
        self._stamp_seen('imu', t)
        try:
            self.pipeline.on_imu(t, accel, gyro, roll, pitch)
        except ValueError as exc:
            self._reject('imu', exc)

    def on_actuator(self, msg: PoseStamped):
        frame = msg.header.frame_id
        if frame not in ('', topics.WORLD_FRAME):
            return self._reject(
                'actuator_pose', f'frame_id {frame!r} is not {topics.WORLD_FRAME!r} ({{W}})'
            )
        try:
            p, R = cv.pose_to_numpy(msg.pose, 'actuator pose')
            t = cv.stamp_to_sec(msg.header.stamp)
        except ValueError as exc:
            return self._reject('actuator_pose', exc)
        self._stamp_seen('actuator_pose', t)
        try:
            self.actuator_track.add(t, p, R)
        except ValueError as exc:
            self._reject('actuator_pose', exc)
        self._flush_waiting()

    def _must_wait(self, t):
        """Whether an array sample at t waits for a newer actuator pose (the actuator is
        subtracted and ActuatorTrack.awaits(t))."""
        P = self.params
        return P.subtract_actuator and P.actuator_wait > 0.0 and self.actuator_track.awaits(t)

    def _flush_waiting(self, newest_array_t=None):
        """Process waiting samples, oldest first, whose pose has come or whose wait is over
        (a newer array sample is more than actuator_wait past it)."""
        while self._waiting:
            msg, t, field, status, arrival = self._waiting[0]
            overdue = newest_array_t is not None and newest_array_t - t > self.params.actuator_wait
            pending = self._must_wait(t)
            if pending and not overdue:
                return
            self._waiting.popleft()
            if pending:
                self.waited['timed_out'] += 1
            self._localize(msg, t, field, status, arrival)

    def on_array(self, msg: SensorArrayField):
        arrival = time.perf_counter()
        try:
            t, field, status, _ = cv.array_field_to_numpy(msg, expected_count=self.n)
            # whole-sample check first: a malformed sample must not move the stream's time
            # (a NaN frame stamped ahead would make every good one after it "go back")
            check_array_sample(field, status, self.n)
        except ValueError as exc:
            return self._reject('array', exc)
        if self.calibration is not None:
            self._calibration_sample(field, status)
        if self.pipeline is None:
            return self._publish_waiting(msg.header.stamp, self.waiting_for)
        self._stamp_seen('array', t)
        pending = self._must_wait(t)
        if self._waiting or pending:
            self.waited['samples'] += pending
            self._waiting.append((msg, t, field, status, arrival))
            self._flush_waiting(newest_array_t=t)
            return
        self._localize(msg, t, field, status, arrival)

    def _localize(self, msg, t, field, status, arrival):
        self.waited['max_wait_s'] = max(self.waited['max_wait_s'], time.perf_counter() - arrival)
        cpu0 = time.process_time()
        try:
            pose = self.actuator_track.at(t)
            if pose is not None and (self._last_pose_t is None or pose[0] > self._last_pose_t):
                self.pipeline.on_actuator_pose(*pose)
                self._last_pose_t = pose[0]
            est = self.pipeline.on_array(t, field, status)
        except ValueError as exc:
            return self._reject('array', exc)
        compute = time.process_time() - cpu0
        self._publish(msg.header.stamp, est, arrival, compute)

    # ---------------------------------------------------------------- outputs
    def _publish_waiting(self, stamp, why):
        out = ProbeState()
        out.header.stamp = stamp
        out.header.frame_id = self.params.frame_id
        out.status = ProbeState.STATUS_INITIALIZING
        out.status_message = why
        out.filter = self.params.filter
        out.pose.orientation.w = 1.0
        out.covariance = [0.0] * 16
        out.protection_level = math.inf
        self.pub_state.publish(out)

    def _publish(self, stamp, est, arrival, compute):
        status = est.reported_status
        self.status_counts[status] += 1
        self.invalid_states += not est.valid
        self.last_estimate = est
        out = ProbeState()
        out.header.stamp = stamp
        out.header.frame_id = self.params.frame_id
        out.status = _STATUS[status]
        out.valid = bool(est.valid)
        out.status_message = '; '.join([r for r in (est.reason, *est.degraded_reasons) if r])
        out.filter = est.filter
        have_pose = bool(np.all(np.isfinite(est.position)) and np.all(np.isfinite(est.R)))
        if have_pose:
            out.pose = cv.numpy_to_pose(est.position, est.R)
            out.heading = cv.to_vector3(est.heading)
            out.magnet_axis = cv.to_vector3(est.magnet_axis)
            out.roll, out.pitch, out.yaw = float(est.roll), float(est.pitch), float(est.yaw)
        else:
            out.pose.orientation.w = 1.0
        cov = np.asarray(est.covariance, dtype=float)
        out.covariance = (
            cov.ravel().tolist() if cov.shape == (4, 4) and np.all(np.isfinite(cov)) else [0.0] * 16
        )
        pl = float(est.protection_level)
        out.protection_level = pl if math.isfinite(pl) else math.inf
        out.residual_rms = float(est.residual_rms) if math.isfinite(est.residual_rms) else 0.0
        out.nis = float(est.nis) if math.isfinite(est.nis) else 0.0
        out.sensors_used = int(est.sensors_used)
        out.compute_time = float(compute)
        out.latency = float(time.perf_counter() - arrival)
        self.pub_state.publish(out)
        self.latency.append(out.latency)
        self.compute.append(compute)
        if have_pose and est.valid:
            self.pub_pose.publish(self._pose_with_covariance(stamp, out, cov))

    def _pose_with_covariance(self, stamp, state, cov4):
        """PoseWithCovarianceStamped: 6x6 over (x y z, rotation about X Y Z); the position and
        yaw block from the filter; roll/pitch variance from the IMU's tilt error (assumed)."""
        msg = PoseWithCovarianceStamped()
        msg.header.stamp = stamp
        msg.header.frame_id = self.params.frame_id
        msg.pose.pose = state.pose
        c = np.zeros((6, 6))
        idx = [0, 1, 2, 5]
        c[np.ix_(idx, idx)] = cov4
        c[3, 3] = c[4, 4] = math.radians(0.3) ** 2
        msg.pose.covariance = c.ravel().tolist()
        return msg

    # ---------------------------------------------------------------- services
    def on_reset(self, request, response):
        if self.pipeline is None:
            response.success, response.message = False, 'no background yet: nothing to reset'
            return response
        self._clear_time_state()
        response.success, response.message = (
            True,
            (
                'reset: filter, queues and time state cleared; '
                're-initializing by global least squares'
            ),
        )
        self.get_logger().info(response.message)
        return response

    async def on_calibrate(self, request, response):
        """Average the next `samples` frames (no magnets present), then adopt, save and
        publish the background. A coroutine: the executor keeps delivering /array/field
        while it waits."""
        if self.calibration is not None:
            response.success, response.message = False, 'a calibration is already running'
            return response
        samples = int(request.samples) or self.params.background_samples
        path = request.save_path or self.params.background_save_path
        done = Future(executor=self.executor)
        deadline = time.monotonic() + samples / max(self.rig.array.rate, 1.0) * 3.0 + 5.0
        self.calibration = (BackgroundAccumulator(self.n, samples), done, deadline)
        self.get_logger().info(f'calibrating the background over {samples} frames')
        acc = await done
        self.calibration = None
        if acc is None:
            response.success = False
            response.message = f'calibration timed out: fewer than {samples} usable frames arrived'
            return response
        problems = implausible_background(
            acc,
            self.background_limits,
            self.rig.earth_field,
            None if self.pipeline is None else self.pipeline.background,
        )
        if problems:
            self.refused_backgrounds += 1
            response.success = False
            response.message = (
                f'refused, nothing changed: the field of {samples} frames is not a plausible '
                f'background (a magnet near the array, or something moving?): '
                + '; '.join(problems)
            )
            self.get_logger().error(response.message)
            return response
        try:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            acc.save(path)
        except OSError as exc:
            response.success, response.message = False, f'cannot write {path}: {exc}'
            return response
        bg = cv.background_msg(time.time(), acc.mean, acc.std, samples, f'service -> {path}')
        self.pub_background.publish(bg)
        self._make_pipeline(acc, f'service ({path})')
        response.success = True
        response.message = f'background of {samples} frames adopted and saved to {path}'
        response.background = bg
        self.get_logger().info(response.message)
        return response

    def _calibration_watchdog(self):
        if (
            self.calibration is not None
            and not self.calibration[1].done()
            and time.monotonic() > self.calibration[2]
        ):
            self.calibration[1].set_result(None)

    def _calibration_sample(self, field, status):
        acc, done, deadline = self.calibration
        if done.done():
            return
        try:
            acc.add(field, status)
        except ValueError as exc:
            self._reject('array', exc)
        if acc.ready:
            done.set_result(acc)
        elif time.monotonic() > deadline:
            done.set_result(None)

    # ---------------------------------------------------------------- diagnostics
    def collect_diagnostics(self):
        yield diag.make_status(
            'localization_node: array geometry',
            diag.WARN if self.geometry_note else diag.OK,
            self.geometry_note or f'{self.n} sensors from {self.geometry_source}',
            {
                'geometry_source': self.geometry_source,
                'geometry_sensors': self.n,
                'rig_file_sensors': self.rig.array.count,
            },
        )
        est = self.last_estimate
        if self.pipeline is None:
            yield diag.make_status('localization_node: estimate', diag.WARN, self.waiting_for)
            return
        status = est.reported_status if est is not None else 'INITIALIZING'
        level = {
            'TRACKING': diag.OK,
            'DEGRADED': diag.WARN,
            'INITIALIZING': diag.WARN,
            'LOST': diag.ERROR,
        }[status]
        lat = np.array(self.latency) if self.latency else np.zeros(1)
        values = {
            'filter': self.params.filter,
            'status': status,
            'background': self.background_source,
            'latency_p50_ms': 1e3 * float(np.percentile(lat, 50)),
            'latency_p99_ms': 1e3 * float(np.percentile(lat, 99)),
            **{f'rejected_{k}': v for k, v in self.rejected.items()},
            **{f'frames_{k.lower()}': v for k, v in self.status_counts.items()},
            # samples that waited for their actuator pose; timeouts were extrapolated
            'actuator_waits': self.waited['samples'],
            'actuator_wait_timeouts': self.waited['timed_out'],
            'actuator_wait_max_ms': 1e3 * self.waited['max_wait_s'],
            'states_invalid': self.invalid_states,
            # restarts on a jump back in time (input stamps or the clock)
            'time_resets': self.time_resets,
            'refused_backgrounds': self.refused_backgrounds,
        }
        if est is not None:
            values.update(
                valid=est.valid,
                sensors_used=est.sensors_used,
                residual_rms_T=est.residual_rms,
                nis=est.nis,
            )
        if self.last_time_reset:
            values['last_time_reset'] = self.last_time_reset
        message = status if est is None else (est.reason or status)
        if est is not None and est.degraded:
            message += ' (degraded: ' + '; '.join(est.degraded_reasons) + ')'
        if self.last_rejection:
            values['last_rejection'] = self.last_rejection
        yield diag.make_status('localization_node: estimate', level, message, values)


def main(args=None):
    return run_node(LocalizationNode, args)
