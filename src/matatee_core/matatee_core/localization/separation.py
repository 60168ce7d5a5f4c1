"""Separating the capsule's field from the raw array measurement.

Paper Sec. IV-C-1: b~_i,c = b~_i - b_i,a - b~_i,e, the measurement minus the
actuator's model field (Derby & Olbert cylinder, paper eqs. 2-13 with the sign
of eta corrected, docs/paper-errata.md E1; field_cylinder.cylinder_field) minus the
background measured before the magnets were present (loc_background).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from matatee_core.magnetics.field_cylinder import cylinder_field
from matatee_core.validate import vec3 as _vec3

__all__ = ['ActuatorParams', 'actuator_field', 'capsule_field', 'saturated_mask']


class ActuatorParams(NamedTuple):
    """The actuator magnet as the estimator models it: an axially magnetized
    cylinder of `radius` and `length` (m) with remanence `remanence` (T)."""

    radius: float
    length: float
    remanence: float

    @classmethod
    def from_dimensions(cls, diameter: float, length: float, remanence: float) -> ActuatorParams:
        return cls(0.5 * float(diameter), float(length), float(remanence))

    @classmethod
    def coerce(cls, params: object) -> ActuatorParams:
        """ActuatorParams from itself, a mapping with radius (or diameter),
        length, remanence, or any object with those attributes."""
        if isinstance(params, cls):
            return params
        get = params.get if isinstance(params, dict) else (lambda k, d=None: getattr(params, k, d))
        r = get('radius', None)
        if r is None and get('diameter', None) is not None:
            r = 0.5 * float(get('diameter'))
        vals = (r, get('length', None), get('remanence', None))
        try:
            out = cls(*(float(v) for v in vals))
        except (TypeError, ValueError):
            raise ValueError(
                f'actuator_params needs radius (or diameter), length, remanence; got {params!r}'
            ) from None
        if not (all(math.isfinite(v) for v in out) and out.radius > 0 and out.length > 0):
            raise ValueError(f'actuator_params must be finite with positive size, got {out}')
        return out


def actuator_field(
    sensors: npt.ArrayLike,
    actuator_position: npt.ArrayLike,
    actuator_axis: npt.ArrayLike,
    actuator_params: object,
) -> npt.NDArray[np.float64]:
    """Model field b_i,a (N, 3) T of the actuator at the sensors (paper eqs.
    2-13 via field_cylinder.cylinder_field). actuator_axis: the magnet axis
    (R_a[:, 2], any length)."""
    p = _vec3(actuator_position, 'actuator_position')
    u = _vec3(actuator_axis, 'actuator_axis')
    n = float(np.linalg.norm(u))
    if n < 1e-9:
        raise ValueError(f'actuator_axis must be non-zero, got {actuator_axis!r}')
    a = ActuatorParams.coerce(actuator_params)
    return cylinder_field(sensors, p, u / n, a.radius, a.length, a.remanence)


def capsule_field(
    measured: npt.ArrayLike,
    background: npt.ArrayLike,
    actuator_position: npt.ArrayLike | None,
    actuator_axis: npt.ArrayLike | None,
    actuator_params: object,
    sensors: npt.ArrayLike,
) -> npt.NDArray[np.float64]:
    """b~_c = measured - background - actuator field (N, 3) T (Sec. IV-C-1).

    measured, background: (N, 3) T. If actuator_position is None the scene has
    no actuator and only the background is subtracted. Rows that are not
    finite in `measured` or `background` stay non-finite (the caller drops
    those sensors).
    """
    s = np.asarray(sensors, dtype=float)
    if s.ndim != 2 or s.shape[1] != 3:
        raise ValueError(f'sensors must have shape (N, 3), got {s.shape}')
    m = np.asarray(measured, dtype=float)
    b = np.asarray(background, dtype=float)
    if m.shape != s.shape:
        raise ValueError(f'measured must have shape {s.shape}, got {m.shape}')
    if b.shape != s.shape:
        raise ValueError(f'background must have shape {s.shape}, got {b.shape}')
    out = m - b
    if actuator_position is not None:
        out = out - actuator_field(s, actuator_position, actuator_axis, actuator_params)
    return out


def saturated_mask(
    measured: npt.ArrayLike, full_scale: float, margin: float = 0.98
) -> npt.NDArray[np.bool_]:
    """Sensors (N,) whose raw reading is within `margin` of the per-axis full
    scale on any axis: their value is clipped, not measured (IIS2MDC +-50 G).
    Non-finite rows count as saturated."""
    m = np.asarray(measured, dtype=float)
    fs = float(full_scale)
    if not (math.isfinite(fs) and fs > 0):
        raise ValueError(f'full_scale must be positive, got {full_scale!r}')
    with np.errstate(invalid='ignore'):
        sat = (np.abs(m) >= margin * fs).any(axis=1)
    return sat | ~np.isfinite(m).all(axis=1)
