"""Scripted motions for the simulator: constant-speed polylines and the paths
of the paper's experiments (Sec. V-B): the 3D spiral of the rigidly moved
probe, the "S"-shaped actuator sweep above each fixed point, and a grid of
actuator poses for calibration. Positions in m in {W}, speeds in m/s.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from matatee_core.rotation import frame_from_axis, rpy_to_matrix

__all__ = ['Polyline', 'spiral_points', 's_path_points', 'PiecewiseSchedule']


class Polyline:
    """Constant-speed motion along points (M,3) starting at t0: position and
    unit tangent at time t (held at the ends)."""

    def __init__(self, points: npt.ArrayLike, speed: float, t0: float = 0.0) -> None:
        P = np.asarray(points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 1 or not np.all(np.isfinite(P)):
            raise ValueError(f'path points must be finite (M,3), got shape {P.shape}')
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f'path speed must be positive, got {speed!r}')
        if P.shape[0] == 1:
            P = np.vstack([P, P])
        seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 1e-12])
        P = P[keep]
        if P.shape[0] == 1:
            P = np.vstack([P, P])
        self.points = P
        self.arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
        self.length = float(self.arc[-1])
        self.speed = float(speed)
        self.t0 = float(t0)
        self.duration = self.length / self.speed

    def at(self, t: float) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(position (3,), unit tangent (3,)) at time t."""
        s = min(max((t - self.t0) * self.speed, 0.0), self.length)
        i = int(np.searchsorted(self.arc, s, side='right')) - 1
        i = min(max(i, 0), self.points.shape[0] - 2)
        d = self.points[i + 1] - self.points[i]
        L = self.arc[i + 1] - self.arc[i]
        u = 0.0 if L <= 0 else (s - self.arc[i]) / L
        tang = d / L if L > 0 else np.array([1.0, 0.0, 0.0])
        return self.points[i] + u * d, tang


def spiral_points(
    centre: npt.ArrayLike,
    radius_start: float,
    radius_end: float,
    z_start: float,
    z_end: float,
    turns: float,
    step: float = 1e-3,
) -> npt.NDArray[np.float64]:
    """A conical 3D spiral: radius and height change linearly with the angle,
    centred on (centre[0], centre[1]); points about `step` m apart."""
    turns = float(turns)
    L_est = 2 * math.pi * turns * 0.5 * (radius_start + radius_end) + abs(z_end - z_start)
    n = max(int(L_est / step), 16)
    a = np.linspace(0.0, 2 * math.pi * turns, n)
    u = a / a[-1]
    r = radius_start + (radius_end - radius_start) * u
    return np.column_stack(
        [centre[0] + r * np.cos(a), centre[1] + r * np.sin(a), z_start + (z_end - z_start) * u]
    )


def s_path_points(centre: npt.ArrayLike, half_width: float, rows: int) -> npt.NDArray[np.float64]:
    """An "S" (boustrophedon) in the horizontal plane through centre: `rows`
    lines along x of length 2 half_width, spread over 2 half_width in y."""
    cx, cy, cz = (float(v) for v in centre)
    ys = np.linspace(cy - half_width, cy + half_width, int(rows)) if rows > 1 else np.array([cy])
    pts = []
    for k, y in enumerate(ys):
        xs = (
            (cx - half_width, cx + half_width) if k % 2 == 0 else (cx + half_width, cx - half_width)
        )
        pts += [(xs[0], y, cz), (xs[1], y, cz)]
    return np.array(pts)


class PiecewiseSchedule:
    """Consecutive segments (t_start, duration, fn) with fn(t_local) -> value;
    the last value is held after the end."""

    def __init__(self) -> None:
        self.segments = []
        self.duration = 0.0

    def add(self, duration: float, fn: Callable[[float], Any]) -> None:
        self.segments.append((self.duration, float(duration), fn))
        self.duration += float(duration)

    def __call__(self, t: float) -> Any:
        for t0, d, fn in self.segments:
            if t < t0 + d:
                return fn(max(t - t0, 0.0))
        t0, d, fn = self.segments[-1]
        return fn(d)

    def segment_bounds(self, t: float) -> tuple[float, float]:
        """(t_start, t_end) of the segment active at t."""
        k = self.index(t)
        t0, d, _ = self.segments[k]
        return t0, t0 + d

    def index(self, t: float) -> int:
        for k, (t0, d, _) in enumerate(self.segments):
            if t < t0 + d:
                return k
        return len(self.segments) - 1


def heading_frame(
    tangent: npt.ArrayLike,
    up: npt.ArrayLike = (0.0, 0.0, 1.0),
    roll: float = 0.0,
    pitch: float = 0.0,
) -> npt.NDArray[np.float64]:
    """Probe frame with x along the horizontal part of `tangent`, then turned
    by roll/pitch about the probe's own x/y: R = R_head Ry(pitch) Rx(roll)."""
    t = np.asarray(tangent, dtype=float).copy()
    t[2] = 0.0
    if np.linalg.norm(t) < 1e-9:
        t = np.array([1.0, 0.0, 0.0])
    yaw = math.atan2(t[1], t[0])
    return rpy_to_matrix(roll, pitch, yaw)


__all__ += ['heading_frame', 'frame_from_axis']
