"""The rig calibration file (config/calibration.yaml): one versioned YAML that
the localization node, the controller, the UR5 driver and the sim's error
model all read, and that is recorded into every bag.

Schema version 1 (full example: config/calibration.yaml, docs/calibration.md):

    schema_version: 1
    date: "2026-12-13T14:00:00+00:00"   # when it was made (ISO 8601)
    source_bag: ""                      # the bag of the latest fit ("" = none; each
                                        # step's bag is in fit.sweep.source / fit.capsule.source)
    actuator: nominal | {remanence, axis_tilt, magnet_offset}
    base:     nominal | {xyz, rpy}
    sensors:  nominal | {entries: [{id, gain, offset, ...}, ...]}
    capsule:  nominal | {moment, axis_tilt}
    fit: {...}                          # optional summary, informational

Each parameter is {value: ..., std: ... | null, determined: true | false}
(std = 1-sigma in the value's unit; determined false = the calibration
could not fix it and the value is the nominal one, or only a combination
with another parameter is known). A section "nominal" means: the values of
config/rig.yaml (actuator Br and flange offset along tool z, arm base xyz /
rpy, capsule moment) and identity sensors. `load_calibration(path, rig)`
resolves them; `calibration_text(cal)` gives the resolved text the recorder
stores (topic CALIBRATION_TOPIC, std_msgs/String, latched), so a bag is
self-contained.

Units SI; angles in rad; frames: {W} array, flange = UR5 tool0, {C} probe.
Every value is validated: a wrong key, type, shape or a NaN is a
ConfigError naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import yaml

from matatee_core.calibration import placement_file as pf
from matatee_core.calibration.limits import limits
from matatee_core.calibration.model import CalibParams, flange_to_magnet_matrix
from matatee_core.calibration.placement import RIGID_HELD
from matatee_core.config import ConfigError, RigConfig, number, read_yaml
from matatee_core.rotation import matrix_to_rpy, rot_x, rot_y, rpy_to_matrix

if TYPE_CHECKING:
    from matatee_core.calibration.array_affine import ArrayCalibration
    from matatee_core.calibration.capsule import CapsuleFit
    from matatee_core.calibration.fit import SweepFit

__all__ = [
    'SCHEMA_VERSION',
    'CALIBRATION_TOPIC',
    'calibration_path',
    'localization_terms',
    'Calibration',
    'nominal_calibration',
    'calibration_from_dict',
    'load_calibration',
    'parse_calibration_text',
    'resolve_calibration',
    'calibration_text',
    'save_calibration',
    'to_calib_params',
    'with_params',
    'with_capsule',
    'actuator_moment',
    'capsule_axis_in_probe',
    'array_calibration',
    'from_sweep_fit',
    'from_capsule_fit',
]

SCHEMA_VERSION = 1
#: Where the recorder finds the calibration in force (std_msgs/String, latched, YAML text).
CALIBRATION_TOPIC = '/rig/calibration'

_SECTIONS = ('actuator', 'base', 'sensors', 'capsule')


@dataclasses.dataclass(frozen=True)
class Calibration:
    """A calibration; a section is None where the file said "nominal" and
    no rig was given to resolve it (`nominal` lists those sections).

    actuator_remanence (T); actuator_axis_tilt (2,) rad: magnet axis in the
    flange frame = R_y(ty) R_x(tx) e_z; actuator_magnet_offset (3,) m: magnet
    centre in the flange frame. base_xyz (3,) m, base_rpy (3,) rad: UR5 base
    in {W}, R = Rz Ry Rx. sensor_ids (N,); sensor_gain (N, 3, 3) and
    sensor_offset (N, 3) T: reading b = G B + o on /array/field (consumers
    apply G^-1 (b - o)). capsule_moment (A m^2); capsule_axis_tilt (2,) rad:
    capsule magnet axis in the probe/IMU frame {C} = R_y(ty) R_x(tx) e_z.
    sensor_position_offset (N, 3) m in {W}: each sensing point's offset from /array/geometry
    (the optional sensor_positions section, calibration/placement_file.py), None without it.
    std / determined: {parameter key: value}, keys as in the file
    ('actuator.remanence', 'base.xyz', 'sensors.gain', ...).
    """

    schema_version: int
    date: str
    source_bag: str
    actuator_remanence: float | None
    actuator_axis_tilt: np.ndarray | None
    actuator_magnet_offset: np.ndarray | None
    base_xyz: np.ndarray | None
    base_rpy: np.ndarray | None
    sensor_ids: tuple | None
    sensor_gain: np.ndarray | None
    sensor_offset: np.ndarray | None
    capsule_moment: float | None
    capsule_axis_tilt: np.ndarray | None
    std: dict
    determined: dict
    nominal: frozenset
    fit: dict
    source: str = ''
    sensor_position_offset: np.ndarray | None = None  # (N, 3) m, {W}; None: none in the file

    @property
    def resolved(self) -> bool:
        return not self.nominal

    @property
    def base_transform(self) -> npt.NDArray[np.float64]:
        """T_WB (4, 4)."""
        self._need('base')
        T = np.eye(4)
        T[:3, :3] = rpy_to_matrix(*self.base_rpy)
        T[:3, 3] = self.base_xyz
        return T

    @property
    def flange_to_magnet_transform(self) -> npt.NDArray[np.float64]:
        """T_FA (4, 4): flange (tool0) -> actuator frame {A} (z = magnet axis)."""
        self._need('actuator')
        return flange_to_magnet_matrix(self.actuator_axis_tilt, self.actuator_magnet_offset)

    def correct_field(self, field: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """G_i^-1 (b_i - o_i) for readings (..., N, 3) T in /array/field order."""
        self._need('sensors')
        b = np.asarray(field, dtype=float)
        if b.shape[-2:] != self.sensor_offset.shape:
            raise ValueError(
                f'field must have shape (..., {self.sensor_offset.shape[0]}, 3), got {b.shape}'
            )
        Ginv = np.linalg.inv(self.sensor_gain)
        return np.einsum('nij,...nj->...ni', Ginv, b - self.sensor_offset)

    def _need(self, section):
        if section in self.nominal:
            raise ValueError(
                f'{self.source or "calibration"}: section {section!r} is "nominal": '
                'resolve it with the rig first (resolve_calibration / load_calibration(path, rig))'
            )


# ------------------------------------------------------------------ construction
def nominal_calibration(
    rig: RigConfig | None = None,
    date: str | None = None,
    sensor_ids: Collection[str] | None = None,
) -> Calibration:
    """The identity calibration (every section nominal), resolved with rig
    (config.RigConfig) when given, for the sensors sensor_ids (default the rig's;
    resolve_calibration)."""
    cal = Calibration(
        SCHEMA_VERSION,
        date or _now(),
        '',
        None,
        None,
        None,
        None,
        None,
        None,
        None,
        None,
        None,
        None,
        {},
        {},
        frozenset(_SECTIONS),
        {},
        '<nominal>',
    )
    return resolve_calibration(cal, rig, sensor_ids) if rig is not None else cal


def _now():
    return datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()


def resolve_calibration(
    cal: Calibration, rig: RigConfig, sensor_ids: Collection[str] | None = None
) -> Calibration:
    """Fill every "nominal" section from rig (config.RigConfig): actuator Br,
    no tilt, offset (0, 0, flange_to_magnet); base from rig.arm_base; sensors
    identity with the rig's ids; capsule moment from rig.capsule. sensor_ids:
    the array in use when it is not the rig file's (its /array/geometry, e.g. a
    4x4 array): a fitted sensors section must have as many entries, a nominal
    one becomes identity for these."""
    ids = tuple(rig.array.sensor_ids if sensor_ids is None else sensor_ids)
    n = len(ids)
    if cal.sensor_ids is not None and 'sensors' not in cal.nominal and len(cal.sensor_ids) != n:
        where = 'the rig has' if sensor_ids is None else 'the array in use has'
        raise ConfigError(
            f'{cal.source}: sensors: {len(cal.sensor_ids)} entries, {where} {n} sensors'
        )
    if not cal.nominal:
        return cal
    kw = {}
    std = dict(cal.std)
    det = dict(cal.determined)
    if 'actuator' in cal.nominal:
        kw.update(
            actuator_remanence=float(rig.actuator.remanence),
            actuator_axis_tilt=_ro(np.zeros(2)),
            actuator_magnet_offset=_ro(np.array([0.0, 0.0, float(rig.flange_to_magnet)])),
        )
        for k in ('actuator.remanence', 'actuator.axis_tilt', 'actuator.magnet_offset'):
            std[k], det[k] = None, False
    if 'base' in cal.nominal:
        kw.update(base_xyz=_ro(rig.arm_base_xyz), base_rpy=_ro(rig.arm_base_rpy))
        for k in ('base.xyz', 'base.rpy'):
            std[k], det[k] = None, False
    if 'sensors' in cal.nominal:
        kw.update(
            sensor_ids=ids,
            sensor_gain=_ro(np.tile(np.eye(3), (n, 1, 1))),
            sensor_offset=_ro(np.zeros((n, 3))),
        )
        for k in ('sensors.gain', 'sensors.offset'):
            std[k], det[k] = None, False
    if 'capsule' in cal.nominal:
        kw.update(capsule_moment=float(rig.capsule.moment), capsule_axis_tilt=_ro(np.zeros(2)))
        for k in ('capsule.moment', 'capsule.axis_tilt'):
            std[k], det[k] = None, False
    return dataclasses.replace(cal, std=std, determined=det, nominal=frozenset(), **kw)


def _ro(a):
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def to_calib_params(cal: Calibration) -> CalibParams:
    """calib_model.CalibParams of a resolved calibration (for the fit and the
    forward model)."""
    for s in ('actuator', 'base', 'sensors'):
        cal._need(s)
    return CalibParams(
        cal.actuator_remanence,
        cal.actuator_axis_tilt,
        cal.actuator_magnet_offset,
        cal.base_xyz,
        rpy_to_matrix(*cal.base_rpy),
        cal.sensor_gain,
        cal.sensor_offset,
    )


def with_params(
    cal: Calibration,
    params: CalibParams,
    *,
    std: Mapping[str, Any] | None = None,
    determined: Mapping[str, Any] | None = None,
    source_bag: str | None = None,
    date: str | None = None,
    fit: Mapping[str, Any] | None = None,
    sections: Collection[str] = ('actuator', 'base', 'sensors'),
) -> Calibration:
    """cal with the actuator / base / sensor values of params (CalibParams),
    their std and determined flags ({key: value}; keys as in the file), a
    new date and source bag."""
    kw = {}
    if 'actuator' in sections:
        kw.update(
            actuator_remanence=float(params.remanence),
            actuator_axis_tilt=_ro(params.axis_tilt),
            actuator_magnet_offset=_ro(params.magnet_offset),
        )
    if 'base' in sections:
        kw.update(
            base_xyz=_ro(params.base_position), base_rpy=_ro(matrix_to_rpy(params.base_rotation))
        )
    if 'sensors' in sections:
        if cal.sensor_ids is not None and len(cal.sensor_ids) != params.n_sensors:
            raise ValueError(
                f'params have {params.n_sensors} sensors, the calibration {len(cal.sensor_ids)}'
            )
        kw.update(sensor_gain=_ro(params.sensor_gain), sensor_offset=_ro(params.sensor_offset))
        if cal.sensor_ids is None:
            kw['sensor_ids'] = tuple(f's{i}' for i in range(params.n_sensors))
    s = dict(cal.std)
    s.update(std or {})
    d = dict(cal.determined)
    d.update(determined or {})
    return dataclasses.replace(
        cal,
        nominal=cal.nominal - set(sections),
        std=s,
        determined=d,
        source_bag=cal.source_bag if source_bag is None else str(source_bag),
        date=date or _now(),
        fit=dict(fit) if fit is not None else cal.fit,
        **kw,
    )


def with_capsule(
    cal: Calibration,
    moment: float,
    axis_tilt: npt.ArrayLike,
    *,
    std: Mapping[str, Any] | None = None,
    determined: Mapping[str, Any] | None = None,
    source_bag: str | None = None,
    date: str | None = None,
    fit: Mapping[str, Any] | None = None,
) -> Calibration:
    """cal with the capsule moment (A m^2) and axis tilt (2,) rad."""
    s = dict(cal.std)
    s.update(std or {})
    d = dict(cal.determined)
    d.update(determined or {})
    f = dict(cal.fit)
    if fit:
        f['capsule'] = dict(fit)
    return dataclasses.replace(
        cal,
        capsule_moment=float(moment),
        capsule_axis_tilt=_ro(axis_tilt),
        nominal=cal.nominal - {'capsule'},
        std=s,
        determined=d,
        source_bag=cal.source_bag if source_bag is None else str(source_bag),
        date=date or _now(),
        fit=f,
    )


def actuator_moment(cal: Calibration, volume: float) -> float:
    """|m_a| = Br V / mu0 (A m^2) of the calibrated actuator (volume m^3)."""
    from matatee_core.magnetics.magnets import moment_from_remanence

    cal._need('actuator')
    return moment_from_remanence(abs(cal.actuator_remanence), volume)


def from_sweep_fit(
    cal: Calibration, fit: SweepFit, source_bag: str = '', date: str | None = None
) -> Calibration:
    """cal updated with a calib_fit.SweepFit: actuator and base sections
    (every parameter with its std and determined flag; base.rpy's std is
    that of the rotation about {W} x, y, z), and the sensors when their
    gains were fitted. A 'held' parameter keeps cal's std / flag."""
    e = fit.estimates

    def pick(names, key, default_det):
        st = [e[n].std if e[n].determined else None for n in names]
        old_d = cal.determined.get(key, default_det)
        old_d = list(old_d) if isinstance(old_d, (tuple, list)) else [bool(old_d)] * len(names)
        det = [e[n].determined if e[n].status != 'held' else old_d[k] for k, n in enumerate(names)]
        if len(names) == 1:
            return (st[0], det[0])
        return (np.array([np.nan if v is None else v for v in st]), tuple(det))

    std, det = {}, {}
    groups = {
        'actuator.remanence': ['actuator.remanence'],
        'actuator.axis_tilt': ['actuator.axis_tilt_x', 'actuator.axis_tilt_y'],
        'actuator.magnet_offset': ['actuator.offset_x', 'actuator.offset_y', 'actuator.offset_z'],
        'base.xyz': ['base.x', 'base.y', 'base.z'],
        'base.rpy': ['base.rot_x', 'base.rot_y', 'base.rot_z'],
    }
    sections = []
    for key, names in groups.items():
        if any(e[n].status != 'held' for n in names):
            std[key], det[key] = pick(names, key, False)
            sec = key.split('.')[0]
            if sec not in sections:
                sections.append(sec)
    if 'actuator' in sections:  # the section is written whole
        for key in ('actuator.remanence', 'actuator.axis_tilt', 'actuator.magnet_offset'):
            if key not in std:
                std[key], det[key] = pick(groups[key], key, False)
    if 'base' in sections:
        for key in ('base.xyz', 'base.rpy'):
            if key not in std:
                std[key], det[key] = pick(groups[key], key, False)
    if any(s == 'fitted' for s in fit.gain_status):
        sections.append('sensors')
        std['sensors.gain'] = _ro(fit.gain_std)
        std['sensors.offset'] = _ro(fit.offset_std)
        det['sensors.gain'] = tuple(s == 'fitted' for s in fit.gain_status)
        det['sensors.offset'] = tuple(s == 'fitted' for s in fit.offset_status)
    ok = np.isfinite(fit.residual_after)
    summary = dict(cal.fit)
    summary['sweep'] = {
        'source': fit.source,
        'poses': fit.n_poses,
        'jacobian_rank': f'{fit.rank_requested} of {fit.n_requested}',
        'not_determined': list(fit.not_determined),
        'gauge': fit.gauge,
        'chi2_per_dof': round(fit.chi2 / max(fit.dof, 1), 4),
        'residual_rms_uT': {
            'before': round(float(np.sqrt(np.mean(fit.residual_before[ok] ** 2))) * 1e6, 4),
            'after': round(float(np.sqrt(np.mean(fit.residual_after[ok] ** 2))) * 1e6, 4),
            'noise': round(float(np.sqrt(np.mean(fit.noise[ok] ** 2))) * 1e6, 4),
        },
        'cannot_determine': limits(fit),
    }
    if fit.arm is not None:
        summary['sweep']['arm_accuracy'] = {
            'position_std_m': fit.arm.position_std,
            'rotation_std_rad': fit.arm.rotation_std,
        }
    if fit.placement is not None:
        summary['sweep']['placement_held'] = RIGID_HELD
        std[f'{pf.KEY}.offset'] = _ro(fit.sensor_position_std)
        det[f'{pf.KEY}.offset'] = tuple(st == 'fitted' for st in fit.placement_status)
    new = with_params(
        cal,
        fit.params,
        std=std,
        determined=det,
        source_bag=source_bag,
        date=date,
        fit=summary,
        sections=tuple(sections),
    )
    if fit.placement is None:
        return new
    return dataclasses.replace(new, sensor_position_offset=_ro(fit.sensor_position_offset))


def from_capsule_fit(
    cal: Calibration, fit: CapsuleFit, source_bag: str = '', date: str | None = None
) -> Calibration:
    """cal updated with a calib_capsule.CapsuleFit (moment, axis tilt)."""
    m, t = fit.values()
    st = fit.status
    ok = np.isfinite(fit.residual_after)
    summary = {
        'source': fit.source,
        'poses': fit.n_poses,
        'jacobian_rank': f'{fit.rank} of {fit.n_free}',
        'not_determined': list(fit.not_determined),
        'residual_rms_uT': {
            'before': round(float(np.sqrt(np.mean(fit.residual_before[ok] ** 2))) * 1e6, 4),
            'after': round(float(np.sqrt(np.mean(fit.residual_after[ok] ** 2))) * 1e6, 4),
        },
    }
    return with_capsule(
        cal,
        m,
        t,
        std={
            'capsule.moment': fit.moment_std,
            'capsule.axis_tilt': None if None in fit.axis_tilt_std else np.array(fit.axis_tilt_std),
        },
        determined={
            'capsule.moment': st['capsule.moment'] == 'fitted',
            'capsule.axis_tilt': (
                st['capsule.axis_tilt_x'] == 'fitted',
                st['capsule.axis_tilt_y'] == 'fitted',
            ),
        },
        source_bag=source_bag,
        date=date,
        fit=summary,
    )


def array_calibration(cal: Calibration) -> ArrayCalibration:
    """The sensor section as a loc_calibration.ArrayCalibration, the form
    LocalizationPipeline(calibration=...) takes (a current background
    replaces the offsets at use time)."""
    from matatee_core.calibration.array_affine import ArrayCalibration

    cal._need('sensors')
    n = len(cal.sensor_ids)
    # A sensor whose gain was not determined keeps G = I and stays usable.
    return ArrayCalibration(
        gain=np.array(cal.sensor_gain),
        offset=np.array(cal.sensor_offset),
        residual_rms=np.full(n, np.nan),
        samples=np.zeros(n, np.int64),
        valid=np.ones(n, bool),
    )


def capsule_axis_in_probe(cal: Calibration) -> npt.NDArray[np.float64]:
    """The capsule moment direction in {C} (3,): R_y(ty) R_x(tx) e_z."""
    cal._need('capsule')
    tx, ty = cal.capsule_axis_tilt
    return (rot_y(ty) @ rot_x(tx))[:, 2]


# ------------------------------------------------------------------ parsing
class _P:
    def __init__(self, source) -> None:
        self.source = source

    def fail(self, key, msg, value):
        raise ConfigError(f'{self.source}: {key}: {msg}, got {value!r}')

    def table(self, key, v, required, optional=()):
        if not isinstance(v, dict):
            self.fail(key or 'the file', 'expected a mapping', v)
        allowed = set(required) | set(optional)
        for k in v:
            if k not in allowed:
                self.fail(
                    f'{key}.{k}' if key else str(k),
                    f'unknown key (allowed: {sorted(allowed)})',
                    v[k],
                )
        for k in required:
            if k not in v:
                self.fail(f'{key}.{k}' if key else k, 'missing required key', None)
        return v

    def num(self, key, v, positive=False):
        return number(self.source, key, v, positive=positive)

    def arr(self, key, v, shape, positive=False, allow_null=False):
        if v is None and allow_null:
            return None
        try:
            a = np.asarray(v, dtype=object)
        except ValueError:
            a = np.empty(0)
        if a.shape != shape:
            self.fail(
                key,
                f'expected {"a number" if shape == () else "an array of shape " + str(shape)}'
                + (' or null' if allow_null else ''),
                v,
            )
        flat = [
            math.nan
            if (x is None and allow_null)
            else self.num(f'{key}[{i}]' if shape else key, x, positive)
            for i, x in enumerate(a.ravel())
        ]
        return _ro(np.array(flat, dtype=float).reshape(shape))

    def param(self, key, v, shape, positive=False, nonneg_std=True):
        """{value, std, determined} -> (value, std or None, determined)."""
        self.table(key, v, ['value'], ['std', 'determined'])
        val = self.arr(f'{key}.value', v['value'], shape, positive)
        std = self.arr(f'{key}.std', v.get('std'), shape, allow_null=True)
        if std is not None and np.any(np.asarray(std) < 0):
            self.fail(f'{key}.std', 'must be >= 0', v.get('std'))
        det = v.get('determined', True)
        if isinstance(det, list):
            if len(det) != (int(np.prod(shape)) if shape else 1) or not all(
                isinstance(x, bool) for x in det
            ):
                self.fail(
                    f'{key}.determined', 'expected true/false or a list of them, one per value', det
                )
            det = tuple(det)
        elif not isinstance(det, bool):
            self.fail(f'{key}.determined', 'expected true or false', det)
        return (
            (float(val) if shape == () else val),
            (None if std is None else (float(std) if shape == () else std)),
            det,
        )


def _schema_version(P, data):
    ver = data['schema_version']
    if isinstance(ver, bool) or not isinstance(ver, int):
        P.fail('schema_version', 'expected an integer', ver)
    if ver != SCHEMA_VERSION:
        P.fail('schema_version', f'unsupported version (this loader reads {SCHEMA_VERSION})', ver)
    return ver


def _date(P, data):
    """The file's date as an ISO 8601 string (YAML may have read it as a date already)."""
    date = data['date']
    if isinstance(date, (datetime.date, datetime.datetime)):
        date = date.isoformat()
    if not isinstance(date, str) or not date:
        P.fail('date', 'expected an ISO 8601 date string', date)
    try:
        datetime.datetime.fromisoformat(date)
    except ValueError:
        P.fail('date', 'not an ISO 8601 date / date-time', date)
    return date


def _source_bag(P, data):
    bag = data['source_bag']
    if bag is None:
        bag = ''
    if not isinstance(bag, str):
        P.fail('source_bag', 'expected a string (the bag path, "" for none)', bag)
    return bag


def _fit_summary(P, data):
    fit = data.get('fit') or {}
    if not isinstance(fit, dict):
        P.fail('fit', 'expected a mapping', fit)
    return fit


class _Parsed:
    """What the sections of a file give: Calibration fields (kw), and std / determined per
    parameter key."""

    def __init__(self) -> None:
        self.kw = dict.fromkeys(
            (
                'actuator_remanence',
                'actuator_axis_tilt',
                'actuator_magnet_offset',
                'base_xyz',
                'base_rpy',
                'sensor_ids',
                'sensor_gain',
                'sensor_offset',
                'capsule_moment',
                'capsule_axis_tilt',
            )
        )
        self.std, self.det = {}, {}

    def param(self, P, key, v, shape, positive=False):
        """Parameter `key` ('section.name') from its {value, std, determined} v into the field
        section_name; returns the value."""
        val, self.std[key], self.det[key] = P.param(key, v, shape, positive=positive)
        self.kw[key.replace('.', '_')] = val
        return val


def _check_misalignment(P, key, tilt, v):
    if np.any(np.abs(tilt) > 0.5):
        P.fail(f'{key}.value', 'a misalignment above 0.5 rad is not a calibration', v['value'])


def _parse_actuator(P, out, v):
    P.table('actuator', v, ['remanence', 'axis_tilt', 'magnet_offset'])
    br = out.param(P, 'actuator.remanence', v['remanence'], ())
    tilt = out.param(P, 'actuator.axis_tilt', v['axis_tilt'], (2,))
    out.param(P, 'actuator.magnet_offset', v['magnet_offset'], (3,))
    if abs(br) > 2.0:
        P.fail('actuator.remanence.value', 'not a permanent magnet remanence (|Br| <= 2 T)', br)
    _check_misalignment(P, 'actuator.axis_tilt', tilt, v['axis_tilt'])


def _parse_base(P, out, v):
    P.table('base', v, ['xyz', 'rpy'])
    out.param(P, 'base.xyz', v['xyz'], (3,))
    out.param(P, 'base.rpy', v['rpy'], (3,))


def _parse_sensor_entry(P, i, e):
    """(id, gain (3, 3), offset (3,), gain_std or None, offset_std or None, determined)."""
    k = f'sensors.entries[{i}]'
    P.table(k, e, ['id', 'gain', 'offset'], ['gain_std', 'offset_std', 'determined'])
    if not isinstance(e['id'], str) or not e['id']:
        P.fail(f'{k}.id', 'expected a sensor id string', e['id'])
    g = P.arr(f'{k}.gain', e['gain'], (3, 3))
    c = np.linalg.cond(g)
    if not math.isfinite(c) or c > 1e3:
        P.fail(f'{k}.gain', f'singular or ill-conditioned (cond {c:.3g})', e['gain'])
    offset = P.arr(f'{k}.offset', e['offset'], (3,))
    g_std = P.arr(f'{k}.gain_std', e.get('gain_std'), (3, 3), allow_null=True)
    o_std = P.arr(f'{k}.offset_std', e.get('offset_std'), (3,), allow_null=True)
    d = e.get('determined', True)
    if not isinstance(d, bool):
        P.fail(f'{k}.determined', 'expected true or false', d)
    return e['id'], g, offset, g_std, o_std, d


def _parse_sensors(P, out, v):
    P.table('sensors', v, ['entries'])
    ents = v['entries']
    if not isinstance(ents, list) or not ents:
        P.fail(
            'sensors.entries',
            'expected a non-empty list (one entry per sensor, /array/field order)',
            ents,
        )
    ids, gains, offsets, Gs, Os, dets = zip(
        *(_parse_sensor_entry(P, i, e) for i, e in enumerate(ents))
    )
    ids = list(ids)
    if len(set(ids)) != len(ids):
        dup = sorted({x for x in ids if ids.count(x) > 1})
        P.fail('sensors.entries', f'duplicate sensor ids {dup}', ids)
    out.kw['sensor_ids'] = tuple(ids)
    out.kw['sensor_gain'] = _ro(np.array(gains))
    out.kw['sensor_offset'] = _ro(np.array(offsets))
    nan33, nan3 = np.full((3, 3), np.nan), np.full(3, np.nan)
    out.std['sensors.gain'] = _ro(np.array([nan33 if s is None else s for s in Gs]))
    out.std['sensors.offset'] = _ro(np.array([nan3 if s is None else s for s in Os]))
    out.det['sensors.gain'] = tuple(dets)
    out.det['sensors.offset'] = tuple(dets)


def _parse_capsule(P, out, v):
    P.table('capsule', v, ['moment', 'axis_tilt'])
    out.param(P, 'capsule.moment', v['moment'], (), positive=True)
    tilt = out.param(P, 'capsule.axis_tilt', v['axis_tilt'], (2,))
    _check_misalignment(P, 'capsule.axis_tilt', tilt, v['axis_tilt'])


_SECTION_PARSERS = {
    'actuator': _parse_actuator,
    'base': _parse_base,
    'sensors': _parse_sensors,
    'capsule': _parse_capsule,
}


def calibration_from_dict(data: Any, source: str = '<dict>') -> Calibration:
    """A Calibration from a parsed YAML mapping (not resolved)."""
    P = _P(source)
    P.table('', data, ['schema_version', 'date', 'source_bag'] + list(_SECTIONS), ['fit', pf.KEY])
    ver = _schema_version(P, data)
    date = _date(P, data)
    bag = _source_bag(P, data)
    fit = _fit_summary(P, data)
    out, nominal = _Parsed(), set()
    for sec in _SECTIONS:
        v = data[sec]
        if v == 'nominal':
            nominal.add(sec)
        elif not isinstance(v, dict):
            P.fail(sec, 'expected "nominal" or a mapping of its parameters', v)
        else:
            _SECTION_PARSERS[sec](P, out, v)
    if data.get(pf.KEY) is not None:
        _, off, std, det = pf.parse_section(P, data[pf.KEY], out.kw['sensor_ids'])
        out.kw['sensor_position_offset'] = _ro(off)
        out.std[f'{pf.KEY}.offset'] = _ro(std)
        out.det[f'{pf.KEY}.offset'] = det
    return Calibration(
        ver,
        date,
        bag,
        std=out.std,
        determined=out.det,
        nominal=frozenset(nominal),
        fit=fit,
        source=str(source),
        **out.kw,
    )


def parse_calibration_text(
    text: str, source: str = '<text>', rig: RigConfig | None = None
) -> Calibration:
    """Calibration from YAML text (e.g. the recorded CALIBRATION_TOPIC)."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f'{source}: invalid YAML: {exc}') from None
    cal = calibration_from_dict(data, source)
    return resolve_calibration(cal, rig) if rig is not None else cal


def load_calibration(path: str | os.PathLike[str], rig: RigConfig | None = None) -> Calibration:
    """Read and validate a calibration file; resolve "nominal" sections with
    rig (config.RigConfig) when given. ConfigError names file and key."""
    cal = calibration_from_dict(read_yaml(path), str(path))
    return resolve_calibration(cal, rig) if rig is not None else cal


# ------------------------------------------------------------------ writing
def _f(x):
    if x is None or not math.isfinite(float(x)):
        return 'null'
    s = repr(float(x))
    # YAML 1.1 (PyYAML) reads "2e-05" as a string: the mantissa needs a dot.
    m, e, ex = s.partition('e')
    return f'{m}.0e{ex}' if e and '.' not in m else s


def _lst(a):
    a = np.asarray(a, dtype=float)
    if a.ndim == 0:
        return _f(float(a))
    return '[' + ', '.join(_lst(x) for x in a) + ']'


def _param(value, std, det):
    s = 'null' if std is None else _lst(std)
    if isinstance(det, (tuple, list)):
        d = '[' + ', '.join('true' if x else 'false' for x in det) + ']'
    else:
        d = 'true' if det else 'false'
    return f'{{value: {_lst(value)}, std: {s}, determined: {d}}}'


_HEADER = [
    '# MA-TEE rig calibration (schema: matatee_core/calibration/file.py, procedure: '
    'docs/calibration.md).',
    '# Read by the localization node, the controller, the UR5 driver and the sim; recorded into',
    f'# every bag on {CALIBRATION_TOPIC}. SI units, angles in rad. Each parameter: value, 1-sigma',
    '# std (null = unknown), determined (false = nominal value kept, or only a combination known).',
]

#: Per section: its line when "nominal", its line otherwise, and its parameters as
#: (name, comment); the value is the Calibration field section_name.
_SECTION_TEXT = {
    'actuator': (
        'actuator: nominal    # rig.yaml Br, axis = tool z, centre flange_to_magnet along tool z',
        'actuator:             # N45 cylinder on the UR5 flange',
        (
            ('remanence', 'T, Br (|m_a| = Br V / mu0)'),
            ('axis_tilt', 'rad (tx, ty): magnet axis = Ry(ty) Rx(tx) tool z'),
            ('magnet_offset', 'm, magnet centre in the flange (tool0) frame'),
        ),
    ),
    'base': (
        'base: nominal        # rig.yaml arm_base',
        'base:                 # UR5 base frame in {W}',
        (
            ('xyz', 'm, base origin in {W}'),
            ('rpy', 'rad, R = Rz(yaw) Ry(pitch) Rx(roll); std: of the rotation about {W} x, y, z'),
        ),
    ),
    'sensors': (
        'sensors: nominal     # identity: G = I, o = 0 for every sensor',
        'sensors:              # reading b = gain @ B + offset on /array/field',
        (),
    ),
    'capsule': (
        'capsule: nominal     # rig.yaml moment, magnet axis = probe z',
        'capsule:              # N52 cuboid in the probe tip',
        (
            ('moment', 'A m^2, |m_c|'),
            ('axis_tilt', 'rad (tx, ty): magnet axis in {C} (IMU frame) = Ry(ty) Rx(tx) z'),
        ),
    ),
}


def _parameter_lines(cal, sec, params):
    L = []
    for name, comment in params:
        key = f'{sec}.{name}'
        value = getattr(cal, f'{sec}_{name}')
        L.append(f'  # {comment}')
        L.append(f'  {name}: {_param(value, cal.std.get(key), cal.determined.get(key, True))}')
    return L


def _sensor_lines(cal):
    L = [
        '  # consumers apply gain^-1 (b - offset); /array/field order; offset in T (includes',
        '  # gain x the background during the sweep: a current background replaces it)',
        '  entries:',
    ]
    gs = cal.std.get('sensors.gain')
    os_ = cal.std.get('sensors.offset')
    dets = cal.determined.get('sensors.gain', (True,) * len(cal.sensor_ids))
    for i, sid in enumerate(cal.sensor_ids):
        e = (
            f'    - {{id: {sid}, gain: {_lst(cal.sensor_gain[i])}, '
            f'offset: {_lst(cal.sensor_offset[i])}'
        )
        if gs is not None and np.isfinite(gs[i]).all():
            e += f', gain_std: {_lst(gs[i])}'
        if os_ is not None and np.isfinite(os_[i]).all():
            e += f', offset_std: {_lst(os_[i])}'
        d = dets[i] if isinstance(dets, (tuple, list)) else dets
        e += f', determined: {"true" if d else "false"}}}'
        L.append(e)
    return L


def _section_lines(cal, sec):
    nominal_line, line, params = _SECTION_TEXT[sec]
    if sec in cal.nominal:
        return [nominal_line]
    body = _sensor_lines(cal) if sec == 'sensors' else _parameter_lines(cal, sec, params)
    return [line] + body


def _fit_lines(fit):
    if not fit:
        return []
    body = yaml.safe_dump(_plain(fit), default_flow_style=None, sort_keys=False, width=100)
    return ['fit:                  # summary of the fit(s) that made this file (informational)'] + [
        '  ' + ln for ln in body.rstrip().splitlines()
    ]


def calibration_text(cal: Calibration, header: bool = True) -> str:
    """The YAML text of a calibration (sections left "nominal" stay so)."""
    L = list(_HEADER) if header else []
    L += [
        f'schema_version: {cal.schema_version}',
        f'date: {json.dumps(cal.date)}        # when it was made (ISO 8601)',
        f'source_bag: {json.dumps(cal.source_bag)}   # bag it was fitted from ("" = none)',
    ]
    for sec in _SECTIONS:
        L += _section_lines(cal, sec)
    L += pf.section_lines(cal)
    L += _fit_lines(cal.fit)
    text = '\n'.join(L) + '\n'
    calibration_from_dict(yaml.safe_load(text), '<generated>')  # never write what cannot be read
    return text


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def save_calibration(cal: Calibration, path: str | os.PathLike[str]) -> Path:
    """Write cal to path (validated first; parent directories created)."""
    text = calibration_text(cal)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(text)
    tmp.replace(path)
    return path


def calibration_path(path: str | os.PathLike[str]) -> Path:
    """A calibration file named by a parameter: as given, else under the config directory."""
    from matatee_core.config import default_config_dir

    p = Path(path)
    return p if p.is_absolute() or p.is_file() else default_config_dir() / path


def localization_terms(
    raw: Calibration, rig: RigConfig | None, n: int, source: str = ''
) -> tuple[float, float, ArrayCalibration | None, Calibration]:
    """What localization takes from a calibration, as localization_node and the offline
    evaluator both use it: (capsule moment A m^2, actuator Br T, ArrayCalibration or None when
    the sensors are nominal, the resolved Calibration) for an array of n sensors (the rig
    file's or another, e.g. a 4x4 array's /array/geometry: a fitted sensors section must then
    have n entries). rig resolves "nominal" sections (None: the calibration must already be
    resolved)."""
    ids = None if rig is None or rig.array.count == n else tuple(f's{i}' for i in range(n))
    cal = resolve_calibration(raw, rig, ids) if rig is not None else raw
    if cal.nominal:
        raise ConfigError(
            f'calibration {source or raw.source}: section(s) {", ".join(sorted(cal.nominal))} '
            '"nominal" and no rig description to resolve them with (config/rig.yaml)'
        )
    sensors = array_calibration(cal) if 'sensors' not in raw.nominal else None
    if sensors is not None and sensors.n_sensors != n:
        raise ValueError(f'calibration {source}: {sensors.n_sensors} sensors, expected {n}')
    return float(cal.capsule_moment), abs(float(cal.actuator_remanence)), sensors, cal
