"""PD control of the probe pose: velocity estimate, pose errors, desired wrench.

Paper Sec. IV-D-2 (Algorithm 2, lines 2-4):
  - the probe velocity (p_c dot, m_hat_c dot) is the simple moving average of
    pose differences between consecutive steps over a short period;
  - e_p = p_d - p_c, de_p = -p_c dot; e_o = m_hat_c x m_hat_d,
    de_o = m_hat_c dot x m_hat_d;
  - eq. 19: f_d = Kp e_p + Kd de_p - f_g - f_res,  tau_d = Kpo e_o + Kdo de_o,
    with f_g = m g (gravity on the probe) and f_res the constant friction of
    eq. 17, f_res = -f_res |.| p_c dot / |p_c dot|.

Friction at rest (eq. 17 is undefined at zero velocity): inside a velocity
deadband v_db the direction is replaced by a linear ramp,
    f_res = -f_res_mag * v / max(|v|, v_db),
which is eq. 17 exactly for |v| >= v_db, continuous, and zero at rest (no
compensation is applied to a probe that is not moving; the static friction it
must break is then carried by the P term: a steady error of up to
f_res_mag / Kp remains). The deadband also keeps estimator noise on a probe at
rest from flipping a full f_res_mag back and forth; it should exceed the
velocity-estimate noise (about sqrt(2) sigma_p / (window dt)), or the
compensation is mostly noise.

Default gains (PDGains), reasoned for the paper's hardware: a ~30 g probe,
~0.85 N maximum force and ~0.06 N m maximum torque with the 600 A m^2
actuator 200 mm from the 3.8 A m^2 capsule (docs/paper-errata.md E8):
  - Kp = 15 N/m: 10 mm of error asks for 0.15 N, of the order of the friction
    (0.05-0.2 N); 50 mm asks for 0.75 N, near the coupling limit.
  - Kd = 1.5 N s/m: critical damping of the bare 30 g mass would be
    2 sqrt(Kp m) = 1.34 N s/m; slightly over it (tether and tissue add more).
    With a 5-sample velocity window at 100 Hz the noise of a ~2 mm position
    estimate gives ~0.05 m/s of velocity noise, i.e. ~0.08 N: a larger Kd would
    mostly feed noise to the actuator.
  - Kpo = 0.02 N m/rad: 15 deg of error asks for 5 mN m, 90 deg for 20 mN m,
    a third of the available torque, leaving the force budget intact.
  - Kdo = 1e-3 N m s/rad: about critical for the probe's inertia about its
    short axes, ~m L^2 / 12 = 8e-6 kg m^2 for 58 mm and 30 g
    (2 sqrt(Kpo I) = 8e-4).
  - velocity_deadband = 0.01 m/s: the paper's propulsion speed (200 mm in 20 s).

Torque saturation (not in the paper): torque_limit caps |tau_d|. An orientation the
probe cannot take (a pitch its guide does not allow) otherwise keeps asking the
full Kpo e_o, and eq. 20 trades position for it.

Integral term (not in the paper, ErrorIntegral): f_i = Ki sum(e_p dt) is added to
the feedback, each axis bounded (integral_limit) and integrating only while its
error is small (integral_zone). A PD law with Kp = 5 N/m leaves m_err g / Kp of
steady error for a mass error m_err: 3.5 g (the sim's probe against rig.yaml's)
is 7 mm, i.e. the probe lies on the floor plate of the line experiment.

Force saturation (not in the paper): force_limit caps |f_d + f_g|, the part of
the request beyond gravity compensation, keeping its direction. A PD law asks
Kp e_p: with Kp = 40 N/m the paper's 100 mm initial offset asks for 4 N, five
times what the actuator can give at 200 mm. Eq. 20 then chases an unreachable
wrench: the actuator dives to the least distance, the vertical pull presses
the probe on its guide and friction stalls it (bench_closed_loop_offline:
4.2 mm off the line with no limit, 1.5 mm with 0.3 N). Default inf = the paper.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from matatee_core import validate as _validate
from matatee_core.param_spec import param
from matatee_core.validate import nonneg as _nonneg
from matatee_core.validate import vec3 as _vec3

__all__ = [
    'PDGains',
    'VelocityEstimator',
    'ErrorIntegral',
    'pose_errors',
    'velocity_errors',
    'friction_force',
    'pd_wrench',
    'STANDARD_GRAVITY',
]

# Gravitational acceleration in {W} (z up), m/s^2.
STANDARD_GRAVITY = (0.0, 0.0, -9.80665)

# A direction; this module's own threshold for a vector too short to have one.
_unit3 = functools.partial(_validate.unit3, tiny=1e-9)


def _gain(value, name):
    """A gain as a 3x3 matrix: scalar -> k I, 3-vector -> diag, 3x3 as is.
    Must be finite and non-negative (a negative gain destabilizes)."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        K = float(a) * np.eye(3)
    elif a.shape == (3,):
        K = np.diag(a)
    elif a.shape == (3, 3):
        K = a.copy()
    else:
        raise ValueError(f'{name} must be a scalar, 3-vector or 3x3, got shape {a.shape}')
    if not np.all(np.isfinite(K)):
        raise ValueError(f'{name} must be finite, got {value!r}')
    if np.any(np.linalg.eigvalsh(0.5 * (K + K.T)) < -1e-12):
        raise ValueError(f'{name} must be positive semi-definite, got {value!r}')
    return K


def _per_axis(default, unit, quantity, aside='', after=''):
    """A parameter of one value >= 0 per axis of {W}, documented as
    '<quantity> per axis (x, y, z in {W}<aside>)<after>'."""
    doc = f'{quantity} per axis (x, y, z in {{W}}{aside}){after}'
    return param(default, unit, doc, lo=0.0, size=3)


@dataclass(frozen=True)
class PDGains:
    """Gains of eq. 19 (SI). Each gain is a scalar (k I), a 3-vector (diag) or
    a 3x3 matrix in {W}. See the module docstring for how defaults were chosen.

    kp: N/m, kd: N s/m, kpo: N m/rad, kdo: N m s/rad,
    ki: N/(m s), integral gain on e_p (not in the paper; 0 = the paper's PD);
    velocity_deadband: m/s, below which eq. 17's direction is ramped to zero;
    force_limit: N, cap of |f_d + f_g| (module docstring); inf = none;
    torque_limit: N m, cap of |tau_d| (direction kept; module docstring); inf = none;
    integral_limit: N, bound of the integral force, one for every axis or
        (x, y, z) in {W} (anti-windup);
    integral_zone: m, an axis integrates only while its |e_p| is below this
        (conditional integration: a 100 mm approach winds nothing up); inf = always.
    """

    # Defaults: the gains tuned on the sim rig (docs/tuning.md).
    kp: object = _per_axis((5.0, 8.0, 2.0), 'N/m', 'position gain Kp')
    kd: object = _per_axis((0.5, 0.5, 0.1), 'N s/m', 'velocity gain Kd')
    kpo: object = param(
        0.02, 'N m', 'orientation gain Kpo on e_o = m_c x m_d (unitless)', lo=0.0, hi=100.0
    )
    kdo: object = param(1e-3, 'N m s', 'orientation rate gain Kdo', lo=0.0, hi=100.0)
    velocity_deadband: float = param(
        0.01,
        'm/s',
        'below this probe speed the friction compensation ramps to 0 (eq. 17 is undefined at rest)',
        lo=1e-6,
        hi=1.0,
    )
    force_limit: float = param(
        0.15,
        'N',
        'cap of |f_d + f_g|, the request beyond gravity compensation '
        '(direction kept); 0 = none (the paper)',
        lo=0.0,
        hi=100.0,
        zero_is=math.inf,
    )
    torque_limit: float = param(
        0.001,
        'N m',
        'cap of |tau_d| (direction kept); 0 = none (the paper)',
        lo=0.0,
        hi=10.0,
        zero_is=math.inf,
    )
    ki: object = _per_axis(
        (0.0, 2.0, 20.0),
        'N/(m s)',
        'integral gain on e_p',
        aside='; not in the paper',
        after="; 0 = the paper's PD",
    )
    integral_limit: object = _per_axis(
        (0.005, 0.005, 0.05), 'N', 'bound of the integral force', aside='; anti-windup'
    )
    integral_zone: float = param(
        0.005,
        'm',
        'an axis integrates only while its |e_p| is below this; 0 = always',
        lo=0.0,
        hi=10.0,
        zero_is=math.inf,
    )

    def __post_init__(self) -> None:
        mats = []
        for name in ('kp', 'kd', 'kpo', 'kdo', 'ki'):
            value = getattr(self, name)
            K = _gain(value, name)
            mats.append(K)
            # hashable, comparable storage (arrays would break == of the dataclass)
            a = np.asarray(value, dtype=float)
            if a.ndim == 0:
                stored = float(a)
            elif a.ndim == 1:
                stored = tuple(a.tolist())
            else:
                stored = tuple(tuple(r) for r in a.tolist())
            object.__setattr__(self, name, stored)
        v = _nonneg(self.velocity_deadband, 'velocity_deadband')
        if v == 0.0:
            raise ValueError('velocity_deadband must be > 0 (eq. 17 is undefined at rest)')
        object.__setattr__(self, 'velocity_deadband', v)
        # inf = no limit / integrate always
        for name in ('force_limit', 'torque_limit', 'integral_zone'):
            object.__setattr__(
                self, name, _validate.positive(getattr(self, name), name, allow_inf=True)
            )
        try:
            lim_i = np.broadcast_to(np.asarray(self.integral_limit, dtype=float), (3,))
        except (TypeError, ValueError):
            lim_i = None
        if lim_i is None or not np.all(np.isfinite(lim_i)) or np.any(lim_i < 0.0):
            raise ValueError(
                'integral_limit must be one or three finite numbers >= 0, '
                f'got {self.integral_limit!r}'
            )
        object.__setattr__(self, 'integral_limit', tuple(float(v) for v in lim_i))
        for K in mats:
            K.setflags(write=False)
        object.__setattr__(self, '_matrices', tuple(mats))

    def matrices(self) -> tuple[npt.NDArray[np.float64], ...]:
        """(Kp, Kd, Kpo, Kdo) as read-only 3x3 arrays."""
        return self._matrices[:4]

    @property
    def ki_matrix(self) -> npt.NDArray[np.float64]:
        """Ki as a read-only 3x3 array."""
        return self._matrices[4]


class ErrorIntegral:
    """The integral force f_i = Ki sum(e_p dt) of a PID position law (not in the paper),
    each axis bounded by integral_limit (N; the bound is applied to the running sum, so it
    does not wind up beyond it). It takes out what a PD law leaves as a steady error: a
    probe heavier than the configured mass (gravity compensation short by the difference),
    a constant tether pull or drag, the bias of the dipole model's force. Each axis
    integrates only inside integral_zone. reset() empties it (on every resume after a hold)."""

    def __init__(self, gains: PDGains) -> None:
        if not isinstance(gains, PDGains):
            raise ValueError(f'gains must be a PDGains, got {type(gains).__name__}')
        self._Ki = gains.ki_matrix
        self._limit = np.array(gains.integral_limit)
        self._zone = gains.integral_zone
        self.active = bool(np.any(self._Ki != 0.0)) and bool(np.any(self._limit > 0.0))
        self._f = np.zeros(3)

    @property
    def force(self) -> npt.NDArray[np.float64]:
        """Current integral force (N, {W}), a copy."""
        return self._f.copy()

    def reset(self) -> None:
        self._f = np.zeros(3)

    def saturated_axes(self) -> tuple[str, ...]:
        """Names ('x', 'y', 'z') of the axes whose integral sits at its limit."""
        at = (self._limit > 0.0) & (np.abs(self._f) >= self._limit * (1.0 - 1e-9))
        return tuple(n for n, a in zip('xyz', at) if a and self.active)

    def update(self, e_p: npt.ArrayLike, dt: float) -> npt.NDArray[np.float64]:
        """Add Ki e_p dt (e_p m, dt s >= 0), only on the axes whose |e_p| is inside the
        integral zone; returns the bounded integral force (N)."""
        e_p = _vec3(e_p, 'e_p')
        dt = _nonneg(dt, 'dt')
        if self.active:
            e_in = np.where(np.abs(e_p) < self._zone, e_p, 0.0)
            self._f = np.clip(self._f + (self._Ki @ e_in) * dt, -self._limit, self._limit)
        return self._f.copy()


class VelocityEstimator:
    """Probe velocity (p_c dot, m_hat_c dot) from successive pose estimates:
    the simple moving average of pose differences over the last `window`
    steps (paper Sec. IV-D-2).

    The average is sum(dp) / sum(dt) over the window, which is the mean of
    dp_k / dt_k at a constant rate and does not blow up on one short, jittery
    dt. A gap longer than max_gap (s) between samples restarts the window
    (differences across a dropout are not a velocity).
    Before two samples exist the velocity is zero.
    """

    def __init__(self, window: int = 5, max_gap: float = 0.5) -> None:
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
            raise ValueError(f'window must be an integer >= 1, got {window!r}')
        self._max_gap = _nonneg(max_gap, 'max_gap')
        if self._max_gap == 0.0:
            raise ValueError(f'max_gap must be > 0, got {max_gap!r}')
        self._window = int(window)
        self._samples = deque(maxlen=self._window + 1)

    @property
    def window(self) -> int:
        return self._window

    def reset(self) -> None:
        self._samples.clear()

    def update(
        self, t: float, p_c: npt.ArrayLike, m_hat_c: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Add the pose estimate at time t (s); return (p_c dot (m/s),
        m_hat_c dot (1/s)). m_hat_c is normalized here.

        A sample at the same time as the previous one is ignored; a time
        earlier than the previous one raises ValueError (call reset() after a
        clock jump, e.g. a looping bag).
        """
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f't must be finite, got {t!r}')
        p = _vec3(p_c, 'p_c')
        m = _unit3(m_hat_c, 'm_hat_c')
        if self._samples:
            t_last = self._samples[-1][0]
            if t < t_last:
                raise ValueError(f't = {t} is earlier than the previous sample {t_last}')
            if t == t_last:
                return self.velocity()
            if t - t_last > self._max_gap:
                self._samples.clear()
        self._samples.append((t, p, m))
        return self.velocity()

    def velocity(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Current (p_c dot, m_hat_c dot) without adding a sample."""
        if len(self._samples) < 2:
            return np.zeros(3), np.zeros(3)
        t0, p0, m0 = self._samples[0]
        t1, p1, m1 = self._samples[-1]
        # sum of consecutive differences telescopes to last - first
        dt = t1 - t0
        return (p1 - p0) / dt, (m1 - m0) / dt


def pose_errors(
    p_c: npt.ArrayLike, m_c: npt.ArrayLike, p_d: npt.ArrayLike, m_d: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Paper Sec. IV-D-2: e_p = p_d - p_c (m), e_o = m_hat_c x m_hat_d
    (unitless, |e_o| = sin of the angle). Moments are normalized first."""
    p_c = _vec3(p_c, 'p_c')
    p_d = _vec3(p_d, 'p_d')
    m_c = _unit3(m_c, 'm_c')
    m_d = _unit3(m_d, 'm_d')
    return p_d - p_c, np.cross(m_c, m_d)


def velocity_errors(
    p_c_dot: npt.ArrayLike,
    m_c_dot: npt.ArrayLike,
    m_d: npt.ArrayLike,
    p_d_dot: npt.ArrayLike | None = None,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Paper Sec. IV-D-2: de_p = -p_c dot, de_o = m_hat_c dot x m_hat_d.

    The paper's de_p assumes a still target; pass p_d_dot (m/s) to use
    de_p = p_d dot - p_c dot for a moving one (default: the paper's).
    """
    v = _vec3(p_c_dot, 'p_c_dot')
    w = _vec3(m_c_dot, 'm_c_dot')
    m_d = _unit3(m_d, 'm_d')
    de_p = -v if p_d_dot is None else _vec3(p_d_dot, 'p_d_dot') - v
    return de_p, np.cross(w, m_d)


def friction_force(
    p_c_dot: npt.ArrayLike, friction: float, velocity_deadband: float
) -> npt.NDArray[np.float64]:
    """Constant friction resistance of eq. 17, f_res = -f_res v / |v| (N),
    with the deadband ramp -f_res v / max(|v|, v_db) so that it is defined
    (and zero) at rest. friction: f_res magnitude (N)."""
    v = _vec3(p_c_dot, 'p_c_dot')
    f = _nonneg(friction, 'friction')
    db = _nonneg(velocity_deadband, 'velocity_deadband')
    if db == 0.0:
        raise ValueError('velocity_deadband must be > 0')
    return -f * v / max(math.sqrt(float(v @ v)), db)


def pd_wrench(
    e_p: npt.ArrayLike,
    de_p: npt.ArrayLike,
    e_o: npt.ArrayLike,
    de_o: npt.ArrayLike,
    p_c_dot: npt.ArrayLike,
    gains: PDGains,
    mass: float,
    friction: float,
    gravity: npt.ArrayLike = STANDARD_GRAVITY,
    f_i: npt.ArrayLike | None = None,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Desired force and torque on the probe, paper eq. 19:

        f_d   = Kp e_p + Kd de_p - f_g - f_res,   f_g = mass * gravity,
        tau_d = Kpo e_o + Kdo de_o,

    f_res from friction_force(p_c_dot, friction, gains.velocity_deadband)
    (eq. 17); f_i (N, optional: ErrorIntegral.force) is added to the feedback;
    then |f_d + f_g| is capped at gains.force_limit. mass in kg,
    friction (f_res magnitude) in N, gravity in m/s^2 ({W}, z up). Returns (f_d (N), tau_d (N m)).
    """
    if not isinstance(gains, PDGains):
        raise ValueError(f'gains must be a PDGains, got {type(gains).__name__}')
    e_p, de_p = _vec3(e_p, 'e_p'), _vec3(de_p, 'de_p')
    e_o, de_o = _vec3(e_o, 'e_o'), _vec3(de_o, 'de_o')
    mass = _nonneg(mass, 'mass')
    g = _vec3(gravity, 'gravity')
    Kp, Kd, Kpo, Kdo = gains.matrices()
    f_g = mass * g
    f_res = friction_force(p_c_dot, friction, gains.velocity_deadband)
    f_fb = Kp @ e_p + Kd @ de_p - f_res
    if f_i is not None:
        f_fb = f_fb + _vec3(f_i, 'f_i')
    n = math.sqrt(float(f_fb @ f_fb))
    if n > gains.force_limit:
        f_fb = f_fb * (gains.force_limit / n)
    f_d = f_fb - f_g
    tau_d = Kpo @ e_o + Kdo @ de_o
    n = math.sqrt(float(tau_d @ tau_d))
    if n > gains.torque_limit:
        tau_d = tau_d * (gains.torque_limit / n)
    return f_d, tau_d
