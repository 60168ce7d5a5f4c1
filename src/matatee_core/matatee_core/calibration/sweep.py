"""The recommended calibration sweep (docs/calibration.md, step 1): the robot
moves the actuator magnet through a grid of positions over the array, at each
with the axis straight down and tilted toward +-x, +-y, cycling joint 6 so
that the fit sees the magnet's rotation about its own axis (the field does
not: a cylinder is symmetric; the flange offset and axis tilt do).

Joint angles come from matatee_core.arm.actuator_arm (the nominal geometry the
robot is commanded through, as on a real rig).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from matatee_core.arm.actuator_arm import DEFAULT_Q_HOME, ArmGeometry, joints_for_magnet

__all__ = ['sweep_axes', 'sweep_joints']


def sweep_axes(
    tilt_deg: float = 30.0,
    directions: Sequence[tuple[float, float]] = ((1, 0), (-1, 0), (0, 1), (0, -1)),
) -> list[npt.NDArray[np.float64]]:
    """Magnet axes ({W}, unit): straight down, then tilted tilt_deg toward each
    (dx, dy) direction."""
    t = math.radians(float(tilt_deg))
    return [np.array([0.0, 0.0, -1.0])] + [
        np.array([dx * math.sin(t), dy * math.sin(t), -math.cos(t)]) for dx, dy in directions
    ]


def sweep_joints(
    xs: Sequence[float] = (-0.2, 0.0, 0.2),
    ys: Sequence[float] = (-0.2, 0.0, 0.2),
    zs: Sequence[float] = (0.30, 0.42),
    tilt_deg: float = 30.0,
    directions: Sequence[tuple[float, float]] = ((1, 0), (-1, 0), (0, 1), (0, -1)),
    q6: Sequence[float] | None = (0.0, math.pi / 2, -math.pi / 2),
    geom: ArmGeometry | None = None,
) -> npt.NDArray[np.float64]:
    """Joint angles (K, 6) of the sweep: every grid position (m, {W}: the
    actuator centre) with each of sweep_axes(tilt_deg, directions), in order
    z, x, y, axis; joint 6 cycles through q6 (rad; None = as the IK leaves it).
    geom: the ArmGeometry commanded through (default: the nominal mount)."""
    geom = geom or ArmGeometry()
    q = np.array(DEFAULT_Q_HOME)
    out = []
    for z in zs:
        for x in xs:
            for y in ys:
                for a in sweep_axes(tilt_deg, directions):
                    q = joints_for_magnet(np.array([x, y, z]), a, q, geom)
                    qq = q.copy()
                    if q6 is not None:
                        qq[5] = q6[len(out) % len(q6)]
                    out.append(qq)
    return np.array(out)
