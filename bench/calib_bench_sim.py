"""Bench helper for bench_calibration.py: a simulated rig whose actuator magnet,
robot base and sensors differ from the nominal calibration.

Built from matatee_core.sim.sensors (MagnetArrayModel: magpylib's exact
cylinder and cuboid fields, per-sensor gain / misalignment / offset, Earth
field, 3 mG noise, 1.5 mG quantization, 16-bit clipping; ImuModel) with the
true pose chain T_WA = T_WB T_BF(q) T_FA composed here: SimWorld has a
single arm geometry (truth = what it reports) and no axis tilt or lateral
flange offset, so it cannot express these errors (see the calibration
report). The robot is commanded through the NOMINAL geometry (as a real
controller with the hand-measured base would be); the driver reports the
actuator pose from the joints through whatever calibration it is given.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from matatee_core.arm.actuator_arm import DEFAULT_Q_HOME, ArmGeometry, joints_for_magnet
from matatee_core.arm.ur5_kinematics import ur5_fk
from matatee_core.calibration.model import CalibParams, flange_to_magnet_transform
from matatee_core.calibration.sweep import sweep_joints
from matatee_core.magnetics.magnets import cuboid_volume, moment_from_remanence
from matatee_core.rotation import matrix_to_rotvec, rotvec_to_matrix
from matatee_core.sim.paths import Polyline, s_path_points, spiral_points
from matatee_core.sim.sensors import (
    ArrayParams,
    ImuModel,
    ImuParams,
    MagnetArrayModel,
    grid_positions,
)

ACTUATOR_DIAMETER = ACTUATOR_LENGTH = 0.090
ACTUATOR_BR = 1.35  # T, N45 nominal (rig.yaml)
CAPSULE_DIMS = (0.020, 0.015, 0.011)
CAPSULE_BR = 1.45  # T, N52 nominal (rig.yaml)
EARTH = (0.0, 2.2e-5, -4.3e-5)

#: The issue's spreads: uniform within +- for the actuator, flange, base and
#: capsule; 1-sigma of the sim's Gaussian sensor error model for gains and
#: misalignment (its own convention, sim_sensors.ArrayParams).
SPREADS = dict(
    remanence=0.02,
    axis_deg=1.0,
    flange_m=0.002,
    base_m=0.003,
    base_deg=0.5,
    gain=0.02,
    misalignment_deg=1.0,
    capsule_moment=0.02,
)


@dataclasses.dataclass
class TrueRig:
    truth: CalibParams  # true global parameters; sensors = effective (G, G earth + o)
    array: MagnetArrayModel  # the sensors (draws noise per sample)
    imu: ImuModel
    nominal: ArmGeometry  # what the controller commands through
    capsule_remanence: float  # T, true
    seed: int

    @property
    def sensors(self):
        return self.array.positions

    def true_pose(self, q):
        """True actuator (p, R) for joints q (6,)."""
        T = self.truth.base_transform @ ur5_fk(q) @ flange_to_magnet_transform(self.truth)
        return T[:3, 3].copy(), T[:3, :3].copy()

    @property
    def capsule_moment(self):
        return moment_from_remanence(self.capsule_remanence, cuboid_volume(CAPSULE_DIMS))


def reported_pose(q, base_transform, flange_to_magnet_tf):
    """What a driver reports: T_WB T_BF(q) T_FA with its calibration."""
    T = np.asarray(base_transform) @ ur5_fk(np.asarray(q)) @ np.asarray(flange_to_magnet_tf)
    return T[..., :3, 3], T[..., :3, :3]


def draw_rig(seed, spreads=SPREADS):
    rng = np.random.default_rng(seed)
    geom = ArmGeometry()
    T0 = np.array(geom.T_world_base)
    w = rng.normal(size=3)
    w *= math.radians(spreads['base_deg']) * rng.uniform(0, 1) / np.linalg.norm(w)
    U = lambda s, n=None: rng.uniform(-s, s, n)  # noqa: E731
    prm = ArrayParams(
        gain_std=spreads['gain'], misalignment_std=math.radians(spreads['misalignment_deg'])
    )
    capsule_br = CAPSULE_BR * (1 + U(spreads['capsule_moment']))
    array = MagnetArrayModel(
        grid_positions(),
        prm,
        np.random.default_rng(seed + 1000),
        EARTH,
        capsule=(CAPSULE_DIMS, capsule_br),
        actuator=(ACTUATOR_DIAMETER, ACTUATOR_LENGTH, ACTUATOR_BR * (1 + U(spreads['remanence']))),
    )
    # Effective sensor model on {W} readings: b = diag(g) M^T B + o (sim_sensors).
    G = np.einsum('ni,nji->nij', array.gain, array.misalignment)
    o_eff = np.einsum('nij,j->ni', G, np.asarray(EARTH)) + array.offset
    truth = CalibParams(
        array.actuator[2],
        U(math.radians(spreads['axis_deg']), 2),
        np.array([0.0, 0.0, geom.flange_to_magnet]) + U(spreads['flange_m'], 3),
        T0[:3, 3] + U(spreads['base_m'], 3),
        rotvec_to_matrix(w) @ T0[:3, :3],
        G,
        o_eff,
    )
    imu = ImuModel(ImuParams(), np.random.default_rng(seed + 2000))
    return TrueRig(truth, array, imu, geom, capsule_br, seed)


# ------------------------------------------------------------------ the sweep
def sweep_poses(geom=None, **kw):
    """Joint angles of the recommended sweep (matatee_core.calibration.sweep.sweep_joints)."""
    return sweep_joints(geom=geom, **kw)


def scenario_grid_poses(scn, geom=None):
    """Joint angles of a scenario's grid script (config/scenarios/calibration_sweep.yaml)."""
    geom = geom or ArmGeometry()
    sp = scn.actuator.script
    q = np.array(DEFAULT_Q_HOME)
    out = []
    for z in sp.zs:
        for x in sp.xs:
            for y in sp.ys:
                for ax in sp.axes:
                    q = joints_for_magnet(np.array([x, y, z]), np.asarray(ax, float), q, geom)
                    out.append(q.copy())
    return np.array(out)


def sweep_series(
    rig, q_poses, report_T_WB, report_T_FA, dwell=1.5, move=1.0, rate=100.0, pose_rate=125.0
):
    """A recorded sweep: array samples (100 Hz) and reported actuator poses
    (125 Hz) while the arm dwells at each pose; during the moves the pose is
    interpolated and the array reads the start pose's field plus 50 uT (bad
    data a dwell detector must skip). Returns a dict of arrays."""
    ta, F, S, tp, P, R = [], [], [], [], [], []
    t0 = 0.0
    for k, q in enumerate(q_poses):
        p_true, R_true = rig.true_pose(q)
        p_rep, R_rep = reported_pose(q, report_T_WB, report_T_FA)
        Btrue = rig.array.true_field(actuator_pose=(p_true, R_true))
        for j in range(int(dwell * pose_rate)):
            tp.append(t0 + j / pose_rate)
            P.append(p_rep)
            R.append(R_rep)
        for j in range(int(dwell * rate)):
            f, st = rig.array.measure(Btrue)
            ta.append(t0 + j / rate + 0.5 / rate)
            F.append(f)
            S.append(st)
        t1 = t0 + dwell
        if k + 1 < len(q_poses):
            p_next, R_next = reported_pose(q_poses[k + 1], report_T_WB, report_T_FA)
            w = matrix_to_rotvec(R_rep.T @ R_next)
            for j in range(int(move * pose_rate)):
                a = (j + 1) / (move * pose_rate)
                tp.append(t1 + j / pose_rate)
                P.append((1 - a) * p_rep + a * p_next)
                R.append(R_rep @ rotvec_to_matrix(a * w))
            for j in range(int(move * rate)):
                f, st = rig.array.measure(Btrue + 5e-5)
                ta.append(t1 + j / rate + 0.5 / rate)
                F.append(f)
                S.append(st)
        t0 = t1 + move
    return dict(
        t_array=np.array(ta),
        field=np.array(F),
        status=np.array(S),
        t_pose=np.array(tp),
        p_a=np.array(P),
        R_a=np.array(R),
    )


# ------------------------------------------------------------------ capsule on the spiral
def spiral_series(rig, rpy, *, every=0.01, speed=0.010, noise_samples=1):
    """The spiral scenario's held probe (config/scenarios/spiral.yaml path:
    radius 30 -> 220 mm, 50 -> 200 mm high, 2 turns), no actuator: known
    poses every `every` m, one array sample and one IMU sample at each."""
    pts = spiral_points((0.0, 0.0), 0.03, 0.22, 0.05, 0.20, 2.0, step=0.001)
    path = Polyline(pts, speed)
    from matatee_core.rotation import rpy_to_matrix

    R_c = rpy_to_matrix(*rpy)
    ts = np.arange(0.0, path.duration, every / speed)
    F, S, P, roll, pitch = [], [], [], [], []
    for t in ts:
        p, _ = path.at(t)
        f, st = rig.array.measure(rig.array.true_field(capsule_pose=(p, R_c)))
        imu = rig.imu.measure(t, R_c, np.zeros(3), np.zeros(3))
        F.append(f)
        S.append(st)
        P.append(p)
        roll.append(imu.roll)
        pitch.append(imu.pitch)
    return dict(
        t=ts,
        field=np.array(F),
        status=np.array(S),
        p_c=np.array(P),
        R_c=np.repeat(R_c[None], len(ts), 0),
        roll=np.array(roll),
        pitch=np.array(pitch),
    )


# ------------------------------------------------------------------ fixed points
def fixed_point_recording(
    rig, points, rpy, *, height=0.25, half_width=0.07, rows=3, speed=0.05, rate=100.0, stride=1
):
    """Paper Sec. V-B / Table I: the probe held at each point, the actuator
    (axis down) sweeping an S 250 mm above it, commanded through the nominal
    geometry. Per point: frames of (t, q, field, status, imu sample) and the
    truth (p_c, R_c). Joints are stored so that any calibration's reported
    actuator pose can be computed at replay."""
    from matatee_core.rotation import rpy_to_matrix

    R_c = rpy_to_matrix(*rpy)
    out = []
    q = np.array(DEFAULT_Q_HOME)
    t = 0.0
    for pt in points:
        p_c = np.asarray(pt, float)
        path = Polyline(s_path_points(p_c + [0.0, 0.0, height], half_width, rows), speed)
        frames = []
        for j in range(0, int(path.duration * rate), stride):
            tl = j / rate
            p_cmd, _ = path.at(tl)
            q = joints_for_magnet(p_cmd, np.array([0.0, 0.0, -1.0]), q, rig.nominal)
            p_a, R_a = rig.true_pose(q)
            f, st = rig.array.measure(
                rig.array.true_field(capsule_pose=(p_c, R_c), actuator_pose=(p_a, R_a))
            )
            imu = rig.imu.measure(t + tl, R_c, np.zeros(3), np.zeros(3))
            frames.append((t + tl, q.copy(), f, st, imu))
        out.append(dict(point=p_c, R_c=R_c, frames=frames))
        t += path.duration + 1.0
    return out


def background(rig, n=100):
    """Raw readings with no magnet present (the paper's background step)."""
    return np.mean(
        [rig.array.measure(np.zeros_like(rig.array.positions))[0] for _ in range(n)], axis=0
    )
