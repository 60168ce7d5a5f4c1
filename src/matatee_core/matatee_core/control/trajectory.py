"""Desired probe pose over time: the targets (p_d, m_hat_d) of the paper's
experiments (Sec. V-C, V-D).

- LinePath: straight line at constant speed (the line experiment: m_d = -z).
- CentrelinePath: an esophagus centreline from points (e.g. a CSV segmented
  from CT), fitted with a B-spline (scipy.interpolate.splprep; the paper fits
  polynomials and B-splines), followed at constant speed by arc length. The
  desired magnet axis is normal to the tangent, in the vertical plane that
  contains the tangent, on the -z side (Sec. V-D: "perpendicular to the
  tangential direction of the esophagus and located in the vertical plane"):
      m_d = unit(-z - (-z . t) t).
- RotationPath: in-place rotation of the magnet axis about the probe x axis
  (turn, the paper's +15 deg) or y axis (ante/retroflex, the paper's -15 deg)
  at a constant rate (Sec. IV-A DOFs; probe frame x = heading, z = magnet
  axis, y = z x x).

Each has target(t) -> PathTarget(p_d, m_d, progress in [0, 1], done) and
heading(t) -> the probe x axis implied by the path. Before t0 the target is
the start, after the end it stays at the end (done = True).
"""

from __future__ import annotations

import functools
import math
import os
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from scipy import interpolate

from matatee_core import validate as _validate
from matatee_core.rotation import rotvec_to_matrix
from matatee_core.validate import finite as _finite
from matatee_core.validate import positive as _positive
from matatee_core.validate import vec3 as _vec3

__all__ = [
    'PathTarget',
    'LinePath',
    'CentrelinePath',
    'RotationPath',
    'load_centreline_csv',
    'crop_centreline',
    'vertical_plane_axis',
]

_DOWN = np.array([0.0, 0.0, -1.0])

# A direction; this module's own threshold for a vector too short to have one.
_unit3 = functools.partial(_validate.unit3, tiny=1e-9)


class PathTarget(NamedTuple):
    p_d: np.ndarray
    m_d: np.ndarray
    progress: float
    done: bool


def vertical_plane_axis(tangent: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Unit axis normal to `tangent`, in the vertical plane containing it, on
    the -z side: unit(-z - (-z . t) t) (Sec. V-D). ValueError if the tangent is
    vertical (the plane is then undefined)."""
    t = _unit3(tangent, 'tangent')
    a = _DOWN - (_DOWN @ t) * t
    n = math.sqrt(float(a @ a))
    if n < 1e-6:
        raise ValueError(f'tangent {tuple(t)} is vertical: the vertical plane is undefined')
    return a / n


class LinePath:
    """Straight line start -> end at `speed` (m/s) from time t0, with a fixed
    desired magnet axis m_d (normalized)."""

    def __init__(
        self,
        start: npt.ArrayLike,
        end: npt.ArrayLike,
        speed: float,
        m_d: npt.ArrayLike,
        t0: float = 0.0,
    ) -> None:
        self.start = _vec3(start, 'start')
        self.end = _vec3(end, 'end')
        d = self.end - self.start
        self.length = math.sqrt(float(d @ d))
        if self.length < 1e-9:
            raise ValueError(f'start and end coincide ({tuple(self.start)}): zero-length line')
        self.direction = d / self.length
        self.speed = _positive(speed, 'speed')
        self.m_d = _unit3(m_d, 'm_d')
        self.t0 = _finite(t0, 't0')
        self.duration = self.length / self.speed

    def target(self, t: float) -> PathTarget:
        s = min(max(self.speed * (_finite(t, 't') - self.t0), 0.0), self.length)
        return PathTarget(
            self.start + s * self.direction, self.m_d.copy(), s / self.length, s >= self.length
        )

    def heading(self, t: float) -> npt.NDArray[np.float64]:
        return self.direction.copy()


def load_centreline_csv(
    path: str | os.PathLike[str], scale: float = 1.0
) -> npt.NDArray[np.float64]:
    """(N, 3) points from a CSV of x, y, z columns (extra columns ignored;
    lines that do not parse as numbers, e.g. a header, are skipped).
    scale multiplies the values (1e-3 for a file in mm)."""
    scale = _positive(scale, 'scale')
    rows = []
    with open(path, 'r', encoding='utf-8') as fh:
        for line in fh:
            parts = [p.strip() for p in line.replace(';', ',').split(',')]
            if len(parts) < 3:
                continue
            try:
                rows.append([float(parts[0]), float(parts[1]), float(parts[2])])
            except ValueError:
                continue
    if not rows:
        raise ValueError(f'path {path!r}: no x, y, z rows found')
    return np.asarray(rows) * scale


class CentrelinePath:
    """B-spline through a centreline, followed at `speed` (m/s) by arc length
    from time t0 (module docstring).

    points: (N, 3) m, in order along the esophagus (consecutive duplicates are
    dropped); smoothing: splprep's s (0 = interpolate the points);
    degree: spline degree (lowered to N-1 for few points);
    min_tilt_deg: refuse paths whose tangent comes within this angle of the
    vertical, where the target axis is undefined.
    """

    _GRID = 4001

    def __init__(
        self,
        points: npt.ArrayLike,
        speed: float,
        t0: float = 0.0,
        smoothing: float = 0.0,
        degree: int = 3,
        min_tilt_deg: float = 5.0,
    ) -> None:
        P = np.asarray(points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3:
            raise ValueError(f'points must have shape (N, 3), got {P.shape}')
        if not np.all(np.isfinite(P)):
            raise ValueError('points must be finite')
        keep = np.ones(len(P), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(P, axis=0), axis=1) > 1e-9
        P = P[keep]
        if len(P) < 2:
            raise ValueError(f'points must hold at least 2 distinct points, got {len(P)}')
        if (
            isinstance(degree, bool)
            or not isinstance(degree, (int, np.integer))
            or not 1 <= degree <= 5
        ):
            raise ValueError(f'degree must be an integer in 1..5, got {degree!r}')
        smoothing = float(smoothing)
        if not math.isfinite(smoothing) or smoothing < 0:
            raise ValueError(f'smoothing must be finite and >= 0, got {smoothing!r}')
        self.speed = _positive(speed, 'speed')
        self.t0 = _finite(t0, 't0')
        self.points = P
        k = int(min(degree, len(P) - 1))
        self._tck, _ = interpolate.splprep(P.T, s=smoothing, k=k)
        # arc-length table: trapezoid of |dr/du| on a fine grid
        u = np.linspace(0.0, 1.0, self._GRID)
        dr = np.array(interpolate.splev(u, self._tck, der=1)).T
        speed_u = np.linalg.norm(dr, axis=1)
        if np.any(speed_u < 1e-12):
            raise ValueError('the fitted spline has a cusp (|dr/du| = 0): check the point order')
        s = np.concatenate([[0.0], np.cumsum(0.5 * (speed_u[1:] + speed_u[:-1]) * np.diff(u))])
        self._u = u
        self._s = s
        self.length = float(s[-1])
        self.duration = self.length / self.speed
        tz = np.abs(dr[:, 2]) / speed_u
        min_tilt = _finite(min_tilt_deg, 'min_tilt_deg')
        worst = int(np.argmax(tz))
        if tz[worst] > math.cos(math.radians(min_tilt)):
            raise ValueError(
                f'the centreline tangent is within {min_tilt} deg of vertical at arc length '
                f'{s[worst]:.4f} m: the target axis (vertical plane) is undefined there'
            )

    @classmethod
    def from_csv(
        cls, path: str | os.PathLike[str], speed: float, scale: float = 1.0, **kwargs: float
    ) -> CentrelinePath:
        return cls(load_centreline_csv(path, scale), speed, **kwargs)

    def _u_of(self, t):
        s = min(max(self.speed * (_finite(t, 't') - self.t0), 0.0), self.length)
        return s, float(np.interp(s, self._s, self._u))

    def point_at(self, s: float) -> npt.NDArray[np.float64]:
        """Position at arc length s (m), clipped to [0, length]."""
        s = min(max(_finite(s, 's'), 0.0), self.length)
        u = float(np.interp(s, self._s, self._u))
        return np.array(interpolate.splev(u, self._tck), dtype=float)

    def tangent_at(self, s: float) -> npt.NDArray[np.float64]:
        s = min(max(_finite(s, 's'), 0.0), self.length)
        u = float(np.interp(s, self._s, self._u))
        d = np.array(interpolate.splev(u, self._tck, der=1), dtype=float)
        return d / np.linalg.norm(d)

    def target(self, t: float) -> PathTarget:
        s, u = self._u_of(t)
        p = np.array(interpolate.splev(u, self._tck), dtype=float)
        d = np.array(interpolate.splev(u, self._tck, der=1), dtype=float)
        m = vertical_plane_axis(d)
        return PathTarget(p, m, s / self.length, s >= self.length)

    def heading(self, t: float) -> npt.NDArray[np.float64]:
        _, u = self._u_of(t)
        d = np.array(interpolate.splev(u, self._tck, der=1), dtype=float)
        return d / np.linalg.norm(d)


def crop_centreline(
    points: npt.ArrayLike, s_start: float, s_end: float, step: float = 0.005
) -> npt.NDArray[np.float64]:
    """The centreline (N, 3) between arc lengths s_start and s_end (m; s_end < 0 = its end),
    resampled every `step` m on its B-spline: a scenario travels a part of the whole
    esophagus. s_start = 0 with s_end < 0 returns the points as given. ValueError when
    s_start is not below the end."""
    if s_start == 0.0 and s_end < 0.0:
        return np.asarray(points, dtype=float)
    full = CentrelinePath(points, 1.0)
    end = full.length if s_end < 0 else min(s_end, full.length)
    if not 0.0 <= s_start < end:
        raise ValueError(
            f'centreline_s_start {s_start} m must be below centreline_s_end '
            f'{end} m (the centreline is {full.length:.4f} m long)'
        )
    n = max(int(round((end - s_start) / step)), 3) + 1
    return np.array([full.point_at(si) for si in np.linspace(s_start, end, n)])


class RotationPath:
    """In-place rotation of the magnet axis about the probe x axis ('x', turn)
    or y axis ('y', ante/retroflex) by `angle` (rad, signed, right hand) at
    `rate` (rad/s) from time t0, holding position p_d.

    m_start: initial magnet axis (probe z); heading: probe x (its component
    normal to m_start is used). The rotation axis is fixed in {W}: a rotation
    about one axis leaves that axis where it is.
    """

    def __init__(
        self,
        p_d: npt.ArrayLike,
        m_start: npt.ArrayLike,
        heading: npt.ArrayLike,
        axis: str,
        angle: float,
        rate: float,
        t0: float = 0.0,
    ) -> None:
        self.p_d = _vec3(p_d, 'p_d')
        z = _unit3(m_start, 'm_start')
        h = _unit3(heading, 'heading')
        x = h - (h @ z) * z
        nx = math.sqrt(float(x @ x))
        if nx < 1e-3:
            raise ValueError(f'heading {tuple(h)} is (nearly) parallel to m_start {tuple(z)}')
        x /= nx
        if axis not in ('x', 'y'):
            raise ValueError(f"axis must be 'x' (turn) or 'y' (flex), got {axis!r}")
        self.axis = axis
        self.m_start = z
        self.x_start = x
        self.rotation_axis = x if axis == 'x' else np.cross(z, x)
        self.angle = _finite(angle, 'angle')
        self.rate = _positive(rate, 'rate')
        self.t0 = _finite(t0, 't0')
        self.duration = abs(self.angle) / self.rate

    def _rotation(self, t):
        a = min(max(self.rate * (_finite(t, 't') - self.t0), 0.0), abs(self.angle))
        theta = math.copysign(a, self.angle)
        progress = 1.0 if self.angle == 0.0 else a / abs(self.angle)
        return rotvec_to_matrix(theta * self.rotation_axis), progress

    def target(self, t: float) -> PathTarget:
        R, progress = self._rotation(t)
        return PathTarget(self.p_d.copy(), R @ self.m_start, progress, progress >= 1.0)

    def heading(self, t: float) -> npt.NDArray[np.float64]:
        R, _ = self._rotation(t)
        return R @ self.x_start
