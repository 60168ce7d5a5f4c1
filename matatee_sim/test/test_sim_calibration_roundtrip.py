"""The calibration loop end to end, as a lab runs it: a simulated rig whose actuator magnet and
robot base differ from what the software believes (sim_node truth_calibration_file), the
calibration_sweep scenario recorded by bringup through the real graph, `matatee calibrate` on
the bag, and the fitted file against the truth the sim was given."""

import math
import shutil
import subprocess

import numpy as np
import pytest

from matatee_common import testing
from matatee_core.calibration import file as calib_file
from matatee_core.config import default_config_dir, load_rig
from matatee_core.rotation import rotation_angle, rpy_to_matrix

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

RIG = load_rig(default_config_dir() / 'rig.yaml')
BR = 1.35 * 1.015  # T: +1.5 %
TILT = [math.radians(0.6), math.radians(-0.8)]  # rad
OFFSET = [0.0015, -0.0010, 0.1018]  # m, flange frame
BASE_XYZ = (np.asarray(RIG.arm_base_xyz) + [0.002, -0.002, 0.0015]).tolist()
BASE_RPY = (np.asarray(RIG.arm_base_rpy) + np.radians([0.3, -0.2, 0.4])).tolist()

TRUTH = f"""schema_version: 1
date: "2026-12-13T12:00:00+00:00"
source_bag: ""
actuator:
  remanence: {{value: {BR!r}}}
  axis_tilt: {{value: {TILT!r}}}
  magnet_offset: {{value: {OFFSET!r}}}
base:
  xyz: {{value: {BASE_XYZ!r}}}
  rpy: {{value: {BASE_RPY!r}}}
sensors: nominal
capsule: nominal
"""


def _run(cmd, timeout, env):
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    assert proc.returncode == 0, (
        f'{cmd}: exit {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}'
    )
    return proc.stdout


def _record_sweep(truth_path, bag, domain, env):
    """bringup's calibration_sweep on the sim with the true rig of truth_path, into bag."""
    _run(
        [
            str(testing.executable('matatee_sim', 'bringup')),
            'calibration_sweep',
            '--rate',
            '4',
            '--domain-id',
            str(domain),
            '--out',
            str(bag),
            '--no-evaluate',
            '--truth-calibration',
            str(truth_path),
            '--timeout',
            '300',
        ],
        330,
        env,
    )


def _calibrate(bag, fitted_path, env):
    """`matatee calibrate` on the bag into fitted_path; its report."""
    # no --calibration: the sim latched the believed calibration on /rig/calibration, so the bag
    # says how its actuator poses were reported
    return _run(
        [
            shutil.which('matatee', path=env.get('PATH')),
            'calibrate',
            str(bag),
            '--out',
            str(fitted_path),
            # this sim's arm is exact (only its base and flange are miscalibrated) and its
            # sensors sit on the geometry: no arm pose errors, no placement (the defaults model
            # a real arm's 1 mm and a real board's 0.15 mm, which would leave the base and
            # flange known to ~0.1 mm instead of the micrometres checked below)
            '--arm-position-std',
            '0',
            '--arm-rotation-std',
            '0',
            '--sensor-position-std',
            '0',
        ],
        300,
        env,
    )


def _assert_remanence_within_the_gauge(fit, truth, report):
    # Br is fixed only up to the array's mean gain (the fit's gauge: mean diagonal gain = 1), and
    # the sim's sensors carry their own gains (rig_seed): the mean of 108 gains of std 0.5 % is off
    # 1 by ~0.05 %, so Br can only come within a few of that, however small its 1-sigma.
    assert 'gauge' in report and 'array_scale' in report, report
    gauge_tol = 4.0 * 0.005 / math.sqrt(3 * RIG.array.count)
    assert abs(fit.actuator_remanence / truth.actuator_remanence - 1.0) < gauge_tol, report
    assert abs(fit.actuator_remanence - truth.actuator_remanence) < 0.1 * abs(
        RIG.actuator.remanence - BR
    )


def _assert_geometry_recovered(fit, truth, report):
    # the geometry: each parameter within a few micrometres / thousandths of a degree of the
    # truth (measured: 0.1-0.7 um, 7e-5 deg) and within 5 % of the miscalibration it undoes.
    checks = [
        (
            'actuator.axis_tilt',
            fit.actuator_axis_tilt,
            truth.actuator_axis_tilt,
            [0.0, 0.0],
            math.radians(0.001),
        ),
        (
            'actuator.magnet_offset',
            fit.actuator_magnet_offset,
            truth.actuator_magnet_offset,
            [0.0, 0.0, RIG.flange_to_magnet],
            5e-6,
        ),
        ('base.xyz', fit.base_xyz, truth.base_xyz, RIG.arm_base_xyz, 5e-6),
    ]
    for key, got, want, nominal, tol in checks:
        got, want, nominal = (np.asarray(x, float) for x in (got, want, nominal))
        assert np.all(fit.determined.get(key, True)), (
            f'{key}: not determined by the sweep\n{report}'
        )
        assert np.max(np.abs(got - want)) < tol, f'{key}: fit {got}, truth {want}\n{report}'
        assert np.linalg.norm(got - want) < 0.05 * np.linalg.norm(nominal - want), (
            f'{key}\n{report}'
        )
    # base orientation: the rotation between fitted and true base frames
    err = rotation_angle(rpy_to_matrix(*fit.base_rpy), rpy_to_matrix(*truth.base_rpy))
    off = rotation_angle(rpy_to_matrix(*RIG.arm_base_rpy), rpy_to_matrix(*truth.base_rpy))
    assert err < math.radians(0.0005) and err < 0.05 * off, (
        f'base.rpy: {math.degrees(err):.4f} deg off (nominal {math.degrees(off):.3f})\n{report}'
    )


@pytest.mark.timeout(400)
def test_sweep_of_a_miscalibrated_sim_recovers_its_true_actuator_and_base(tmp_path):
    truth_path = tmp_path / 'truth.yaml'
    truth_path.write_text(TRUTH)
    bag = tmp_path / 'sweep'
    domain = testing.fresh_domain_id()
    env = testing.ros_env(domain)
    _record_sweep(truth_path, bag, domain, env)
    fitted_path = tmp_path / 'fitted.yaml'
    report = _calibrate(bag, fitted_path, env)
    assert 'bag /rig/calibration' in report and 'has no /rig/calibration' not in report, report
    fit = calib_file.load_calibration(fitted_path, RIG)
    truth = calib_file.load_calibration(truth_path, RIG)
    assert fit.source_bag and str(bag) in fit.source_bag
    _assert_remanence_within_the_gauge(fit, truth, report)
    _assert_geometry_recovered(fit, truth, report)
    # the residual field after the fit is within the 1.5x the noise of a dwell mean
    # (measured 0.92x; 1.9x before the dwell's pose was taken from its averaged window)
    res = fit.fit['sweep']['residual_rms_uT']
    assert res['after'] < 1.5 * res['noise'] and res['before'] > 100 * res['after'], report
