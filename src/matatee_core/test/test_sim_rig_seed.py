"""The simulated rig keeps its sensor errors across runs (rig_seed); the noise follows seed."""

import numpy as np

from matatee_core.sim.world import SimConfig, SimWorld


def _world(seed, rig_seed):
    return SimWorld(
        SimConfig(seed=seed, rig_seed=rig_seed, contact='absent', actuator_present=False)
    )


def test_same_rig_seed_same_sensor_errors_other_noise():
    a, b = _world(1, 7), _world(2, 7)
    np.testing.assert_array_equal(a.array.gain, b.array.gain)
    np.testing.assert_array_equal(a.array.offset, b.array.offset)
    np.testing.assert_array_equal(a.array.misalignment, b.array.misalignment)
    zero = np.zeros((36, 3))
    assert not np.array_equal(a.array.measure(zero)[0], b.array.measure(zero)[0])


def test_without_rig_seed_errors_follow_seed():
    assert not np.array_equal(_world(1, None).array.gain, _world(2, None).array.gain)
    assert not np.array_equal(_world(1, 7).array.gain, _world(1, 8).array.gain)
