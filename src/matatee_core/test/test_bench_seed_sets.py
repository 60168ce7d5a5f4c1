"""Seed discipline in the accuracy benchmarks (issue 16 item 2): one definition of the tuning and
report seed sets (bench/_common.py), the --seeds options every accuracy bench takes, and the
pooling of a set's runs."""

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[3] / 'bench'
sys.path.insert(0, str(BENCH))

import _common  # noqa: E402 - bench/ put on the path above

# The benches whose figures are accuracy claims: each takes the seed sets.
ACCURACY_BENCHES = (
    'bench_localization_accuracy.py',
    'bench_calibration.py',
    'bench_closed_loop_offline.py',
    'bench_closed_loop.py',
    'bench_error_profile.py',
)


def _parser(**kw):
    ap = argparse.ArgumentParser()
    _common.add_seed_options(ap, **kw)
    return ap


def test_the_sets_are_disjoint_and_as_the_issue_defines_them():
    assert _common.TUNING_SEEDS == tuple(range(10))
    assert _common.REPORT_SEEDS == tuple(range(100, 105))
    assert not set(_common.TUNING_SEEDS) & set(_common.REPORT_SEEDS)


def test_bench_error_profile_exports_the_common_sets():
    import bench_error_profile

    assert bench_error_profile.TUNING_SEEDS is _common.TUNING_SEEDS
    assert bench_error_profile.REPORT_SEEDS is _common.REPORT_SEEDS


@pytest.mark.parametrize('bench', ACCURACY_BENCHES)
def test_every_accuracy_bench_takes_the_seed_sets_and_defines_none(bench):
    text = (BENCH / bench).read_text()
    assert '_common.add_seed_options(ap' in text and '_common.seed_sets(' in text
    # no second definition of a set (a bench may only name them through _common)
    assert 'range(100, 105)' not in text and 'range(0, 10)' not in text


def test_default_runs_both_sets_tuning_first():
    sets = _common.seed_sets(_parser().parse_args([]))
    assert list(sets) == ['tuning', 'report']
    assert sets == {'tuning': _common.TUNING_SEEDS, 'report': _common.REPORT_SEEDS}


def test_one_set_and_subsets():
    ap = _parser()
    assert _common.seed_sets(ap.parse_args(['--seeds', 'report'])) == {
        'report': _common.REPORT_SEEDS
    }
    args = ap.parse_args(['--seeds', 'both', '--tuning-seeds', '0,3-5,3', '--report-seeds', '101'])
    assert _common.seed_sets(args) == {'tuning': (0, 3, 4, 5), 'report': (101,)}
    # a subset of a set that does not run is not run
    args = ap.parse_args(['--seeds', 'tuning', '--report-seeds', '101'])
    assert _common.seed_sets(args) == {'tuning': _common.TUNING_SEEDS}


def test_a_bench_default_subset():
    args = _parser(default='report', tuning=(0, 1, 2)).parse_args([])
    assert _common.seed_sets(args) == {'report': _common.REPORT_SEEDS}
    args = _parser(tuning=(0, 1, 2)).parse_args([])
    assert _common.seed_sets(args)['tuning'] == (0, 1, 2)


@pytest.mark.parametrize(
    'argv, message',
    [
        (['--tuning-seeds', '8-12'], '[10, 11, 12] not in the tuning set 0-9'),
        (['--report-seeds', '5'], '[5] not in the report set 100-104'),
        (['--tuning-seeds', 'a'], 'seeds are integers or ranges'),
        (['--seeds', 'all'], "invalid choice: 'all'"),
    ],
)
def test_a_seed_outside_its_set_is_refused_before_anything_runs(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        _parser().parse_args(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_bad_bench_defaults_raise():
    with pytest.raises(ValueError, match='one of tuning, report, both'):
        _parser(default='all')
    with pytest.raises(ValueError, match='not within'):
        _parser(tuning=(0, 100))
    with pytest.raises(ValueError, match='not within'):
        _parser(report=())


def test_seed_record_names_what_ran():
    rec = _common.seed_record({'report': (100, 101)})
    assert rec['seed_set'] == 'report' and rec['seeds'] == {'report': [100, 101]}
    assert rec['tuning_seeds'] == list(range(10)) and rec['report_seeds'] == list(range(100, 105))
    both = {'tuning': (0,), 'report': (100,)}
    assert _common.seed_record(both)['seed_set'] == 'both'
    assert _common.headline_set(both) == 'report'
    assert _common.headline_set({'tuning': (0,)}) == 'tuning'


def test_pooled_mean_std_is_that_of_the_samples_pooled():
    rng = np.random.default_rng(4)
    runs = [rng.normal(m, s, n) for m, s, n in ((1.0, 0.5, 40), (2.0, 0.1, 40), (0.5, 1.0, 40))]
    pairs = [(x.mean(), x.std()) for x in runs]
    mean, std = _common.pooled_mean_std(pairs)
    pooled = np.concatenate(runs)
    assert mean == pytest.approx(pooled.mean(), rel=1e-12)
    assert std == pytest.approx(pooled.std(), rel=1e-12)
    # unequal counts: weighted by them
    runs[1] = runs[1][:7]
    pairs = [(x.mean(), x.std()) for x in runs]
    mean, std = _common.pooled_mean_std(pairs, [len(x) for x in runs])
    pooled = np.concatenate(runs)
    assert (mean, std) == pytest.approx((pooled.mean(), pooled.std()), rel=1e-12)
    assert all(math.isnan(v) for v in _common.pooled_mean_std([]))


def test_localization_accuracy_pools_the_frames_of_every_seed():
    import bench_localization_accuracy as acc

    rng = np.random.default_rng(7)

    def errors(n, lost):
        return (
            rng.random(n),
            rng.random(n),
            rng.random(n),
            rng.normal(size=(n, 3)),
            rng.normal(size=(n, 3)),
            lost,
        )

    never_tracked = (*(np.array([]) for _ in range(5)), 4)  # _errors of a seed that lost it
    runs = [errors(5, 1), never_tracked, errors(3, 0)]
    pos, ori, axis, dpos, drpy, lost = acc._pool(runs)
    assert lost == 5
    assert np.array_equal(pos, np.concatenate([runs[0][0], runs[2][0]]))
    assert dpos.shape == (8, 3) and np.array_equal(dpos[5:], runs[2][3])
    summary = acc._filter_summary(
        [
            dict(errors=e, valid=(e[0] * 1e-3, np.full(len(e[0]), 1.0)), fps=10.0, by_height=None)
            for e in runs
        ]
    )
    assert summary['pos_mm'] == pytest.approx((pos.mean(), pos.std()))
    assert summary['frames_scored'] == 8 and summary['frames_not_tracking'] == 5
    assert summary['pos_rms_mm'] == pytest.approx(math.sqrt(np.mean(pos**2)))
    assert summary['protection']['exceed'] == 0.0  # every error < 1 mm, every level 1 m
