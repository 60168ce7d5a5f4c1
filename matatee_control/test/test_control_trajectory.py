"""trajectory_node as a separate process over DDS: the test plays localization and reads
/probe/target.

line: nothing before the probe is TRACKING, the start target during the start delay, then the
line at the configured speed (consecutive targets against p1 - p0 = v (t1 - t0) d over their own
stamps), progress 0 -> 1, the end held, exit status 0 with exit_on_end. centreline: through the
file's first and last points, m_d normal to the tangent in the vertical plane, on the -z side.
rotation: from the probe's estimated pose, m_d turning about the probe x axis at the rate, by
the angle. A path that leaves the probe workspace stops the node at start (status 2)."""

import math
import time

import numpy as np
import pytest
from control_support import CONFIG, TARGETS, control_node, node_and_harness, probe_state_msg

from matatee_common import conversions, qos, testing, topics
from matatee_core import rotation
from matatee_core.control.trajectory import load_centreline_csv
from matatee_msgs.msg import ProbeState

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

NODE = 'trajectory_node'
DOWN = np.array([0.0, 0.0, -1.0])


ESTIMATE = (ProbeState.STATUS_TRACKING, ProbeState.STATUS_DEGRADED)


def state(status, p=(0.0, 0.0, 0.1), R=None, valid=None):
    """A state as localization publishes it: with an estimate (valid) when TRACKING or DEGRADED
    unless `valid` says otherwise; an INITIALIZING one as it starts: no pose, no axes."""
    if status == ProbeState.STATUS_INITIALIZING:
        msg = ProbeState(status=status, status_message='waiting for the background')
        msg.header.stamp = conversions.sec_to_stamp(time.time())
        msg.header.frame_id = topics.WORLD_FRAME
        msg.pose.orientation.w = 1.0
        return msg
    msg = probe_state_msg(p, np.eye(3) if R is None else R, status=status)
    msg.valid = status in ESTIMATE if valid is None else valid
    return msg


def run_path(tmp_path, params, status_plan, timeout=20.0, R=None):
    """Start the node, publish probe states (status_plan: [(seconds, status[, valid]), ...], the
    last one until the node exits), collect targets; returns (targets, exit code, log)."""
    publishers = {'state': (ProbeState, topics.PROBE_STATE, qos.STATE)}
    params = dict(exit_on_end=True, **params)
    with node_and_harness(NODE, tmp_path, params, publishers, TARGETS) as (h, node):
        deadline = time.time() + timeout
        phases = []
        for seconds, status, *valid in status_plan:
            n = len(h.msgs['target'])
            end = time.time() + seconds
            while node.alive() and time.time() < min(end, deadline):
                h.publish('state', state(status, R=R, valid=(valid or [None])[0]))
                t_next = time.time() + 0.01
                h.spin_until(lambda: time.time() >= t_next, 0.05, period=0.002)
            phases.append(h.msgs['target'][n:])
        code = node.proc.wait(max(deadline - time.time(), 1.0))
        # the last targets in flight: taken once the node's writer has left the graph
        h.spin_until(lambda: h.node.count_publishers(topics.PROBE_TARGET) == 0, 5.0)
        targets = [
            (conversions.target_to_numpy(m), m.progress, m.source) for _, m in h.msgs['target']
        ]
        return targets, phases, code, node.output()


def test_line_at_the_configured_speed_then_exit_0(tmp_path):
    start, end, speed = np.array([-0.02, 0.01, 0.10]), np.array([0.01, 0.05, 0.10]), 0.05
    d = (end - start) / np.linalg.norm(end - start)
    targets, phases, code, log = run_path(
        tmp_path,
        dict(
            path='line',
            line_start=start.tolist(),
            line_end=end.tolist(),
            speed=speed,
            start_delay=0.3,
            hold_at_end=0.3,
            wait_for_tracking=True,
        ),
        [(0.4, ProbeState.STATUS_INITIALIZING), (30.0, ProbeState.STATUS_TRACKING)],
    )
    assert code == 0, log
    assert phases[0] == [], 'targets before the probe was TRACKING'
    progress = [pr for _, pr, _ in targets]
    assert progress[0] == 0.0 and progress[-1] == 1.0
    assert all(b >= a for a, b in zip(progress, progress[1:]))
    (_, p_first, _, _), _, _ = targets[0]
    np.testing.assert_allclose(p_first, start, atol=1e-12)
    n_start = sum(1 for _, pr, _ in targets if pr == 0.0)
    assert n_start >= 10  # 0.3 s of start delay at 50 Hz, give or take
    moving = [(t, p, m, x) for (t, p, m, x), pr, _ in targets if 0.0 < pr < 1.0]
    assert len(moving) >= 20  # 1 s of line at 50 Hz, give or take
    for (t0, p0, m0, x0), (t1, p1, m1, x1) in zip(moving, moving[1:]):
        np.testing.assert_allclose(p1 - p0, speed * (t1 - t0) * d, atol=1e-9)
        np.testing.assert_allclose(m1, DOWN, atol=1e-12)
        np.testing.assert_allclose(x1, d, atol=1e-12)  # heading along the line
    finals = [(t, p) for (t, p, _, _), pr, _ in targets if pr == 1.0]
    np.testing.assert_allclose(finals[-1][1], end, atol=1e-12)
    assert 0.3 - 0.05 <= finals[-1][0] - finals[0][0] <= 0.3 + 0.05
    assert all(src == 'trajectory:line' for *_, src in targets)
    for pct in range(10, 101, 10):
        assert f'progress {pct} %' in log
    assert 'done' in log


def test_states_without_an_estimate_are_ignored_without_an_error(tmp_path):
    """A normal start: localization's INITIALIZING states (no pose, zero axes), then a TRACKING
    state whose valid flag is false and a LOST one: none starts the path, none is an ERROR;
    the first valid TRACKING state does."""
    targets, phases, code, log = run_path(
        tmp_path,
        dict(path='line', start_delay=0.1, hold_at_end=0.1, speed=0.2, wait_for_tracking=True),
        [
            (0.5, ProbeState.STATUS_INITIALIZING),
            (0.5, ProbeState.STATUS_TRACKING, False),
            (0.5, ProbeState.STATUS_LOST),
            (30.0, ProbeState.STATUS_TRACKING),
        ],
    )
    assert code == 0, log
    assert phases[:3] == [[], [], []], 'a target from a state without an estimate'
    assert targets and targets[-1][1] == 1.0
    assert '[ERROR]' not in log and 'unit vector' not in log, log


def test_centreline_axis_normal_to_tangent_in_vertical_plane(tmp_path):
    points = load_centreline_csv(CONFIG / 'esophagus_centreline.csv')
    targets, _, code, log = run_path(
        tmp_path,
        dict(path='centreline', speed=0.2, start_delay=0.1, hold_at_end=0.1),
        [(30.0, ProbeState.STATUS_TRACKING)],
    )
    assert code == 0, log
    P = np.array([tg[0][1] for tg in targets])
    M = np.array([tg[0][2] for tg in targets])
    np.testing.assert_allclose(P[0], points[0], atol=1e-9)
    np.testing.assert_allclose(P[-1], points[-1], atol=1e-9)
    assert len(P) >= 20
    checked = 0
    for k in range(1, len(P) - 1):
        h1, h2 = np.linalg.norm(P[k] - P[k - 1]), np.linalg.norm(P[k + 1] - P[k])
        if min(h1, h2) < 1e-4:
            continue  # at the ends, where the target stands
        if h1 * h2 > 2 * 0.004**2:
            # steps wider than nominal (0.2 m/s at 50 Hz: 4 mm; a descheduled node): the
            # estimate's error grows as h1 h2 (0.011 at 4 mm), past the bound below at 6 mm
            continue
        checked += 1
        # tangent at P[k]: the non-uniform three-point derivative in (chord) arc length, second
        # order even though the stamps jitter
        tangent = (
            -h2 / (h1 * (h1 + h2)) * P[k - 1]
            + (h2 - h1) / (h1 * h2) * P[k]
            + h1 / (h2 * (h1 + h2)) * P[k + 1]
        )
        tangent /= np.linalg.norm(tangent)
        # normal to it (the tangent climbs ~12 deg here, so m_d = -z alone would fail)
        assert (
            abs(M[k] @ tangent) < 0.025
        )  # (measured 0.011 at worst: the spline's third derivative)
        side = np.cross([0.0, 0.0, 1.0], tangent)  # normal of the vertical plane holding it
        assert abs(M[k] @ side) < 1e-2 * np.linalg.norm(side) + 1e-9
        assert M[k][2] < 0.0
    assert checked >= 10


def test_rotation_from_the_probe_pose(tmp_path):
    R0 = rotation.rpy_to_matrix(0.1, 0.2, -0.4)
    angle, rate = math.radians(20.0), math.radians(40.0)
    targets, _, code, log = run_path(
        tmp_path,
        dict(
            path='rotation',
            rotation_axis='x',
            rotation_angle=angle,
            rotation_rate=rate,
            start_delay=0.0,
            hold_at_end=0.1,
        ),
        [(30.0, ProbeState.STATUS_TRACKING)],
        R=R0,
    )
    assert code == 0, log
    x0, m0 = R0[:, 0], R0[:, 2]
    ts = np.array([tg[0][0] for tg in targets])
    prog = np.array([tg[1] for tg in targets])
    for (t, p, m, x), pr, _ in targets:
        np.testing.assert_allclose(p, [0.0, 0.0, 0.1], atol=1e-12)
        th = rotation.axis_angle_between(m0, m)
        assert abs(float(m @ x0)) < 1e-9  # m stays normal to the turn axis (probe x)
        np.testing.assert_allclose(x, x0, atol=1e-9)
        assert abs(th - pr * angle) < 1e-9
        # positive about +x: m0 rotates towards x0 x m0
        if th > 1e-6:
            assert float(np.cross(m0, m) @ x0) > 0.0
    moving = np.flatnonzero((prog > 0) & (prog < 1))
    assert len(moving) >= 10
    for a, b in zip(moving, moving[1:]):  # turning at the rate, over the stamps
        assert abs((prog[b] - prog[a]) * angle - rate * (ts[b] - ts[a])) < 1e-9
    assert prog[-1] == 1.0


def test_path_outside_the_workspace_stops_the_node_at_start(tmp_path):
    node = control_node(NODE, testing.fresh_domain_id(), dict(line_end=[0.4, 0.0, 0.1]), tmp_path)
    try:
        code = node.proc.wait(20)
    finally:
        node.stop()
    assert code == 2
    assert 'leaves the probe workspace' in node.output()
