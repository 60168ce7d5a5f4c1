"""Message <-> numpy conversions, written once for every node (docs/design.md#layout).

Readers validate: a wrong length, a NaN where a number must be, or an unknown sensor count
raises `MessageError` (a ValueError) with what was wrong, so a node can reject the message,
log it throttled, count it on /diagnostics and keep running.
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, Vector3, Wrench
from sensor_msgs.msg import Imu

from matatee_core import rotation
from matatee_msgs.msg import (
    ActuatorCommand,
    ArrayGeometry,
    BackgroundField,
    MagnetParameters,
    ProbeState,
    ProbeTarget,
    SensorArrayField,
)

from .topics import WORLD_FRAME


class MessageError(ValueError):
    """A message that cannot be used; the text says why."""


# ------------------------------------------------------------------ time


def stamp_to_sec(stamp: Time) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def sec_to_stamp(t: float) -> Time:
    if not math.isfinite(t) or t < 0.0:
        raise MessageError(f'time {t!r} s is not a valid stamp')
    sec = int(math.floor(t))
    nsec = int(round((t - sec) * 1e9))
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return Time(sec=sec, nanosec=nsec)


# ------------------------------------------------------------------ geometry primitives


def _finite(values, what):
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise MessageError(f'{what} contains NaN or inf')
    return arr


def vec3(v: Vector3 | Point, what='vector') -> np.ndarray:
    return _finite([v.x, v.y, v.z], what)


def to_vector3(a) -> Vector3:
    a = np.asarray(a, dtype=float)
    return Vector3(x=float(a[0]), y=float(a[1]), z=float(a[2]))


def to_point(a) -> Point:
    a = np.asarray(a, dtype=float)
    return Point(x=float(a[0]), y=float(a[1]), z=float(a[2]))


def unit3(v: Vector3, what='axis') -> np.ndarray:
    a = vec3(v, what)
    n = float(np.linalg.norm(a))
    if not 0.5 < n < 1.5:
        raise MessageError(f'{what} must be a unit vector, has norm {n:.3g}')
    return a / n


def quaternion_to_matrix(q: Quaternion, what='orientation') -> np.ndarray:
    arr = _finite([q.x, q.y, q.z, q.w], what)
    n = float(np.linalg.norm(arr))
    if not 0.5 < n < 1.5:
        raise MessageError(f'{what} quaternion has norm {n:.3g}, not a rotation')
    return rotation.matrix_from_quat(arr / n)


def matrix_to_quaternion(R) -> Quaternion:
    q = rotation.quat_from_matrix(np.asarray(R, dtype=float))
    return Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


def pose_to_numpy(pose: Pose, what='pose'):
    """(p (3,) m, R (3,3)) from a geometry_msgs/Pose."""
    return vec3(pose.position, f'{what}.position'), quaternion_to_matrix(pose.orientation, what)


def numpy_to_pose(p, R) -> Pose:
    return Pose(position=to_point(p), orientation=matrix_to_quaternion(R))


def pose_stamped(t, p, R, frame_id=WORLD_FRAME) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = sec_to_stamp(t)
    msg.header.frame_id = frame_id
    msg.pose = numpy_to_pose(p, R)
    return msg


def wrench(f, tau) -> Wrench:
    return Wrench(force=to_vector3(f), torque=to_vector3(tau))


def wrench_to_numpy(w: Wrench):
    return vec3(w.force, 'force'), vec3(w.torque, 'torque')


# ------------------------------------------------------------------ array


def array_field_to_numpy(msg: SensorArrayField, expected_count: int | None = None):
    """(t s, field (N,3) T, status (N,) uint8, sequence) from /array/field.

    Sensors flagged non-OK may carry any value (they are left out downstream); an OK
    sensor with NaN/inf is a malformed message.
    """
    n3 = len(msg.field)
    n = len(msg.status)
    if n == 0 or n3 != 3 * n:
        raise MessageError(
            f'field has {n3} values for {n} sensor status entries (need 3 per sensor)'
        )
    if expected_count is not None and n != expected_count:
        raise MessageError(f'{n} sensors in the message, the array geometry has {expected_count}')
    field = np.asarray(msg.field, dtype=float).reshape(n, 3)
    status = np.asarray(msg.status, dtype=np.uint8)
    if np.any(status > SensorArrayField.STATUS_STALE):
        raise MessageError(
            f'unknown sensor status value(s) {sorted(set(status[status > 3].tolist()))}'
        )
    ok = status == SensorArrayField.STATUS_OK
    if not np.all(np.isfinite(field[ok])):
        raise MessageError('an OK sensor carries NaN or inf')
    return stamp_to_sec(msg.header.stamp), field, status, int(msg.sequence)


def numpy_to_array_field(t, field, status, sequence, frame_id=WORLD_FRAME) -> SensorArrayField:
    msg = SensorArrayField()
    msg.header.stamp = sec_to_stamp(t)
    msg.header.frame_id = frame_id
    msg.sequence = int(sequence) % (1 << 32)
    msg.field = np.ascontiguousarray(field, dtype=float).ravel().tolist()
    msg.status = bytes(np.asarray(status, dtype=np.uint8).tolist())
    return msg


def geometry_msg(array, t=0.0) -> ArrayGeometry:
    """ArrayGeometry from a matatee_core.config.ArrayConfig."""
    msg = ArrayGeometry()
    msg.header.stamp = sec_to_stamp(t)
    msg.header.frame_id = WORLD_FRAME
    msg.positions = np.asarray(array.positions, dtype=float).ravel().tolist()
    msg.sensor_ids = list(array.sensor_ids)
    msg.lsb = float(array.lsb)
    msg.full_scale = float(array.full_scale)
    msg.noise_std = float(array.noise_std)
    msg.rate = float(array.rate)
    return msg


def geometry_positions(msg: ArrayGeometry) -> np.ndarray:
    if len(msg.positions) == 0 or len(msg.positions) % 3:
        raise MessageError(
            f'ArrayGeometry.positions has {len(msg.positions)} values, not 3 per sensor'
        )
    return _finite(msg.positions, 'ArrayGeometry.positions').reshape(-1, 3)


def background_msg(t, field, std, samples, source) -> BackgroundField:
    msg = BackgroundField()
    msg.header.stamp = sec_to_stamp(t)
    msg.header.frame_id = WORLD_FRAME
    msg.field = np.asarray(field, dtype=float).ravel().tolist()
    msg.std = np.asarray(std, dtype=float).ravel().tolist()
    msg.samples = int(samples)
    msg.source = str(source)
    return msg


def background_to_numpy(msg: BackgroundField, expected_count: int | None = None):
    n3 = len(msg.field)
    if n3 == 0 or n3 % 3 or (expected_count is not None and n3 != 3 * expected_count):
        raise MessageError(f'BackgroundField has {n3} values, expected 3 x {expected_count}')
    return _finite(msg.field, 'BackgroundField.field').reshape(-1, 3)


def magnets_msg(rig, t=0.0) -> MagnetParameters:
    """MagnetParameters from a matatee_core.config.RigConfig."""
    msg = MagnetParameters()
    msg.header.stamp = sec_to_stamp(t)
    msg.header.frame_id = WORLD_FRAME
    for prefix, mag in (('capsule', rig.capsule), ('actuator', rig.actuator)):
        shape = (
            MagnetParameters.SHAPE_CUBOID
            if mag.shape == 'cuboid'
            else MagnetParameters.SHAPE_CYLINDER
        )
        dims = list(mag.dimensions) + [0.0] * (3 - len(mag.dimensions))
        setattr(msg, f'{prefix}_shape', shape)
        setattr(msg, f'{prefix}_dimensions', [float(d) for d in dims])
        setattr(msg, f'{prefix}_remanence', float(mag.remanence))
        setattr(msg, f'{prefix}_moment', float(mag.moment))
    msg.flange_to_magnet = float(rig.flange_to_magnet)
    return msg


# ------------------------------------------------------------------ IMU


def imu_to_numpy(msg: Imu):
    """(t, accel (3,) m/s^2 specific force in {C}, gyro (3,) rad/s in {C}, roll, pitch).

    Roll and pitch come from the orientation (R = Rz Ry Rx); its yaw is ignored: the IMU
    does not measure it (orientation_covariance[8] = -1 or large, per sensor_msgs/Imu).
    """
    if msg.orientation_covariance[0] < 0.0:
        raise MessageError(
            'IMU has no orientation (orientation_covariance[0] = -1): roll/pitch needed'
        )
    R = quaternion_to_matrix(msg.orientation, 'IMU orientation')
    roll, pitch, _ = rotation.matrix_to_rpy(R)
    accel = vec3(msg.linear_acceleration, 'IMU linear_acceleration')
    gyro = vec3(msg.angular_velocity, 'IMU angular_velocity')
    return stamp_to_sec(msg.header.stamp), accel, gyro, float(roll), float(pitch)


def numpy_to_imu(
    t, accel, gyro, roll, pitch, *, accel_var, gyro_var, tilt_var, frame_id='probe_imu'
) -> Imu:
    """sensor_msgs/Imu with roll/pitch in the orientation (yaw = 0, marked unknown)."""
    msg = Imu()
    msg.header.stamp = sec_to_stamp(t)
    msg.header.frame_id = frame_id
    msg.orientation = matrix_to_quaternion(rotation.rpy_to_matrix(roll, pitch, 0.0))
    # Yaw not measured: a huge variance for it (not -1, which would void roll/pitch too).
    msg.orientation_covariance = [tilt_var, 0.0, 0.0, 0.0, tilt_var, 0.0, 0.0, 0.0, 1e6]
    msg.angular_velocity = to_vector3(gyro)
    msg.angular_velocity_covariance = [gyro_var, 0.0, 0.0, 0.0, gyro_var, 0.0, 0.0, 0.0, gyro_var]
    msg.linear_acceleration = to_vector3(accel)
    msg.linear_acceleration_covariance = [
        accel_var,
        0.0,
        0.0,
        0.0,
        accel_var,
        0.0,
        0.0,
        0.0,
        accel_var,
    ]
    return msg


# ------------------------------------------------------------------ probe target / state


def target_msg(t, p_d, m_d, heading=None, source='', progress=-1.0) -> ProbeTarget:
    msg = ProbeTarget()
    msg.header.stamp = sec_to_stamp(t)
    msg.header.frame_id = WORLD_FRAME
    msg.position = to_point(p_d)
    msg.magnet_axis = to_vector3(m_d)
    msg.heading = to_vector3(heading if heading is not None else [0.0, 0.0, 0.0])
    msg.source = source
    msg.progress = float(progress)
    return msg


def target_to_numpy(msg: ProbeTarget):
    """(t, p_d (3,), m_d (3,) unit, heading (3,) unit or None)."""
    p = vec3(msg.position, 'target position')
    m = unit3(msg.magnet_axis, 'target magnet_axis')
    h = vec3(msg.heading, 'target heading')
    heading = h / np.linalg.norm(h) if np.linalg.norm(h) > 0.5 else None
    return stamp_to_sec(msg.header.stamp), p, m, heading


def probe_state_to_numpy(msg: ProbeState):
    """(t, p_c (3,), R_c (3,3), status, covariance (4,4))."""
    p, R = pose_to_numpy(msg.pose, 'probe pose')
    cov = np.asarray(msg.covariance, dtype=float).reshape(4, 4)
    return stamp_to_sec(msg.header.stamp), p, R, int(msg.status), cov


# ------------------------------------------------------------------ actuator command


def command_msg(
    t,
    p_a,
    m_a,
    f_d,
    tau_d,
    f_pred,
    tau_pred,
    status,
    message='',
    cost=0.0,
    iterations=0,
    solve_time=0.0,
    solve_cpu_time=0.0,
    state_stamp=0.0,
) -> ActuatorCommand:
    msg = ActuatorCommand()
    msg.header.stamp = sec_to_stamp(t)
    msg.state_stamp = sec_to_stamp(state_stamp)
    msg.header.frame_id = WORLD_FRAME
    msg.position = to_point(p_a)
    msg.magnet_axis = to_vector3(m_a)
    msg.desired_wrench = wrench(f_d, tau_d)
    msg.predicted_wrench = wrench(f_pred, tau_pred)
    msg.status = int(status)
    msg.status_message = message
    msg.solver_cost = float(cost)
    msg.solver_iterations = int(iterations)
    msg.solve_time = float(solve_time)
    msg.solve_cpu_time = float(solve_cpu_time)
    return msg


def command_to_numpy(msg: ActuatorCommand):
    """(t, p_a (3,), m_a (3,) unit, status)."""
    return (
        stamp_to_sec(msg.header.stamp),
        vec3(msg.position, 'command position'),
        unit3(msg.magnet_axis, 'command magnet_axis'),
        int(msg.status),
    )
