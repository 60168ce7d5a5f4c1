"""Argument checks shared by the core's functions: a bad input is a ValueError that names the
argument and the value, before any computation."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt


def vec3(v: npt.ArrayLike, name: str) -> npt.NDArray[np.float64]:
    """v as a finite float (3,) array."""
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise ValueError(f'{name} must have shape (3,), got {a.shape} ({v!r})')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must be finite, got {v!r}')
    return a


def unit3(v: npt.ArrayLike, name: str, tiny: float = 1e-12) -> npt.NDArray[np.float64]:
    """v normalized; a vector shorter than `tiny` has no direction."""
    a = vec3(v, name)
    n = math.sqrt(float(a @ a))
    if n < tiny:
        raise ValueError(f'{name} must be a non-zero vector, got {v!r}')
    return a / n


def finite(x: object, name: str) -> float:
    """x as a finite float."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a real number, got {x!r}') from None
    if not math.isfinite(v):
        raise ValueError(f'{name} must be finite, got {x!r}')
    return v


def positive(x: object, name: str, allow_inf: bool = False) -> float:
    """x as a float > 0, finite unless allow_inf (inf = "no limit")."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a real number, got {x!r}') from None
    if math.isnan(v) or v <= 0.0 or (math.isinf(v) and not allow_inf):
        what = 'positive (inf allowed)' if allow_inf else 'positive and finite'
        raise ValueError(f'{name} must be {what}, got {x!r}')
    return v


def nonneg(x: object, name: str) -> float:
    """x as a finite float >= 0."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a real number, got {x!r}') from None
    if not math.isfinite(v) or v < 0.0:
        raise ValueError(f'{name} must be finite and >= 0, got {x!r}')
    return v
