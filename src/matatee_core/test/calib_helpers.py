"""Shared fixtures of the calibration tests: a sweep of UR5 joint angles and
its readings computed independently of calib_model (explicit 4 x 4 pose
chain with scipy rotations, magpylib's exact cylinder via sim_magnets)."""

import math

import numpy as np
from scipy.spatial.transform import Rotation

from matatee_core.arm.actuator_arm import ArmGeometry
from matatee_core.arm.ur5_kinematics import ur5_fk
from matatee_core.calibration import sweep as calib_sweep
from matatee_core.calibration.model import CalibParams
from matatee_core.sim.magnets import cylinder_field_exact
from matatee_core.sim.sensors import grid_positions

SENSORS = grid_positions()
EARTH = np.array([0.0, 2.2e-5, -4.3e-5])
DIAMETER = LENGTH = 0.090
BR = 1.35
GEOM = ArmGeometry()
T_NOMINAL = np.array(GEOM.T_world_base)


def sweep_joints(**kw):
    """Joint angles (K, 6) of the recommended sweep through GEOM (calib_sweep.sweep_joints)."""
    return calib_sweep.sweep_joints(geom=GEOM, **kw)


def true_params(rng, n=36, normalize_gauge=True):
    """Parameters drawn around the nominal ones with the issue's spreads."""
    w = rng.uniform(-1, 1, 3)
    w *= math.radians(0.5) / np.linalg.norm(w)
    R = Rotation.from_rotvec(w).as_matrix() @ T_NOMINAL[:3, :3]
    G = np.array(
        [
            np.diag(1 + rng.uniform(-0.02, 0.02, 3))
            @ Rotation.from_rotvec(rng.normal(size=3) * math.radians(1) / math.sqrt(3)).as_matrix()
            for _ in range(n)
        ]
    )
    if normalize_gauge:
        G /= np.mean(np.trace(G, axis1=1, axis2=2)) / 3.0
    return CalibParams(
        BR * (1 + rng.uniform(-0.02, 0.02)),
        rng.uniform(-1, 1, 2) * math.radians(1),
        np.array([0, 0, 0.1]) + rng.uniform(-0.002, 0.002, 3),
        T_NOMINAL[:3, 3] + rng.uniform(-0.003, 0.003, 3),
        R,
        G,
        rng.normal(0, 2e-6, (n, 3)),
    )


def true_magnet_transforms(q, P):
    """T_WA (K, 4, 4) = T_WB T_BF(q) T_FA, T_FA from scipy's intrinsic Y-X
    Euler angles (R_y(ty) R_x(tx))."""
    T_WB = np.eye(4)
    T_WB[:3, :3], T_WB[:3, 3] = P.base_rotation, P.base_position
    T_FA = np.eye(4)
    T_FA[:3, :3] = Rotation.from_euler('YX', [P.axis_tilt[1], P.axis_tilt[0]]).as_matrix()
    T_FA[:3, 3] = P.magnet_offset
    return T_WB @ ur5_fk(q) @ T_FA


def readings(q, P, sensors=SENSORS, earth=EARTH):
    """Flange poses T_BF (K, 4, 4) and noise-free readings (K, N, 3): G (B + earth) + o."""
    out = []
    for T in true_magnet_transforms(q, P):
        B = cylinder_field_exact(sensors, T[:3, 3], T[:3, :3], DIAMETER, LENGTH, P.remanence)
        out.append(np.einsum('nij,nj->ni', P.sensor_gain, B + earth) + P.sensor_offset)
    return ur5_fk(q), np.array(out)


# ------------------------------------------------------------------ bags
def write_bag(path, messages):
    """A rosbag2 MCAP bag at path from [(topic, msgtype, t (s), fields dict)],
    fields by name (a 'stamp' key fills header.stamp); serialized with the
    project's typestore (bag_types), as the recorder does."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from matatee_core.bags import types as bag_types

    store = bag_types.typestore()
    T = store.types

    def header(t):
        sec = int(math.floor(t))
        return T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](
                sec=sec, nanosec=int(round((t - sec) * 1e9)) % 1000000000
            ),
            frame_id='array',
        )

    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    conns = {}
    for topic, msgtype, t, fields in messages:
        if topic not in conns:
            conns[topic] = w.add_connection(topic, msgtype, typestore=store)
        f = dict(fields)
        if 'header' in [n for n, _ in store.fielddefs[msgtype][1]]:
            f['header'] = header(t)
        w.write(conns[topic], int(t * 1e9), store.serialize_cdr(T[msgtype](**f), msgtype))
    w.close()


def pose_msg(p, R):
    from matatee_core.bags import types as bag_types
    from matatee_core.rotation import quat_from_matrix

    T = bag_types.typestore().types
    q = quat_from_matrix(R)
    return {
        'pose': T['geometry_msgs/msg/Pose'](
            position=T['geometry_msgs/msg/Point'](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=T['geometry_msgs/msg/Quaternion'](
                x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
            ),
        )
    }


def _latched_rig_messages(sensors, calibration_text):
    """The latched /array/geometry, /rig/magnets and (if given) /rig/calibration at t = 0."""
    msgs = [
        (
            '/array/geometry',
            'matatee_msgs/msg/ArrayGeometry',
            0.0,
            dict(
                positions=np.asarray(sensors, float).ravel(),
                sensor_ids=[f's{i}' for i in range(len(sensors))],
                lsb=1.5e-7,
                full_scale=4.9e-3,
                noise_std=3e-7,
                rate=100.0,
            ),
        ),
        (
            '/rig/magnets',
            'matatee_msgs/msg/MagnetParameters',
            0.0,
            dict(
                capsule_shape=0,
                capsule_dimensions=np.array([0.02, 0.015, 0.011]),
                capsule_remanence=1.45,
                capsule_moment=3.8,
                actuator_shape=1,
                actuator_dimensions=np.array([DIAMETER, LENGTH, 0.0]),
                actuator_remanence=BR,
                actuator_moment=611.0,
                flange_to_magnet=0.1,
            ),
        ),
    ]
    if calibration_text is not None:
        msgs.append(('/rig/calibration', 'std_msgs/msg/String', 0.0, dict(data=calibration_text)))
    return msgs


def _pose_messages(t, n, pose_at):
    """n /actuator/pose messages at 125 Hz from t, the j-th at pose_at(j) = (p, R)."""
    return [
        ('/actuator/pose', 'geometry_msgs/msg/PoseStamped', t + j / 125, pose_msg(*pose_at(j)))
        for j in range(n)
    ]


def _field_message(t, seq, field, status):
    return (
        '/array/field',
        'matatee_msgs/msg/SensorArrayField',
        t + 0.002,
        dict(sequence=seq, field=field.ravel(), status=status),
    )


def _dwell_messages(T, b, t, seq, dwell, noise, rng):
    """The actuator still at T for `dwell` s from t: its pose, and readings b plus noise
    (saturated sensors flagged). Returns (messages, next sequence number)."""
    msgs = _pose_messages(t, int(dwell * 125), lambda j: (T[:3, 3], T[:3, :3]))
    for j in range(int(dwell * 100)):
        f = b + (rng.normal(0, noise, b.shape) if noise else 0.0)
        sat = np.any(np.abs(f) > 4.9e-3, axis=1)
        msgs.append(_field_message(t + j / 100, seq, f, sat.astype(np.uint8)))
        seq += 1
    return msgs, seq


def _move_messages(T, Tn, b, t, seq, move):
    """The actuator moving from T to Tn for `move` s from t (linear in position, along the
    rotation vector in orientation), the readings off (b + 0.1 mT, not a dwell's)."""
    w = Rotation.from_matrix(T[:3, :3].T @ Tn[:3, :3]).as_rotvec()

    def pose_at(j):
        a = (j + 1) / (move * 125)
        return (1 - a) * T[:3, 3] + a * Tn[:3, 3], T[:3, :3] @ Rotation.from_rotvec(
            a * w
        ).as_matrix()

    msgs = _pose_messages(t, int(move * 125), pose_at)
    for j in range(int(move * 100)):
        msgs.append(_field_message(t + j / 100, seq, b + 1e-4, np.zeros(len(b), np.uint8)))
        seq += 1
    return msgs, seq


def sweep_bag_messages(
    q,
    P,
    reported_T_WB,
    reported_T_FA,
    calibration_text=None,
    dwell=0.8,
    move=0.3,
    noise=0.0,
    rng=None,
    sensors=SENSORS,
):
    """Messages of a sweep: latched geometry / magnets / calibration, then per
    pose a dwell of array samples (100 Hz) and reported poses (125 Hz), and a
    move (pose changing, readings off)."""
    TBF, b = readings(q, P, sensors)
    msgs = _latched_rig_messages(sensors, calibration_text)
    t, seq = 0.01, 0
    for k in range(len(q)):
        T = reported_T_WB @ TBF[k] @ reported_T_FA
        Tn = reported_T_WB @ TBF[min(k + 1, len(q) - 1)] @ reported_T_FA
        dwell_msgs, seq = _dwell_messages(T, b[k], t, seq, dwell, noise, rng)
        msgs += dwell_msgs
        t += dwell
        if k + 1 == len(q):
            break
        move_msgs, seq = _move_messages(T, Tn, b[k], t, seq, move)
        msgs += move_msgs
        t += move
    msgs.sort(key=lambda m: m[2])
    return msgs


# ------------------------------------------------------------------ sim runs
class WorldRecorder:
    """What a bag of a SimWorld run would hold: `step(dt)` advances the world by dt (s) and
    keeps the reported actuator pose (tp, pa, Ra), the array samples (t, field, status) and the
    IMU's roll and pitch (ti, rp); `arrays()` gives them as numpy arrays."""

    KEYS = ('t', 'field', 'status', 'tp', 'pa', 'Ra', 'ti', 'rp')

    def __init__(self, world):
        self.world = world
        self.rec = {k: [] for k in self.KEYS}

    def step(self, dt):
        w, rec = self.world, self.rec
        w.advance(w.t + dt)
        if w.arm is not None:
            p, R = w.actuator_pose()
            rec['tp'].append(w.t)
            rec['pa'].append(p)
            rec['Ra'].append(R)
        for s in w.read_array():
            rec['t'].append(s.stamp)
            rec['field'].append(s.field)
            rec['status'].append(s.status)
        for s in w.read_imu():
            rec['ti'].append(s.stamp)
            rec['rp'].append((s.roll, s.pitch))

    def arrays(self):
        return {k: np.array(v) for k, v in self.rec.items()}
