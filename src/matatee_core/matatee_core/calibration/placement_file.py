"""The calibration file's optional `sensor_positions` section (calibration/file.py; the
placement fit of calibration/placement.py):

    sensor_positions:      # each sensor's offset from /array/geometry, m in {W}
      held: "array-rigid placement ... held at zero ..."     # what the fit could not see
      entries:             # /array/field order
        - {id: b0s0, offset: [dx, dy, dz], std: [sx, sy, sz], determined: true}

Absent: the sensors sit where the geometry says (every file written before issue 16). The
ids must be those of the sensors section when that is written out. `sensor_positions(cal,
geometry)` gives the corrected positions a consumer of the array geometry uses (the evaluator,
evaluation/run.py; localization_node not yet).
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from matatee_core.calibration.file import Calibration

__all__ = ['KEY', 'MAX_OFFSET', 'parse_section', 'section_lines', 'sensor_positions']

KEY = 'sensor_positions'
#: m: a larger offset is not a placement error (a wrong geometry: fix /array/geometry)
MAX_OFFSET = 0.005


def parse_section(P: Any, v: Any, sensor_ids: tuple | None) -> tuple:
    """(ids, offset (N, 3) m, std (N, 3) m (NaN = unknown), determined (N,)) of the section v;
    P: file.py's parser (its fail/table/arr). ConfigError via P for a bad entry, an offset
    above MAX_OFFSET or ids other than the sensors section's (sensor_ids; None = nominal)."""
    P.table(KEY, v, ['entries'], ['held'])
    if not isinstance(v.get('held', ''), str):
        P.fail(f'{KEY}.held', 'expected a string', v['held'])
    ents = v['entries']
    if not isinstance(ents, list) or not ents:
        P.fail(f'{KEY}.entries', 'expected a non-empty list (one entry per sensor)', ents)
    ids, off, std, det = [], [], [], []
    for i, e in enumerate(ents):
        k = f'{KEY}.entries[{i}]'
        P.table(k, e, ['id', 'offset'], ['std', 'determined'])
        if not isinstance(e['id'], str) or not e['id']:
            P.fail(f'{k}.id', 'expected a sensor id string', e['id'])
        o = P.arr(f'{k}.offset', e['offset'], (3,))
        if np.abs(o).max() > MAX_OFFSET:
            P.fail(f'{k}.offset', f'above {MAX_OFFSET} m: not a placement error', e['offset'])
        s = P.arr(f'{k}.std', e.get('std'), (3,), allow_null=True)
        d = e.get('determined', True)
        if not isinstance(d, bool):
            P.fail(f'{k}.determined', 'expected true or false', d)
        ids.append(e['id'])
        off.append(o)
        std.append(np.full(3, np.nan) if s is None else s)
        det.append(d)
    if sensor_ids is not None and tuple(ids) != tuple(sensor_ids):
        P.fail(
            f'{KEY}.entries', 'ids differ from the sensors section (same sensors, same order)', ids
        )
    return tuple(ids), np.array(off), np.array(std), tuple(det)


def _lst(a: npt.ArrayLike) -> str:
    return '[' + ', '.join('null' if not np.isfinite(x) else repr(float(x)) for x in a) + ']'


def section_lines(cal: Calibration) -> list[str]:
    """The section's lines for cal (none without sensor offsets)."""
    off = cal.sensor_position_offset
    if off is None:
        return []
    ids = cal.sensor_ids or tuple(f's{i}' for i in range(len(off)))
    std = cal.std.get(f'{KEY}.offset', np.full(off.shape, np.nan))
    det = cal.determined.get(f'{KEY}.offset', (True,) * len(off))
    L = [
        f'{KEY}:     # offset of each sensing point from /array/geometry, m in {{W}}',
        f'  held: {json.dumps(cal.fit.get("sweep", {}).get("placement_held", ""))}',
        '  entries:',
    ]
    for i, sid in enumerate(ids):
        L.append(
            f'    - {{id: {sid}, offset: {_lst(off[i])}, std: {_lst(std[i])}, '
            f'determined: {"true" if det[i] else "false"}}}'
        )
    return L


def sensor_positions(cal: Calibration, geometry: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The sensor positions (N, 3) m in {W}: geometry (N, 3) plus the file's offsets (the
    geometry unchanged without them). ValueError for another sensor count."""
    g = np.asarray(geometry, dtype=float)
    off = cal.sensor_position_offset
    if off is None:
        return g.copy()
    if g.shape != off.shape:
        raise ValueError(
            f'{cal.source or "calibration"}: {KEY} has {off.shape[0]} sensors, the geometry '
            f'{g.shape[0] if g.ndim == 2 else g.shape}'
        )
    return g + off
