"""Actuator pose at an array stamp: interpolation, bounded extrapolation, stale pass-through."""

import numpy as np
import pytest

from matatee_core.localization.actuator_track import ActuatorTrack
from matatee_core.rotation import rot_z, rotation_angle


def test_interpolates_position_and_rotation():
    tr = ActuatorTrack(timeout=0.2)
    tr.add(0.0, [0, 0, 0.3], rot_z(0.0))
    tr.add(0.008, [0.002, 0, 0.3], rot_z(0.08))
    t, p, R = tr.at(0.004)
    assert t == 0.004
    np.testing.assert_allclose(p, [0.001, 0, 0.3], atol=1e-15)
    assert rotation_angle(R, rot_z(0.04)) < 1e-12


def test_extrapolation_capped_and_stale_passed_with_its_stamp():
    tr = ActuatorTrack(timeout=0.2)
    tr.add(0.0, [0, 0, 0.3], np.eye(3))
    tr.add(0.008, [0.008, 0, 0.3], np.eye(3))  # 1 m/s
    _, p, _ = tr.at(0.012)
    assert p[0] == pytest.approx(0.012)
    _, p, _ = tr.at(0.1)  # capped
    assert p[0] == pytest.approx(0.016)  # one pose interval (8 ms) past the newest
    t, p, _ = tr.at(0.5)  # stale: the newest pose, its own stamp
    assert t == 0.008 and p[0] == pytest.approx(0.008)


def test_rejects_bad_poses():
    tr = ActuatorTrack(timeout=0.2)
    tr.add(1.0, [0, 0, 0.3], np.eye(3))
    with pytest.raises(ValueError, match='not after'):
        tr.add(1.0, [0, 0, 0.3], np.eye(3))
    with pytest.raises(ValueError, match='not finite'):
        tr.add(2.0, [np.nan, 0, 0.3], np.eye(3))
    assert tr.at(1.5)[0] == 1.0


def test_awaits_a_newer_pose_only_while_the_stream_is_alive():
    track = ActuatorTrack(timeout=0.2)
    assert not track.awaits(1.0)  # no pose yet: nothing to wait for
    track.add(1.0, np.zeros(3), np.eye(3))
    assert not track.awaits(1.0)  # the pose of its instant is there
    assert not track.awaits(0.99)  # older sample: interpolated/held
    assert track.awaits(1.004)  # newer than every pose
    assert not track.awaits(1.25)  # stream 250 ms old: stale, no wait


def test_clear_forgets_every_pose_so_an_earlier_stamp_is_accepted():
    track = ActuatorTrack(0.2)
    for k in range(3):
        track.add(10.0 + 0.01 * k, np.array([0.0, 0.0, 0.3]), np.eye(3))
    assert track.newest_stamp == pytest.approx(10.02)
    with pytest.raises(ValueError):
        track.add(1.0, np.zeros(3), np.eye(3))
    track.clear()
    assert track.newest_stamp is None and track.at(1.0) is None
    track.add(1.0, np.zeros(3), np.eye(3))
    assert track.at(1.0)[0] == 1.0
