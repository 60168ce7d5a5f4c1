import copy
import math

import numpy as np
import pytest

from loc_helpers import (ACTUATOR, EARTH, MOMENT, SENSORS, cylinder_actuator, dipole_capsule,
                         specific_force, yaw_error)
from matatee_core.loc_health import (HealthConfig, HealthMonitor, LocalizationPipeline, Status)
from matatee_core.loc_least_squares import CapsuleLeastSquares
from matatee_core.rotation import frame_from_axis

DT = 0.01
SIGMA = 3e-7
POSE = (np.array([0.04, -0.06, 0.11]), 0.35, -0.25, 1.2)     # p, roll, pitch, yaw


@pytest.fixture(scope='module')
def solver():
    return CapsuleLeastSquares(SENSORS, MOMENT)


class Rig:
    """Feeds a pipeline 100 Hz IMU + array samples of a static probe."""

    def __init__(self, pipeline, seed=0, noise=SIGMA, actuator=False):
        self.pl = pipeline
        self.t = 0.0
        self.rng = np.random.default_rng(seed)
        self.noise = noise
        self.offsets = self.rng.normal(0, 2e-6, SENSORS.shape)
        self.actuator = actuator

    def actuator_pose(self):
        # Moving over the probe on a line 250 mm above it, axis tilted.
        p_a = np.array([-0.1 + 0.2 * math.sin(0.5 * self.t), 0.02, 0.36])
        return p_a, frame_from_axis([0.2 * math.cos(0.5 * self.t), 0.1, -1.0])

    def step(self, pose=POSE, status=None, imu=True, capsule=True, invalid=()):
        p, r, pi, y = pose
        if imu:
            self.pl.on_imu(self.t, specific_force(r, pi, y), np.zeros(3), r, pi)
        B = EARTH + self.offsets + self.rng.normal(0, self.noise, SENSORS.shape)
        if capsule:
            B = B + dipole_capsule(p, r, pi, y)
        if self.actuator:
            p_a, R_a = self.actuator_pose()
            self.pl.on_actuator_pose(self.t, p_a, R_a)
            B = B + cylinder_actuator(p_a, R_a)
        st = np.zeros(36, int) if status is None else np.array(status)
        for i in invalid:
            st[i] = 2
            B[i] = np.nan
        est = self.pl.on_array(self.t, B, st)
        self.t += DT
        return est

    def background(self, n):
        out = [self.step(capsule=False) for _ in range(n)]
        return out


@pytest.mark.parametrize('name', ['team', 'paper', 'ls'])
def test_background_init_and_tracking_with_a_moving_actuator(name, solver):
    pl = LocalizationPipeline(SENSORS, MOMENT, filter=name, background_samples=20,
                              actuator=ACTUATOR, ls_solver=solver)
    rig = Rig(pl, seed=1)
    rig.actuator = True
    # Background is collected with the actuator present in this rig, so take
    # it without: the paper measures it before the magnets come in.
    rig.actuator = False
    bg = rig.background(20)
    assert all(e.status == 'INITIALIZING' and not e.valid for e in bg)
    assert 'background' in bg[0].reason
    rig.actuator = True
    est = [rig.step() for _ in range(60)]
    assert est[0].source == 'ls_init' and est[0].status == 'TRACKING'
    assert all(e.source == 'filter' for e in est[1:])
    p, r, pi, y = POSE
    for e in est[10:]:
        assert e.valid and not e.degraded
        assert np.linalg.norm(e.position - p) < 3e-4
        # The team filter de-weights sensors under the actuator (1 % model
        # error of a mT field), so its yaw is looser here; within its own 3 sigma.
        assert yaw_error(e.yaw, y) < min(math.radians(1.0), 3 * math.sqrt(e.covariance[3, 3]))
        np.testing.assert_allclose(e.magnet_axis, e.R[:, 2])
        assert e.covariance.shape == (4, 4) and e.sensors_used >= 30
    assert est[-1].residual_rms < 5 * SIGMA


def test_lost_when_most_sensors_fail_and_recovery(solver):
    cfg = HealthConfig(lost_timeout=0.2, min_sensors=8, reinit_interval=0.05)
    pl = LocalizationPipeline(SENSORS, MOMENT, background=EARTH[None, :].repeat(36, 0),
                              health=cfg, ls_solver=solver)
    rig = Rig(pl, seed=2)
    rig.offsets[:] = 0.0
    for _ in range(10):
        assert rig.step().valid
    t_fail = rig.t
    dead = list(range(30))
    lost_at = None
    for _ in range(40):
        e = rig.step(invalid=dead)
        if e.status == 'LOST':
            lost_at = e.t
            break
        assert e.status == 'TRACKING'
    assert lost_at is not None
    assert cfg.lost_timeout - 1e-9 <= lost_at - t_fail <= cfg.lost_timeout + 1.5 * DT
    assert not e.valid and 'usable sensors' in e.reason
    for _ in range(10):       # still failing: re-init refuses
        assert rig.step(invalid=dead).status == 'LOST'
    back = [rig.step() for _ in range(10)]
    first = next(i for i, e in enumerate(back) if e.status == 'TRACKING')
    assert first * DT <= cfg.reinit_interval + DT and back[first].source == 'ls_init'
    assert np.linalg.norm(back[-1].position - POSE[0]) < 1e-4


@pytest.mark.parametrize('name', ['team', 'paper', 'ls'])
def test_lost_when_probe_removed_and_reacquired_elsewhere(name, solver):
    cfg = HealthConfig(lost_timeout=0.15, reinit_interval=0.05)
    pl = LocalizationPipeline(SENSORS, MOMENT, filter=name, health=cfg, ls_solver=solver,
                              background=EARTH[None, :].repeat(36, 0))
    rig = Rig(pl, seed=3)
    rig.offsets[:] = 0.0
    for _ in range(10):
        assert rig.step().valid
    t_gone = rig.t
    states = [rig.step(capsule=False) for _ in range(60)]
    lost = [e for e in states if e.status == 'LOST']
    assert lost, [e.reason for e in states[-3:]]
    assert lost[0].t - t_gone <= cfg.lost_timeout + 1.5 * DT
    assert all(e.status == 'LOST' for e in states[states.index(lost[0]):])   # no false re-init
    new_pose = (np.array([-0.15, 0.12, 0.07]), -0.3, 0.4, -2.5)
    back = [rig.step(pose=new_pose) for _ in range(20)]
    assert back[-1].status == 'TRACKING'
    assert np.linalg.norm(back[-1].position - new_pose[0]) < 3e-4
    assert math.degrees(yaw_error(back[-1].yaw, new_pose[3])) < 0.2


def test_degraded_flags_for_stale_imu_and_actuator(solver):
    cfg = HealthConfig(imu_timeout=0.05, actuator_timeout=0.05)
    pl = LocalizationPipeline(SENSORS, MOMENT, health=cfg, ls_solver=solver, actuator=ACTUATOR,
                              background=EARTH[None, :].repeat(36, 0))
    rig = Rig(pl, seed=4, actuator=True)
    rig.offsets[:] = 0.0
    for _ in range(5):
        assert not rig.step().degraded
    es = [rig.step(imu=False) for _ in range(10)]
    assert es[-1].degraded and any('IMU stale' in r for r in es[-1].degraded_reasons)
    assert es[-1].valid          # still tracking, on the last roll/pitch
    rig.actuator = False         # no more poses, magnet parked (its field gone too)
    es = [rig.step() for _ in range(10)]
    assert any('actuator pose stale' in r for r in es[-1].degraded_reasons)


def test_waiting_for_imu_before_localizing(solver):
    pl = LocalizationPipeline(SENSORS, MOMENT, ls_solver=solver,
                              background=EARTH[None, :].repeat(36, 0))
    rig = Rig(pl, seed=5)
    rig.offsets[:] = 0.0
    e = rig.step(imu=False)
    assert e.status == 'INITIALIZING' and 'IMU' in e.reason and not e.valid
    assert rig.step().status == 'TRACKING'


def _snapshot(pl):
    return (pl.status, None if pl.filter.x is None else pl.filter.x.copy(),
            None if getattr(pl.filter, 'P', None) is None else pl.filter.P.copy(),
            pl._t_array, pl._imu, pl._actuator, pl.last_estimate, len(pl._imu_since))


def _same(a, b):
    for u, v in zip(a, b):
        if isinstance(u, np.ndarray):
            np.testing.assert_array_equal(u, v)
        else:
            assert u is v or u == v


def test_malformed_inputs_raise_and_leave_state_unchanged(solver):
    pl = LocalizationPipeline(SENSORS, MOMENT, ls_solver=solver, actuator=ACTUATOR,
                              background=EARTH[None, :].repeat(36, 0))
    rig = Rig(pl, seed=6)
    rig.offsets[:] = 0.0
    for _ in range(5):
        rig.step()
    before = copy.copy(_snapshot(pl))
    good = EARTH + dipole_capsule(*[POSE[0], POSE[1], POSE[2], POSE[3]])
    bad_calls = [
        lambda: pl.on_array(rig.t, good[:35]),                        # wrong sensor count
        lambda: pl.on_array(rig.t, good.reshape(-1)),                 # flat
        lambda: pl.on_array(rig.t, np.where(np.arange(36)[:, None] == 3, np.nan, good)),
        lambda: pl.on_array(rig.t, good, np.zeros(35, int)),          # status length
        lambda: pl.on_array(float('nan'), good),
        lambda: pl.on_array(0.0, good),                               # time going back
        lambda: pl.on_imu(rig.t, [0, 0], [0, 0, 0], 0, 0),
        lambda: pl.on_imu(rig.t, [0, 0, 9.8], [0, np.inf, 0], 0, 0),
        lambda: pl.on_imu(rig.t, [0, 0, 9.8], [0, 0, 0], float('nan'), 0),
        lambda: pl.on_imu(0.0, [0, 0, 9.8], [0, 0, 0], 0, 0),
        lambda: pl.on_actuator_pose(rig.t, [0, 0], np.eye(3)),
        lambda: pl.on_actuator_pose(rig.t, [0, 0, 0.4], 2 * np.eye(3)),
        lambda: pl.on_actuator_pose(rig.t, [0, 0, 0.4], np.diag([1.0, 1.0, -1.0])),
    ]
    for call in bad_calls:
        with pytest.raises(ValueError):
            call()
        _same(_snapshot(pl), before)
    assert rig.step().valid      # and it still works
    with pytest.raises(ValueError, match='filter'):
        LocalizationPipeline(SENSORS, MOMENT, filter='kalman', ls_solver=solver)
    with pytest.raises(ValueError, match='background'):
        LocalizationPipeline(SENSORS, MOMENT, background=np.zeros((35, 3)), ls_solver=solver)


def test_health_monitor_timing():
    m = HealthMonitor(HealthConfig(lost_timeout=0.3), 'team')
    assert m.status == Status.INITIALIZING
    assert m.on_update(0.0, 'bad') == Status.INITIALIZING   # not tracking yet: no-op
    m.on_reinit(0.0, True)
    assert m.on_update(0.1, 'bad') == Status.TRACKING
    assert m.on_update(0.2, '') == Status.TRACKING           # a good update resets the timer
    assert m.on_update(0.3, 'bad') == Status.TRACKING
    assert m.on_update(0.59, 'bad') == Status.TRACKING
    assert m.on_update(0.6, 'bad') == Status.LOST
    assert m.judge(True, 30.0, 3, 10) == ''
    assert 'NIS' in m.judge(True, 300.0, 3, 10)
    assert 'sensors' in m.judge(True, 1.0, 3, 2)
