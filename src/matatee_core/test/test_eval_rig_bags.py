"""Bags recorded on the real rig (no sim_node: no /rig/magnets, no /sim/ground_truth, maybe
no /array/geometry or /array/background) re-localize with the rig file's magnets and
geometry, say where each came from, and report what needs no truth (issue 16, item 6); every
form of a recorded /rig/calibration is read or refused naming its section."""

from pathlib import Path

import numpy as np
import pytest

from matatee_core.bags import read as bag_read
from matatee_core.bags import synthetic as bag_synthetic
from matatee_core.bags import types as bag_types
from matatee_core.bags.recorded_rig import recorded_rig
from matatee_core.calibration import file as calib_file
from matatee_core.cli import main as cli
from matatee_core.config import ConfigError, default_config_dir, load_rig
from matatee_core.evaluation import run as eval_run
from matatee_core.localization.background import BackgroundAccumulator

SIM_ONLY = ('/rig/magnets', '/sim/ground_truth')  # what only sim_node publishes


@pytest.fixture(scope='module')
def rig():
    return load_rig(default_config_dir() / 'rig.yaml')


@pytest.fixture(scope='module')
def run(rig):
    # the rig file's magnets and array: the relocalization must not depend on where they came from
    a = rig.actuator
    return bag_synthetic.synthetic_run(
        1.5,
        seed=5,
        moment=rig.capsule.moment,
        actuator=(a.dimensions[0], a.dimensions[1], a.remanence),
    )


def _bag(run, path, skip=(), calibration_text=None):
    store = bag_types.typestore()
    msgs = bag_synthetic.messages(run, store)
    if calibration_text is not None:
        msgs.append(
            (
                '/rig/calibration',
                'std_msgs/msg/String',
                msgs[0][2],
                store.types['std_msgs/msg/String'](data=calibration_text),
            )
        )
        msgs.sort(key=lambda m: m[2])
    return bag_synthetic.write_bag(path, msgs, store, skip_topics=skip)


@pytest.fixture(scope='module')
def sim_bag(run, tmp_path_factory):
    return _bag(run, tmp_path_factory.mktemp('sim') / 'run')


@pytest.fixture(scope='module')
def reference(sim_bag):
    return eval_run.evaluate(sim_bag, 'team')


def test_the_rig_file_stands_in_for_what_the_bag_lacks(run, rig, tmp_path):
    assert rig.array.count == len(run.sensors)
    np.testing.assert_allclose(rig.array.positions, run.sensors, atol=1e-12)
    bag = bag_read.read_bag(_bag(run, tmp_path / 'b', skip=SIM_ONLY + ('/array/geometry',)))
    rec = recorded_rig(bag, rig)
    assert 'rig.yaml' in rec.geometry_source and 'no /array/geometry' in rec.geometry_source
    assert 'rig.yaml' in rec.magnets_source and 'no /rig/magnets' in rec.magnets_source
    assert rec.capsule_moment == rig.capsule.moment
    assert rec.actuator.remanence == rig.actuator.remanence
    assert rec.actuator.radius == 0.5 * rig.actuator.dimensions[0]
    assert rec.noise_std == rig.array.noise_std and rec.full_scale == rig.array.full_scale
    with pytest.raises(bag_read.BagError, match='no /array/geometry in the bag and no rig'):
        recorded_rig(bag, None)


@pytest.mark.parametrize('skip', [SIM_ONLY, SIM_ONLY + ('/array/geometry',)])
def test_a_real_rig_bag_relocalizes_as_the_sim_bag_did(run, reference, tmp_path, skip):
    ev = eval_run.evaluate(_bag(run, tmp_path / 'rig', skip=skip), 'team')
    # the same numbers, from the rig file instead of the latched topics
    np.testing.assert_array_equal(ev.estimates.valid, reference.estimates.valid)
    np.testing.assert_allclose(ev.estimates.position, reference.estimates.position, atol=1e-9)
    assert 'rig.yaml' in ev.metrics['sources']['magnets']
    assert reference.metrics['sources']['magnets'] == 'bag /rig/magnets'
    geometry = ev.metrics['sources']['geometry']
    assert ('rig.yaml' in geometry) == ('/array/geometry' in skip)
    # no truth: the error against it is said to be unavailable, the rest is reported
    assert 'truth' not in ev.metrics
    assert any('error against the truth is not available' in n for n in ev.notes)
    co = ev.metrics['consistency']
    assert sum(co['status_counts'].values()) == len(run.t) and co['status_counts']['TRACKING'] > 0
    assert co['nis_samples'] > 100 and 0.0 < co['nis_per_dof_mean'] < 10.0
    assert 0.0 <= co['nis_above_chi2_99_fraction'] <= 1.0
    # and the estimates are right (checked here against the run's own truth)
    err = np.linalg.norm(ev.estimates.position - run.p_c, axis=1)[ev.estimates.valid]
    assert ev.estimates.valid.sum() > 100 and np.median(err) < 1e-3


def test_the_cli_says_where_the_magnets_came_from_and_that_truth_is_missing(run, tmp_path, capsys):
    bag = _bag(run, tmp_path / 'rig', skip=SIM_ONLY)
    code = cli.main(
        ['evaluate', str(bag), '--relocalize', 'ls', '--out', str(tmp_path / 'r'), '--no-plots']
    )
    out = capsys.readouterr()
    assert code == 0, out.err
    assert 'matatee evaluate: magnets: ' in out.err and 'no /rig/magnets in the bag' in out.err
    assert 'matatee evaluate: geometry: bag /array/geometry' in out.err
    assert 'matatee evaluate: calibration: none' in out.err
    assert 'error against the truth: not available (no /sim/ground_truth in the bag)' in out.out
    report = (tmp_path / 'r' / 'report.md').read_text()
    assert 'Magnets: ' in report and 'Status: ' in report


def test_a_bag_without_background_needs_the_background_file_the_node_used(run, tmp_path):
    bag = _bag(run, tmp_path / 'rig', skip=SIM_ONLY + ('/array/background',))
    with pytest.raises(bag_read.BagError, match='no /array/background in the bag.*background_file'):
        eval_run.evaluate(bag, 'ls')
    acc = BackgroundAccumulator(len(run.sensors), 20)
    rng = np.random.default_rng(3)
    for _ in range(20):
        acc.add(run.background + rng.normal(0.0, 1e-9, run.background.shape))
    acc.save(tmp_path / 'bg.npz')
    params = tmp_path / 'loc.yaml'
    params.write_text(f'background_source: file\nbackground_file: {tmp_path / "bg.npz"}\n')
    ev = eval_run.evaluate(bag, 'ls', params_file=params)
    assert ev.metrics['sources']['background'] == f'file {tmp_path / "bg.npz"}'
    err = np.linalg.norm(ev.estimates.position - run.p_c, axis=1)[ev.estimates.valid]
    assert ev.estimates.valid.sum() > 100 and np.median(err) < 1e-3


def test_a_4x4_rig_bag_with_its_own_calibration_relocalizes_without_a_rig_edit(rig, tmp_path):
    """16 sensors in the bag's /array/geometry and calibration, 36 in config/rig.yaml: the
    bag's geometry and calibration are used, the magnets come from the rig file."""
    c = (np.arange(4) - 1.5) * 0.10
    sensors = np.array([[x, y, 0.0] for y in c for x in c])
    a = rig.actuator
    run = bag_synthetic.synthetic_run(
        1.5,
        seed=9,
        moment=rig.capsule.moment,
        actuator=(a.dimensions[0], a.dimensions[1], a.remanence),
        sensors=sensors,
    )
    cal = calib_file.nominal_calibration(rig, sensor_ids=[f's{i}' for i in range(16)])
    assert cal.sensor_gain.shape == (16, 3, 3) and not cal.nominal
    bag = _bag(
        run, tmp_path / 'b', skip=SIM_ONLY, calibration_text=calib_file.calibration_text(cal)
    )
    ev = eval_run.evaluate(bag, 'team')
    assert ev.metrics['sources']['geometry'] == 'bag /array/geometry'
    assert ev.metrics['sources']['calibration'] == 'bag /rig/calibration'
    err = np.linalg.norm(ev.estimates.position - run.p_c, axis=1)[ev.estimates.valid]
    assert ev.estimates.valid.sum() > 100 and np.median(err) < 1e-3


# ------------------------------------------------------------------ calibration forms


def _forms(rig):
    """Every form of calibration text a bag can carry: name -> text."""
    full = calib_file.nominal_calibration(rig)  # resolved: every section written out
    some = calib_file.calibration_text(
        calib_file.with_capsule(calib_file.nominal_calibration(), rig.capsule.moment, (0.0, 0.0))
    )
    return {
        'all nominal': calib_file.calibration_text(calib_file.nominal_calibration()),
        'some nominal': some,
        'full': calib_file.calibration_text(full),
    }


@pytest.mark.parametrize('form', ['all nominal', 'some nominal', 'full'])
def test_every_calibration_form_the_tool_writes_relocalizes(run, rig, reference, tmp_path, form):
    text = _forms(rig)[form]
    ev = eval_run.evaluate(_bag(run, tmp_path / 'b', calibration_text=text), 'team')
    assert ev.metrics['sources']['calibration'] == 'bag /rig/calibration'
    # every form is the identity calibration with the rig's magnets: the same estimates
    np.testing.assert_allclose(ev.estimates.position, reference.estimates.position, atol=1e-7)


def test_a_nominal_calibration_without_a_rig_is_refused_naming_the_sections(rig):
    """The crash of issue 16 (TypeError: float(None) in localization_terms) is a clear
    ConfigError now."""
    raw = calib_file.parse_calibration_text(_forms(rig)['some nominal'], 'bag')
    assert raw.nominal == {'actuator', 'base', 'sensors'}
    with pytest.raises(ConfigError, match=r'actuator, base, sensors "nominal" and no rig'):
        calib_file.localization_terms(raw, None, 36, 'bag')
    moment, br, sensors, cal = calib_file.localization_terms(raw, rig, 36, 'bag')
    assert (moment, br, sensors) == (rig.capsule.moment, rig.actuator.remanence, None)
    assert cal.resolved


BAD_FORMS = [
    ('unknown section', 'magnets: nominal\n', 'magnets: unknown key'),
    ('section not nominal', None, 'actuator: expected "nominal" or a mapping'),
    ('wrong type', None, 'capsule.moment.value: expected a number'),
    ('sensors not a list', None, 'sensors.entries: expected a non-empty list'),
    ('not a mapping', None, 'the file: expected a mapping'),
]


def _bad_text(rig, name, extra):
    import yaml

    text = _forms(rig)['full']
    if name == 'unknown section':
        return text + extra
    if name == 'not a mapping':
        return '- nominal\n'
    d = yaml.safe_load(text)
    if name == 'section not nominal':
        d['actuator'] = 'default'
    elif name == 'wrong type':
        d['capsule']['moment']['value'] = 'strong'
    else:
        d['sensors'] = {'entries': 'identity'}
    return yaml.safe_dump(d)


@pytest.mark.parametrize('name, extra, message', BAD_FORMS)
def test_a_bad_recorded_calibration_is_refused_naming_its_section(
    run, rig, tmp_path, capsys, name, extra, message
):
    text = _bad_text(rig, name, extra)
    with pytest.raises(ConfigError, match=message):
        calib_file.parse_calibration_text(text, 'x')
    bag = _bag(run, tmp_path / 'b', skip=SIM_ONLY, calibration_text=text)
    with pytest.raises(ConfigError, match=message):
        eval_run.evaluate(bag, 'ls')
    assert cli.main(['evaluate', str(bag), '--relocalize', 'ls', '--no-plots']) == 2
    err = capsys.readouterr().err
    assert '/rig/calibration in the bag' in err and message in err and 'Traceback' not in err
    assert not (Path(bag) / 'eval-ls').exists()  # nothing written


def test_a_calibration_with_sensor_positions_moves_the_geometry(run, rig, reference, tmp_path):
    """The sweep's placement fit (calibration/placement_file.py): a bag whose /array/geometry
    is off the sensors by per-sensor offsets, with a calibration carrying those offsets as
    sensor_positions, relocalizes exactly as the bag with the right geometry (and says so in
    the geometry's source); without the section its estimates differ."""
    import dataclasses

    off = np.random.default_rng(7).normal(0.0, 2e-4, run.sensors.shape)
    wrong = dataclasses.replace(run, sensors=run.sensors - off)
    full = calib_file.nominal_calibration(rig)
    placed = calib_file.calibration_text(dataclasses.replace(full, sensor_position_offset=off))
    assert 'sensor_positions:' in placed
    ev = eval_run.evaluate(_bag(wrong, tmp_path / 'a', calibration_text=placed), 'team')
    assert ev.metrics['sources']['geometry'].endswith("calibration's sensor_positions offsets")
    np.testing.assert_allclose(ev.estimates.position, reference.estimates.position, atol=1e-7)
    plain = calib_file.calibration_text(full)
    ev0 = eval_run.evaluate(_bag(wrong, tmp_path / 'b', calibration_text=plain), 'team')
    assert 'sensor_positions' not in ev0.metrics['sources']['geometry']
    assert np.nanmax(np.abs(ev0.estimates.position - reference.estimates.position)) > 1e-4
