"""Actuator pose from a desired wrench on the capsule: paper eq. 20.

    p_a*, m_a* = argmin || [f_d; tau_d] - [f(p_a, m_a); tau(p_a, m_a)] ||^2
                 s.t. p_a in W (safe box), m_a in R^3,
    m_hat_a = m_a* / |m_a*|,

with the point-dipole force and torque of eqs. 14-16 (force_dipole). Solved by
a bounded Levenberg-Marquardt on the 6 unknowns [p_a; m_a], using the analytic
Jacobian d[f; tau]/d[p_a; m_a] of force_dipole.dipole_force_torque_jacobian,
warm-started from the previous solution.

What is added to eq. 20, and why:

- Torque projection. tau = m_c x b is always normal to m_c, so the component
  of tau_d along m_hat_c is reachable by no actuator pose; it is removed before
  solving (it would only add a constant to the cost) and the projected tau_d is
  what the result reports as torque_desired.
- Magnitude term. The reachable wrenches are then 5-dimensional (3 force +
  2 torque) while [p_a; m_a] has 6 unknowns: with m_a free as in the paper the
  solutions form a one-parameter family and the normalized moment does not
  produce the solved wrench (f and tau are linear in m_a, so normalizing
  scales the wrench by |m_a| / |m_a*|). A residual
  magnitude_weight * (|m_a| / M - 1), M = the actuator's known moment, picks
  the member of the family with |m_a| = M, where the solved wrench is the
  one the arm will produce. magnitude_weight = 0 is the paper as written.
  Either way the result reports the wrench predicted with M m_hat_a.
- Residual weights. Force residuals are divided by force_scale (N), torque
  residuals by torque_scale (N m). Defaults 0.1 N and 5 mN m: their ratio,
  0.05 m, is close to the ratio of the largest torque to the largest force one
  dipole exerts on another at 150-200 mm, (mu0 m m / 2 pi r^3) /
  (3 mu0 m m / 2 pi r^4) = r / 3, so a unit of residual is an equal share of
  what the actuator can do in either.
- Per-cycle limits. From the previous commanded pose the actuator may move at
  most min(max_translation_step, max_speed dt) per axis and turn its moment
  by at most min(max_rotation_step, max_angular_speed dt); the translation
  limit is a box, intersected with W. A minimum actuator-to-capsule distance
  caps the force (the dipole force grows as 1/r^4).

Constraint handling: box bounds by an active set (a variable at a bound whose
gradient points out of the box is frozen for the step), the distance and
rotation limits by projection after each step. Every returned pose satisfies
W, the per-cycle limits and (when any such point exists) the minimum
distance; when none exists the farthest reachable point is returned with
status FAILED.

Status:
  OK          the predicted wrench (normalized moment) is within ok_tolerance
              of the request (relative, weighted norm);
  LIMITED     not within tolerance and a per-cycle limit is active: the
              actuator is on its way, this cycle's step was clipped;
  INFEASIBLE  not within tolerance with no per-cycle limit active: the
              request is not reachable in W (or outside the minimum
              distance); the best pose found is returned;
  FAILED      no pose satisfies all constraints (previous pose unusable, or
              the capsule closer than min_distance to every reachable pose),
              or non-finite model output; a safe pose is returned.
"""

import enum
import math
import time
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    'SolverStatus', 'ActuatorSolverConfig', 'ActuatorSolution',
    'ActuatorSolver', 'solve_actuator_pose', 'project_torque',
]


class SolverStatus(str, enum.Enum):
    OK = 'OK'
    LIMITED = 'LIMITED'
    INFEASIBLE = 'INFEASIBLE'
    FAILED = 'FAILED'


def _vec3(v, name):
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise ValueError(f'{name} must have shape (3,), got {a.shape} ({v!r})')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must be finite, got {v!r}')
    return a


def _unit3(v, name):
    a = _vec3(v, name)
    n = math.sqrt(float(a @ a))
    if n < 1e-12:
        raise ValueError(f'{name} must be a non-zero vector, got {v!r}')
    return a / n


def _positive(x, name, allow_inf=False):
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a real number, got {x!r}') from None
    if math.isnan(v) or v <= 0.0 or (math.isinf(v) and not allow_inf):
        raise ValueError(f'{name} must be positive{" (inf allowed)" if allow_inf else " and finite"}, got {x!r}')
    return v


def _nonneg(x, name):
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a real number, got {x!r}') from None
    if not math.isfinite(v) or v < 0.0:
        raise ValueError(f'{name} must be finite and >= 0, got {x!r}')
    return v


def project_torque(tau, m_c):
    """tau with its component along m_c removed: the part of a desired torque
    a field can produce, since tau = m_c x b (eq. 15) is normal to m_c."""
    tau = _vec3(tau, 'tau')
    m = _unit3(m_c, 'm_c')
    return tau - (tau @ m) * m


@dataclass(frozen=True)
class ActuatorSolverConfig:
    """Settings of the eq. 20 solver (SI).

    workspace_lo, workspace_hi: corners of the safe box W for p_a (m, {W}).
    capsule_moment, actuator_moment: dipole moment magnitudes (A m^2)
        (paper hardware ~3.8 and ~600; PAPER-NOTES item 8: from config/).
    max_translation_step (m), max_rotation_step (rad): per-cycle limits from
        the previous commanded pose; max_speed (m/s), max_angular_speed
        (rad/s) limit the same by dt. inf disables a limit.
    min_distance: least |p_a - p_c| (m); 0.15 m caps the coaxial force of the
        paper's magnets near 2.7 N.
    force_scale (N), torque_scale (N m): residual weights 1/scale (module doc).
    magnitude_weight: weight of (|m_a|/M - 1); 0 = the paper's free m_a.
    ok_tolerance: relative weighted wrench error accepted as OK.
    max_iterations: LM iterations per solve.
    """

    workspace_lo: tuple
    workspace_hi: tuple
    capsule_moment: float
    actuator_moment: float
    max_translation_step: float = 0.01
    max_rotation_step: float = math.radians(10.0)
    max_speed: float = 0.25
    max_angular_speed: float = math.radians(90.0)
    min_distance: float = 0.15
    force_scale: float = 0.1
    torque_scale: float = 0.005
    magnitude_weight: float = 1.0
    ok_tolerance: float = 0.02
    max_iterations: int = 30

    def __post_init__(self):
        lo = _vec3(self.workspace_lo, 'workspace_lo')
        hi = _vec3(self.workspace_hi, 'workspace_hi')
        if np.any(lo >= hi):
            raise ValueError(f'workspace_lo {tuple(lo)} must be below workspace_hi {tuple(hi)} on every axis')
        object.__setattr__(self, 'workspace_lo', tuple(lo.tolist()))
        object.__setattr__(self, 'workspace_hi', tuple(hi.tolist()))
        for name in ('capsule_moment', 'actuator_moment', 'force_scale', 'torque_scale',
                     'ok_tolerance'):
            object.__setattr__(self, name, _positive(getattr(self, name), name))
        for name in ('max_translation_step', 'max_rotation_step', 'max_speed',
                     'max_angular_speed'):
            object.__setattr__(self, name, _positive(getattr(self, name), name, allow_inf=True))
        object.__setattr__(self, 'min_distance', _nonneg(self.min_distance, 'min_distance'))
        object.__setattr__(self, 'magnitude_weight',
                           _nonneg(self.magnitude_weight, 'magnitude_weight'))
        it = self.max_iterations
        if isinstance(it, bool) or not isinstance(it, (int, np.integer)) or it < 1:
            raise ValueError(f'max_iterations must be an integer >= 1, got {it!r}')


@dataclass(frozen=True)
class ActuatorSolution:
    """Result of one solve. Vectors in {W}, SI.

    p_a: commanded actuator position; m_hat_a: commanded moment direction;
    m_a: the solved (unnormalized) moment vector of eq. 20;
    force, torque: wrench on the capsule predicted with actuator_moment *
        m_hat_a (what the arm will produce);
    force_desired, torque_desired: the request (torque projected normal to m_c);
    cost: 0.5 |weighted wrench residual|^2 of the prediction;
    relative_error: |weighted residual| / |weighted request|;
    iterations, status (SolverStatus), active (names of active constraints:
    'workspace', 'translation_step', 'rotation_step', 'min_distance'),
    solve_time (s, wall clock), message.
    """

    p_a: np.ndarray
    m_hat_a: np.ndarray
    m_a: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    force_desired: np.ndarray
    torque_desired: np.ndarray
    cost: float
    relative_error: float
    iterations: int
    status: SolverStatus
    active: tuple = field(default_factory=tuple)
    solve_time: float = 0.0
    message: str = ''


def _default_model():
    from .force_dipole import dipole_force_torque_jacobian
    return dipole_force_torque_jacobian


def _rotate_towards(u_from, u_to, max_angle):
    """Unit vector at most max_angle from u_from on the great circle to u_to
    (both unit). Returns (vector, clipped)."""
    c = float(u_from @ u_to)
    ang = math.atan2(math.sqrt(max(0.0, 1.0 - c * c)), c)
    if ang <= max_angle:
        return u_to, False
    w = u_to - c * u_from
    nw = math.sqrt(float(w @ w))
    if nw < 1e-12:
        # u_to opposite u_from: any great circle; pick one normal to u_from
        k = int(np.argmin(np.abs(u_from)))
        e = np.zeros(3)
        e[k] = 1.0
        w = e - (e @ u_from) * u_from
        nw = math.sqrt(float(w @ w))
    w /= nw
    return math.cos(max_angle) * u_from + math.sin(max_angle) * w, True


class _Problem:
    """One cycle's constraints and residual for eq. 20."""

    def __init__(self, cfg, model, p_c, m_c, f_d, tau_d, lo, hi, m_hat_prev, max_rot):
        self.cfg = cfg
        self.model = model
        self.p_c = p_c
        self.m_c = m_c
        self.f_d = f_d
        self.tau_d = tau_d
        self.lo = lo
        self.hi = hi
        self.m_hat_prev = m_hat_prev
        self.max_rot = max_rot
        self.M = cfg.actuator_moment
        self.wf = 1.0 / cfg.force_scale
        self.wt = 1.0 / cfg.torque_scale
        self.wm = cfg.magnitude_weight
        self.d2min = cfg.min_distance ** 2

    def evaluate(self, p, m):
        """(weighted residual r (7,), Jacobian dr/d[p; m] (7, 6))."""
        f, tau, J = self.model(self.p_c, self.m_c, p, m)
        nm = math.sqrt(float(m @ m))
        r = np.empty(7)
        r[:3] = self.wf * (np.asarray(f) - self.f_d)
        r[3:6] = self.wt * (np.asarray(tau) - self.tau_d)
        r[6] = self.wm * (nm / self.M - 1.0)
        Jr = np.empty((7, 6))
        Jr[:3] = self.wf * J[:3]
        Jr[3:6] = self.wt * J[3:]
        Jr[6, :3] = 0.0
        Jr[6, 3:] = (self.wm / (self.M * nm)) * m
        return r, Jr

    def project_position(self, p):
        """Nearest-ish point of box [lo, hi] outside the min-distance ball.
        Returns (p, ok)."""
        p = np.minimum(np.maximum(p, self.lo), self.hi)
        if self.d2min == 0.0:
            return p, True
        for _ in range(4):
            d = p - self.p_c
            d2 = float(d @ d)
            if d2 >= self.d2min * (1.0 - 1e-12):
                return p, True
            if d2 < 1e-24:
                d = np.array([0.0, 0.0, 1.0])
                d2 = 1.0
            p = self.p_c + d * (self.cfg.min_distance / math.sqrt(d2))
            p = np.minimum(np.maximum(p, self.lo), self.hi)
        d = p - self.p_c
        if float(d @ d) >= self.d2min * (1.0 - 1e-12):
            return p, True
        # radial pushes keep hitting the box: the farthest box vertex is the
        # safest reachable point (distance is convex, maximal at a vertex)
        far = np.where(np.abs(self.lo - self.p_c) > np.abs(self.hi - self.p_c), self.lo, self.hi)
        d = far - self.p_c
        return far, float(d @ d) >= self.d2min * (1.0 - 1e-12)

    def project_moment(self, m, m_fallback):
        nm = math.sqrt(float(m @ m))
        if not math.isfinite(nm) or nm < 1e-6 * self.M:
            m = m_fallback
            nm = math.sqrt(float(m @ m))
        u, _ = _rotate_towards(self.m_hat_prev, m / nm, self.max_rot)
        return u * nm

    def project(self, p, m, m_fallback):
        p, ok = self.project_position(p)
        return p, self.project_moment(m, m_fallback), ok


def _lm(prob, p, m, max_iter):
    """Bounded Levenberg-Marquardt in scaled variables [p / L; m / M].
    Returns (p, m, iterations, ok_position, finite)."""
    L = 0.05  # m: length of the order of a few per-cycle steps
    scale = np.array([L, L, L, prob.M, prob.M, prob.M])
    p, m, ok_pos = prob.project(p, m, prob.M * prob.m_hat_prev)
    r, Jr = prob.evaluate(p, m)
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(Jr))):
        return p, m, 0, ok_pos, False
    cost = 0.5 * float(r @ r)
    lam = None
    it = 0
    eps_b = 1e-12
    while it < max_iter:
        it += 1
        Js = Jr * scale
        g = Js.T @ r
        free = np.ones(6, dtype=bool)
        at_lo = p <= prob.lo + eps_b
        at_hi = p >= prob.hi - eps_b
        # frozen: at a bound with the descent direction (-g) pointing out
        free[:3] = ~((at_lo & (g[:3] > 0.0)) | (at_hi & (g[:3] < 0.0)))
        A = Js[:, free].T @ Js[:, free]
        gf = g[free]
        if lam is None:
            lam = 1e-3 * max(float(np.max(np.diag(A))), 1e-12)
        if float(np.max(np.abs(gf), initial=0.0)) < 1e-14:
            break
        improved = False
        while lam < 1e12:
            try:
                step = -np.linalg.solve(A + lam * np.eye(A.shape[0]), gf)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            ds = np.zeros(6)
            ds[free] = step
            dx = ds * scale
            p_t, m_t, ok_t = prob.project(p + dx[:3], m + dx[3:], m)
            r_t, J_t = prob.evaluate(p_t, m_t)
            if not (np.all(np.isfinite(r_t)) and np.all(np.isfinite(J_t))):
                lam *= 10.0
                continue
            cost_t = 0.5 * float(r_t @ r_t)
            if cost_t < cost:
                moved = float(np.max(np.abs((np.concatenate([p_t - p, m_t - m])) / scale)))
                rel = (cost - cost_t) / max(cost, 1e-300)
                p, m, r, Jr, cost, ok_pos = p_t, m_t, r_t, J_t, cost_t, ok_t
                lam = max(lam / 3.0, 1e-15)
                improved = True
                break
            lam *= 4.0
        if not improved:
            break
        if cost < 1e-20 or rel < 1e-12 or moved < 1e-12:
            break
    return p, m, it, ok_pos, True


def solve_actuator_pose(config, p_c, m_hat_c, f_d, tau_d, p_a_prev, m_hat_a_prev, dt,
                        warm_start=None, model=None):
    """One cycle of eq. 20 (see module docstring).

    p_c, m_hat_c: capsule position (m) and moment direction (normalized here);
    f_d (N), tau_d (N m): desired wrench (eq. 19);
    p_a_prev, m_hat_a_prev: previous commanded actuator pose (the per-cycle
        limits are measured from it);
    dt: time since that command (s, > 0), for the speed limits;
    warm_start: optional (p_a, m_a) start (e.g. the previous solution's raw
        m_a); default the previous pose with moment actuator_moment;
    model: f(p_c, m_c, p_a, m_a) -> (f, tau, J 6x6 = d[f; tau]/d[p_a; m_a]);
        default force_dipole.dipole_force_torque_jacobian.
    Returns ActuatorSolution.
    """
    t_start = time.perf_counter()
    if not isinstance(config, ActuatorSolverConfig):
        raise ValueError(f'config must be an ActuatorSolverConfig, got {type(config).__name__}')
    cfg = config
    p_c = _vec3(p_c, 'p_c')
    m_hat_c = _unit3(m_hat_c, 'm_hat_c')
    f_d = _vec3(f_d, 'f_d')
    tau_d = _vec3(tau_d, 'tau_d')
    p_prev = _vec3(p_a_prev, 'p_a_prev')
    m_hat_prev = _unit3(m_hat_a_prev, 'm_hat_a_prev')
    dt = _positive(dt, 'dt')
    if model is None:
        model = _default_model()
    M = cfg.actuator_moment
    m_c = cfg.capsule_moment * m_hat_c
    tau_p = tau_d - (tau_d @ m_hat_c) * m_hat_c

    step = min(cfg.max_translation_step, cfg.max_speed * dt)
    max_rot = min(cfg.max_rotation_step, cfg.max_angular_speed * dt, math.pi)
    w_lo = np.array(cfg.workspace_lo)
    w_hi = np.array(cfg.workspace_hi)
    lo = np.maximum(w_lo, p_prev - step)
    hi = np.minimum(w_hi, p_prev + step)

    def finish(p, m, iterations, status, active, message):
        nm = math.sqrt(float(m @ m))
        m_hat = m / nm if nm > 0 and math.isfinite(nm) else m_hat_prev
        try:
            f, tau, _ = model(p_c, m_c, p, M * m_hat)
            f = np.asarray(f, dtype=float)
            tau = np.asarray(tau, dtype=float)
        except (ValueError, FloatingPointError, ZeroDivisionError):
            f = tau = np.full(3, np.nan)
        res = np.concatenate([(f - f_d) / cfg.force_scale, (tau - tau_p) / cfg.torque_scale])
        req = np.concatenate([f_d / cfg.force_scale, tau_p / cfg.torque_scale])
        err = float(np.linalg.norm(res))
        rel = err / max(float(np.linalg.norm(req)), 1e-9)
        if not np.isfinite(err):
            status = SolverStatus.FAILED
            message = message or 'non-finite predicted wrench'
        elif status is None:
            cyc = 'translation_step' in active or 'rotation_step' in active
            if rel <= cfg.ok_tolerance:
                status = SolverStatus.OK
            elif cyc:
                status = SolverStatus.LIMITED
            else:
                status = SolverStatus.INFEASIBLE
        return ActuatorSolution(
            p_a=p.copy(), m_hat_a=m_hat.copy(), m_a=m.copy(), force=f, torque=tau,
            force_desired=f_d.copy(), torque_desired=tau_p, cost=0.5 * err * err,
            relative_error=rel, iterations=int(iterations), status=status,
            active=tuple(active), solve_time=time.perf_counter() - t_start,
            message=message)

    if np.any(lo > hi):
        # previous pose farther from W than one step: no pose meets both
        return finish(p_prev, M * m_hat_prev, 0, SolverStatus.FAILED, (),
                      'previous actuator pose is more than one step outside the workspace W; '
                      'holding it')

    if warm_start is None:
        p0, m0 = p_prev, M * m_hat_prev
    else:
        p0 = _vec3(warm_start[0], 'warm_start[0]')
        m0 = _vec3(warm_start[1], 'warm_start[1]')
    prob = _Problem(cfg, model, p_c, m_c, f_d, tau_p, lo, hi, m_hat_prev, max_rot)
    p, m, it, ok_pos, finite = _lm(prob, p0, m0, cfg.max_iterations)
    if not finite:
        p, _ = prob.project_position(p_prev)
        return finish(p, M * m_hat_prev, it, SolverStatus.FAILED, (),
                      'model returned non-finite values; holding')

    tol = 1e-9
    active = []
    if np.any(np.abs(p - w_lo) < tol) or np.any(np.abs(p - w_hi) < tol):
        active.append('workspace')
    at_step = ((np.abs(p - (p_prev - step)) < tol) & (p_prev - step > w_lo)) | \
              ((np.abs(p - (p_prev + step)) < tol) & (p_prev + step < w_hi))
    if np.any(at_step):
        active.append('translation_step')
    nm = math.sqrt(float(m @ m))
    ang = math.atan2(np.linalg.norm(np.cross(m_hat_prev, m / nm)), float(m_hat_prev @ m) / nm)
    if max_rot < math.pi and ang >= max_rot - 1e-9:
        active.append('rotation_step')
    if cfg.min_distance > 0 and np.linalg.norm(p - p_c) <= cfg.min_distance * (1 + 1e-9):
        active.append('min_distance')
    if not ok_pos:
        return finish(p, m, it, SolverStatus.FAILED, active,
                      f'capsule within min_distance {cfg.min_distance} m of every reachable '
                      'actuator position; moved to the farthest one')
    return finish(p, m, it, None, active, '')


class ActuatorSolver:
    """eq. 20 solved each control cycle, warm-started from the last solution
    and limited relative to the last commanded pose."""

    def __init__(self, config, model=None):
        if not isinstance(config, ActuatorSolverConfig):
            raise ValueError(f'config must be an ActuatorSolverConfig, got {type(config).__name__}')
        self.config = config
        self._model = model if model is not None else _default_model()
        self._last = None  # (p_a, m_hat_a, m_a raw)

    @property
    def last(self):
        """Last commanded (p_a, m_hat_a), or None."""
        return None if self._last is None else (self._last[0].copy(), self._last[1].copy())

    def reset(self, p_a=None, m_hat_a=None):
        """Forget the last solution; optionally seed it with the actuator's
        measured pose."""
        if p_a is None and m_hat_a is None:
            self._last = None
            return
        p = _vec3(p_a, 'p_a')
        u = _unit3(m_hat_a, 'm_hat_a')
        self._last = (p, u, self.config.actuator_moment * u)

    def solve(self, p_c, m_hat_c, f_d, tau_d, dt, p_a_prev=None, m_hat_a_prev=None):
        """Solve one cycle. p_a_prev / m_hat_a_prev default to the last
        commanded pose (required on the first call, or call reset first)."""
        if p_a_prev is None or m_hat_a_prev is None:
            if self._last is None:
                raise ValueError('p_a_prev and m_hat_a_prev are required before the first solve '
                                 '(or call reset(p_a, m_hat_a))')
            p_prev = self._last[0] if p_a_prev is None else p_a_prev
            m_prev = self._last[1] if m_hat_a_prev is None else m_hat_a_prev
        else:
            p_prev, m_prev = p_a_prev, m_hat_a_prev
        warm = None
        if self._last is not None:
            warm = (self._last[0], self._last[2])
        sol = solve_actuator_pose(self.config, p_c, m_hat_c, f_d, tau_d, p_prev, m_prev, dt,
                                  warm_start=warm, model=self._model)
        self._last = (sol.p_a.copy(), sol.m_hat_a.copy(), sol.m_a.copy())
        return sol
