"""The loopback UR peer against the real ur_rtde client (RTDEReceiveInterface,
RTDEControlInterface) and its arm model.

ur_rtde's constructors hold the GIL while they wait for the controller, so the client runs in
a subprocess and the peer (Python threads) in the test process. Ports are ur_rtde's fixed
ones on 127.0.0.1: one peer at a time, started and stopped per test.
"""

import contextlib
import json
import math
import subprocess
import sys
import textwrap

import drivers_ur5_support as support
import numpy as np
import pytest

from matatee_core.arm.ur5_kinematics import UR5Limits, ur5_fk
from matatee_drivers import ur_peer
from matatee_drivers.ur5_tcp import matrix_to_ur_pose, ur_pose_to_matrix

Q0 = support.Q0


ports, peer = support.ports, support.peer  # the fixtures


def client_code(body):
    """A client program: r = RTDEReceiveInterface, c = RTDEControlInterface, then `body`, which
    fills the dict `out`, printed as JSON at the end."""
    return (
        textwrap.dedent('''
        import json, time
        import rtde_control, rtde_receive
        out = {}
        r = rtde_receive.RTDEReceiveInterface('127.0.0.1')
        c = rtde_control.RTDEControlInterface('127.0.0.1')
    ''')
        + textwrap.dedent(body)
        + '\nprint("RESULT " + json.dumps(out), flush=True)\n'
    )


def run_client(body, timeout=30):
    proc = subprocess.run(
        [sys.executable, '-c', client_code(body)], capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0 and _result_lines(proc.stdout), (
        f'client failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}'
    )
    return client_result(proc.stdout)


@contextlib.contextmanager
def client_in_background(body):
    """The client program running beside the test (which reads its stdout as it goes); killed
    if it is still running at the end."""
    proc = subprocess.Popen(
        [sys.executable, '-c', client_code(body)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def _result_lines(stdout):
    return [ln for ln in stdout.splitlines() if ln.startswith('RESULT ')]


def client_result(stdout):
    """The `out` dict the client printed last."""
    return json.loads(_result_lines(stdout)[-1][len('RESULT ') :])


def _same_pose(a, b, atol):
    np.testing.assert_allclose(ur_pose_to_matrix(a), ur_pose_to_matrix(b), atol=atol)


def test_receive_interface_reads_fk_of_the_peer_joints(peer):
    out = run_client('''
        out['tcp'] = r.getActualTCPPose(); out['q'] = r.getActualQ()
        out['mode'] = r.getRobotMode(); out['pstop'] = r.isProtectiveStopped()
        out['safety'] = r.getSafetyMode(); t0 = r.getTimestamp()
        deadline = time.monotonic() + 10
        while r.getTimestamp() - t0 < 0.1 and time.monotonic() < deadline:
            time.sleep(0.01)
        out['dt'] = r.getTimestamp() - t0
    ''')
    np.testing.assert_allclose(out['q'], Q0, atol=1e-12)
    _same_pose(out['tcp'], matrix_to_ur_pose(ur5_fk(Q0)), 1e-12)  # no TCP offset yet: the flange
    assert out['mode'] == ur_peer.ROBOT_MODE_RUNNING and out['safety'] == ur_peer.SAFETY_MODE_NORMAL
    assert out['pstop'] is False
    # The controller clock advances with the stream (how fast against the wall clock is the
    # peer's real-time behaviour, not asserted here: a loaded machine delays the packets).
    assert out['dt'] >= 0.1
    assert peer.scripts, 'the control interface uploads its script'


def test_servol_moves_the_peer_and_is_logged_with_its_arguments(peer):
    out = run_client('''
        flange = r.getActualTCPPose()
        assert c.setTcp([0, 0, 0.1, 0, 0, 0])
        deadline = time.monotonic() + 10
        # the new TCP streamed
        while r.getActualTCPPose() == flange and time.monotonic() < deadline:
            time.sleep(0.01)
        start = r.getActualTCPPose(); out['start'] = start
        tgt = list(start); tgt[0] += 0.01; tgt[2] -= 0.01
        out['target'] = tgt
        oks = []
        for i in range(150):
            t = c.initPeriod()
            oks.append(c.servoL(tgt, 0.3, 0.6, 0.008, 0.1, 300))
            c.waitPeriod(t)
        out['oks'] = all(oks)
        out['stop'] = c.servoStop(4.0)
        deadline = time.monotonic() + 10
        while (max(abs(a - b) for a, b in zip(r.getActualTCPPose(), tgt)) > 1e-7
               and time.monotonic() < deadline):                     # the last state streamed
            time.sleep(0.01)
        out['end'] = r.getActualTCPPose()
    ''')
    assert out['oks'] and out['stop']
    # setTcp moved the reported TCP to the magnet centre, 0.1 m along flange z.
    T0 = ur5_fk(Q0)
    np.testing.assert_allclose(out['start'][:3], T0[:3, 3] + 0.1 * T0[:3, 2], atol=1e-9)
    _same_pose(out['end'], out['target'], 1e-6)
    pkts = peer.servo_log
    assert len(pkts) == 150
    last = pkts[-1]
    np.testing.assert_allclose(last.pose, out['target'], atol=1e-12)
    assert (
        last.speed,
        last.acceleration,
        last.time,
        last.lookahead_time,
        last.gain,
    ) == pytest.approx((0.3, 0.6, 0.008, 0.1, 300))
    assert peer.stop_log and peer.stop_log[-1][1] == pytest.approx(4.0)
    assert peer.stop_log[-1][0] > last.t


def test_protective_stop_blocks_servol_until_the_script_is_uploaded_again(peer):
    # The client runs concurrently with the test's stop/clear: start it in the background.
    body = '''
        import sys
        pose = r.getActualTCPPose()
        out['servo_before'] = c.servoL(pose, 0.3, 0.6, 0.008, 0.1, 300)
        deadline = time.monotonic() + 10
        while not r.isProtectiveStopped() and time.monotonic() < deadline:
            time.sleep(0.01)
        out['pstop_seen'] = r.isProtectiveStopped()
        # the control interface's program state may trail the receive interface by a cycle
        # on a loaded machine: wait for it (deadline-bounded), then record it
        while c.isProgramRunning() and time.monotonic() < deadline:
            time.sleep(0.01)
        out['running_in_pstop'] = c.isProgramRunning()
        out['servo_in_pstop'] = c.servoL(pose, 0.3, 0.6, 0.008, 0.1, 300)
        print('TRIED', flush=True)
        while r.isProtectiveStopped() and time.monotonic() < deadline:
            time.sleep(0.01)
        out['reupload'] = c.reuploadScript()
        # reuploadScript returns before the program runs (observed): wait for it.
        while not c.isProgramRunning() and time.monotonic() < deadline:
            time.sleep(0.01)
        out['servo_after'] = c.servoL(pose, 0.3, 0.6, 0.008, 0.1, 300)
    '''
    with client_in_background(body) as proc:
        assert peer.wait_for(lambda: len(peer.servo_log) >= 1, 20)
        n_before = len(peer.servo_log)
        peer.protective_stop()
        assert peer.snapshot()['runtime_state'] == ur_peer.RUNTIME_STOPPED
        assert proc.stdout.readline().strip() == 'TRIED'  # the client tried servoL while stopped
        assert len(peer.servo_log) == n_before  # ... and it never reached the robot
        uploads = len(peer.scripts)
        peer.clear_protective_stop()
        stdout, stderr = proc.communicate(timeout=30)
    out = client_result(stdout)
    assert out['servo_before'] and out['pstop_seen']
    assert out['running_in_pstop'] is False and out['servo_in_pstop'] is False
    assert out['reupload'] and out['servo_after']
    assert len(peer.scripts) == uploads + 1
    assert len(peer.servo_log) == n_before + 1


def test_stop_script_ends_the_program(peer):
    out = run_client('''
        c.stopScript()
        deadline = time.monotonic() + 5
        while r.getRuntimeState() != 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        out['runtime'] = r.getRuntimeState()
    ''')
    assert out['runtime'] == ur_peer.RUNTIME_STOPPED
    assert any(e[1] == 'stop_script' for e in peer.events)


def test_script_death_on_demand_is_seen_by_the_client(peer):
    body = '''
        deadline = time.monotonic() + 10
        out['running'] = c.isProgramRunning()
        print('UP', flush=True)
        while c.isProgramRunning() and time.monotonic() < deadline:
            time.sleep(0.01)
        out['running_after_kill'] = c.isProgramRunning()
        out['servo_after_kill'] = c.servoL(r.getActualTCPPose(), 0.3, 0.6, 0.008, 0.1, 300)
    '''
    with client_in_background(body) as proc:
        assert proc.stdout.readline().strip() == 'UP'
        peer.kill_script()
        stdout, _ = proc.communicate(timeout=30)
    out = client_result(stdout)
    assert out['running'] is True and out['running_after_kill'] is False
    assert out['servo_after_kill'] is False and peer.servo_log == []


# ------------------------------------------------------------------ the arm model (no sockets)


def _servo_packet(peer, pose):
    regs = {'input_int_register_0': ur_peer.CMD_SERVOL}
    values = list(pose) + [0.25, 1.2, 0.008, 0.1, 300]  # pose, speed, accel, time, lookahead, gain
    regs.update({f'input_double_register_{i}': float(v) for i, v in enumerate(values)})
    with peer.lock:
        peer._on_inputs_locked(regs)


def test_servo_tracking_respects_joint_speed_and_acceleration_limits():
    limits = UR5Limits(qd_max=(1.0,) * 6, qdd_max=(5.0,) * 6)
    p = ur_peer.URPeer(Q0, limits=limits)  # not started: stepped by hand
    p.state.runtime_state = ur_peer.RUNTIME_PLAYING
    T = ur5_fk(Q0)
    T[:3, 3] += [0.05, -0.05, 0.03]
    target = matrix_to_ur_pose(T)
    _servo_packet(p, target)
    dt = 1.0 / p.rate
    qs, qds = [p.state.arm.q], [p.state.arm.qd]
    for _ in range(400):
        p._step_locked(dt)
        qs.append(p.state.arm.q)
        qds.append(p.state.arm.qd)
    qs, qds = np.array(qs), np.array(qds)
    assert np.abs(qds).max() <= 1.0 + 1e-12
    assert np.abs(np.diff(qds, axis=0)).max() <= 5.0 * dt + 1e-12
    # The joint velocity is the finite difference of the joints (q integrates qd).
    np.testing.assert_allclose(np.diff(qs, axis=0) / dt, qds[1:], atol=1e-9)
    # It arrives: FK of the final joints is the servo target.
    np.testing.assert_allclose(ur5_fk(qs[-1]), ur_pose_to_matrix(target), atol=1e-9)


def test_unreachable_servo_target_halts_the_program_like_a_controller():
    p = ur_peer.URPeer(Q0)
    p.state.runtime_state = ur_peer.RUNTIME_PLAYING
    _servo_packet(p, [0.0, 3.0, 0.0, 0.0, math.pi, 0.0])
    assert p.state.runtime_state == ur_peer.RUNTIME_STOPPED
    assert any(e[1] == 'servo_unreachable' for e in p.events)
    np.testing.assert_array_equal(p.state.arm.q, Q0)


def test_rtde_setup_rejects_unknown_output_names():
    assert ur_peer.output_type('actual_TCP_pose') == 'VECTOR6D'
    assert ur_peer.output_type('output_int_register_0') == 'INT32'
    assert ur_peer.output_type('output_int_register_48') == 'NOT_FOUND'
    assert ur_peer.output_type('no_such_variable') == 'NOT_FOUND'
    assert ur_peer.input_type('input_double_register_7') == 'DOUBLE'
    assert ur_peer.input_type('output_int_register_0') == 'NOT_FOUND'
    with pytest.raises(ValueError, match='host'):
        ur_peer.URPeer(Q0, host='0.0.0.0')
