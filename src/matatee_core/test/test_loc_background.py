import numpy as np
import pytest
from loc_helpers import SENSORS

from matatee_core.localization.background import (
    BackgroundAccumulator,
    BackgroundLimits,
    check_array_sample,
    implausible_background,
)
from matatee_core.magnetics.field_dipole import dipole_field


def _samples(n_frames=50, n=6, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.normal(0, 3e-5, (n, 3))
    return base, base + rng.normal(0, 3e-7, (n_frames, n, 3))


def test_mean_std_match_numpy_and_ready_after_n_samples():
    base, F = _samples()
    acc = BackgroundAccumulator(6, n_samples=50)
    for k, f in enumerate(F):
        assert acc.ready == (k >= 50)
        acc.add(f)
    assert acc.ready
    np.testing.assert_allclose(acc.mean, F.mean(axis=0), rtol=0, atol=1e-15)
    np.testing.assert_allclose(acc.std, F.std(axis=0, ddof=1), rtol=1e-9)
    assert (acc.count == 50).all()


def test_flagged_samples_are_ignored_per_sensor():
    base, F = _samples()
    acc = BackgroundAccumulator(6, n_samples=50)
    status = np.zeros(6, dtype=int)
    for k, f in enumerate(F):
        f = f.copy()
        st = status.copy()
        if k % 5 == 0:  # sensor 2 saturated now and then, with a garbage value
            f[2] = 5e-3
            st[2] = 1
        if k >= 0:  # sensor 4 dead the whole time, NaN
            f[4] = np.nan
            st[4] = 2
        acc.add(f, st)
    keep = np.arange(50) % 5 != 0
    np.testing.assert_allclose(acc.mean[2], F[keep, 2].mean(axis=0), atol=1e-15)
    assert acc.count[2] == keep.sum()
    assert not acc.valid[4] and np.isnan(acc.mean[4]).all()
    np.testing.assert_allclose(acc.mean[0], F[:, 0].mean(axis=0), atol=1e-15)


@pytest.mark.parametrize('suffix', ['.npz', '.yaml'])
def test_save_load_round_trip(tmp_path, suffix):
    _, F = _samples(n_frames=20)
    acc = BackgroundAccumulator(6, n_samples=20)
    for k, f in enumerate(F):
        st = np.zeros(6, int)
        st[1] = 2 if k < 20 else 0  # sensor 1 never valid -> NaN mean
        f = f.copy()
        f[1] = np.nan
        acc.add(f, st)
    path = tmp_path / f'bg{suffix}'
    acc.save(path)
    back = BackgroundAccumulator.load(path, n_sensors=6)
    np.testing.assert_allclose(back.mean, acc.mean, rtol=1e-12, equal_nan=True)
    np.testing.assert_allclose(back.std, acc.std, rtol=1e-9, equal_nan=True)
    assert back.ready and (back.count == acc.count).all()
    with pytest.raises(ValueError, match='6 sensors'):
        BackgroundAccumulator.load(path, n_sensors=36)


def test_bad_input_raises_and_leaves_state_unchanged():
    _, F = _samples(n_frames=3)
    acc = BackgroundAccumulator(6, n_samples=10)
    acc.add(F[0])
    before = (acc.mean.copy(), acc.count.copy(), acc.frames)
    bad = F[1].copy()
    bad[3, 0] = np.nan
    with pytest.raises(ValueError, match='sensor 3'):
        acc.add(bad)  # NaN in a sensor flagged OK
    with pytest.raises(ValueError, match='shape'):
        acc.add(F[1][:5])  # wrong sensor count
    with pytest.raises(ValueError, match='status'):
        acc.add(F[1], np.zeros(5, int))
    with pytest.raises(ValueError, match='status'):
        acc.add(F[1], np.zeros(6, bool))
    np.testing.assert_array_equal(acc.mean, before[0])
    assert (acc.count == before[1]).all() and acc.frames == before[2]
    with pytest.raises(ValueError):
        BackgroundAccumulator(0)
    with pytest.raises(ValueError):
        acc.save('bg.txt')


def test_check_array_sample_allows_nan_only_in_flagged_sensors():
    f = np.zeros((4, 3))
    f[1] = np.nan
    _, s = check_array_sample(f, [0, 2, 0, 0], 4)
    assert s.tolist() == [0, 2, 0, 0]
    with pytest.raises(ValueError):
        check_array_sample(f, None, 4)


EARTH = np.array([0.0, 2.2e-5, -4.3e-5])


def _background(extra=None, noise=3e-7, n=36, frames=100, seed=5):
    """A collected background: the Earth field + sensor offsets (+-6 uT, IIS2MDC typical) +
    noise, plus an `extra` field (N, 3) or a function of the frame index."""
    rng = np.random.default_rng(seed)
    offsets = rng.uniform(-6e-6, 6e-6, (n, 3))
    acc = BackgroundAccumulator(n, frames)
    for k in range(frames):
        f = EARTH + offsets + rng.normal(0, noise, (n, 3))
        if extra is not None:
            f = f + (extra(k) if callable(extra) else extra)
        acc.add(f)
    return acc, EARTH + offsets


def _capsule_at(p, moment=(0.0, 0.0, -3.8)):
    return dipole_field(SENSORS, np.asarray(p, float), np.asarray(moment, float))


def test_a_plain_background_is_plausible():
    acc, previous = _background()
    assert implausible_background(acc, BackgroundLimits(), EARTH, previous + 2e-6) == []
    assert implausible_background(acc, BackgroundLimits(), None, None) == []


def test_a_magnet_nearby_makes_the_background_implausible():
    """A capsule 0.2 m above the array adds ~100 uT under it: far from the Earth field and
    from the previous background; the message names the sensors and the numbers."""
    clean, previous = _background()
    acc, _ = _background(_capsule_at([0.06, 0.06, 0.2]))
    problems = implausible_background(acc, BackgroundLimits(), EARTH, previous)
    assert len(problems) == 2
    assert problems[0].startswith('far from the previous background (limit 10 uT): sensor ')
    assert problems[1].startswith('far from the Earth field (limit 25 uT): sensor ')
    assert ' uT' in problems[0] and 'more' in problems[0]


def test_a_field_changing_during_the_window_is_implausible():
    def drift(k):
        return _capsule_at([0.0, 0.0, 0.4 + 0.002 * k])  # a magnet moving away

    acc, previous = _background(drift)
    problems = implausible_background(acc, BackgroundLimits(), None, None)
    assert len(problems) == 1 and problems[0].startswith(
        'too variable over the window (std) (limit 1.5 uT)'
    )


def test_background_limits_are_checked():
    with pytest.raises(ValueError, match='max_std'):
        BackgroundLimits(max_std=0.0)
