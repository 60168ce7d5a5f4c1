"""Permanent-magnet parameters: volumes and dipole moments from remanence.

No magnet literals here: the N52 capsule and N45 actuator values live in
config/. The single vacuum permeability of the library is defined here.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.constants import mu_0

from matatee_core.validate import positive as _positive

__all__ = ['MU0', 'moment_from_remanence', 'cuboid_volume', 'cylinder_volume']

# Vacuum permeability (T m / A), CODATA 2022 via scipy; same value magpylib
# uses, so oracle comparisons are not limited by the constant.
MU0 = float(mu_0)


def moment_from_remanence(remanence: float, volume: float) -> float:
    """Dipole moment magnitude |m| = Br V / mu0 (A m^2) of a uniformly
    magnetized magnet: M = Br / mu0 (A/m) times the volume
    (docs/paper-errata.md E8; e.g. Furlani, "Permanent Magnet and Electromechanical Devices",
    2001, Sec. 2.7, B = mu0 (H + M) with H = 0 at remanence).

    remanence: Br in T; volume: m^3.
    """
    return _positive(remanence, 'remanence') * _positive(volume, 'volume') / MU0


def cuboid_volume(dims: npt.ArrayLike) -> float:
    """Volume a b c (m^3) of a cuboid with edge lengths dims = (a, b, c) in m."""
    try:
        d = np.asarray(dims, dtype=float)
    except (TypeError, ValueError):
        d = None
    if d is None or d.shape != (3,):
        raise ValueError(f'dims must be three edge lengths (a, b, c) in m, got {dims!r}')
    a, b, c = (_positive(v, f'dims[{i}]') for i, v in enumerate(d))
    return a * b * c


def cylinder_volume(diameter: float, length: float) -> float:
    """Volume pi d^2 L / 4 (m^3) of a cylinder of diameter d and length L (m)."""
    d = _positive(diameter, 'diameter')
    return math.pi * d * d * _positive(length, 'length') / 4.0
