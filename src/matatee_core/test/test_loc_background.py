import numpy as np
import pytest

from matatee_core.loc_background import BackgroundAccumulator, check_array_sample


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
        if k % 5 == 0:           # sensor 2 saturated now and then, with a garbage value
            f[2] = 5e-3
            st[2] = 1
        if k >= 0:               # sensor 4 dead the whole time, NaN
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
        st[1] = 2 if k < 20 else 0     # sensor 1 never valid -> NaN mean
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
        acc.add(bad)                         # NaN in a sensor flagged OK
    with pytest.raises(ValueError, match='shape'):
        acc.add(F[1][:5])                    # wrong sensor count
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
