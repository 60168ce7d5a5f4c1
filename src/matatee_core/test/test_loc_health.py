import copy
import math

import numpy as np
import pytest
from loc_helpers import (
    ACTUATOR,
    EARTH,
    MOMENT,
    SENSORS,
    cylinder_actuator,
    dipole_capsule,
    specific_force,
    yaw_error,
)

from matatee_core.localization.health import HealthConfig, HealthMonitor, Status
from matatee_core.localization.least_squares import CapsuleLeastSquares
from matatee_core.localization.pipeline import LocalizationPipeline
from matatee_core.rotation import frame_from_axis

DT = 0.01
SIGMA = 3e-7
POSE = (np.array([0.04, -0.06, 0.11]), 0.35, -0.25, 1.2)  # p, roll, pitch, yaw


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


EARTH_BG = EARTH[None, :].repeat(36, 0)


def _offset_free_rig(solver, seed, noise=SIGMA, rig_actuator=False, **options):
    """A Rig without sensor offsets on a pipeline given the background (the Earth field alone);
    rig_actuator: the rig moves the actuator; options: LocalizationPipeline's."""
    pl = LocalizationPipeline(SENSORS, MOMENT, ls_solver=solver, background=EARTH_BG, **options)
    rig = Rig(pl, seed=seed, noise=noise, actuator=rig_actuator)
    rig.offsets[:] = 0.0
    return rig


@pytest.mark.parametrize('name', ['team', 'paper', 'ls'])
def test_background_init_and_tracking_with_a_moving_actuator(name, solver):
    pl = LocalizationPipeline(
        SENSORS, MOMENT, filter=name, background_samples=20, actuator=ACTUATOR, ls_solver=solver
    )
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
    rig = _offset_free_rig(solver, seed=2, health=cfg)
    for _ in range(10):
        e = rig.step()
        assert e.valid
        # The protection level bounds the error of a tracked estimate (docs/validity.md).
        assert np.linalg.norm(e.position - POSE[0]) < e.protection_level < 0.01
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
    for _ in range(10):  # still failing: re-init refuses; the held estimate has no bound
        held = rig.step(invalid=dead)
        assert held.status == 'LOST' and held.source == 'none'
        assert held.protection_level == math.inf
    back = [rig.step() for _ in range(10)]
    first = next(i for i, e in enumerate(back) if e.status == 'TRACKING')
    assert first * DT <= cfg.reinit_interval + DT and back[first].source == 'ls_init'
    assert np.linalg.norm(back[-1].position - POSE[0]) < 1e-4


@pytest.mark.parametrize('name', ['team', 'paper', 'ls'])
def test_lost_when_probe_removed_and_reacquired_elsewhere(name, solver):
    cfg = HealthConfig(lost_timeout=0.15, reinit_interval=0.05)
    rig = _offset_free_rig(solver, seed=3, filter=name, health=cfg)
    for _ in range(10):
        assert rig.step().valid
    t_gone = rig.t
    states = [rig.step(capsule=False) for _ in range(60)]
    lost = [e for e in states if e.status == 'LOST']
    assert lost, [e.reason for e in states[-3:]]
    assert lost[0].t - t_gone <= cfg.lost_timeout + 1.5 * DT
    assert all(e.status == 'LOST' for e in states[states.index(lost[0]) :])  # no false re-init
    new_pose = (np.array([-0.15, 0.12, 0.07]), -0.3, 0.4, -2.5)
    back = [rig.step(pose=new_pose) for _ in range(20)]
    assert back[-1].status == 'TRACKING'
    assert np.linalg.norm(back[-1].position - new_pose[0]) < 3e-4
    assert math.degrees(yaw_error(back[-1].yaw, new_pose[3])) < 0.2


def test_degraded_flags_for_stale_imu_and_actuator(solver):
    cfg = HealthConfig(imu_timeout=0.05, actuator_timeout=0.05)
    rig = _offset_free_rig(solver, seed=4, rig_actuator=True, health=cfg, actuator=ACTUATOR)
    for _ in range(5):
        assert not rig.step().degraded
    es = [rig.step(imu=False) for _ in range(10)]
    assert es[-1].degraded and any('IMU stale' in r for r in es[-1].degraded_reasons)
    assert es[-1].valid  # still tracking, on the last roll/pitch
    rig.actuator = False  # no more poses, magnet parked (its field gone too)
    es = [rig.step() for _ in range(10)]
    assert any('actuator pose stale' in r for r in es[-1].degraded_reasons)


def test_waiting_for_imu_before_localizing(solver):
    rig = _offset_free_rig(solver, seed=5)
    e = rig.step(imu=False)
    assert e.status == 'INITIALIZING' and 'IMU' in e.reason and not e.valid
    assert rig.step().status == 'TRACKING'


def _snapshot(pl):
    tr = pl.tracker
    return (
        pl.status,
        tr.state.copy() if tr.initialized else None,
        tr.covariance.copy() if tr.initialized else None,
        pl._t_array,
        pl._imu,
        pl._actuator,
        pl.last_estimate,
        len(pl._imu_since),
    )


def _same(a, b):
    for u, v in zip(a, b):
        if isinstance(u, np.ndarray):
            np.testing.assert_array_equal(u, v)
        else:
            assert u is v or u == v


def test_malformed_inputs_raise_and_leave_state_unchanged(solver):
    rig = _offset_free_rig(solver, seed=6, actuator=ACTUATOR)
    pl = rig.pl
    for _ in range(5):
        rig.step()
    before = copy.copy(_snapshot(pl))
    good = EARTH + dipole_capsule(*[POSE[0], POSE[1], POSE[2], POSE[3]])
    bad_calls = [
        lambda: pl.on_array(rig.t, good[:35]),  # wrong sensor count
        lambda: pl.on_array(rig.t, good.reshape(-1)),  # flat
        lambda: pl.on_array(rig.t, np.where(np.arange(36)[:, None] == 3, np.nan, good)),
        lambda: pl.on_array(rig.t, good, np.zeros(35, int)),  # status length
        lambda: pl.on_array(float('nan'), good),
        lambda: pl.on_array(0.0, good),  # time going back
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
    assert rig.step().valid  # and it still works
    with pytest.raises(ValueError, match='filter'):
        LocalizationPipeline(SENSORS, MOMENT, filter='kalman', ls_solver=solver)
    with pytest.raises(ValueError, match='background'):
        LocalizationPipeline(SENSORS, MOMENT, background=np.zeros((35, 3)), ls_solver=solver)


def test_health_monitor_timing():
    m = HealthMonitor(HealthConfig(lost_timeout=0.3, recovery_time=0.1))
    assert m.status == Status.INITIALIZING
    assert m.on_update(0.0, ('bad',)) == Status.INITIALIZING  # not tracking yet: no-op
    m.on_reinit(0.0, True)
    assert m.on_update(0.1, ('bad',)) == Status.TRACKING and m.recovering
    assert m.on_update(0.2, ()) == Status.TRACKING and m.recovering  # one pass: still recovering
    assert m.on_update(0.31, ()) == Status.TRACKING and not m.recovering  # 0.11 s of passes: clean
    assert m.on_update(0.4, ('bad',)) == Status.TRACKING
    assert m.on_update(0.69, ('bad',)) == Status.TRACKING
    assert m.on_update(0.71, ('bad',)) == Status.LOST
    assert 'bad' in m.reason and 'LOST' in m.reason


def test_estimate_outside_the_workspace_is_degraded_from_the_global_fix_on(solver):
    """The LS search covers the workspace plus a margin; a fix in the margin starts tracking
    but is never valid (no silent margin), says why at once and goes LOST on time."""
    cfg = HealthConfig(lost_timeout=0.2)
    rig = _offset_free_rig(solver, seed=7, health=cfg)
    below = (np.array([0.02, -0.03, 0.035]), 0.35, -0.25, 1.2)  # z 15 mm under the 50 mm floor
    es = [rig.step(pose=below) for _ in range(30)]
    first = es[0]
    assert first.source == 'ls_init' and first.status == 'TRACKING'
    assert not first.valid and first.reported_status == 'DEGRADED'
    assert 'outside the probe workspace (z = 35 mm)' in first.reason
    assert np.linalg.norm(first.position - below[0]) < 1e-3  # the fix itself is right
    assert not any(e.valid for e in es)
    lost = next(e for e in es if e.status == 'LOST')
    assert lost.t - first.t <= cfg.lost_timeout + 1e-9


def test_an_estimate_crossing_the_workspace_edge_reaches_lost(solver):
    """In and out of the workspace (3 samples each): the passing updates between failures do
    not restart the LOST clock, and none of them is valid (recovering)."""
    cfg = HealthConfig()  # lost_timeout 0.3 s, recovery_time 0.1 s
    rig = _offset_free_rig(solver, seed=8, filter='ls', health=cfg)
    inside = (np.array([0.235, 0.05, 0.1]), 0.35, -0.25, 1.2)
    outside = (np.array([0.265, 0.05, 0.1]), 0.35, -0.25, 1.2)
    for _ in range(5):
        assert rig.step(pose=inside).valid
    t_out = rig.t
    es = [rig.step(pose=outside if (k // 3) % 2 == 0 else inside) for k in range(40)]
    assert not any(e.valid for e in es)
    assert any('recovering from "outside the probe workspace' in e.reason for e in es)
    lost = next(e for e in es if e.status == 'LOST')
    assert lost.t - t_out <= cfg.lost_timeout + 1e-9
    back = [rig.step(pose=inside) for _ in range(30)]  # inside for good: valid again
    assert back[-1].valid and back[-1].reported_status == 'TRACKING'


def test_inconsistent_global_fix_is_not_valid(solver):
    """The NIS test applies from the first sample: a field ten times noisier than the filter's
    model fails it at the LS fix already."""
    rig = _offset_free_rig(solver, seed=9, noise=10 * SIGMA)
    first = rig.step()
    assert first.source == 'ls_init' and not first.valid
    assert first.reported_status == 'DEGRADED' and 'NIS/dof' in first.reason


def test_valid_only_after_recovery_time_of_passing_updates(solver):
    cfg = HealthConfig(lost_timeout=1.0, recovery_time=0.1)
    rig = _offset_free_rig(solver, seed=10, health=cfg)
    for _ in range(5):
        assert rig.step().valid
    bad = rig.step(invalid=range(30))  # 6 sensors: a failure
    assert not bad.valid and 'usable sensors' in bad.reason
    after = [rig.step() for _ in range(15)]
    first = next(i for i, e in enumerate(after) if e.valid)
    assert after[first].t - after[0].t >= cfg.recovery_time - 1e-9
    assert first <= round(cfg.recovery_time / DT) + 1
    assert all('recovering' in e.reason for e in after[:first])


@pytest.mark.parametrize('stream', ['array', 'imu'])
def test_time_going_back_restarts_the_pipeline(stream, solver):
    """A jump back beyond time_jump_tolerance: no sample is refused as 'before the previous';
    the filter and all time state restart and tracking resumes on the new timeline."""
    rig = _offset_free_rig(solver, seed=11, rig_actuator=True, actuator=ACTUATOR)
    pl = rig.pl  # time_jump_tolerance 0.1 s
    rig.t = 100.0
    for _ in range(10):
        assert rig.step().valid
    rig.t = 5.0
    if stream == 'imu':
        pl.on_imu(rig.t, specific_force(*POSE[1:]), np.zeros(3), POSE[1], POSE[2])
        assert pl.status == 'INITIALIZING' and pl._actuator is None and pl._t_array is None
    es = [rig.step() for _ in range(10)]
    assert pl.time_resets == 1 and 'before the previous one' in pl.last_time_reset
    assert es[0].source == 'ls_init' and es[-1].valid
    assert np.linalg.norm(es[-1].position - POSE[0]) < 3e-4
    with pytest.raises(ValueError, match='before the previous'):  # a small step back is refused
        pl.on_array(rig.t - 0.05, EARTH_BG)
    assert pl.time_resets == 1


@pytest.mark.parametrize('name', ['team', 'ls'])
def test_systematic_field_error_widens_the_covariance_and_the_level(name, solver):
    # The same run with and without HealthConfig.systematic_field_error: the estimates are the
    # same, the covariance grows by the systematic part (integrity.systematic_covariance) and
    # so does the protection level.
    out = {}
    for k in (0.0, 0.02):
        health = HealthConfig(systematic_field_error=k)
        rig = _offset_free_rig(solver, seed=4, filter=name, health=health)
        out[k] = [rig.step() for _ in range(30)][-1]
    a, b = out[0.0], out[0.02]
    assert a.valid and b.valid
    np.testing.assert_allclose(a.position, b.position, rtol=0, atol=1e-12)
    extra = b.covariance[:3, :3] - a.covariance[:3, :3]
    assert np.linalg.eigvalsh(extra).min() > 0
    assert 1e-5 < math.sqrt(np.trace(extra)) < 2e-3  # m: 2 % of the field is ~0.1-1 mm here
    assert b.protection_level > a.protection_level
