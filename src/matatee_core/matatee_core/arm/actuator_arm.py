"""The actuator magnet on the UR5: actuator pose from joints, joints for a
5-DOF actuator pose, and a simulated joint servo with speed and acceleration
limits.

Frames (docs/design.md#frames): world {W} = the sensor array, z up. The UR5's DH base
frame {0} (ur5_kinematics) sits at ``base_pose_world`` in {W}. The actuator
frame {A} is the flange frame moved ``flange_to_magnet`` (100 mm, paper
Sec. V-A) along the tool z axis: z of {A} = actuator magnet axis m_a = tool z.

Default mount. A floor-standing UR5 beside the array (base at (0, -0.55, 0),
z up) cannot cover the task: about 13 % of the test poses fail, over the far
edge (the magnet tilted back towards the base puts the wrist centre out of
reach) and over the near edge (tilted away from the base, the wrist centre
p_05 = p_a - 0.1823 m_a falls inside the d4 = 0.109 m cylinder about the base
axis, which no UR5 configuration reaches). Raising an upright base helps the
far edge but not the near one, the cylinder being vertical. What works is a
pedestal above the array's -y edge with the base leaning towards the array:
base at (0, -0.41, 0.75) m, base z tilted 30 deg from vertical towards +y
(T_WB rotation Rx(-30 deg)). Below the base the axis then runs down and away
from the array, clear of the near-edge wrist centres, while the shoulder sits
close enough for the far edge. The lean is kept at 30 deg because the wrist
singularity (tool z parallel to joint 2's axis, which is normal to the base
axis) comes within (45 - lean) deg of the 45 deg-tilted poses; at this mount
|theta_5| >= 15 deg over the workspace. Verified (test_actuator_arm): every
actuator pose with centre over the 0.5 x 0.5 m workspace (|x|, |y| <= 0.25 m),
height 0.25-0.45 m, axis -z or tilted up to 45 deg in any direction is reached
on the IK branch of DEFAULT_Q_HOME (elbow up, links above the actuator). The
margin is small: a UR5 with a 100 mm magnet offset is at its limit here, and
poses a centimetre or a degree beyond that set already fail at the edges
(about 0.1 % of them). The
mount is a default only: config/ carries the measured transform (paper
Sec. V-A: "the transformation between the robot base and the external sensor
array was measured before the experiments").

Free rotation. The actuator is axially symmetric, so its pose is 5-DOF and
the rotation about m_a is free. The tool z axis is joint 6's axis, so that
rotation is joint 6 alone: with the flange origin and z axis fixed, theta_1..5
do not depend on it (Hawkins 2013: theta_1 and theta_5 come from p_06 and
z_6 only, and T_05 = T_06 A_6^-1 is unchanged when T_06 and A_6 turn together
about z). The least-motion choice is therefore closed form: keep joint 6
where it is and pick the branch of theta_1..5 nearest q_current.

Servo. ArmServo moves each joint toward its target under the UR5 speed limit
(180 deg/s) and an acceleration limit (UR5Limits.qdd_max, default 1.4 rad/s^2,
URScript movej's default): velocity follows the discrete-time braking curve
v = a dt (sqrt(1/4 + 2|e|/(a dt^2)) - 1/2), the largest speed from which
steps of a dt deceleration stop exactly at the target, and is limited to
change by at most a dt per step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from matatee_core import validate as _validate
from matatee_core.arm.ur5_kinematics import (
    UnreachableError,
    UR5Limits,
    select_closest,
    ur5_fk,
    ur5_ik,
)
from matatee_core.rotation import frame_from_axis
from matatee_core.validate import vec3 as _vec3


def _unit3(v, name):
    """A direction; this module's own threshold for a vector too short to have one."""
    return _validate.unit3(v, name, tiny=1e-9)


__all__ = [
    'DEFAULT_BASE_POSE_WORLD',
    'DEFAULT_FLANGE_TO_MAGNET',
    'DEFAULT_Q_HOME',
    'ArmGeometry',
    'UnreachableError',
    'magnet_pose_from_joints',
    'joints_for_magnet',
    'in_box',
    'ArmServo',
]


def _leaning_mount(x, y, z, lean_deg):
    """Base at (x, y, z) with its z axis tilted lean_deg from vertical towards
    +y: rotation Rx(-lean), base z = (0, sin lean, cos lean)."""
    c, s = math.cos(math.radians(lean_deg)), math.sin(math.radians(lean_deg))
    return ((1.0, 0.0, 0.0, x), (0.0, c, s, y), (0.0, -s, c, z), (0.0, 0.0, 0.0, 1.0))


#: UR5 DH base frame {0} in world {W} (4x4 as nested tuples): see module docstring.
DEFAULT_BASE_POSE_WORLD = _leaning_mount(0.0, -0.41, 0.75, 30.0)
#: Actuator magnet centre from the flange along tool z, m (paper Sec. V-A).
DEFAULT_FLANGE_TO_MAGNET = 0.100
#: Joints (rad) putting the actuator at about (0, 0, 0.35) m, axis -z, with the
#: default mount; the IK branch that covers the whole workspace.
DEFAULT_Q_HOME = (-1.8083, -0.691705, 2.15769, 2.735046, -1.452885, 0.0)


def _pose4(T, name):
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f'{name} must be a 4x4 transform, got shape {T.shape}')
    if not np.all(np.isfinite(T)):
        raise ValueError(f'{name} must be finite, got {T!r}')
    R = T[:3, :3]
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > 1e-6 or np.linalg.det(R) < 0.0 or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-12:
        raise ValueError(
            f'{name} must be a rigid transform (|R^T R - I| = {err:.1e}, last row {T[3]})'
        )
    # Nearest rotation (polar factor), so a pose rounded in a message or YAML
    # file is stored exactly rigid and its inverse is exact.
    U, _, Vt = np.linalg.svd(R)
    T = T.copy()
    T[:3, :3] = U @ Vt
    T[3] = [0.0, 0.0, 0.0, 1.0]
    return T


def _read_only(a):
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class ArmGeometry:
    """Where the UR5 stands and where the actuator sits on it.

    base_pose_world: T_WB, the UR5 DH base frame {0} in {W} (4x4, stored as
    nested tuples; the array is ``T_world_base``). flange_to_magnet: actuator
    centre from the flange along tool z, m. limits: joint limits.
    """

    base_pose_world: tuple = DEFAULT_BASE_POSE_WORLD
    flange_to_magnet: float = DEFAULT_FLANGE_TO_MAGNET
    limits: UR5Limits = UR5Limits()
    T_world_base: np.ndarray = field(init=False, repr=False, compare=False)
    T_base_world: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        T = _pose4(self.base_pose_world, 'base_pose_world')
        off = float(self.flange_to_magnet)
        if not math.isfinite(off) or off < 0.0:
            raise ValueError(
                f'flange_to_magnet must be finite and >= 0, got {self.flange_to_magnet!r}'
            )
        if not isinstance(self.limits, UR5Limits):
            raise ValueError(f'limits must be a UR5Limits, got {type(self.limits).__name__}')
        R, t = T[:3, :3], T[:3, 3]
        Tinv = np.eye(4)
        Tinv[:3, :3], Tinv[:3, 3] = R.T, -R.T @ t
        nested = tuple(tuple(float(v) for v in row) for row in T)
        object.__setattr__(self, 'base_pose_world', nested)
        object.__setattr__(self, 'flange_to_magnet', off)
        object.__setattr__(self, 'T_world_base', _read_only(T))
        object.__setattr__(self, 'T_base_world', _read_only(Tinv))


_DEFAULT_GEOMETRY = ArmGeometry()


def _q6(q, name, limits):
    q = np.asarray(q, dtype=float)
    if q.shape != (6,):
        raise ValueError(f'{name} must have shape (6,), got {q.shape}')
    if not np.all(np.isfinite(q)):
        raise ValueError(f'{name} must be finite, got {q!r}')
    if np.any(q < limits.q_min) or np.any(q > limits.q_max):
        raise ValueError(f'{name} must be within the joint limits, got {q!r}')
    return q


def magnet_pose_from_joints(
    q: npt.ArrayLike, geom: ArmGeometry = _DEFAULT_GEOMETRY
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Actuator frame {A} in {W} for joints q (..., 6): (p_a (..., 3),
    R_a (..., 3, 3)). T_WA = T_WB T_06(q) Tz(flange_to_magnet); R_a[..., :, 2]
    is the actuator magnet axis m_a (tool z).
    """
    T = geom.T_world_base @ ur5_fk(q)
    R = T[..., :3, :3]
    p = T[..., :3, 3] + geom.flange_to_magnet * R[..., :, 2]
    return p, R


def joints_for_magnet(
    p_a: npt.ArrayLike,
    m_a: npt.ArrayLike,
    q_current: npt.ArrayLike,
    geom: ArmGeometry = _DEFAULT_GEOMETRY,
    weights: npt.ArrayLike | None = None,
) -> npt.NDArray[np.float64]:
    """Joints placing the actuator centre at p_a (3,) in {W} with magnet axis
    m_a (3,; normalized here), least weighted joint motion from q_current
    (ur5_kinematics.select_closest, weights default 1).

    The rotation about m_a is free; it is joint 6's rotation, so joint 6 keeps
    its value and theta_1..5 come from one closed-form IK (module docstring).
    The flange sits at p_a - flange_to_magnet * m_a. At the wrist singularity
    (m_a parallel to joint 2's axis) theta_2+3+4 couples to the free rotation;
    there the solution with joint 6 kept is returned without optimizing that
    coupling. Raises UnreachableError (a ValueError) when no configuration
    within the joint limits reaches the pose.
    """
    p_a = _vec3(p_a, 'p_a')
    m_a = _unit3(m_a, 'm_a')
    qc = _q6(q_current, 'q_current', geom.limits)
    Tbw = geom.T_base_world
    m_b = Tbw[:3, :3] @ m_a
    T = np.eye(4)
    T[:3, :3] = frame_from_axis(m_b)
    T[:3, 3] = Tbw[:3, :3] @ p_a + Tbw[:3, 3] - geom.flange_to_magnet * m_b
    sols = ur5_ik(T, geom.limits, q6_singular=qc[5])
    if len(sols) == 0:
        raise UnreachableError(
            f'actuator pose p_a={p_a.tolist()}, m_a={m_a.tolist()} is out of the UR5 workspace'
        )
    sols[:, 5] = qc[5]
    return select_closest(sols, qc, weights, geom.limits)


def in_box(p: npt.ArrayLike, lo: npt.ArrayLike, hi: npt.ArrayLike) -> bool | npt.NDArray[np.bool_]:
    """Whether point(s) p (3,) or (N, 3) lie in the axis-aligned box
    lo <= p <= hi (bounds included); bool or (N,) bool array.
    """
    p = np.asarray(p, dtype=float)
    lo, hi = _vec3(lo, 'lo'), _vec3(hi, 'hi')
    if np.any(lo > hi):
        raise ValueError(f'lo must be <= hi componentwise, got lo={lo.tolist()}, hi={hi.tolist()}')
    if p.shape[-1:] != (3,) or p.ndim > 2:
        raise ValueError(f'p must have shape (3,) or (N, 3), got {p.shape}')
    inside = np.all((p >= lo) & (p <= hi), axis=-1)
    return bool(inside) if p.ndim == 1 else inside


class ArmServo:
    """The simulated UR5 carrying the actuator: joint positions and
    velocities, a joint target, and limited-rate motion toward it.

    The commanded pose (set_target) and the actual pose (pose) differ while
    the joints are moving, as on the real arm.
    """

    def __init__(
        self,
        geom: ArmGeometry = _DEFAULT_GEOMETRY,
        q0: npt.ArrayLike = DEFAULT_Q_HOME,
        weights: npt.ArrayLike | None = None,
    ) -> None:
        if not isinstance(geom, ArmGeometry):
            raise ValueError(f'geom must be an ArmGeometry, got {type(geom).__name__}')
        self._geom = geom
        self._q = _q6(q0, 'q0', geom.limits).copy()
        self._qd = np.zeros(6)
        self._target = self._q.copy()
        self._weights = weights
        self._qd_max = np.asarray(geom.limits.qd_max)
        self._qdd_max = np.asarray(geom.limits.qdd_max)
        self._lo = np.asarray(geom.limits.q_min)
        self._hi = np.asarray(geom.limits.q_max)

    @property
    def geometry(self) -> ArmGeometry:
        return self._geom

    @property
    def q(self) -> npt.NDArray[np.float64]:
        """Actual joint angles (rad), a copy."""
        return self._q.copy()

    @property
    def qd(self) -> npt.NDArray[np.float64]:
        """Actual joint velocities (rad/s), a copy."""
        return self._qd.copy()

    @property
    def q_target(self) -> npt.NDArray[np.float64]:
        """Joint target (rad), a copy."""
        return self._target.copy()

    def set_target(self, p_a: npt.ArrayLike, m_a: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Command the actuator pose (p_a, m_a) in {W}. The joint target is the
        IK solution nearest the actual joints. Raises ValueError for
        non-finite input and UnreachableError out of reach; the previous
        target is then kept. Returns the new joint target.
        """
        q = joints_for_magnet(p_a, m_a, self._q, self._geom, self._weights)
        self._target = q
        return q.copy()

    def set_target_joints(self, q: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Command a joint target directly (within the limits)."""
        self._target = _q6(q, 'q', self._geom.limits).copy()
        return self._target.copy()

    def step(self, dt: float) -> npt.NDArray[np.float64]:
        """Advance the joints by dt seconds toward the target; returns q."""
        dt = float(dt)
        if not math.isfinite(dt) or dt <= 0.0:
            raise ValueError(f'dt must be finite and > 0, got {dt!r}')
        a, vmax = self._qdd_max, self._qd_max
        e = self._target - self._q
        ae = np.abs(e)
        adt = a * dt
        v_brake = adt * (np.sqrt(0.25 + 2.0 * ae / (adt * dt)) - 0.5)
        v_des = np.sign(e) * np.minimum(np.minimum(vmax, v_brake), ae / dt)
        v = np.clip(v_des, self._qd - adt, self._qd + adt)
        v = np.clip(v, -vmax, vmax)
        q = self._q + v * dt
        # An overshoot from a reversed target must not leave the joint range.
        out = (q < self._lo) | (q > self._hi)
        q = np.clip(q, self._lo, self._hi)
        v = np.where(out, 0.0, v)
        self._q, self._qd = q, v
        return q.copy()

    def pose(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Actual actuator pose (p_a (3,), R_a (3, 3)) in {W}, from FK."""
        return magnet_pose_from_joints(self._q, self._geom)

    def target_pose(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Commanded actuator pose (p_a, R_a) in {W}, FK of the joint target."""
        return magnet_pose_from_joints(self._target, self._geom)

    def at_target(self, tol: float = 1e-9) -> bool:
        """Whether every joint is within tol (rad) of the target and at rest."""
        return bool(
            np.all(np.abs(self._target - self._q) <= tol) and np.all(np.abs(self._qd) <= tol)
        )
