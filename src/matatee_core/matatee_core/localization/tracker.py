"""The tracker interface of the localization pipeline and the registry of trackers.

A tracker follows the capsule after a global LS fix (paper Algorithm 1; lines 1-3 are the
fix): the pipeline (loc_pipeline) starts it from the fix, then per array sample predicts over
dt (with the IMU's mean accelerometer and gyro since the last sample, or None), updates it with
the capsule field z = reading - background - actuator field (loc_separation, Sec. IV-C-1), and
judges the result by the validity rules (loc_validity, docs/validity.md). Everything that differs
between trackers is a member of `Tracker`; the pipeline never asks which tracker it runs.

Registered here: 'team' (loc_filter_team.TeamFilter), 'paper' (loc_ekf_paper.PaperEKF, eqs.
14-22) and 'ls' (loc_least_squares.LeastSquaresTracker, the paper's LS baseline), each through
a thin adapter of loc_tracker_adapters (the filters' math is theirs). A new tracker is one
module with a class that satisfies `Tracker` and takes (context, **options), plus one
`register(name, factory, description)` line; every list of filter names (localization_node's
`filter` parameter, `matatee evaluate --relocalize`, bringup --filter, eval_run, the benches)
reads `names()`. A factory may be given as 'module:attribute', imported on first use, so
reading the names costs no filter import (scipy; the command line's --help stays fast).
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Optional, Protocol, Union, runtime_checkable

if TYPE_CHECKING:
    import numpy as np

    from matatee_core.localization.ekf_paper import EKFUpdate
    from matatee_core.localization.least_squares import CapsuleLeastSquares, LSResult

__all__ = [
    'Tracker',
    'TrackerContext',
    'TrackerEntry',
    'register',
    'unregister',
    'names',
    'entry',
    'describe',
    'check_name',
    'make',
]


@dataclass(frozen=True)
class TrackerContext:
    """What the pipeline knows when it builds a tracker.

    sensors (N, 3) m; moment_magnitude |m_c| A m^2; ls: the pipeline's CapsuleLeastSquares;
    sensor_noise (T): nominal per-axis noise; background_std (N,) T: per-sensor std measured
    with the background (NaN where unknown), or None; min_sensors: HealthConfig.min_sensors.
    """

    sensors: np.ndarray
    moment_magnitude: float
    ls: CapsuleLeastSquares
    sensor_noise: float
    background_std: Optional[np.ndarray]
    min_sensors: int


@runtime_checkable
class Tracker(Protocol):
    """What LocalizationPipeline needs from a tracker.

    default_nis_per_dof: the NIS / dof limit when HealthConfig.max_nis_per_dof is 0 (inf: no
    innovation test). weighted_residual: the relative residual |z - h(x)| / |z| is weighted by
    noise_variance (docs/validity.md). state (4,) [x y z yaw] (m, rad), roll and pitch (rad)
    the model uses, covariance (4, 4) of the state: valid once initialized. The name is the
    registry's (LocalizationEstimate.filter). Optional: field_scales, the (capsule, actuator)
    moment scales of the tracker's field model (TeamFilter's moment-scale states; absent =
    (1, 1)), used by the pipeline's residual; imu_tilt_variance (rad^2), the IMU's roll and
    pitch as a measurement of that variance (absent or None: taken as exact), used by the
    protection level's systematic part.
    """

    default_nis_per_dof: float
    weighted_residual: bool

    @property
    def initialized(self) -> bool: ...

    @property
    def state(self) -> np.ndarray: ...

    @property
    def roll(self) -> float: ...

    @property
    def pitch(self) -> float: ...

    @property
    def covariance(self) -> np.ndarray: ...

    def ls_sigma(self, z: np.ndarray, actuator_field: Optional[np.ndarray]) -> Optional[np.ndarray]:
        """Per-sensor std (T) that weights the global LS (None: unweighted); z (N, 3)."""

    def initialize(self, fix: LSResult, roll: float, pitch: float) -> np.ndarray:
        """Start from a successful global LS fix (loc_least_squares.LSResult: x, covariance);
        returns the covariance the fix is judged with."""

    def predict(self, dt: float, accel: Optional[np.ndarray], gyro: Optional[np.ndarray]) -> None:
        """Propagate over dt (s); accel (3,) m/s^2, gyro (3,) rad/s in the probe frame, or None."""

    def update(
        self,
        z: np.ndarray,
        roll: float,
        pitch: float,
        mask: np.ndarray,
        actuator_field: Optional[np.ndarray],
    ) -> EKFUpdate:
        """Correct with the capsule field z (N, 3) T (NaN rows unusable), the IMU's roll and
        pitch, the usable sensors mask (N,) and the subtracted actuator field (N, 3) or None.
        Returns accepted, reason (why not), mask (sensors used), nis and dof."""

    def noise_variance(
        self,
        B: np.ndarray,
        actuator_field: Optional[np.ndarray],
        used: np.ndarray,
        position: np.ndarray,
    ) -> np.ndarray:
        """Per used sensor, the per-axis variance (T^2) the tracker assumes, given the
        predicted capsule field B (M, 3) at the used sensors."""


# ------------------------------------------------------------------ registry


@dataclass(frozen=True)
class TrackerEntry:
    name: str
    factory: Union[Callable[..., Any], str]  # (TrackerContext, **options) -> Tracker, or 'mod:attr'
    description: str  # one line

    def load(self) -> Callable[..., Any]:
        """The factory itself (a 'module:attribute' one imported)."""
        if callable(self.factory):
            return self.factory
        module, _, attr = self.factory.partition(':')
        return getattr(importlib.import_module(module), attr)


_REGISTRY: dict = {}


def register(
    name: str, factory: Union[Callable[..., Any], str], description: str, *, replace: bool = False
) -> None:
    """Offer a tracker under `name`: factory(TrackerContext, **options) -> Tracker, or its
    'module:attribute'. replace: allow a name already taken."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f'tracker name must be an identifier, got {name!r}')
    if name in _REGISTRY and not replace:
        raise ValueError(f'tracker {name!r} is already registered')
    if not (callable(factory) or (isinstance(factory, str) and ':' in factory)):
        raise ValueError(f"factory must be callable or 'module:attribute', got {factory!r}")
    _REGISTRY[name] = TrackerEntry(name, factory, str(description))


def unregister(name: str) -> None:
    _REGISTRY.pop(name, None)


def names() -> tuple[str, ...]:
    """The registered tracker names, in registration order."""
    return tuple(_REGISTRY)


def entry(name: str) -> TrackerEntry:
    check_name(name)
    return _REGISTRY[name]


def describe() -> str:
    """One text naming every tracker with its description (parameter and --help texts)."""
    return '; '.join(f'"{e.name}": {e.description}' for e in _REGISTRY.values())


def check_name(name: str, what: str = 'filter') -> str:
    if name not in _REGISTRY:
        raise ValueError(f'{what} must be one of {names()}, got {name!r}')
    return name


def make(name: str, ctx: TrackerContext, options: Optional[Mapping[str, Any]] = None) -> Tracker:
    """A new tracker `name` for ctx, with extra keyword options for its constructor."""
    return entry(name).load()(ctx, **dict(options or {}))


_BUILTIN = 'matatee_core.localization.tracker_adapters:'
register(
    'team',
    _BUILTIN + 'TeamTracker',
    'ours: iterated EKF, per-sensor noise model, gating, tilt states',
)
register('paper', _BUILTIN + 'PaperTracker', "the paper's EKF as written (Sec. IV-C-3, eqs. 14-22)")
register(
    'ls',
    _BUILTIN + 'LSTracker',
    "the paper's LS baseline, LM per frame from the last fix (Sec. V-B)",
)
