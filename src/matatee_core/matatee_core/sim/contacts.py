"""Contact models of the simulated probe, one per experimental setting:

(a) `PlateContact`: free between two horizontal acrylic plates (the paper's
    line experiments, Sec. V-C), z_low <= body <= z_high;
(b) `TubeContact`: inside an esophagus-like tube of radius R around a
    centreline given as points (B-spline fit, scipy.interpolate.splprep, as
    the paper fits its CT points, Sec. V-D);
(c) `HeldPose`: the probe rigidly moved on a scripted pose trajectory (the
    localization experiments, Sec. V-B): no dynamics, the pose is the script's.

The probe's rounded envelope is represented by 8 corner spheres
(`sim_probe.ProbeParams.contact_spheres`). Each sphere that penetrates a
surface by d > 0 gets a penalty (spring-damper) normal force
f_n = max(0, k_n d + c_n d'), and a tangential force from an anchored
tangential spring with Coulomb stick-slip (an elasto-plastic "bristle" model;
e.g. Dupont et al., "Single state elastoplastic friction models", IEEE TAC
47(5), 2002):

    f_trial = -N (k_t e_t + c_t v_t)    (e_t: tangential offset from the anchor;
                                         stiffness and damping grow with the load N)
    stick  if |f_trial| <= mu N  (mu = mu_s while sticking, mu_k while slipping)
    slip   otherwise: f_t = mu_k N f_trial/|f_trial|, anchor dragged along.

A stuck contact therefore holds any tangential load below mu_s N with only the
elastic offset |f|/(k_t N) (micrometres) and no creep; above it, it slides
against mu_k N. The probe integrates the contact springs implicitly (each model
returns its linearization rows), so stiff acrylic contacts are stable at the
1 kHz step.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt
from scipy.interpolate import splev, splprep

from matatee_core.rotation import matrix_to_rotvec

__all__ = [
    'ContactParams',
    'PlateContact',
    'TubeContact',
    'HeldPose',
    'implicit_matrix',
    'fit_centreline',
    'load_centreline',
]


@dataclasses.dataclass(frozen=True)
class ContactParams:
    """Penalty contact with Coulomb friction (per contact sphere).

    Defaults for TPE on acrylic (dry): mu_s 0.45, mu_k 0.35 - an assumption in
    the range reported for elastomers on PMMA (0.3-0.8). k_n = 2e4 N/m per
    sphere: a 1 mm TPE skin on acrylic, 12 um sag per newton on four spheres.
    The probe step treats the contact springs implicitly (sim_probe), so this
    stiffness is stable at 1 kHz although the pitch mode on the plates would
    be ~3600 rad/s (omega dt > 2 explicit).
    """

    k_n: float = 2.0e4  # N/m, normal stiffness per sphere
    c_n: float = 20.0  # N s/m, normal damping per sphere (zeta ~ 0.8 on 4 spheres)
    mu_s: float = 0.45  # static friction coefficient
    mu_k: float = 0.35  # kinetic friction coefficient (<= mu_s)
    k_t: float = 5.5e4  # N/m per N of normal force: tangential (stick) stiffness
    c_t: float = 110.0  # N s/m per N of normal force: tangential damping (zeta ~ 0.7
    # for the resting probe: a load step does not overshoot)
    angular_damping: float = 2e-4  # N m s about the centre of mass while touching

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f'ContactParams.{f.name} must be finite and >= 0, got {v!r}')
        if self.mu_k > self.mu_s:
            raise ValueError(
                f'ContactParams: mu_k ({self.mu_k!r}) must not exceed mu_s ({self.mu_s!r})'
            )
        if self.k_n <= 0 or self.k_t <= 0:
            raise ValueError('ContactParams: k_n and k_t must be positive')


# Soft, gel-lubricated tissue (Sec. V-D: "lubricated with ultrasound coupling
# gel"): friction of capsules on lubricated GI mucosa is ~0.1-0.3 (e.g. Lin et
# al. 2017, the paper's [lin2017friction]); tissue is far softer than acrylic.
TUBE_DEFAULTS = ContactParams(
    k_n=500.0, c_n=1.0, mu_s=0.2, mu_k=0.15, k_t=2.5e4, c_t=50.0, angular_damping=3e-4
)


_SLIP_EPS = 1e-3  # m/s, floor of |u_t| in the implicit sliding friction (caps its damping)


class _Friction:
    """Per-sphere penalty normal force and stick-slip tangential force.

    Plain-float loop over the spheres: with at most 8 contacts this is several
    times faster than numpy's per-call overhead at the 1 kHz step.
    """

    def __init__(self, params: ContactParams, count: int = 8) -> None:
        self.params = params
        self.anchor = [(0.0, 0.0, 0.0)] * count
        self.active = [False] * count
        self.stick = [True] * count
        self.kn_eff = self.kt_eff = self.ct_eff = 0.0

    def reset(self):
        n = len(self.active)
        self.active = [False] * n
        self.stick = [True] * n

    def implicit_terms(self, h, rx, ry, rz, nx, ny, nz, ux, uy, uz):
        """This contact's share of the implicit-step matrix (a 38-tuple, summed
        over the contacts by `implicit_matrix`), for step h: the contact's
        stiffness A = k_t I + (k_n - k_t) n n^T and damping C (same form with
        c_t, c_n) enter as J^T (h^2 A + h C) J with J = [I, -[r]x], and its
        velocity force h J^T A u (u: contact-point velocity) on the right-hand
        side. Sliding contacts have no tangential stiffness; their Coulomb
        force enters C as the viscous mu_k N / |u_t| (see `contact`)."""
        kn, kt, ct = self.kn_eff, self.kt_eff, self.ct_eff
        cn = self.params.c_n if kn > 0.0 else 0.0
        a = h * h * kt + h * ct
        b = h * h * (kn - kt) + h * (cn - ct)
        mx, my, mz = ry * nz - rz * ny, rz * nx - rx * nz, rx * ny - ry * nx  # r x n
        arx, ary, arz = a * rx, a * ry, a * rz
        bx, by, bz = b * nx, b * ny, b * nz
        bmx, bmy, bmz = b * mx, b * my, b * mz
        un = ux * nx + uy * ny + uz * nz
        dk = (kn - kt) * un
        gx, gy, gz = kt * ux + dk * nx, kt * uy + dk * ny, kt * uz + dk * nz  # A u
        return (
            a,
            arx,
            ary,
            arz,
            arx * rx + ary * ry + arz * rz,
            arx * rx,
            arx * ry,
            arx * rz,
            ary * ry,
            ary * rz,
            arz * rz,
            bx * nx,
            bx * ny,
            bx * nz,
            by * ny,
            by * nz,
            bz * nz,
            bx * mx,
            bx * my,
            bx * mz,
            by * mx,
            by * my,
            by * mz,
            bz * mx,
            bz * my,
            bz * mz,
            bmx * mx,
            bmx * my,
            bmx * mz,
            bmy * my,
            bmy * mz,
            bmz * mz,
            gx,
            gy,
            gz,
            ry * gz - rz * gy,
            rz * gx - rx * gz,
            rx * gy - ry * gx,
        )

    def release(self, k):
        self.active[k] = False

    def contact(self, k, d, nx, ny, nz, px, py, pz, vx, vy, vz):
        """Force (fx, fy, fz) of sphere k touching with penetration d > 0, unit
        normal n (pushing the body out), contact point P and its velocity v."""
        prm = self.params
        vn = vx * nx + vy * ny + vz * nz
        fn = prm.k_n * d - prm.c_n * vn
        if fn < 0.0:
            fn = 0.0
        if not self.active[k]:
            self.active[k] = True
            self.stick[k] = True
            self.anchor[k] = (px, py, pz)
        ax, ay, az = self.anchor[k]
        # Tangential stiffness and damping proportional to the normal load (the
        # contact patch grows with it): every stuck contact then reaches its
        # limit mu_s N at the same displacement, so a rigid body holds exactly
        # up to mu_s sum(N) however its weight is shared.
        kt, ct = prm.k_t * fn, prm.c_t * fn
        if kt <= 0.0:
            self.kt_eff = 0.0
            self.kn_eff = 0.0
            self.ct_eff = 0.0
            self.stick[k] = True
            self.anchor[k] = (px, py, pz)
            return fn * nx, fn * ny, fn * nz
        tx = -kt * (px - ax) - ct * vx
        ty = -kt * (py - ay) - ct * vy
        tz = -kt * (pz - az) - ct * vz
        tn = tx * nx + ty * ny + tz * nz  # keep the tangential part only
        tx -= tn * nx
        ty -= tn * ny
        tz -= tn * nz
        mag = math.sqrt(tx * tx + ty * ty + tz * tz)
        lim = (prm.mu_s if self.stick[k] else prm.mu_k) * fn
        self.kt_eff = kt
        self.ct_eff = ct
        self.kn_eff = prm.k_n
        if mag > lim:
            # Sliding: Coulomb force, no tangential stiffness. Explicit, mu_k N
            # would reverse a slow contact within one step (at 9 N on 35 g,
            # 0.1 m/s per ms) and chatter forever (a period-2 limit cycle, all
            # contacts slipping); its implicit linearization as a viscous
            # force mu_k N / |u_t| (Coulomb = c |u_t|) lets backward Euler only
            # brake the contact to rest, never reverse it.
            self.kt_eff = 0.0
            un = vx * nx + vy * ny + vz * nz
            wtx, wty, wtz = vx - un * nx, vy - un * ny, vz - un * nz
            ut = math.sqrt(wtx * wtx + wty * wty + wtz * wtz)
            self.ct_eff = prm.mu_k * fn / max(ut, _SLIP_EPS)
            sc = prm.mu_k * fn / mag
            tx *= sc
            ty *= sc
            tz *= sc
            # Drag the anchor so the spring alone carries the kinetic force.
            self.anchor[k] = (px + tx / kt, py + ty / kt, pz + tz / kt)
            self.stick[k] = False
        else:
            self.stick[k] = True
        return fn * nx + tx, fn * ny + ty, fn * nz + tz


def implicit_matrix(
    rows: Sequence[Sequence[float]],
) -> tuple[list[list[float]], list[float]]:
    """(H (6,6) nested lists, g (6,) list) from the contacts' implicit terms
    (`_Friction.implicit_terms`): H = sum J^T (h^2 A + h C) J, g = sum J^T A u."""
    acc = [sum(c) for c in zip(*rows)]
    sa, arx, ary, arz, ar2 = acc[0:5]
    xx, xy, xz, yy, yz, zz = acc[5:11]
    h03, h04, h05 = acc[17], acc[18] + arz, acc[19] - ary
    h13, h14, h15 = acc[20] - arz, acc[21], acc[22] + arx
    h23, h24, h25 = acc[23] + ary, acc[24] - arx, acc[25]
    h34, h35, h45 = -xy + acc[27], -xz + acc[28], -yz + acc[30]
    H = [
        [sa + acc[11], acc[12], acc[13], h03, h04, h05],
        [acc[12], sa + acc[14], acc[15], h13, h14, h15],
        [acc[13], acc[15], sa + acc[16], h23, h24, h25],
        [h03, h13, h23, ar2 - xx + acc[26], h34, h35],
        [h04, h14, h24, h34, ar2 - yy + acc[29], h45],
        [h05, h15, h25, h35, h45, ar2 - zz + acc[31]],
    ]
    return H, acc[32:38]


def _accumulate(F, T, fx, fy, fz, rx, ry, rz):
    F[0] += fx
    F[1] += fy
    F[2] += fz
    T[0] += ry * fz - rz * fy
    T[1] += rz * fx - rx * fz
    T[2] += rx * fy - ry * fx


class PlateContact:
    """Two horizontal plates at z_low (floor, pushes up) and z_high (ceiling,
    pushes down), m in {W}; z_high = inf for a single floor."""

    def __init__(
        self,
        z_low: float,
        z_high: float = math.inf,
        params: ContactParams = ContactParams(),
        count: int = 8,
    ) -> None:
        if not (math.isfinite(z_low) and z_high > z_low):
            raise ValueError(
                f'plates need finite z_low < z_high, got z_low={z_low!r} z_high={z_high!r}'
            )
        self.z_low = float(z_low)
        self.z_high = float(z_high)
        self.params = params
        self.angular_damping = params.angular_damping
        self._fr = _Friction(params, count)

    def reset(self) -> None:
        self._fr.reset()

    @property
    def stuck(self) -> list[bool]:
        """Per sphere: touching and in the stick state."""
        return [a and s for a, s in zip(self._fr.active, self._fr.stick)]

    def wrench(
        self,
        centres: Sequence[Sequence[float]],
        radius: float,
        p: Sequence[float],
        v: Sequence[float],
        w: Sequence[float],
        h: float | None = None,
        rows: list[tuple[float, ...]] | None = None,
    ) -> tuple[list[float], list[float], int]:
        """Total contact force (3,) and torque about p (3,) as lists and the
        number of touching spheres; with step h and a list `rows`, also appends
        each touching contact's implicit-step terms (`_Friction.implicit_terms`).
        centres: list of (x, y, z) sphere centres in {W}; p, v: centre of mass position and
        velocity; w: angular velocity in {W} (all plain float sequences)."""
        return _sum_contacts(self._fr, self._touching(centres, radius), p, v, w, h, rows)

    def _touching(self, centres, radius):
        """(k, penetration d, unit normal n (3 floats), contact point (3 floats)) of each
        sphere k touching a plate, the normal pushing the body out; the others are released."""
        for k, (cx, cy, cz) in enumerate(centres):
            d = self.z_low + radius - cz
            nz = 1.0
            if d <= 0.0:
                d = cz + radius - self.z_high
                nz = -1.0
                if d <= 0.0:
                    self._fr.release(k)
                    continue
            yield k, d, 0.0, 0.0, nz, cx, cy, cz - radius * nz


def _sum_contacts(fr, touching, p, v, w, h, rows):
    """The contact models' common sum (`PlateContact.wrench`): the friction model's force at
    each touching contact from `touching` (see `PlateContact._touching`), its torque about p,
    and its implicit-step row appended to `rows` (when not None)."""
    F = [0.0, 0.0, 0.0]
    T = [0.0, 0.0, 0.0]
    n = 0
    px, py, pz = p
    vx, vy, vz = v
    wx, wy, wz = w
    for k, d, nx, ny, nz, qx, qy, qz in touching:
        # the contact point's velocity v + w x (P - p)
        rx, ry, rz = qx - px, qy - py, qz - pz
        ux = vx + wy * rz - wz * ry
        uy = vy + wz * rx - wx * rz
        uz = vz + wx * ry - wy * rx
        fx, fy, fz = fr.contact(k, d, nx, ny, nz, qx, qy, qz, ux, uy, uz)
        _accumulate(F, T, fx, fy, fz, rx, ry, rz)
        if rows is not None:
            rows.append(fr.implicit_terms(h, rx, ry, rz, nx, ny, nz, ux, uy, uz))
        n += 1
    return F, T, n


def fit_centreline(
    points: npt.ArrayLike, smoothing: float | None = None, spacing: float = 5e-4
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Smooth B-spline through noisy centreline points (M,3) (scipy splprep,
    cubic), resampled at about `spacing` m. Returns (samples (S,3), unit
    tangents (S,3), arclength (S,)). smoothing: splprep's s (default M * (0.5
    mm)^2, the point noise of a hand segmentation)."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 4 or not np.all(np.isfinite(pts)):
        raise ValueError(f'centreline must be (M>=4, 3) finite points, got shape {pts.shape}')
    s = pts.shape[0] * (5e-4) ** 2 if smoothing is None else float(smoothing)
    tck, _ = splprep(pts.T, s=s, k=3)
    u = np.linspace(0.0, 1.0, 4001)
    dense = np.array(splev(u, tck)).T
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(math.ceil(arc[-1] / spacing)) + 1, 4)
    u_even = np.interp(np.linspace(0.0, arc[-1], n), arc, u)
    samples = np.array(splev(u_even, tck)).T
    tang = np.array(splev(u_even, tck, der=1)).T
    tang /= np.linalg.norm(tang, axis=1)[:, None]
    seg = np.linalg.norm(np.diff(samples, axis=0), axis=1)
    return samples, tang, np.concatenate([[0.0], np.cumsum(seg)])


def load_centreline(path: str | os.PathLike[str]) -> npt.NDArray[np.float64]:
    """Points (M,3) m in {W} from a CSV with header x,y,z (m)."""
    try:
        data = np.loadtxt(path, delimiter=',', skiprows=1, ndmin=2)
    except (OSError, ValueError) as exc:
        raise ValueError(f'centreline file {path!s}: cannot read ({exc})') from None
    if data.shape[1] != 3 or not np.all(np.isfinite(data)):
        raise ValueError(
            f'centreline file {path!s}: expected finite x,y,z columns, got shape {data.shape}'
        )
    return data


class TubeContact:
    """A tube of radius R (m) around a centreline (points (M,3) in {W});
    wall contact is radial (towards the axis), friction along the wall. The
    tube continues straight along the end tangents for `extension` m (the
    esophagus goes on beyond the segmented part) and is open beyond."""

    def __init__(
        self,
        centreline_points: npt.ArrayLike,
        radius: float = 0.010,
        params: ContactParams = TUBE_DEFAULTS,
        count: int = 8,
        spacing: float = 5e-4,
        window: int = 24,
        extension: float = 0.10,
        smoothing: float | None = None,
    ) -> None:
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError(f'tube radius must be positive, got {radius!r}')
        self.samples, self.tangents, self.arclength = fit_centreline(
            centreline_points, smoothing=smoothing, spacing=spacing
        )
        self.radius = float(radius)
        self.extension = float(extension)
        self.params = params
        self.angular_damping = params.angular_damping
        self._fr = _Friction(params, count)
        self._hint = [-1] * count
        # Cached closest point per sphere, refreshed after sliding this far
        # along the tangent (chord error ~ l^2 / (2 rho_curvature) < 10 um).
        self.refresh_length = 1e-3
        self._foot = [None] * count
        self._tang = [None] * count
        self._inside = [False] * count
        self._win = np.arange(-window, window + 1)
        self._segs = np.diff(self.samples, axis=0)
        self._seglen2 = np.einsum('ij,ij->i', self._segs, self._segs)

    def reset(self) -> None:
        self._fr.reset()
        self._hint = [-1] * len(self._hint)
        self._foot = [None] * len(self._foot)

    def closest(
        self, x: npt.ArrayLike, hint: npt.ArrayLike | None = None
    ) -> tuple[
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        npt.NDArray[np.bool_],
        npt.NDArray[np.intp],
    ]:
        """Closest centreline points (K,3), unit tangents (K,3), arclength (K,),
        an 'inside the tube's length' mask and the nearest sample indices (K,)
        for query points x (K,3); hint (K,) = previous indices (windowed search)."""
        x = np.asarray(x, dtype=float).reshape(-1, 3)
        S = self.samples
        nS = S.shape[0]
        if hint is None:
            idx = np.argmin(((x[:, None, :] - S[None, :, :]) ** 2).sum(-1), axis=1)
        else:
            cand = np.clip(np.asarray(hint)[:, None] + self._win, 0, nS - 1)
            j = np.argmin(((S[cand] - x[:, None, :]) ** 2).sum(-1), axis=1)
            idx = cand[np.arange(x.shape[0]), j]
            edge = (j == 0) | (j == self._win.size - 1)
            if edge.any():  # moved beyond the window: full search
                d2f = ((x[edge][:, None, :] - S[None, :, :]) ** 2).sum(-1)
                idx[edge] = np.argmin(d2f, axis=1)
        # Project onto the segment after (or before) the nearest sample.
        i0 = np.clip(idx, 0, nS - 2)
        t = np.einsum('ij,ij->i', x - S[i0], self._segs[i0]) / self._seglen2[i0]
        i0 = np.where((t < 0) & (i0 > 0), i0 - 1, i0)
        t = np.einsum('ij,ij->i', x - S[i0], self._segs[i0]) / self._seglen2[i0]
        # The tube continues straight along its end tangents for `extension` m.
        seg = np.sqrt(self._seglen2[i0])
        before = (i0 == 0) & (t < 0)
        after = (i0 == nS - 2) & (t > 1)
        inside = ~(
            (before & (-t * seg > self.extension)) | (after & ((t - 1) * seg > self.extension))
        )
        t = np.where(before | after, t, np.clip(t, 0.0, 1.0))
        foot = S[i0] + t[:, None] * self._segs[i0]
        tang = self._segs[i0] / np.sqrt(self._seglen2[i0])[:, None]
        s = self.arclength[i0] + t * np.sqrt(self._seglen2[i0])
        return foot, tang, s, inside, idx

    def _refresh(self, k, x):
        hint = None if self._hint[k] < 0 else [self._hint[k]]
        foot, tang, _, inside, idx = self.closest([x], hint)
        self._foot[k] = tuple(foot[0].tolist())
        self._tang[k] = tuple(tang[0].tolist())
        self._inside[k] = bool(inside[0])
        self._hint[k] = int(idx[0])

    # As `PlateContact.wrench` (the same sum), against the tube wall: over this `_touching`.
    wrench = PlateContact.wrench

    def _touching(self, centres, radius):
        """As `PlateContact._touching`, against the tube wall (the normal towards the axis)."""
        fr = self._fr
        R = self.radius
        lim = self.refresh_length
        for k, c in enumerate(centres):
            cx, cy, cz = c
            foot = self._foot[k]
            if foot is None:
                self._refresh(k, c)
                foot = self._foot[k]
            tx, ty, tz = self._tang[k]
            ex, ey, ez = cx - foot[0], cy - foot[1], cz - foot[2]
            al = ex * tx + ey * ty + ez * tz
            if al > lim or al < -lim:
                # slid along the centreline: new closest point
                self._refresh(k, c)
                foot = self._foot[k]
                tx, ty, tz = self._tang[k]
                ex, ey, ez = cx - foot[0], cy - foot[1], cz - foot[2]
                al = ex * tx + ey * ty + ez * tz
            if not self._inside[k]:
                fr.release(k)
                continue
            ex -= al * tx
            ey -= al * ty
            ez -= al * tz
            rho = math.sqrt(ex * ex + ey * ey + ez * ez)
            d = rho + radius - R
            if d <= 0.0 or rho < 1e-12:
                fr.release(k)
                continue
            nx, ny, nz = -ex / rho, -ey / rho, -ez / rho
            yield k, d, nx, ny, nz, cx - radius * nx, cy - radius * ny, cz - radius * nz


class HeldPose:
    """A scripted, rigidly held probe: pose_fn(t) -> (p_c (3,), R_c (3,3)).
    `kinematics(t)` adds the velocity, body angular velocity and accelerations
    by central differences of the script over +-h s (default 20 ms: smooths
    the corners of polyline scripts, whose true accelerations are tiny). A
    script with ``segment_bounds(t) -> (t0, t1)`` (e.g. a probe remounted at a
    sequence of points) is differenced within its segment only, so a jump
    between segments is not seen as motion."""

    def __init__(
        self,
        pose_fn: Callable[[float], tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]],
        h: float = 0.02,
    ) -> None:
        self.pose_fn = pose_fn
        self.h = float(h)

    def pose(self, t: float) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        return self.pose_fn(t)

    def kinematics(self, t: float) -> tuple[npt.NDArray[np.float64], ...]:
        """(p, R, v {W}, w {C}, a {W}, alpha {C}) of the capsule centre at t."""
        h = self.h
        lo, hi = -math.inf, math.inf
        if hasattr(self.pose_fn, 'segment_bounds'):
            lo, hi = self.pose_fn.segment_bounds(t)
        # Shift the stencil into the segment (its end instant belongs to the next).
        eps = 1e-6
        tc = min(max(t, lo + h), hi - h - eps) if hi - lo > 2 * h + eps else 0.5 * (lo + hi)
        if not math.isfinite(tc):
            tc = t
        p0, R0 = self.pose_fn(tc - h)
        p1, R1 = self.pose_fn(tc)
        p2, R2 = self.pose_fn(tc + h)
        v = (p2 - p0) / (2 * h)
        a = (p2 - 2 * p1 + p0) / (h * h)
        w_a = matrix_to_rotvec(R0.T @ R1) / h
        w_b = matrix_to_rotvec(R1.T @ R2) / h
        p, R = self.pose_fn(t)
        return p, R, v, 0.5 * (w_a + w_b), a, (w_b - w_a) / h
