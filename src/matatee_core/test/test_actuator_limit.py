"""The shared command limit: distance and angle of a command from the actual pose against closed
forms, refusal exactly beyond either limit, bad inputs refused loudly, and rig.yaml's values."""

import math
from pathlib import Path

import numpy as np
import pytest

from matatee_core import config
from matatee_core.arm.actuator_limit import check_command
from matatee_core.rotation import rot_x, rot_z

RIG = Path(__file__).resolve().parents[3] / 'config' / 'rig.yaml'
LIMIT = config.CommandLimitConfig(max_distance=0.05, max_angle=math.radians(18.0))
P0 = np.array([0.03, -0.02, 0.32])  # m, {W}: an actual magnet centre inside W
DOWN = np.array([0.0, 0.0, -1.0])


@pytest.mark.parametrize('seed', range(5))
def test_distance_and_angle_are_the_closed_forms(seed):
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    d = rng.uniform(0.0, 0.2)  # m
    theta = rng.uniform(0.0, math.pi)  # rad
    # Turn the actual axis by theta about a horizontal axis (perpendicular to it), then about
    # the actual axis itself, which changes nothing: the angle stays theta.
    R = rot_z(rng.uniform(-math.pi, math.pi))
    m_actual = R @ DOWN
    m_command = R @ rot_z(rng.uniform(-math.pi, math.pi)) @ rot_x(theta) @ DOWN
    scale = rng.uniform(0.5, 3.0)  # axes need not be unit
    off = check_command(LIMIT, P0 + d * direction, scale * m_command, P0, m_actual)
    assert off.distance == pytest.approx(d, abs=1e-12)
    assert off.angle == pytest.approx(theta, abs=1e-9)
    assert (off.refusal is None) == (d <= LIMIT.max_distance and theta <= LIMIT.max_angle)


def test_refused_just_beyond_either_limit_and_not_at_it():
    e = 1e-9
    x = np.array([1.0, 0.0, 0.0])
    at = check_command(
        LIMIT, P0 + (LIMIT.max_distance - e) * x, rot_x(LIMIT.max_angle - e) @ DOWN, P0, DOWN
    )
    assert at.refusal is None
    far = check_command(LIMIT, P0 + (LIMIT.max_distance + e) * x, DOWN, P0, DOWN)
    assert (
        far.refusal is not None
        and '50.0 mm' in far.refusal
        and 'actuator_command_limit' in far.refusal
    )
    turned = check_command(LIMIT, P0, rot_x(LIMIT.max_angle + e) @ DOWN, P0, DOWN)
    assert turned.refusal is not None and '18.0 deg' in turned.refusal
    # The case: 331 mm away inside W, axis unchanged.
    case = check_command(LIMIT, P0 + [0.0, 0.331, 0.0], DOWN, P0, DOWN)
    assert case.distance == pytest.approx(0.331) and case.angle == 0.0
    assert case.refusal.startswith('331.0 mm and 0.0 deg')
    flipped = check_command(LIMIT, P0, -DOWN, P0, DOWN)
    assert flipped.angle == pytest.approx(math.pi) and flipped.refusal is not None


@pytest.mark.parametrize(
    'bad',
    [
        dict(p_command=[math.nan, 0.0, 0.3]),
        dict(p_actual=[0.0, math.inf, 0.3]),
        dict(m_command=[0.0, 0.0, 0.0]),
        dict(m_actual=[math.nan, 0.0, -1.0]),
        dict(p_command=[0.0, 0.3]),
    ],
)
def test_non_finite_or_shapeless_inputs_raise_instead_of_passing(bad):
    args = dict(p_command=P0, m_command=DOWN, p_actual=P0, m_actual=DOWN)
    args.update(bad)
    with pytest.raises(ValueError, match=next(iter(bad))):
        check_command(LIMIT, **args)


def test_rig_yaml_gives_the_shared_limit():
    rig = config.load_rig(RIG)
    assert rig.actuator_command_limit.max_distance == pytest.approx(0.05)
    assert math.degrees(rig.actuator_command_limit.max_angle) == pytest.approx(18.0, abs=0.01)
