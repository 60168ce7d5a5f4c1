"""The paper's localization and tracking metrics (Sec. V), over stacks of K samples.

* Position error: Euclidean distance |p_est - p_true| (Sec. V-B).
* Orientation error: the minimum rotation angle between estimate and truth,
  arccos((tr(R_est^T R_true) - 1) / 2) (Sec. V-B; docs/paper-errata.md E6).
* Table I: signed per-axis mean +- std of p_est - p_true, and of the roll, pitch, yaw
  differences (R = Rz(yaw) Ry(pitch) Rx(roll)), wrapped to (-pi, pi].
* Tracking (Sec. V-C): lateral offset of the estimate from the desired path, the angle between
  the estimated and desired magnet axes m_c, m_d, and their steady-state mean +- std after the
  probe has travelled for t0 s (9 s in the paper's line experiment).

Standard deviations are sample standard deviations (ddof = 1; 0 for a single sample).
Errors are in SI units (m, rad); reports convert.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from matatee_core import rotation


def _points(a, name):
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f'{name} must have shape (K, 3), got {a.shape}')
    return a


def _rotations(R, name):
    R = np.asarray(R, dtype=float)
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise ValueError(f'{name} must have shape (K, 3, 3), got {R.shape}')
    return R


def _same_length(a, b, na, nb):
    if len(a) != len(b):
        raise ValueError(f'{na} has {len(a)} samples, {nb} has {len(b)}')


def wrap_angle(a: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Angles wrapped to (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + math.pi, 2.0 * math.pi) - math.pi
    return np.where(w == -math.pi, math.pi, w)


# ------------------------------------------------------------------ per-sample errors


def position_error(p_est: npt.ArrayLike, p_true: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(K,) m: Euclidean distance between estimated and true positions (Sec. V-B)."""
    p_est, p_true = _points(p_est, 'p_est'), _points(p_true, 'p_true')
    _same_length(p_est, p_true, 'p_est', 'p_true')
    return np.linalg.norm(p_est - p_true, axis=1)


def rotation_error(R_est: npt.ArrayLike, R_true: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(K,) rad: minimum rotation angle from R_est to R_true (Sec. V-B, rotation.rotation_angle)."""
    R_est, R_true = _rotations(R_est, 'R_est'), _rotations(R_true, 'R_true')
    _same_length(R_est, R_true, 'R_est', 'R_true')
    return np.array([rotation.rotation_angle(a, b) for a, b in zip(R_est, R_true)])


def axis_error(m_est: npt.ArrayLike, m_ref: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(K,) rad: angle between estimated and desired magnet axes (Sec. V-C, e.g. m_c vs m_d)."""
    m_est, m_ref = _points(m_est, 'm_est'), _points(m_ref, 'm_ref')
    _same_length(m_est, m_ref, 'm_est', 'm_ref')
    return np.array([rotation.axis_angle_between(u, v) for u, v in zip(m_est, m_ref)])


def rpy(R: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(K, 3) roll, pitch, yaw (rad) of a stack of rotations (rotation.matrix_to_rpy)."""
    R = _rotations(R, 'R')
    return np.array([rotation.matrix_to_rpy(Rk) for Rk in R]).reshape(-1, 3)


def per_axis_errors(
    p_est: npt.ArrayLike, p_true: npt.ArrayLike, R_est: npt.ArrayLike, R_true: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Table I's signed errors: ((K, 3) p_est - p_true in m, (K, 3) roll/pitch/yaw differences
    est - true in rad, wrapped)."""
    p_est, p_true = _points(p_est, 'p_est'), _points(p_true, 'p_true')
    _same_length(p_est, p_true, 'p_est', 'p_true')
    _same_length(p_est, R_est, 'p_est', 'R_est')
    return p_est - p_true, wrap_angle(rpy(R_est) - rpy(R_true))


# ------------------------------------------------------------------ paths


def segment_distance(
    points: npt.ArrayLike, a: npt.ArrayLike, b: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """(K,) m: distance of each point to the segment a-b (a point if a == b)."""
    points = _points(points, 'points')
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    d = b - a
    L2 = float(d @ d)
    if L2 == 0.0:
        return np.linalg.norm(points - a, axis=1)
    s = np.clip((points - a) @ d / L2, 0.0, 1.0)
    return np.linalg.norm(points - (a + s[:, None] * d), axis=1)


def lateral_offset(points: npt.ArrayLike, path: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(K,) m: distance of each point to the closest point of the polyline `path` (M, 3)
    (the paper's lateral offset from the desired trajectory, Sec. V-C)."""
    points = _points(points, 'points')
    path = _points(path, 'path')
    if len(path) == 0:
        raise ValueError('path must have at least one point')
    if len(path) == 1:
        return np.linalg.norm(points - path[0], axis=1)
    out = np.full(len(points), np.inf)
    for a, b in zip(path[:-1], path[1:]):
        out = np.minimum(out, segment_distance(points, a, b))
    return out


def fit_line(points: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(centroid (3,), unit direction (3,)): total-least-squares line through points (the
    principal axis of their scatter)."""
    points = _points(points, 'points')
    if len(points) < 2:
        raise ValueError(f'fit_line needs at least 2 points, got {len(points)}')
    c = points.mean(axis=0)
    _, s, vt = np.linalg.svd(points - c, full_matrices=False)
    if s[0] <= 1e-12:
        raise ValueError('fit_line: all points coincide')
    return c, vt[0]


def line_offset(
    points: npt.ArrayLike, origin: npt.ArrayLike, direction: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """(K,) m: distance of each point to the infinite line origin + s direction."""
    points = _points(points, 'points')
    d = np.asarray(direction, dtype=float)
    n = float(np.linalg.norm(d))
    if not n > 0.0:
        raise ValueError(f'direction must be non-zero, got {direction!r}')
    d = d / n
    r = points - np.asarray(origin, dtype=float)
    return np.linalg.norm(r - (r @ d)[:, None] * d, axis=1)


def simplify_path(points: npt.ArrayLike, min_step: float = 1e-4) -> npt.NDArray[np.float64]:
    """Drop consecutive path points closer than min_step (m): a target held still repeats."""
    points = _points(points, 'points')
    if len(points) == 0:
        return points
    keep = [0]
    for k in range(1, len(points)):
        if np.linalg.norm(points[k] - points[keep[-1]]) >= min_step:
            keep.append(k)
    return points[keep]


# ------------------------------------------------------------------ time alignment


def match_nearest(
    t_query: npt.ArrayLike, t_ref: npt.ArrayLike, tolerance: float
) -> npt.NDArray[np.intp]:
    """(K,) index into t_ref of the sample nearest each t_query, -1 where none is within
    tolerance (s). t_ref must be non-decreasing."""
    tq = np.asarray(t_query, dtype=float)
    tr = np.asarray(t_ref, dtype=float)
    if len(tr) == 0:
        return np.full(len(tq), -1)
    if np.any(np.diff(tr) < 0):
        raise ValueError('t_ref must be non-decreasing')
    i = np.clip(np.searchsorted(tr, tq), 1, max(len(tr) - 1, 1))
    lo = np.clip(i - 1, 0, len(tr) - 1)
    hi = np.clip(i, 0, len(tr) - 1)
    pick = np.where(np.abs(tr[lo] - tq) <= np.abs(tr[hi] - tq), lo, hi)
    return np.where(np.abs(tr[pick] - tq) <= tolerance, pick, -1)


def match_previous(t_query: npt.ArrayLike, t_ref: npt.ArrayLike) -> npt.NDArray[np.intp]:
    """(K,) index of the last t_ref sample at or before each t_query, -1 before the first."""
    tr = np.asarray(t_ref, dtype=float)
    return np.searchsorted(tr, np.asarray(t_query, dtype=float), side='right') - 1


# ------------------------------------------------------------------ summaries


@dataclass(frozen=True)
class Summary:
    n: int
    mean: float
    std: float
    rms: float
    median: float
    max: float

    def scaled(self, k: float) -> Summary:
        return Summary(
            self.n, self.mean * k, self.std * k, self.rms * k, self.median * k, self.max * k
        )

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    def __str__(self) -> str:
        return f'{self.mean:.3g} +- {self.std:.3g} (n={self.n})'


def summarize(x: npt.ArrayLike) -> Summary:
    """Mean, sample std, RMS, median, max of the finite values of x (NaN fields if none)."""
    x = np.asarray(x, dtype=float).ravel()
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return Summary(0, math.nan, math.nan, math.nan, math.nan, math.nan)
    return Summary(
        n,
        float(x.mean()),
        float(x.std(ddof=1)) if n > 1 else 0.0,
        float(np.sqrt(np.mean(x * x))),
        float(np.median(x)),
        float(np.max(x)),
    )


def mean_std(
    x: npt.ArrayLike, axis: int = 0
) -> tuple[npt.NDArray[np.float64] | np.float64, npt.NDArray[np.float64]]:
    """(mean, sample std) along axis, over finite values; a Table I cell is mean +- std."""
    x = np.asarray(x, dtype=float)
    ok = np.isfinite(x)
    n = ok.sum(axis=axis)
    xs = np.where(ok, x, 0.0)
    with np.errstate(invalid='ignore', divide='ignore'):
        mean = xs.sum(axis=axis) / n
        dev = np.where(ok, x - np.expand_dims(mean, axis), 0.0)
        std = np.sqrt((dev * dev).sum(axis=axis) / np.maximum(n - 1, 1))
    return mean, np.where(n > 1, std, np.where(n == 1, 0.0, np.nan))


def steady_state(
    t: npt.ArrayLike, err: npt.ArrayLike, t0: float, t_start: float | None = None
) -> Summary:
    """Summary of err over samples with t - t_start >= t0 (t_start: the first sample's time
    unless given); the paper's steady-state error after t0 s of travel."""
    t = np.asarray(t, dtype=float)
    err = np.asarray(err, dtype=float)
    if t.shape[0] != err.shape[0]:
        raise ValueError(f't has {t.shape[0]} samples, err has {err.shape[0]}')
    if not math.isfinite(t0) or t0 < 0.0:
        raise ValueError(f't0 must be finite and >= 0 s, got {t0!r}')
    if len(t) == 0:
        return summarize(err)
    start = float(t[0] if t_start is None else t_start)
    return summarize(err[t - start >= t0])
