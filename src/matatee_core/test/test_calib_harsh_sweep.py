"""The sweep fit on the sim's harsh profile (issue 16, item 5): a short sweep (20 poses of the
recommended grid) run by SimWorld on a harsh rig (rig seed 2, of the tuning set 0-9), fed
through sweep_from_series like a bag. With the reported poses taken as exact and the geometry
exact (the fit before issue 16) its own chi-square rejects it; with the arm's accuracy modelled
(the default) chi2/dof falls by more than 10x, with the sensor placement too (opt-in) by more
than 50x and the residual to a
few times the noise (what is left: the bed frame's iron and the temperature drift, not
modelled), and Br lands within 3 of its (chi2-scaled) sigmas of the truth in the gauge's
units."""

import dataclasses

import numpy as np
import pytest
from calib_helpers import WorldRecorder

from matatee_core.calibration import fit as cf
from matatee_core.calibration import sweep as calib_sweep
from matatee_core.calibration.model import nominal_params
from matatee_core.calibration.placement import SENSOR_POSITION_STD
from matatee_core.sim.scenarios import build_world, load_scenario, scenario_dir

SEED = 2


@pytest.fixture(scope='module')
def harsh():
    scn = load_scenario(scenario_dir() / 'calibration_sweep.yaml')
    act = dataclasses.replace(scn.actuator, drive='parked', position=(0.0, 0.0, 0.35))
    w = build_world(
        dataclasses.replace(scn, actuator=act),
        seed=SEED,
        rig_seed=SEED,
        error_profile='harsh',
        physics_rate=250.0,
    )
    q = calib_sweep.sweep_joints(xs=(-0.2, 0.2), ys=(-0.2, 0.2), zs=(0.30,))
    rec = WorldRecorder(w)
    for qk in q:
        w.arm.set_target_joints(qk)
        while not w.arm.at_target():
            rec.step(0.04)
        for _ in range(190):  # 1.5 s still
            rec.step(0.008)
    r = rec.arrays()
    (T_WB, T_FA), _ = w._chain  # the believed calibration the poses were reported with
    cfg = w.config
    data = cf.sweep_from_series(
        r['t'], r['field'], r['status'], r['tp'], r['pa'], r['Ra'], w.array.positions,
        T_WB, T_FA, 0.5 * cfg.actuator_diameter, cfg.actuator_length,
        noise_std=cfg.array.noise_std,
    )  # fmt: skip
    start = nominal_params(data.n_sensors, cfg.actuator_remanence, T_WB, T_FA[2, 3])
    # Br in the gauge's units: the true Br times the array's true mean gain
    G = np.einsum('ni,nij->nij', w.array.gain, w.array._MT)
    br_gauge = w._j_a * float(np.mean(np.trace(G, axis1=1, axis2=2)) / 3.0)
    return data, start, br_gauge


def test_the_error_model_makes_the_harsh_sweep_fit_hold_up(harsh):
    data, start, br_gauge = harsh
    assert data.n_poses == 20
    exact = cf.fit_sweep(
        data, start, arm_position_std=0.0, arm_rotation_std=0.0, sensor_position_std=0.0
    )
    arm = cf.fit_sweep(data, start)  # the defaults: the arm's accuracy
    full = cf.fit_sweep(data, start, sensor_position_std=SENSOR_POSITION_STD)
    ok = np.isfinite(full.residual_after)

    def rms(x):
        return float(np.sqrt(np.mean(x[ok] ** 2)))

    assert exact.chi2 / exact.dof > 500  # rejected by its own test
    assert arm.chi2 / arm.dof < exact.chi2 / exact.dof / 10
    assert full.chi2 / full.dof < arm.chi2 / arm.dof / 2
    assert full.chi2 / full.dof < exact.chi2 / exact.dof / 50
    assert rms(full.residual_after) < 0.25 * rms(exact.residual_after)
    assert rms(full.residual_after) < 10 * rms(full.noise)
    e = full.estimates['actuator.remanence']
    assert e.status == 'gauge' and abs(e.value - br_gauge) < 3 * e.std
    # the report says what it could not determine, in words
    text = cf.format_sweep_report(full)
    assert 'what this sweep cannot determine:' in text
    assert 'array-rigid placement' in text and 'rotation about its own axis' in text
    assert 'arm pose error per dwell' in text
