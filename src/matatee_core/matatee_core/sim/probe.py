"""Rigid-body truth dynamics of the probe tip (the paper's eq. 17, and beyond).

The paper's model (eq. 17): m_c p'' = f + f_g + f_res, I_c alpha = tau, with
the dipole wrench of eq. 13 and a constant resistance f_res (eq. 16). The
simulator is richer on purpose, so that the controller is tested against
physics its own model does not contain:

* magnetic force and torque: the exact finite cylinder field on the finite
  capsule cuboid (`sim_magnets.CapsuleWrench`, magpylib kernels), not a dipole;
* gravity at the centre of mass, which is not the magnet centre;
* contact (normal force, Coulomb friction with stick-slip, angular damping)
  from a `sim_contacts` model;
* the tether: a viscous drag at its attachment point and a pull toward the
  insertion point (spring beyond a slack length, plus a constant tension);
* external pushes (the disturbances of the line_push experiment);
* full rigid-body rotation with the gyroscopic term.

Frames: {C} = capsule magnet frame, origin at the magnet centre, x = heading,
z = magnet axis (docs/design.md#frames); state in {W} (REP-103). SI units.

Integration: fixed step, semi-implicit (symplectic) Euler - velocities first
from the forces at the current pose, then positions from the new velocities;
orientation advanced by the exponential map of the body angular velocity
(unit quaternion, renormalized each step). Viscous drag and damping terms are
applied implicitly per principal axis, so they cannot destabilize the step.

Mass properties (assumed, from the paper's Sec. V-A parts list; the paper
gives sizes, not masses):

    part                        mass    centre in {C}    size (mm)
    N52 magnet, 7500 kg/m^3     24.75 g (0, 0, 0)        20 x 15 x 11
    dummy transducer (PLA)       4.0 g  (+19.5, 0, 0)    18 x 14 x 12
    IMU ICM-20948 on PCB         0.6 g  (-17.5, 0, 0)    12 x 10 x 1.6
    PLA connectors               1.5 g  (0, 0, 0)        50 x 14 x 13 (solid box)
    TPE shell, 1 mm wall         4.7 g  (0, 0, 0)        58 x 16 x 15 (hollow box)
    total                       35.55 g, centre of mass x = +1.9 mm

(TPE density about 1.15 g/cm^3 over the 4.1 cm^3 of a 1 mm skin. The rig
config's 32 g is within the uncertainty of these guesses.)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.linalg.lapack import dposv as _dposv

from matatee_core.magnetics.magnets import cuboid_volume
from matatee_core.sim.contacts import PlateContact, TubeContact, implicit_matrix

if TYPE_CHECKING:  # only for the hints: sim.magnets needs magpylib
    from matatee_core.sim.magnets import CapsuleWrench

__all__ = [
    'ProbePart',
    'ProbeParams',
    'TetherParams',
    'probe_mass_properties',
    'box_inertia',
    'ProbeBody',
]


@dataclasses.dataclass(frozen=True)
class ProbePart:
    """One rigid part: mass (kg), centre (3,) in {C} (m), box size (3,) (m),
    wall (m): 0 = solid box, > 0 = hollow box of that wall thickness."""

    name: str
    mass: float
    centre: tuple
    size: tuple
    wall: float = 0.0


def _default_parts():
    magnet_mass = 7500.0 * cuboid_volume((0.020, 0.015, 0.011))
    return (
        ProbePart('magnet', magnet_mass, (0.0, 0.0, 0.0), (0.020, 0.015, 0.011)),
        ProbePart('transducer', 0.0040, (0.0195, 0.0, 0.0), (0.018, 0.014, 0.012)),
        ProbePart('imu', 0.0006, (-0.0175, 0.0, 0.0), (0.012, 0.010, 0.0016)),
        ProbePart('connectors', 0.0015, (0.0, 0.0, 0.0), (0.050, 0.014, 0.013)),
        ProbePart('shell', 0.0047, (0.0, 0.0, 0.0), (0.058, 0.016, 0.015), 0.001),
    )


@dataclasses.dataclass(frozen=True)
class ProbeParams:
    """Geometry and parts of the probe tip (paper Sec. V-A; masses assumed,
    see module docstring). Lengths in m, in {C}."""

    body_size: tuple = (0.058, 0.016, 0.015)  # probe envelope (paper: 58 x 16 x 15 mm)
    body_centre: tuple = (0.0, 0.0, 0.0)  # envelope centre in {C}
    magnet_size: tuple = (0.020, 0.015, 0.011)  # N52 cuboid (paper), x y z(magnetization)
    magnet_remanence: float = 1.45  # T, N52 Br 1.43-1.48 (docs/paper-errata.md E8)
    parts: tuple = dataclasses.field(default_factory=_default_parts)
    # Contact geometry: the rounded envelope as 8 spheres of this radius at the
    # corners of the envelope shrunk by it (TPE-wrapped edges are rounded).
    corner_radius: float = 0.003
    tether_attach: tuple = (-0.029, 0.0, 0.0)  # tether exit at the back end, {C}
    imu_position: tuple = (-0.0175, 0.0, 0.0)  # accelerometer location, {C}

    def contact_spheres(self) -> tuple[npt.NDArray[np.float64], float]:
        """(8,3) sphere centres in {C} and their radius (m)."""
        h = 0.5 * np.asarray(self.body_size, dtype=float) - self.corner_radius
        if np.any(h < 0):
            raise ValueError(f'corner_radius {self.corner_radius!r} exceeds half the body size')
        s = np.array(
            [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float
        )
        return np.asarray(self.body_centre, dtype=float) + s * h, float(self.corner_radius)


@dataclasses.dataclass(frozen=True)
class TetherParams:
    """The soft tether (6 mm, paper Sec. V-A) as seen by the tip: a pull toward
    the insertion point, f = (tension + stiffness * max(0, L - slack)) u, with u
    the unit vector from the attachment point to the insertion point and L
    their distance, plus viscous drag at the attachment point. The values are
    assumptions (no tether data in the paper), chosen so that the tether is a
    mild damper, as the paper observes (Sec. IV-D-1)."""

    insertion_point: tuple = (0.0, 0.0, 0.1)  # m, {W}
    stiffness: float = 2.0  # N/m beyond the slack length
    slack: float = 0.5  # m of free tether before it pulls
    tension: float = 0.0  # N, constant pull
    drag: float = 0.1  # N s/m, linear, at the attachment point
    angular_drag: float = 2.0e-5  # N m s, about the centre of mass
    enabled: bool = True


def box_inertia(mass: float, size: npt.ArrayLike, wall: float = 0.0) -> npt.NDArray[np.float64]:
    """Inertia (3,) about the centre of a solid (wall=0) or hollow box."""
    a, b, c = (float(v) for v in size)

    def solid(m, a, b, c):
        return m / 12.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])

    if wall <= 0.0:
        return solid(mass, a, b, c)
    ai, bi, ci = a - 2 * wall, b - 2 * wall, c - 2 * wall
    vo, vi = a * b * c, ai * bi * ci
    rho = mass / (vo - vi)
    return solid(rho * vo, a, b, c) - solid(rho * vi, ai, bi, ci)


def probe_mass_properties(
    params: ProbeParams,
) -> tuple[float, npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(mass kg, centre of mass (3,) in {C}, inertia (3,3) about it in {C})
    from the parts (parallel-axis theorem)."""
    masses = np.array([p.mass for p in params.parts], dtype=float)
    if np.any(~np.isfinite(masses)) or np.any(masses <= 0):
        raise ValueError(f'part masses must be positive, got {masses.tolist()!r}')
    centres = np.array([p.centre for p in params.parts], dtype=float)
    m = float(masses.sum())
    com = masses @ centres / m
    inertia = np.zeros((3, 3))
    for part, c in zip(params.parts, centres):
        d = c - com
        inertia += np.diag(box_inertia(part.mass, part.size, part.wall))
        inertia += part.mass * (float(d @ d) * np.eye(3) - np.outer(d, d))
    return m, com, inertia


_EYE3 = np.eye(3)
# Symmetric splitting of the free rigid body (axis, fraction of the step).
_DLM = ((0, 0.5), (1, 0.5), (2, 1.0), (1, 0.5), (0, 0.5))


def _quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def _quat_to_matrix(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _quat_from_matrix(R):
    # Shepperd's method: largest diagonal pivot.
    t = R[0, 0] + R[1, 1] + R[2, 2]
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s)
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = (0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s)
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = ((R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s)
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = ((R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s)
    n = math.sqrt(sum(v * v for v in q))
    return tuple(float(v) / n for v in q)


def _cross(a, b):
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))


def _check_pose(p, R, name):
    p = np.asarray(p, dtype=float).reshape(3)
    R = np.asarray(R, dtype=float).reshape(3, 3)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(R))):
        raise ValueError(f'{name} must be finite, got p={p!r}')
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise ValueError(f'{name} orientation is not a rotation matrix: {R!r}')
    return p, R


class ProbeBody:
    """The probe tip as a rigid body: state p (centre of mass, {W}), v, the
    orientation R = R_c (quaternion inside) and the body-frame angular
    velocity w. Forces are assembled by `step` from the magnetic wrench, a
    contact model, the tether, gravity and an optional external push.

    wrench: a `sim_magnets.CapsuleWrench` (None = no actuator field);
    contact: an object with ``forces(centres, velocities, radius)`` ->
    (F (K,3), points (K,3), active count) and attribute ``angular_damping``
    (N m s while touching), or None for free flight.
    """

    def __init__(
        self,
        params: ProbeParams,
        p_c: npt.ArrayLike,
        R_c: npt.ArrayLike,
        *,
        gravity: npt.ArrayLike = (0.0, 0.0, -9.81),
        tether: TetherParams | None = None,
        contact: PlateContact | TubeContact | None = None,
        wrench: CapsuleWrench | None = None,
    ) -> None:
        self.params = params
        self.mass, self.com, self.inertia = probe_mass_properties(params)
        if np.abs(self.inertia - np.diag(np.diag(self.inertia))).max() > 1e-12 * np.trace(
            self.inertia
        ):
            raise ValueError('probe inertia must be diagonal in {C} (parts centred on the x axis)')
        self.I = np.diag(self.inertia).copy()
        self.gravity = np.asarray(gravity, dtype=float).reshape(3)
        self.tether = tether if (tether is not None and tether.enabled) else None
        self.contact = contact
        self.wrench = wrench
        self._spheres, self._sphere_r = params.contact_spheres()
        # tether attachment relative to the centre of mass, in {C}
        self._attach_com = np.asarray(params.tether_attach, dtype=float) - self.com
        self._insert_l = (
            None if self.tether is None else [float(v) for v in self.tether.insertion_point]
        )
        self._attach_com_l = self._attach_com.tolist()
        self._com_l = self.com.tolist()
        self._I_l = self.I.tolist()
        self._weight = (self.mass * self.gravity).tolist()
        self.set_pose(p_c, R_c)
        self.last_accel = np.zeros(3)  # {W} centre-of-mass acceleration of the last step
        self.last_alpha = np.zeros(3)  # body angular acceleration of the last step
        self.last_contacts = 0
        self.last_magnetic = (np.zeros(3), np.zeros(3))

    # ---------------------------------------------------------------- state
    def set_pose(
        self,
        p_c: npt.ArrayLike,
        R_c: npt.ArrayLike,
        v: npt.ArrayLike | None = None,
        w_body: npt.ArrayLike | None = None,
    ) -> None:
        """Place the capsule centre at p_c with orientation R_c (velocities zero
        unless given: v of the centre of mass in {W}, w in {C})."""
        p_c, R_c = _check_pose(p_c, R_c, 'probe pose')
        self.q = _quat_from_matrix(R_c)
        self.R = _quat_to_matrix(self.q)
        self.p = p_c + self.R @ self.com
        self.v = np.zeros(3) if v is None else np.asarray(v, dtype=float).reshape(3).copy()
        self.w = (
            np.zeros(3) if w_body is None else np.asarray(w_body, dtype=float).reshape(3).copy()
        )

    def capsule_pose(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(p_c, R_c): magnet centre and frame in {W}."""
        return self.p - self.R @ self.com, self.R.copy()

    def capsule_velocity(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(v_c in {W}, w in {C}) of the magnet centre."""
        return self.v + _cross(self.R @ self.w, -(self.R @ self.com)), self.w.copy()

    def kinetic_energy(self) -> float:
        return 0.5 * self.mass * float(self.v @ self.v) + 0.5 * float(self.w @ (self.I * self.w))

    def gravity_energy(self) -> float:
        return -self.mass * float(self.gravity @ self.p)

    def tether_energy(self) -> float:
        """Potential of the tether pull (J): tension L + stiffness max(0, L - slack)^2 / 2."""
        tp = self.tether
        if tp is None:
            return 0.0
        x_t = self.p + self.R @ self._attach_com
        L = float(np.linalg.norm(np.asarray(tp.insertion_point, float) - x_t))
        return tp.tension * L + 0.5 * tp.stiffness * max(0.0, L - tp.slack) ** 2

    # ---------------------------------------------------------------- dynamics
    def step(
        self,
        dt: float,
        p_a: npt.NDArray[np.float64] | None = None,
        R_a: npt.NDArray[np.float64] | None = None,
        push_force: npt.ArrayLike | None = None,
        push_point: npt.ArrayLike | None = None,
    ) -> None:
        """Advance by dt (s). p_a, R_a: actuator pose (ignored without a wrench);
        push_force (3,) N applied at push_point (3,) {W} (default: the centre
        of mass).

        The wrench of eq. 17 (and beyond it, module docstring) is summed at the
        current pose; the velocities follow from it (linearly implicit while
        touching, the free rigid body's split flow otherwise), then the pose
        from the new velocities.

        Written with plain floats for the 3-vectors: at the 1 kHz step numpy's
        per-call overhead on 3-element arrays would dominate the budget.
        """
        s = self._step_start()
        net = _NetWrench(self._weight)
        self._add_magnetic(net, s, p_a, R_a)
        rows = self._add_contact(net, s, dt)
        self._add_tether(net, s)
        self._add_push(net, s, push_force, push_point)
        if rows is not None:
            v_new, w_new = self._implicit_contact_velocities(net, s, dt, rows)
            q = _exp_map(self.q, w_new, dt)
        else:
            v_new, w_new, q = self._free_flow(net, s, dt)
        self._commit(s, dt, v_new, w_new, q)

    def _step_start(self):
        """The state at the start of the step as plain floats (`_StepStart`)."""
        Rl = self.R.tolist()
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = Rl
        p = self.p.tolist()
        wbx, wby, wbz = w_body = self.w.tolist()
        cx, cy, cz = self._com_l
        gx = r00 * cx + r01 * cy + r02 * cz
        gy = r10 * cx + r11 * cy + r12 * cz
        gz = r20 * cx + r21 * cy + r22 * cz
        w = (
            r00 * wbx + r01 * wby + r02 * wbz,
            r10 * wbx + r11 * wby + r12 * wbz,
            r20 * wbx + r21 * wby + r22 * wbz,
        )
        return _StepStart(self.R, Rl, p, self.v.tolist(), w_body, w, (gx, gy, gz))

    def _add_magnetic(self, net, s, p_a, R_a):
        """The actuator's force and torque on the capsule (the wrench of eq. 13,
        here of the exact finite magnets), the torque moved to the centre of mass."""
        if self.wrench is None or p_a is None:
            return
        gx, gy, gz = s.com
        p_c = np.array(s.capsule_centre())
        f_m, t_m = self.wrench.wrench(p_c, s.R, p_a, R_a)
        self.last_magnetic = (f_m, t_m)
        fx, fy, fz = f_m.tolist()
        tx, ty, tz = t_m.tolist()
        # torque about the centre of mass: tau_c + (p_c - p) x f, p_c - p = -R com
        net.add(
            fx, fy, fz, tx - (gy * fz - gz * fy), ty - (gz * fx - gx * fz), tz - (gx * fy - gy * fx)
        )

    def _add_contact(self, net, s, dt):
        """The contact model's wrench on the corner spheres. Returns the touching
        contacts' implicit-step rows, or None when nothing touches (free flight)."""
        if self.contact is None:
            return None
        centres = (s.capsule_centre() + self._spheres @ s.R.T).tolist()
        rows = []
        Fc, Tc, n = self.contact.wrench(centres, self._sphere_r, s.p, s.v, s.w, dt, rows)
        self.last_contacts = n
        if not n:
            return None
        net.add(Fc[0], Fc[1], Fc[2], Tc[0], Tc[1], Tc[2])
        net.angular_damping += self.contact.angular_damping
        return rows

    def _add_tether(self, net, s):
        """The tether's pull toward the insertion point and its viscous drag, at
        the attachment point (TetherParams)."""
        tp = self.tether
        if tp is None:
            return
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = s.Rl
        px, py, pz = s.p
        vx, vy, vz = s.v
        wx, wy, wz = s.w
        ax, ay, az = self._attach_com_l
        rx = r00 * ax + r01 * ay + r02 * az
        ry = r10 * ax + r11 * ay + r12 * az
        rz = r20 * ax + r21 * ay + r22 * az
        ix, iy, iz = self._insert_l
        ux, uy, uz = ix - px - rx, iy - py - ry, iz - pz - rz
        L = math.sqrt(ux * ux + uy * uy + uz * uz)
        fx = fy = fz = 0.0
        if L > 1e-9:
            pull = (tp.tension + tp.stiffness * max(0.0, L - tp.slack)) / L
            fx, fy, fz = pull * ux, pull * uy, pull * uz
        # Viscous drag at the attachment point (explicit: c dt / m ~ 3e-3).
        c = tp.drag
        fx -= c * (vx + wy * rz - wz * ry)
        fy -= c * (vy + wz * rx - wx * rz)
        fz -= c * (vz + wx * ry - wy * rx)
        net.add(fx, fy, fz, ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx)
        net.angular_damping += tp.angular_drag

    def _add_push(self, net, s, push_force, push_point):
        """An external push (a Disturbance), at push_point or the centre of mass."""
        if push_force is None:
            return
        fx, fy, fz = (float(v) for v in push_force)
        if push_point is None:
            net.add_force(fx, fy, fz)
            return
        px, py, pz = s.p
        rx, ry, rz = push_point[0] - px, push_point[1] - py, push_point[2] - pz
        net.add(fx, fy, fz, ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx)

    def _world_inertia(self, Rl):
        """R diag(I) R^T, the inertia about the centre of mass in {W} (nested lists)."""
        I0, I1, I2 = self._I_l
        return [
            [
                I0 * Rl[i][0] * Rl[j][0] + I1 * Rl[i][1] * Rl[j][1] + I2 * Rl[i][2] * Rl[j][2]
                for j in range(3)
            ]
            for i in range(3)
        ]

    def _implicit_contact_velocities(self, net, s, dt, rows):
        """(v {W}, w {C}) at the end of a touching step.

        Contacts are stiff: linearly implicit (backward) Euler in the 6-DOF
        velocity, (M + dt C + dt^2 K) dxi = dt (f - dt K xi), with K, C the
        contact stiffness and damping seen through each contact's Jacobian
        J = [I, -[r]x] (unconditionally stable for the springs)."""
        H, g = implicit_matrix(rows)
        Iw = self._world_inertia(s.Rl)
        ang_drag = net.angular_damping
        # M + dt C: mass, world inertia and the implicit angular damping
        cd = dt * ang_drag
        for i in range(3):
            H[i][i] += self.mass
            Hi = H[3 + i]
            Ii = Iw[i]
            Hi[3] += Ii[0]
            Hi[4] += Ii[1]
            Hi[5] += Ii[2]
            Hi[3 + i] += cd
        # gyroscopic torque -w x (Iw w) and damping
        wx, wy, wz = s.w
        lx = Iw[0][0] * wx + Iw[0][1] * wy + Iw[0][2] * wz
        ly = Iw[1][0] * wx + Iw[1][1] * wy + Iw[1][2] * wz
        lz = Iw[2][0] * wx + Iw[2][1] * wy + Iw[2][2] * wz
        T = net.T
        T[0] += -(wy * lz - wz * ly) - ang_drag * wx
        T[1] += -(wz * lx - wx * lz) - ang_drag * wy
        T[2] += -(wx * ly - wy * lx) - ang_drag * wz
        d = _solve_spd(H, net.F, T, g, dt)
        vx, vy, vz = s.v
        nwx, nwy, nwz = wx + d[3], wy + d[4], wz + d[5]
        # back to the body frame: R^T w
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = s.Rl
        w_body = (
            r00 * nwx + r10 * nwy + r20 * nwz,
            r01 * nwx + r11 * nwy + r21 * nwz,
            r02 * nwx + r12 * nwy + r22 * nwz,
        )
        return (vx + d[0], vy + d[1], vz + d[2]), w_body

    def _free_flow(self, net, s, dt):
        """(v {W}, w {C}, orientation quaternion) at the end of a free step.

        Symplectic Euler - kick with the forces at the current pose, then
        drift. The rotational drift is the free rigid body's exact split flow
        (Dullweber, Leimkuhler & McLachlan, J. Chem. Phys. 107, 1997):
        rotations about the body axes 1,2,3,2,1, each exact, so the scheme
        stays symplectic (no energy drift) with the gyroscopic term."""
        Fx, Fy, Fz = net.F
        Tx, Ty, Tz = net.T
        ang_drag = net.angular_damping
        I0, I1, I2 = self._I_l
        vx, vy, vz = s.v
        wbx, wby, wbz = s.w_body
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = s.Rl
        h = dt / self.mass
        v_new = (vx + h * Fx, vy + h * Fy, vz + h * Fz)
        tbx = r00 * Tx + r10 * Ty + r20 * Tz
        tby = r01 * Tx + r11 * Ty + r21 * Tz
        tbz = r02 * Tx + r12 * Ty + r22 * Tz
        # angular momentum kick, damping implicit per axis
        p0 = (I0 * wbx + dt * tbx) / (1.0 + dt * ang_drag / I0)
        p1 = (I1 * wby + dt * tby) / (1.0 + dt * ang_drag / I1)
        p2 = (I2 * wbz + dt * tbz) / (1.0 + dt * ang_drag / I2)
        (p0, p1, p2), q = _split_rotation(self.q, (p0, p1, p2), self._I_l, dt)
        return v_new, (p0 / I0, p1 / I1, p2 / I2), q

    def _commit(self, s, dt, v_new, w_new, q):
        """The end of the step: new velocities, the position drifted with them,
        the unit orientation, and the accelerations they imply (for the IMU)."""
        vx, vy, vz = s.v
        wbx, wby, wbz = s.w_body
        px, py, pz = s.p
        nvx, nvy, nvz = v_new
        nbx, nby, nbz = w_new
        idt = 1.0 / dt
        self.last_accel = np.array(((nvx - vx) * idt, (nvy - vy) * idt, (nvz - vz) * idt))
        self.last_alpha = np.array(((nbx - wbx) * idt, (nby - wby) * idt, (nbz - wbz) * idt))
        self.v = np.array((nvx, nvy, nvz))
        self.p = np.array((px + dt * nvx, py + dt * nvy, pz + dt * nvz))
        self.w = np.array((nbx, nby, nbz))
        n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        self.q = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
        self.R = _quat_to_matrix(self.q)


class _StepStart(NamedTuple):
    """A step's starting state as plain floats: R (the matrix) and Rl (nested
    lists), centre of mass p and v in {W}, angular velocity w_body in {C} and
    w in {W}, com = R com (the centre of mass from the magnet centre, {W})."""

    R: np.ndarray
    Rl: list
    p: list
    v: list
    w_body: list
    w: tuple
    com: tuple

    def capsule_centre(self):
        """p_c = p - R com, the magnet centre in {W}."""
        (px, py, pz), (gx, gy, gz) = self.p, self.com
        return (px - gx, py - gy, pz - gz)


class _NetWrench:
    """The step's total force F and torque T about the centre of mass ({W},
    lists), summed source by source from the weight, and the angular damping
    (N m s) the sources add."""

    __slots__ = ('F', 'T', 'angular_damping')

    def __init__(self, weight: Sequence[float]) -> None:
        self.F = list(weight)
        self.T = [0.0, 0.0, 0.0]
        self.angular_damping = 0.0

    def add_force(self, fx, fy, fz):
        F = self.F
        F[0] += fx
        F[1] += fy
        F[2] += fz

    def add(self, fx, fy, fz, tx, ty, tz):
        self.add_force(fx, fy, fz)
        T = self.T
        T[0] += tx
        T[1] += ty
        T[2] += tz


def _solve_spd(H, F, T, g, dt):
    """The velocity change dxi (6,) of the implicit contact step:
    H dxi = dt (f - dt g), H symmetric positive definite."""
    dt2 = dt * dt
    # LAPACK Cholesky solve; called directly, it has a third of
    # numpy.linalg.solve's overhead.
    _, d, info = _dposv(
        H,
        [
            dt * F[0] - dt2 * g[0],
            dt * F[1] - dt2 * g[1],
            dt * F[2] - dt2 * g[2],
            dt * T[0] - dt2 * g[3],
            dt * T[1] - dt2 * g[4],
            dt * T[2] - dt2 * g[5],
        ],
    )
    if info != 0:
        raise FloatingPointError(
            f'implicit contact step: matrix not positive definite (info={info})'
        )
    return d.tolist()


def _split_rotation(q, L_body, inertia, dt):
    """The free rigid body's rotation over dt as the symmetric split 1,2,3,2,1
    (`_DLM`): each part an exact rotation about one body axis, of the body
    angular momentum L_body (3,) and of the orientation q. Returns (L_body, q)."""
    p0, p1, p2 = L_body
    I0, I1, I2 = inertia
    for axis, frac in _DLM:
        if axis == 0:
            th = frac * dt * p0 / I0
            c, s = math.cos(th), math.sin(th)
            p1, p2 = c * p1 + s * p2, c * p2 - s * p1
        elif axis == 1:
            th = frac * dt * p1 / I1
            c, s = math.cos(th), math.sin(th)
            p0, p2 = c * p0 - s * p2, s * p0 + c * p2
        else:
            th = frac * dt * p2 / I2
            c, s = math.cos(th), math.sin(th)
            p0, p1 = c * p0 + s * p1, c * p1 - s * p0
        sh, ch = math.sin(0.5 * th), math.cos(0.5 * th)
        e = [0.0, 0.0, 0.0, ch]
        e[axis] = sh
        q = _quat_mul(q, e)
    return (p0, p1, p2), q


def _exp_map(q, w_body, dt):
    """q * exp(w dt / 2): the orientation q advanced by the body angular
    velocity w_body (3,) held over dt (not normalized)."""
    wx, wy, wz = w_body[0] * dt, w_body[1] * dt, w_body[2] * dt
    th = math.sqrt(wx * wx + wy * wy + wz * wz)
    if th < 1e-8:
        s, c = 0.5, 1.0
    else:
        s, c = math.sin(0.5 * th) / th, math.cos(0.5 * th)
    return _quat_mul(q, (wx * s, wy * s, wz * s, c))


def _cross_rows(a, B):
    """a (3,) x each row of B (K,3), and row-wise A x B for A (K,3)."""
    A = np.broadcast_to(a, B.shape)
    out = np.empty(B.shape)
    out[:, 0] = A[:, 1] * B[:, 2] - A[:, 2] * B[:, 1]
    out[:, 1] = A[:, 2] * B[:, 0] - A[:, 0] * B[:, 2]
    out[:, 2] = A[:, 0] * B[:, 1] - A[:, 1] * B[:, 0]
    return out
