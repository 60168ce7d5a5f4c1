"""The one check every consumer of /actuator/command (sim_node, ur5_node) makes before it
moves the arm: a command whose magnet centre is farther from the actuator's current (actual)
pose than rig.yaml's `actuator_command_limit.max_distance`, or whose axis is turned from the
actual axis by more than `max_angle`, is refused, whoever sent it. A controller steps a few mm
per cycle; a command far from the arm is a replay, a second controller, or a solver restarted
from a wrong pose, and the arm must not jump there.

Pure numpy; positions in m and axes in {W}; angles in rad.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional, Protocol

import numpy.typing as npt

from matatee_core import validate
from matatee_core.rotation import axis_angle_between

__all__ = ['CommandOffset', 'check_command']


class _CommandLimit(Protocol):
    """What check_command reads of `limit`: config.CommandLimitConfig, or a node config with
    the same two fields."""

    @property
    def max_distance(self) -> float: ...  # m

    @property
    def max_angle(self) -> float: ...  # rad


class CommandOffset(NamedTuple):
    distance: float  # m, |p_command - p_actual|
    angle: float  # rad, between the command axis and the actual axis, [0, pi]
    refusal: Optional[str]  # why the command is refused; None = within the limit


def check_command(
    limit: _CommandLimit,
    p_command: npt.ArrayLike,
    m_command: npt.ArrayLike,
    p_actual: npt.ArrayLike,
    m_actual: npt.ArrayLike,
) -> CommandOffset:
    """Distance and angle of a command (magnet centre p_command (3,) m, axis m_command (3,),
    any non-zero length) from the actual pose (p_actual, m_actual), and the refusal reason
    when either exceeds `limit` (config.CommandLimitConfig: max_distance m, max_angle rad).

    A non-finite or zero-length input is a ValueError: it has no distance to compare, and a
    NaN distance would pass every `>` test."""
    p_c = validate.vec3(p_command, 'p_command')
    p_a = validate.vec3(p_actual, 'p_actual')
    distance = math.sqrt(float((p_c - p_a) @ (p_c - p_a)))
    angle = axis_angle_between(
        validate.unit3(m_command, 'm_command'), validate.unit3(m_actual, 'm_actual')
    )
    refusal = None
    if distance > limit.max_distance or angle > limit.max_angle:
        refusal = (
            f'{distance * 1e3:.1f} mm and {math.degrees(angle):.1f} deg from the actual pose: '
            f'beyond the limit of {limit.max_distance * 1e3:g} mm, '
            f'{math.degrees(limit.max_angle):.1f} deg (rig.yaml actuator_command_limit)'
        )
    return CommandOffset(distance, angle, refusal)
