"""Typed, validated loading of the rig description (config/rig.yaml).

Every value is checked on load: an unknown key, a missing key, a wrong type or shape,
a NaN or a non-positive size is a `ConfigError` naming the file, the key and the value,
so a typo in a YAML file stops a node at start instead of silently using a default.
SI units throughout; positions in the array frame {W} (REP-103, z up).
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import numpy.typing as npt
import yaml

from matatee_core.magnetics import magnets


class ConfigError(ValueError):
    """A configuration file or value that cannot be used; the message names where."""


@dataclasses.dataclass(frozen=True)
class ArrayConfig:
    positions: np.ndarray  # (N, 3) m, {W}: sensor centres, in the order of /array/field
    sensor_ids: tuple  # N labels "b<board>s<slot>"
    lsb: float  # T per LSB
    full_scale: float  # T, per-axis saturation
    noise_std: float  # T, per-axis RMS noise of one sample
    rate: float  # Hz

    @property
    def count(self) -> int:
        return int(self.positions.shape[0])


@dataclasses.dataclass(frozen=True)
class MagnetConfig:
    shape: str  # "cuboid" | "cylinder"
    dimensions: tuple  # m: cuboid (a, b, c); cylinder (diameter, length)
    remanence: float  # T, Br
    moment_override: float  # A m^2; 0 = derive from Br V / mu0

    @property
    def volume(self) -> float:
        if self.shape == 'cuboid':
            return magnets.cuboid_volume(self.dimensions)
        return magnets.cylinder_volume(self.dimensions[0], self.dimensions[1])

    @property
    def moment(self) -> float:
        """|m| in A m^2 (docs/paper-errata.md E8: m = Br V / mu0 unless calibrated)."""
        if self.moment_override > 0.0:
            return self.moment_override
        return magnets.moment_from_remanence(self.remanence, self.volume)


@dataclasses.dataclass(frozen=True)
class BoxConfig:
    lo: np.ndarray  # (3,) m, {W}
    hi: np.ndarray  # (3,) m, {W}

    def contains(self, p: npt.ArrayLike) -> bool:
        p = np.asarray(p, dtype=float)
        return bool(np.all(np.isfinite(p)) and np.all(p >= self.lo) and np.all(p <= self.hi))


@dataclasses.dataclass(frozen=True)
class CommandLimitConfig:
    """How far an /actuator/command may be from the actuator's current (actual) pose: every
    consumer of the topic refuses one beyond either limit (actuator_limit.check_command)."""

    max_distance: float  # m, magnet centre of the command from the actual one, {W}
    max_angle: float  # rad, command axis from the actual magnet axis, in (0, pi]


@dataclasses.dataclass(frozen=True)
class RigConfig:
    array: ArrayConfig
    capsule: MagnetConfig
    actuator: MagnetConfig
    flange_to_magnet: float  # m, along tool z
    arm_base_xyz: np.ndarray  # (3,) m, UR5 base origin in {W}
    arm_base_rpy: np.ndarray  # (3,) rad, UR5 base orientation in {W} (R = Rz Ry Rx)
    earth_field: np.ndarray  # (3,) T, {W}: nominal environmental field (sim; initial background)
    probe_workspace: BoxConfig  # where probe targets may lie
    actuator_workspace: BoxConfig  # the safe box W of eq. 20
    actuator_command_limit: CommandLimitConfig  # a command this far from the actual pose is refused
    probe_mass: float  # kg
    gravity: np.ndarray  # (3,) m/s^2, {W}
    source: str  # the file it came from

    def arm_base_pose(self) -> np.ndarray:
        """4x4 pose of the UR5 DH base frame in {W}."""
        from matatee_core.rotation import rpy_to_matrix

        T = np.eye(4)
        T[:3, :3] = rpy_to_matrix(*self.arm_base_rpy)
        T[:3, 3] = self.arm_base_xyz
        return T


# ---------------------------------------------------------------- validation helpers


def _where(path, key):
    return f'{path}: {key}'


def _check_keys(path, key, table, required, optional=()):
    if not isinstance(table, Mapping):
        raise ConfigError(f'{_where(path, key)}: expected a mapping, got {table!r}')
    allowed = set(required) | set(optional)
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ConfigError(
            f'{_where(path, key)}: unknown key(s) {unknown}; allowed: {sorted(allowed)}'
        )
    missing = sorted(set(required) - set(table))
    if missing:
        raise ConfigError(f'{_where(path, key)}: missing key(s) {missing}')


def number(
    path: str | os.PathLike[str],
    key: str,
    value: object,
    *,
    positive: bool = False,
    nonnegative: bool = False,
    lo: float | None = None,
    hi: float | None = None,
) -> float:
    """A finite real; bools are rejected (YAML's `yes` is not a number)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f'{_where(path, key)}: expected a number, got {value!r}')
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(f'{_where(path, key)}: must be finite, got {value!r}')
    if positive and v <= 0.0:
        raise ConfigError(f'{_where(path, key)}: must be > 0, got {value!r}')
    if nonnegative and v < 0.0:
        raise ConfigError(f'{_where(path, key)}: must be >= 0, got {value!r}')
    if lo is not None and v < lo:
        raise ConfigError(f'{_where(path, key)}: must be >= {lo}, got {value!r}')
    if hi is not None and v > hi:
        raise ConfigError(f'{_where(path, key)}: must be <= {hi}, got {value!r}')
    return v


def vector(
    path: str | os.PathLike[str], key: str, value: object, length: int, *, positive: bool = False
) -> npt.NDArray[np.float64]:
    if not isinstance(value, (list, tuple)) or len(value) != length:
        raise ConfigError(
            f'{_where(path, key)}: expected a list of {length} numbers, got {value!r}'
        )
    return np.array(
        [number(path, f'{key}[{i}]', v, positive=positive) for i, v in enumerate(value)]
    )


def _box(path, key, table) -> BoxConfig:
    _check_keys(path, key, table, ('lo', 'hi'))
    lo = vector(path, f'{key}.lo', table['lo'], 3)
    hi = vector(path, f'{key}.hi', table['hi'], 3)
    if np.any(hi <= lo):
        raise ConfigError(
            f'{_where(path, key)}: hi must exceed lo on every axis, got lo={lo.tolist()} '
            f'hi={hi.tolist()}'
        )
    return BoxConfig(lo, hi)


def _command_limit(path, key, table) -> CommandLimitConfig:
    _check_keys(path, key, table, ('max_distance', 'max_angle'))
    return CommandLimitConfig(
        max_distance=number(path, f'{key}.max_distance', table['max_distance'], positive=True),
        max_angle=number(path, f'{key}.max_angle', table['max_angle'], positive=True, hi=math.pi),
    )


def _magnet(path, key, table) -> MagnetConfig:
    _check_keys(path, key, table, ('shape', 'dimensions', 'remanence'), ('moment',))
    shape = table['shape']
    if shape not in ('cuboid', 'cylinder'):
        raise ConfigError(
            f'{_where(path, key + ".shape")}: expected "cuboid" or "cylinder", got {shape!r}'
        )
    n = 3 if shape == 'cuboid' else 2
    dims = tuple(vector(path, f'{key}.dimensions', table['dimensions'], n, positive=True))
    br = number(path, f'{key}.remanence', table['remanence'], positive=True, hi=2.0)
    moment = number(path, f'{key}.moment', table.get('moment', 0.0), nonnegative=True)
    return MagnetConfig(shape, dims, br, moment)


def _array(path, key, table) -> ArrayConfig:
    _check_keys(
        path, key, table, ('xs', 'ys', 'z', 'lsb', 'full_scale', 'noise_std', 'rate'), ('boards',)
    )
    xs = table['xs']
    ys = table['ys']
    if not isinstance(xs, list) or not xs or not isinstance(ys, list) or not ys:
        raise ConfigError(
            f'{_where(path, key)}: xs and ys must be non-empty lists, got {xs!r}, {ys!r}'
        )
    xs = [number(path, f'{key}.xs[{i}]', v) for i, v in enumerate(xs)]
    ys = [number(path, f'{key}.ys[{i}]', v) for i, v in enumerate(ys)]
    z = number(path, f'{key}.z', table['z'])
    # Row-major over y then x: sensor k = iy * len(xs) + ix.
    positions = np.array([[x, y, z] for y in ys for x in xs])
    boards = table.get('boards', 2)  # board edge in sensors: 2 -> 2x2 sensors per board (9 boards)
    boards = int(number(path, f'{key}.boards', boards, positive=True))
    if len(xs) % boards or len(ys) % boards:
        raise ConfigError(
            f'{_where(path, key + ".boards")}: {boards} does not divide the {len(xs)}x{len(ys)} '
            'grid'
        )
    per_row = len(xs) // boards
    ids = []
    for iy in range(len(ys)):
        for ix in range(len(xs)):
            board = (iy // boards) * per_row + ix // boards
            slot = (iy % boards) * boards + ix % boards
            ids.append(f'b{board}s{slot}')
    return ArrayConfig(
        positions=positions,
        sensor_ids=tuple(ids),
        lsb=number(path, f'{key}.lsb', table['lsb'], positive=True),
        full_scale=number(path, f'{key}.full_scale', table['full_scale'], positive=True),
        noise_std=number(path, f'{key}.noise_std', table['noise_std'], positive=True),
        rate=number(path, f'{key}.rate', table['rate'], positive=True),
    )


def read_yaml(path: str | os.PathLike[str]) -> Any:
    """Parse a YAML file; a missing file or bad syntax is a ConfigError naming it."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f'{path}: cannot read: {exc.strerror}') from exc
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path}: invalid YAML: {exc}') from exc


def rig_from_dict(data: Any, source: str | os.PathLike[str] = '<dict>') -> RigConfig:
    _check_keys(
        source,
        'rig',
        data,
        (
            'array',
            'capsule',
            'actuator',
            'flange_to_magnet',
            'arm_base',
            'earth_field',
            'probe_workspace',
            'actuator_workspace',
            'actuator_command_limit',
            'probe_mass',
        ),
        ('gravity',),
    )
    base = data['arm_base']
    _check_keys(source, 'arm_base', base, ('xyz', 'rpy'))
    rig = RigConfig(
        array=_array(source, 'array', data['array']),
        capsule=_magnet(source, 'capsule', data['capsule']),
        actuator=_magnet(source, 'actuator', data['actuator']),
        flange_to_magnet=number(
            source, 'flange_to_magnet', data['flange_to_magnet'], positive=True
        ),
        arm_base_xyz=vector(source, 'arm_base.xyz', base['xyz'], 3),
        arm_base_rpy=vector(source, 'arm_base.rpy', base['rpy'], 3),
        earth_field=vector(source, 'earth_field', data['earth_field'], 3),
        probe_workspace=_box(source, 'probe_workspace', data['probe_workspace']),
        actuator_workspace=_box(source, 'actuator_workspace', data['actuator_workspace']),
        actuator_command_limit=_command_limit(
            source, 'actuator_command_limit', data['actuator_command_limit']
        ),
        probe_mass=number(source, 'probe_mass', data['probe_mass'], positive=True),
        gravity=vector(source, 'gravity', data.get('gravity', [0.0, 0.0, -9.81]), 3),
        source=str(source),
    )
    if np.linalg.norm(rig.earth_field) > 1e-3:
        raise ConfigError(
            f'{source}: earth_field: {rig.earth_field.tolist()} T is not an environmental field (> '
            '1 mT)'
        )
    return rig


def load_rig(path: str | os.PathLike[str]) -> RigConfig:
    """Load and validate config/rig.yaml (or any file of that shape)."""
    return rig_from_dict(read_yaml(path), source=str(path))


def default_config_dir() -> Path:
    """Where config/ is: $MATATEE_CONFIG_DIR if set; else the checkout this package was
    built from (so edits to config/ take effect without a rebuild); else the copy installed
    in <prefix>/share/matatee_core/config."""
    import os

    env = os.environ.get('MATATEE_CONFIG_DIR')
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / 'config' / 'rig.yaml').is_file():
            return parent / 'config'
    for parent in here.parents:
        if (parent / 'share' / 'matatee_core' / 'config' / 'rig.yaml').is_file():
            return parent / 'share' / 'matatee_core' / 'config'
    raise ConfigError('cannot find config/rig.yaml: set MATATEE_CONFIG_DIR')
