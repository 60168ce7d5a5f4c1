"""keyboard_teleop as a separate process whose stdin is a pseudo-terminal: keys written to the
master become sensor_msgs/Joy on /joy in teleop_node's layout (deadman pressed while a key is
held, turbo for upper case), the deadman is released key_timeout after the last key, and the
terminal's attributes are restored however the program ends (q, SIGINT, a configuration error
after the terminal was switched)."""

import os
import select
import signal
import subprocess
import termios
import time

import pytest
from control_support import Harness
from sensor_msgs.msg import Joy

from matatee_common import qos, testing, topics

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

ENABLE, TURBO = 4, 5
AX_ADV, AX_TURN, AX_FLEX = 1, 0, 4
KEY_TIMEOUT = 0.3


class Terminal:
    def __init__(self):
        self.master, self.slave = os.openpty()
        self.before = termios.tcgetattr(self.slave)
        self.output = b''

    def write(self, data: bytes):
        os.write(self.master, data)

    def read(self):
        while select.select([self.master], [], [], 0.0)[0]:
            try:
                chunk = os.read(self.master, 4096)
            except OSError:
                break
            if not chunk:
                break
            self.output += chunk
        return self.output.decode(errors='replace')

    def lflag(self):
        return termios.tcgetattr(self.slave)[3]

    def close(self):
        os.close(self.master)
        os.close(self.slave)


def start(term, domain, tmp_path, **params):
    cmd = [str(testing.executable('matatee_control', 'keyboard_teleop')), '--ros-args']
    for k, v in {**dict(key_timeout=KEY_TIMEOUT, rate=20.0), **params}.items():
        cmd += ['-p', f'{k}:={v}']
    log = open(tmp_path / f'keyboard-{time.monotonic_ns()}.log', 'w')
    proc = subprocess.Popen(
        cmd,
        stdin=term.slave,
        stdout=term.slave,
        stderr=log,
        env=testing.ros_env(domain),
        start_new_session=True,
    )
    return proc, log


def stop(proc):
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(5)


def state_of(msg):
    return (tuple(msg.axes), tuple(msg.buttons))


@pytest.fixture()
def rig(tmp_path):
    domain = testing.fresh_domain_id()
    h = Harness(domain, subscriptions={'joy': (Joy, topics.JOY, qos.SENSOR)})
    term = Terminal()
    procs = []
    yield h, term, domain, procs
    for p, log in procs:
        stop(p)
        log.close()
    h.close()
    term.close()


def wait_joy(h, pred, timeout=5.0):
    n0 = len(h.msgs['joy'])
    ok = h.spin_until(lambda: any(pred(m) for _, m in h.msgs['joy'][n0:]), timeout)
    return ok


def enabled(m):
    return len(m.buttons) > ENABLE and m.buttons[ENABLE] == 1


def test_keys_become_joy_with_implied_deadman_and_the_terminal_is_restored(rig, tmp_path):
    h, term, domain, procs = rig
    proc, log = start(term, domain, tmp_path)
    procs.append((proc, log))
    assert h.spin_until(lambda: len(h.msgs['joy']) >= 2, 20.0), term.read()
    assert not term.lflag() & termios.ICANON and not term.lflag() & termios.ECHO  # raw-ish
    assert 'advance' in term.read() and 'quit' in term.output.decode()  # the key map
    # neutral while idle: deadman released, axes at 0
    _, m = h.msgs['joy'][-1]
    assert not enabled(m) and all(a == 0.0 for a in m.axes)

    t_key = time.time()
    term.write(b'w')
    assert wait_joy(h, lambda m: enabled(m) and m.axes[AX_ADV] == 1.0 and m.buttons[TURBO] == 0)
    # released key_timeout after the last key, not before: a lower bound from before the key
    # was written, which a loaded machine (later reads, later deliveries) can only lengthen
    assert wait_joy(h, lambda m: not enabled(m) and m.axes[AX_ADV] == 0.0)
    assert time.time() - t_key >= KEY_TIMEOUT - 0.05

    for key, axis, value, turbo in (
        (b'a', AX_TURN, 1.0, 0),
        (b'd', AX_TURN, -1.0, 0),
        (b'r', AX_FLEX, 1.0, 0),
        (b'f', AX_FLEX, -1.0, 0),
        (b's', AX_ADV, -1.0, 0),
        (b'D', AX_TURN, -1.0, 1),
    ):
        term.write(key)
        assert wait_joy(
            h,
            lambda m: (
                enabled(m)
                and m.axes[axis] == value
                and m.buttons[TURBO] == turbo
                and sum(abs(a) for a in m.axes) == 1.0
            ),
        ), key
        term.write(b' ')  # space: released at once
        assert wait_joy(h, lambda m: not enabled(m)), key

    # a held key (auto-repeat every 0.1 s < key_timeout): no gap in the deadman
    term.write(b'r')
    assert wait_joy(h, enabled)
    n0 = len(h.msgs['joy'])
    end = time.time() + 0.8
    while time.time() < end:
        term.write(b'r')
        t_next = time.time() + 0.1
        h.spin_until(lambda: time.time() >= t_next, 0.2)
    held = [m for _, m in h.msgs['joy'][n0:]]
    assert len(held) >= 10 and all(enabled(m) and m.axes[AX_FLEX] == 1.0 for m in held)

    term.write(b'q')
    assert proc.wait(10) == 0
    # a last neutral sample on the way out (the node has exited: nothing comes after it)
    assert h.spin_until(lambda: not enabled(h.msgs['joy'][-1][1]), 5.0)
    assert termios.tcgetattr(term.slave) == term.before


def test_terminal_restored_on_sigint_and_on_a_configuration_error(rig, tmp_path):
    h, term, domain, procs = rig
    proc, log = start(term, domain, tmp_path)
    procs.append((proc, log))
    assert h.spin_until(lambda: len(h.msgs['joy']) >= 1, 20.0)
    assert termios.tcgetattr(term.slave) != term.before
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C
    assert proc.wait(10) == 0
    assert termios.tcgetattr(term.slave) == term.before

    # a bad parameter fails after the terminal was switched: restored all the same
    proc, log = start(term, domain, tmp_path, key_timeout=-1.0)
    procs.append((proc, log))
    assert proc.wait(20) == 2
    assert termios.tcgetattr(term.slave) == term.before


def test_refuses_a_stdin_that_is_not_a_terminal(tmp_path):
    proc = subprocess.run(
        [str(testing.executable('matatee_control', 'keyboard_teleop'))],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=30,
        env=testing.ros_env(testing.fresh_domain_id()),
    )
    assert proc.returncode == 2 and 'not a terminal' in proc.stderr
