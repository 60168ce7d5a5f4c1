"""What a sweep fit cannot determine, in words (issue 16, item 5): the lines the sweep report
(fit.format_sweep_report) ends with, and the list the calibration file's fit summary keeps.

Four kinds: parameters held because they were not asked for (--fit); parameters the data do
not determine (NOT DETERMINED: in a null direction, or 1-sigma above undetermined_std of their
a-priori tolerance), with the combination that is known; directions no sweep can see by
construction (the gauge of the array scale, the magnet's rotation about its own axis, the
array-rigid sensor placement); and sensors whose placement the sweep leaves at its prior.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from matatee_core.calibration.placement import RIGID_HELD

if TYPE_CHECKING:
    from matatee_core.calibration.fit import SweepFit

__all__ = ['limits', 'arm_and_placement_lines']


def _null_text(d: dict) -> str:
    """A null direction {name: weight} in words."""
    terms = ' '.join(f'{v:+.2f} {k}' for k, v in d.items())
    return f'the sweep sees no change along {terms} (only the other combinations are known)'


def limits(fit: SweepFit) -> list[str]:
    """What the fit could not determine, one sentence per item (empty: everything asked for
    was determined and no structural limit applies)."""
    out = []
    held = [n for n, e in fit.estimates.items() if e.status == 'held']
    if held:
        out.append('held at the start values (not asked for): ' + ', '.join(held))
    if fit.not_determined:
        out.append(
            'NOT DETERMINED by this sweep (kept at the start values): '
            + ', '.join(fit.not_determined)
        )
    out += [_null_text(d) for d in fit.null_directions[:6]]
    if fit.gauge:
        out.append(
            "the array's common gain scale and Br only as their product: fixed by the gauge, "
            + fit.gauge
        )
    if fit.arm is not None:
        chain = any(
            e.status != 'held' for n, e in fit.estimates.items() if not n.endswith('remanence')
        )
        common = (
            ' an arm pose error common to all dwells is in the base and flange values, known to'
            f' about {fit.arm.position_std * 1e3:.3g} mm / sqrt({fit.n_poses}) from the prior'
            if chain
            else ' with the base and flange held, a pose error common to all dwells is taken by'
            ' the per-dwell errors within their prior'
        )
        out.append(
            "each dwell's magnet rotation about its own axis (no field changes): its prior only;"
            + common
        )
    if fit.placement is not None:
        out.append(RIGID_HELD)
        weak = [i for i, s in enumerate(fit.placement_status) if s == 'prior_only']
        if weak:
            out.append(
                f'placement of {len(weak)} sensor(s) left at its prior (std above the limit): '
                + ', '.join(f'sensor[{i}]' for i in weak)
            )
    return out


def arm_and_placement_lines(fit: SweepFit) -> list[str]:
    """The report's lines on the fitted per-dwell pose errors and sensor offsets."""
    out = []
    if fit.arm is not None and fit.pose_error.size:
        pe = fit.pose_error
        out.append(
            f'arm pose error per dwell (prior {fit.arm.position_std * 1e3:.3g} mm, '
            f'{math.degrees(fit.arm.rotation_std):.3g} deg): fitted RMS '
            f'{math.sqrt(np.mean(pe[:, :3] ** 2)) * 1e3:.3g} mm, max '
            f'{np.linalg.norm(pe[:, :3], axis=1).max() * 1e3:.3g} mm'
        )
    if fit.placement is not None:
        ok = [i for i, s in enumerate(fit.placement_status) if s == 'fitted']
        if ok:
            d = fit.sensor_position_offset[ok]
            out.append(
                f'sensor placement (prior {fit.placement.std * 1e3:.3g} mm): {len(ok)} fitted, '
                f'RMS offset {math.sqrt(np.mean(d**2)) * 1e3:.3g} mm, max 1-sigma '
                f'{fit.sensor_position_std[ok].max() * 1e3:.3g} mm'
            )
        else:
            out.append('sensor placement: no sensor determined by this sweep')
    return out
