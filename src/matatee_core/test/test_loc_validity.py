"""The validity rules of docs/validity.md, one by one (loc_validity)."""

import math

import numpy as np
import pytest

from matatee_core.localization.tracker_adapters import TeamTracker
from matatee_core.localization.validity import (
    HealthConfig,
    UpdateFacts,
    ValidityRules,
    covariance_rule,
    is_valid,
    nis_rule,
    reported_status,
    residual_rule,
    sensors_rule,
    time_went_back,
    update_rule,
    workspace_rule,
)

LO, HI = np.array([-0.25, -0.25, 0.03]), np.array([0.25, 0.25, 0.23])
GOOD_COV = np.diag([1e-8, 2e-8, 3e-8, 1e-4])


def test_workspace_has_no_margin():
    assert workspace_rule([0.0, 0.0, 0.1], LO, HI) == ''
    assert workspace_rule(HI, LO, HI) == ''  # the boundary is inside
    assert workspace_rule([0.251, 0.0, 0.1], LO, HI) == 'outside the probe workspace (x = 251 mm)'
    assert 'z = -629 mm' in workspace_rule([0.0, 0.0, -0.629], LO, HI)
    assert workspace_rule([math.nan, 0.0, 0.1], LO, HI) == 'position not finite'


def test_covariance_must_be_finite_positive_definite_and_bounded():
    assert covariance_rule(GOOD_COV, 0.01) == ''
    # an unobservable yaw (vertical magnet axis) does not make it invalid
    assert covariance_rule(np.diag([1e-8, 1e-8, 1e-8, 1e12]), 0.01) == ''
    assert covariance_rule(np.full((4, 4), math.nan), 0.01) == 'covariance not finite'
    singular = np.ones((4, 4)) * 1e-6
    assert covariance_rule(singular, 0.01) == 'covariance not positive definite'
    assert (
        covariance_rule(np.diag([1e-8, -1e-8, 1e-8, 1e-4]), 0.01)
        == 'covariance not positive definite'
    )
    skew = GOOD_COV.copy()
    skew[0, 1] = 1e-9
    assert covariance_rule(skew, 0.01) == 'covariance not positive definite'
    wide = np.diag([4e-4, 1e-8, 1e-8, 1e-4])  # 20 mm std in x
    assert covariance_rule(wide, 0.01) == 'position std 20 mm > max_position_std 10 mm'


def test_consistency_rules():
    assert (
        residual_rule(0.3, 0.7) == '' and residual_rule(0.8, 0.7) == 'relative residual 0.8 > 0.7'
    )
    assert residual_rule(math.nan, 0.7) == 'relative residual not finite'
    assert nis_rule(200.0, 100, 10.0) == '' and nis_rule(1100.0, 100, 10.0) == 'NIS/dof 11 > 10'
    assert nis_rule(math.nan, 100, 10.0) == 'NIS not finite'
    assert nis_rule(math.nan, 0, math.inf) == ''  # the 'ls' filter has no NIS
    assert sensors_rule(7, 8) == '7 usable sensors < min_sensors 8' and sensors_rule(8, 8) == ''
    assert update_rule(False, 'gated') == 'update rejected: gated' and update_rule(True) == ''


def test_rules_report_every_failure():
    rules = ValidityRules(HealthConfig(), LO, HI, TeamTracker.default_nis_per_dof)
    good = UpdateFacts(
        np.array([0.0, 0.0, 0.1]), GOOD_COV, 36, nis=100.0, dof=108, relative_residual=0.05
    )
    assert rules.failures(good) == ()
    bad = UpdateFacts(
        np.array([0.0, 0.0, -0.629]),
        np.diag([1.0, 1.0, 1.0, 1.0]),
        36,
        nis=5000.0,
        dof=108,
        relative_residual=0.95,
    )
    found = rules.failures(bad)
    assert [f.split(' ')[0] for f in found] == ['outside', 'position', 'relative', 'NIS/dof']
    assert rules.max_nis_per_dof == 10.0
    assert ValidityRules(HealthConfig(max_nis_per_dof=3.0), LO, HI, 1.0).max_nis_per_dof == 3.0
    assert ValidityRules(HealthConfig(max_nis_per_dof=0.0), LO, HI, 1.0).max_nis_per_dof == 1.0


def test_valid_and_reported_status():
    assert is_valid('TRACKING', (), False)
    assert not is_valid('TRACKING', ('x',), True) and not is_valid('TRACKING', (), True)
    assert not is_valid('LOST', (), False) and not is_valid('INITIALIZING', (), False)
    assert reported_status('TRACKING', True, False) == 'TRACKING'
    assert reported_status('TRACKING', True, True) == 'DEGRADED'  # stale input, still valid
    assert reported_status('TRACKING', False, False) == 'DEGRADED'
    assert reported_status('LOST', False, False) == 'LOST'


def test_time_went_back():
    assert not time_went_back(5.0, None, 0.1)
    assert not time_went_back(9.95, 10.0, 0.1)  # out of order: refused, no restart
    assert time_went_back(9.85, 10.0, 0.1)


@pytest.mark.parametrize(
    'field, value',
    [
        ('recovery_time', -1.0),
        ('max_position_std', 0.0),
        ('time_jump_tolerance', math.inf),
        ('max_nis_per_dof', -1.0),
    ],
)
def test_config_is_checked(field, value):
    with pytest.raises(ValueError, match=field):
        HealthConfig(**{field: value})
