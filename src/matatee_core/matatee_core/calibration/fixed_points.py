"""Known probe poses from a fixture (issue 16, item 5): the capsule step without a robot holding
the probe. The probe sits in a fixture at known positions (config/scenarios/fixed_points.yaml:
20 points on 4 planes), its orientation known from the fixture (or its roll and pitch from
the IMU, frame 'imu'), while the actuator moves above it; `matatee calibrate --fit capsule
--probe-points FILE` takes the poses from a YAML file:

    points:                      # in the order they were visited
      - {position: [-0.18, -0.18, 0.05], rpy: [0.0, 0.0, 0.0], t: [2.0, 14.0]}
      - {position: [-0.18,  0.18, 0.05]}          # rpy default [0, 0, 0]; t from dwell
    dwell: 14.0                  # s per point, when a point has no t (optional)
    start: 0.0                   # s, when the first point's dwell begins (default 0)
    settle: 2.0                  # s dropped at the start of each window (default 0)

position: m, the capsule centre in {W}; rpy: rad, the probe frame R = Rz Ry Rx in {W}; t: the
window [t_start, t_end] in s from the bag's first /array/field sample while the probe was at
that point. A point without t gets [start + i dwell, start + (i + 1) dwell] (i its index in
the list). `pose_series` turns the points into a pose stream that capsule_data_from_series
reads like a recorded one; `in_windows` selects the array samples inside the windows (between
them the probe is being moved, and a pose interpolated between two points is no pose).
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import numpy as np
import numpy.typing as npt

from matatee_core.config import ConfigError, read_yaml
from matatee_core.rotation import rpy_to_matrix

__all__ = ['KnownPoint', 'load_points', 'points_from_dict', 'pose_series', 'in_windows']


@dataclasses.dataclass(frozen=True)
class KnownPoint:
    """position (3,) m in {W}; rpy (3,) rad (probe frame R = Rz Ry Rx); window (t0, t1) s from
    the first array sample."""

    position: tuple
    rpy: tuple
    window: tuple


def _fail(src, key, msg, v):
    raise ConfigError(f'{src}: {key}: {msg}, got {v!r}')


def _vec(src, key, v, n):
    if not isinstance(v, (list, tuple)) or len(v) != n:
        _fail(src, key, f'expected a list of {n} numbers', v)
    out = []
    for x in v:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            _fail(src, key, f'expected a list of {n} finite numbers', v)
        out.append(float(x))
    return tuple(out)


def _num(src, key, v, default, positive=False):
    if v is None:
        return default
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        _fail(src, key, 'expected a finite number >= 0', v)
    if positive and v == 0:
        _fail(src, key, 'expected a number > 0', v)
    return float(v)


def points_from_dict(data: Any, source: str = '<dict>') -> list[KnownPoint]:
    """The known points of a parsed points file (module docstring); ConfigError naming the
    source and the key for anything else."""
    if not isinstance(data, dict):
        _fail(source, 'the file', 'expected a mapping with a points list', data)
    unknown = set(data) - {'points', 'dwell', 'start', 'settle'}
    if unknown:
        _fail(
            source, sorted(unknown)[0], "unknown key (allowed: points, dwell, start, settle)", data
        )
    pts = data.get('points')
    if not isinstance(pts, list) or not pts:
        _fail(source, 'points', 'expected a non-empty list of {position, rpy, t}', pts)
    dwell = _num(source, 'dwell', data.get('dwell'), None, positive=True)
    start = _num(source, 'start', data.get('start'), 0.0)
    settle = _num(source, 'settle', data.get('settle'), 0.0)
    out = []
    for i, e in enumerate(pts):
        k = f'points[{i}]'
        if not isinstance(e, dict) or 'position' not in e or set(e) - {'position', 'rpy', 't'}:
            _fail(source, k, 'expected {position: [x, y, z], rpy: [r, p, y], t: [t0, t1]}', e)
        p = _vec(source, f'{k}.position', e['position'], 3)
        rpy = _vec(source, f'{k}.rpy', e.get('rpy', [0.0, 0.0, 0.0]), 3)
        if 't' in e:
            w = _vec(source, f'{k}.t', e['t'], 2)
        elif dwell is None:
            _fail(source, f'{k}.t', 'missing: give each point its t window, or dwell', None)
        else:
            w = (start + i * dwell, start + (i + 1) * dwell)
        w = (w[0] + settle, w[1])
        if not w[1] > w[0]:
            _fail(source, f'{k}.t', 'the window (after settle) must have t_end > t_start', list(w))
        out.append(KnownPoint(p, rpy, w))
    return out


def load_points(path: str | os.PathLike[str]) -> list[KnownPoint]:
    """The known points of a points file (points_from_dict)."""
    return points_from_dict(read_yaml(path), str(path))


def pose_series(
    points: list[KnownPoint], t_first: float, rate: float = 100.0
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(t (M,) s, p (M, 3) m, R (M, 3, 3)): the points as a pose stream at `rate` Hz inside
    each window, times on the bag's clock (windows are from t_first, the first array
    sample)."""
    ts, ps, Rs = [], [], []
    for pt in points:
        t0, t1 = (t_first + w for w in pt.window)
        n = max(int(math.ceil((t1 - t0) * rate)) + 1, 2)
        t = np.linspace(t0, t1, n)
        ts.append(t)
        ps.append(np.tile(pt.position, (n, 1)))
        Rs.append(np.tile(rpy_to_matrix(*pt.rpy), (n, 1, 1)))
    t = np.concatenate(ts)
    order = np.argsort(t, kind='stable')
    return t[order], np.concatenate(ps)[order], np.concatenate(Rs)[order]


def in_windows(points: list[KnownPoint], t_first: float, t: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """(S,) bool: which times t (s, the bag's clock) lie inside a point's window [t0, t1) (half
    open: with windows from dwell, one ends where the next begins)."""
    t = np.asarray(t, dtype=float)
    out = np.zeros(t.shape, bool)
    for pt in points:
        out |= (t >= t_first + pt.window[0]) & (t < t_first + pt.window[1])
    return out
