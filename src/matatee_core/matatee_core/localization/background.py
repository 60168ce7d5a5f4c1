"""Environmental (background) field of the sensor array, measured before the
magnets are brought into the workspace.

The paper estimates b_i,e "before introducing the magnets in the workspace and
directly use[s] the estimated value during the operation" (Sec. IV-C-1, the
paragraph after eq. 13): mostly the Earth's field plus each sensor's offset.
`BackgroundAccumulator` averages a configured number of array samples with
Welford's running mean and variance (Welford, Technometrics 4(3), 1962),
per sensor, skipping samples a sensor flags as not OK.

`implausible_background` says why a collected field cannot be a background
(a magnet is near, or something moved during the window) before anything
adopts it.

Sensor status convention (shared by all loc_* modules): status 0 = OK;
any other integer flags the sample (saturated, invalid, stale ...) and the
sample is ignored.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from matatee_core.param_spec import param
from matatee_core.validate import positive, positive_int

__all__ = [
    'SENSOR_OK',
    'BackgroundAccumulator',
    'BackgroundLimits',
    'check_array_sample',
    'implausible_background',
    'usable_mask',
]

SENSOR_OK = 0


def check_array_sample(
    field: npt.ArrayLike, status: npt.ArrayLike | None, n_sensors: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """Validate one array sample; returns (field (N, 3) float, status (N,) int).

    field: (N, 3) T. status: (N,) integers, 0 = OK (None = all OK). A NaN or
    inf is allowed only in a sensor whose status flags it (a driver may fill a
    dead sensor with NaN); anywhere else it is a ValueError, as is a wrong
    shape or a non-integer status.
    """
    f = np.asarray(field, dtype=float)
    if f.shape != (n_sensors, 3):
        raise ValueError(f'field must have shape ({n_sensors}, 3), got {f.shape}')
    if status is None:
        s = np.zeros(n_sensors, dtype=np.int64)
    else:
        s_raw = np.asarray(status)
        if s_raw.shape != (n_sensors,):
            raise ValueError(f'status must have shape ({n_sensors},), got {s_raw.shape}')
        if s_raw.dtype == bool or not np.issubdtype(s_raw.dtype, np.integer):
            if not (
                np.issubdtype(s_raw.dtype, np.floating)
                and np.all(np.isfinite(s_raw))
                and np.all(s_raw == np.round(s_raw))
            ):
                raise ValueError(f'status must be integers (0 = OK), got dtype {s_raw.dtype}')
        s = s_raw.astype(np.int64)
    bad = ~np.isfinite(f).all(axis=1) & (s == SENSOR_OK)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f'field of sensor {i} is not finite ({f[i]!r}) but its status is OK')
    return f, s


def usable_mask(status: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """Boolean mask of sensors whose status is OK (0)."""
    return np.asarray(status) == SENSOR_OK


class BackgroundAccumulator:
    """Per-sensor mean and standard deviation of the background field.

    Feed raw array samples with `add(field, status)` while no magnet is in
    the workspace; `ready` becomes True after `n_samples` samples. A sensor
    whose every sample was flagged has no background (`valid[i]` False, mean
    NaN); downstream code must drop it.
    """

    def __init__(self, n_sensors: int, n_samples: int = 100) -> None:
        self.n_sensors = positive_int(n_sensors, 'n_sensors')
        self.n_samples = positive_int(n_samples, 'n_samples')
        self.reset()

    def reset(self) -> None:
        self._count = np.zeros(self.n_sensors, dtype=np.int64)
        self._mean = np.zeros((self.n_sensors, 3))
        self._m2 = np.zeros((self.n_sensors, 3))
        self.frames = 0

    def add(self, field: npt.ArrayLike, status: npt.ArrayLike | None = None) -> bool:
        """Add one array sample (field (N, 3) T, status (N,) 0 = OK).
        Returns `ready`. Raises ValueError (state unchanged) on bad input."""
        f, s = check_array_sample(field, status, self.n_sensors)
        ok = s == SENSOR_OK
        self._count[ok] += 1
        n = self._count[ok][:, None].astype(float)
        d = f[ok] - self._mean[ok]
        self._mean[ok] += d / n
        self._m2[ok] += d * (f[ok] - self._mean[ok])
        self.frames += 1
        return self.ready

    @property
    def ready(self) -> bool:
        return self.frames >= self.n_samples

    @property
    def count(self) -> npt.NDArray[np.int64]:
        """Number of accepted samples per sensor (N,)."""
        return self._count.copy()

    @property
    def valid(self) -> npt.NDArray[np.bool_]:
        """Sensors with at least one accepted sample (N,) bool."""
        return self._count > 0

    @property
    def mean(self) -> npt.NDArray[np.float64]:
        """Background field (N, 3) T; NaN for sensors with no sample."""
        m = self._mean.copy()
        m[~self.valid] = np.nan
        return m

    @property
    def std(self) -> npt.NDArray[np.float64]:
        """Sample standard deviation per axis (N, 3) T (NaN below 2 samples)."""
        c = self._count[:, None].astype(float)
        with np.errstate(invalid='ignore', divide='ignore'):
            sd = np.sqrt(self._m2 / (c - 1.0))
        sd[self._count < 2] = np.nan
        return sd

    # --- persistence -------------------------------------------------------

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write mean, std, per-sensor count to `path` (.npz, or .yaml/.yml)."""
        path = Path(path)
        if path.suffix in ('.yaml', '.yml'):
            import yaml

            mean, std = self.mean, self.std
            doc = {
                'n_sensors': self.n_sensors,
                'n_samples': self.n_samples,
                'frames': int(self.frames),
                'count': [int(c) for c in self._count],
                # NaN has no YAML literal that round-trips everywhere: null.
                'mean': [[None if not math.isfinite(v) else float(v) for v in row] for row in mean],
                'std': [[None if not math.isfinite(v) else float(v) for v in row] for row in std],
            }
            path.write_text(yaml.safe_dump(doc, sort_keys=False))
        else:
            if path.suffix != '.npz':
                raise ValueError(f'path must end in .npz, .yaml or .yml, got {str(path)!r}')
            np.savez(
                path,
                n_sensors=self.n_sensors,
                n_samples=self.n_samples,
                frames=self.frames,
                count=self._count,
                mean=self._mean,
                m2=self._m2,
            )

    @classmethod
    def load(
        cls, path: str | os.PathLike[str], n_sensors: int | None = None
    ) -> BackgroundAccumulator:
        """Read a file written by `save`. If `n_sensors` is given it must match
        the file's sensor count (ValueError otherwise)."""
        path = Path(path)
        if path.suffix in ('.yaml', '.yml'):
            import yaml

            doc = yaml.safe_load(path.read_text())
            n = int(doc['n_sensors'])
            acc = cls._checked(n, int(doc['n_samples']), n_sensors, path)
            count = np.asarray(doc['count'], dtype=np.int64)
            mean = np.array(
                [[np.nan if v is None else v for v in row] for row in doc['mean']], dtype=float
            )
            std = np.array(
                [[np.nan if v is None else v for v in row] for row in doc['std']], dtype=float
            )
            if count.shape != (n,) or mean.shape != (n, 3) or std.shape != (n, 3):
                raise ValueError(f'{path}: count/mean/std shapes do not match n_sensors={n}')
            acc._count = count
            acc._mean = np.where(np.isfinite(mean), mean, 0.0)
            c = count[:, None].astype(float)
            acc._m2 = np.where(np.isfinite(std), std**2 * np.maximum(c - 1.0, 0.0), 0.0)
            acc.frames = int(doc.get('frames', int(count.max(initial=0))))
            return acc
        with np.load(path) as d:
            n = int(d['n_sensors'])
            acc = cls._checked(n, int(d['n_samples']), n_sensors, path)
            acc._count = d['count'].astype(np.int64)
            acc._mean = d['mean'].astype(float)
            acc._m2 = d['m2'].astype(float)
            acc.frames = int(d['frames'])
        if acc._count.shape != (n,) or acc._mean.shape != (n, 3):
            raise ValueError(f'{path}: array shapes do not match n_sensors={n}')
        return acc

    @classmethod
    def _checked(cls, n, n_samples, expected, path):
        if expected is not None and int(expected) != n:
            raise ValueError(f'{path}: background has {n} sensors, expected n_sensors={expected}')
        return cls(n, n_samples)


def _refusal_limit(default, which, lo=1e-8):
    """A BackgroundLimits field (T): calibrate_background refuses a sensor `which`."""
    return param(default, 'T', f'calibrate_background refuses a sensor {which}', lo=lo, hi=1e-2)


@dataclass(frozen=True)
class BackgroundLimits:
    """How far a background may be from what is expected (T; each sensor's field as a
    vector, its std per axis). max_change: from the previous background; max_earth_deviation:
    from the configured Earth field (the sensor offsets and gain errors are in it);
    max_std: over the averaging window (the sensor noise is 3e-7 T)."""

    max_change: float = _refusal_limit(1e-5, 'farther than this from the previous background')
    max_earth_deviation: float = _refusal_limit(
        2.5e-5, 'farther than this from rig.yaml earth_field'
    )
    max_std: float = _refusal_limit(1.5e-6, 'whose std over the window is above this', lo=1e-9)

    def __post_init__(self) -> None:
        for name in ('max_change', 'max_earth_deviation', 'max_std'):
            positive(getattr(self, name), f'BackgroundLimits.{name}')


def _worst(values, limit, what, shown=4):
    """'' if no value exceeds limit, else the sensors that do, worst first, in uT."""
    v = np.where(np.isfinite(values), values, -np.inf)
    over = np.flatnonzero(v > limit)
    if over.size == 0:
        return ''
    order = over[np.argsort(-v[over])]
    listed = ', '.join(f'sensor {i} {1e6 * v[i]:.1f} uT' for i in order[:shown])
    more = f' and {order.size - shown} more' if order.size > shown else ''
    return f'{what} (limit {1e6 * limit:.3g} uT): {listed}{more}'


def implausible_background(
    acc: BackgroundAccumulator,
    limits: BackgroundLimits,
    earth_field: npt.ArrayLike | None = None,
    previous: npt.ArrayLike | None = None,
) -> list[str]:
    """Why the field collected in `acc` (a ready BackgroundAccumulator) is not a plausible
    background, as a list of sentences naming the sensors and numbers; [] if it is.

    earth_field (3,) T: the configured Earth field (None: not checked); previous (N, 3) T:
    the background in use (None: none yet; NaN rows are skipped)."""
    mean = acc.mean
    problems = []
    if previous is not None:
        change = np.linalg.norm(mean - np.asarray(previous, dtype=float), axis=1)
        problems.append(_worst(change, limits.max_change, 'far from the previous background'))
    if earth_field is not None:
        dev = np.linalg.norm(mean - np.asarray(earth_field, dtype=float)[None, :], axis=1)
        problems.append(_worst(dev, limits.max_earth_deviation, 'far from the Earth field'))
    sd = acc.std
    std = np.max(np.where(np.isfinite(sd), sd, -np.inf), axis=1)  # worst axis; -inf: unknown
    problems.append(_worst(std, limits.max_std, 'too variable over the window (std)'))
    return [p for p in problems if p]
