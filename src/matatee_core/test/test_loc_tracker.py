"""The tracker registry (loc_tracker): a new tracker is one module and one register line, and it
runs in LocalizationPipeline and in `matatee evaluate --relocalize` (eval_run) without another
edit; every list of filter names reads the registry."""

import argparse
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from constant_position_tracker import ConstantPositionTracker

from matatee_core.bags import synthetic as bag_synthetic
from matatee_core.bags import types as bag_types
from matatee_core.cli import evaluate as cli_evaluate
from matatee_core.evaluation import run as eval_run
from matatee_core.localization import tracker as loc_tracker
from matatee_core.localization.pipeline import LocalizationPipeline
from matatee_core.localization.separation import actuator_field

NEW = 'constant_position'


@pytest.fixture
def registered():
    loc_tracker.register(
        NEW, ConstantPositionTracker, 'test: constant position, LS fix as the measurement'
    )
    yield NEW
    loc_tracker.unregister(NEW)


@pytest.fixture(scope='module')
def run():
    return bag_synthetic.synthetic_run(1.5, seed=5)


def _feed(pl, run):
    out = []
    for k, t in enumerate(run.t):
        pl.on_imu(t - 0.001, run.accel[k], run.gyro[k], run.rpy[k, 0], run.rpy[k, 1])
        pl.on_actuator_pose(t - 0.001, run.p_a[k], run.R_a[k])
        out.append(pl.on_array(t, run.field[k], run.status[k]))
    return out


def _relocalize_options():
    ap = argparse.ArgumentParser()
    cli_evaluate.configure(ap)
    return next(a for a in ap._actions if a.dest == 'relocalize').choices


def test_builtin_trackers_keep_their_validity_defaults():
    # docs/validity.md: the NIS limit is each filter's own (team 10, paper 1, ls none)
    defaults = {n: loc_tracker.entry(n).load().default_nis_per_dof for n in ('team', 'paper', 'ls')}
    assert defaults == {'team': 10.0, 'paper': 1.0, 'ls': math.inf}
    for name in loc_tracker.names():
        assert loc_tracker.entry(name).description


def test_names_cost_no_filter_import():
    code = (
        'import sys; from matatee_core.localization import tracker; '
        'from matatee_core.cli import evaluate; tracker.names(); '
        'print(any(m in sys.modules for m in ("scipy", "matatee_core.localization.filter_team")))'
    )
    out = subprocess.run(
        [sys.executable, '-c', code],
        capture_output=True,
        text=True,
        check=True,
        cwd=str(Path(__file__).parents[1]),
    )
    assert out.stdout.strip() == 'False'


def test_cli_evaluate_offers_the_registry(registered):
    assert tuple(_relocalize_options()) == loc_tracker.names() and registered in loc_tracker.names()
    loc_tracker.unregister(registered)
    assert (
        tuple(_relocalize_options()) == loc_tracker.names()
        and registered not in _relocalize_options()
    )


def test_registration_errors(registered):
    with pytest.raises(ValueError, match='already registered'):
        loc_tracker.register(registered, ConstantPositionTracker, 'again')
    with pytest.raises(ValueError, match='identifier'):
        loc_tracker.register('two words', ConstantPositionTracker, 'bad name')
    with pytest.raises(ValueError, match='factory'):
        loc_tracker.register('no_factory', 42, 'not callable')
    with pytest.raises(ValueError, match=registered):  # the message lists the names
        loc_tracker.check_name('kalman')


def test_builtin_adapters_satisfy_the_interface(run):
    pl = LocalizationPipeline(run.sensors, run.moment, background=run.background, actuator=None)
    ctx = loc_tracker.TrackerContext(run.sensors, run.moment, pl.ls, 3e-7, None, 8)
    b_a = actuator_field(run.sensors, run.p_a[0], run.R_a[0][:, 2], run.actuator)
    z = run.field[0] - run.background - b_a
    roll, pitch = run.rpy[0, :2]
    fix = pl.ls.solve(z, roll, pitch)
    assert fix.success
    mask = np.ones(len(run.sensors), bool)
    for name in loc_tracker.names():
        tr = loc_tracker.make(name, ctx)
        assert not tr.initialized
        assert tr.initialize(fix, roll, pitch).shape == (4, 4)
        assert isinstance(tr, loc_tracker.Tracker), name  # every member, once it has a state
        tr.predict(0.01, run.accel[1], run.gyro[1])
        u = tr.update(run.field[1] - run.background - b_a, roll, pitch, mask, b_a)
        assert u.accepted and u.mask.all(), (name, u.reason)
        assert np.linalg.norm(tr.state[:3] - run.p_c[1]) < 2e-3 and tr.covariance.shape == (4, 4)


def test_new_tracker_runs_in_the_pipeline(registered, run):
    pl = LocalizationPipeline(
        run.sensors,
        run.moment,
        filter=registered,
        background=run.background,
        actuator=run.actuator,
        sensor_noise=run.noise_std,
    )
    assert isinstance(pl.tracker, ConstantPositionTracker)
    ests = _feed(pl, run)
    assert pl.tracker.updates == len(run.t) - 1  # the first frame is the LS fix
    assert ests[0].source == 'ls_init' and all(e.source == 'filter' for e in ests[1:])
    assert all(e.filter == registered for e in ests)
    valid = np.array([e.valid for e in ests])
    assert valid.mean() > 0.95
    err = np.linalg.norm(np.array([e.position for e in ests]) - run.p_c, axis=1)
    assert err[valid].max() < 2e-3
    assert np.isfinite([e.nis for e in ests[1:]]).all() and {e.nis_dof for e in ests[1:]} == {4}


def test_new_tracker_relocalizes_a_bag(registered, run, tmp_path):
    store = bag_types.typestore()
    bag = bag_synthetic.write_bag(tmp_path / 'run', bag_synthetic.messages(run, store), store)
    f = tmp_path / 'params.yaml'
    f.write_text(f'filter: {registered}\nfilter_options:\n  position_noise: 1.0e-4\n')
    opts, ignored = eval_run.load_params(f)
    assert opts['filter'] == registered and ignored == []
    est = eval_run.relocalize(eval_run.bag_read.read_bag(bag), registered, opts)
    assert est.filter == registered and len(est.t) == len(run.t)
    assert est.valid.mean() > 0.95
    err = np.linalg.norm(est.position - run.p_c, axis=1)
    assert err[est.valid].max() < 2e-3
