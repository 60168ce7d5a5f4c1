"""Shared fixtures of the calibration tests: a sweep of UR5 joint angles and
its readings computed independently of calib_model (explicit 4 x 4 pose
chain with scipy rotations, magpylib's exact cylinder via sim_magnets)."""
import math

import numpy as np
from scipy.spatial.transform import Rotation

from matatee_core.actuator_arm import DEFAULT_Q_HOME, ArmGeometry, joints_for_magnet
from matatee_core.calib_model import CalibParams
from matatee_core.sim_magnets import cylinder_field_exact
from matatee_core.sim_sensors import grid_positions
from matatee_core.ur5_kinematics import ur5_fk

SENSORS = grid_positions()
EARTH = np.array([0.0, 2.2e-5, -4.3e-5])
DIAMETER = LENGTH = 0.090
BR = 1.35
GEOM = ArmGeometry()
T_NOMINAL = np.array(GEOM.T_world_base)


def sweep_joints(xs=(-0.2, 0.0, 0.2), ys=(-0.2, 0.0, 0.2), zs=(0.30, 0.42), tilt_deg=30.0,
                 directions=((1, 0), (-1, 0), (0, 1), (0, -1)), q6=(0.0, math.pi / 2, -math.pi / 2)):
    """Joint angles (K, 6): every grid position with the axis down and tilted
    tilt_deg toward each direction, joint 6 cycling through q6."""
    t = math.radians(tilt_deg)
    axes = [np.array([0.0, 0.0, -1.0])] + [
        np.array([dx * math.sin(t), dy * math.sin(t), -math.cos(t)]) for dx, dy in directions]
    q = np.array(DEFAULT_Q_HOME)
    out = []
    for z in zs:
        for x in xs:
            for y in ys:
                for a in axes:
                    q = joints_for_magnet(np.array([x, y, z]), a, q, GEOM)
                    qq = q.copy()
                    qq[5] = q6[len(out) % len(q6)]
                    out.append(qq)
    return np.array(out)


def true_params(rng, n=36, normalize_gauge=True):
    """Parameters drawn around the nominal ones with the issue's spreads."""
    w = rng.uniform(-1, 1, 3)
    w *= math.radians(0.5) / np.linalg.norm(w)
    R = Rotation.from_rotvec(w).as_matrix() @ T_NOMINAL[:3, :3]
    G = np.array([np.diag(1 + rng.uniform(-0.02, 0.02, 3))
                  @ Rotation.from_rotvec(rng.normal(size=3) * math.radians(1) / math.sqrt(3)).as_matrix()
                  for _ in range(n)])
    if normalize_gauge:
        G /= np.mean(np.trace(G, axis1=1, axis2=2)) / 3.0
    return CalibParams(BR * (1 + rng.uniform(-0.02, 0.02)), rng.uniform(-1, 1, 2) * math.radians(1),
                       np.array([0, 0, 0.1]) + rng.uniform(-0.002, 0.002, 3),
                       T_NOMINAL[:3, 3] + rng.uniform(-0.003, 0.003, 3), R, G,
                       rng.normal(0, 2e-6, (n, 3)))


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
