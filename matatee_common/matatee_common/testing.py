"""Helpers for tests that run nodes as separate processes over real (loopback-only) DDS."""
from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

_domains = itertools.count((os.getpid() % 40) * 2 + 10)


def fresh_domain_id() -> int:
    """A domain id for one test: distinct per test in this run (ids 10..99, loopback only)."""
    return 10 + (next(_domains) - 10) % 90


def ros_env(domain_id: int, **extra) -> dict:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    env.update({k: str(v) for k, v in extra.items()})
    return env


def executable(package: str, name: str) -> Path:
    """Where `ros2 run package name` finds it: <prefix>/lib/<package>/<name>."""
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        path = Path(prefix) / 'lib' / package / name
        if path.is_file():
            return path
    raise FileNotFoundError(f'{package}/{name} not installed (run colcon build; source install/setup.bash)')


class NodeProcess:
    """A node started from its installed executable, as `ros2 run` would; output to a log file."""

    def __init__(self, package, name, domain_id, args=(), params_file=None, params=None, log_dir=None):
        cmd = [str(executable(package, name))]
        ros_args = []
        if params_file:
            ros_args += ['--params-file', str(params_file)]
        for k, v in (params or {}).items():
            ros_args += ['-p', f'{k}:={_param(v)}']
        cmd += list(args)
        if ros_args:
            cmd += ['--ros-args'] + ros_args
        log_dir = Path(log_dir or os.environ.get('MATATEE_TEST_LOGS', '/tmp'))
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f'{name}-{domain_id}-{os.getpid()}-{time.monotonic_ns()}.log'
        self._log = open(self.log_path, 'w')
        self.proc = subprocess.Popen(cmd, env=ros_env(domain_id), stdout=self._log,
                                     stderr=subprocess.STDOUT, start_new_session=True)

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout=10.0) -> int:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self._log.close()
        return self.proc.returncode

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def _param(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, (list, tuple)):
        return '[' + ','.join(_param(x) for x in v) + ']'
    return str(v)


def spin_until(node, predicate, timeout, period=0.02) -> bool:
    """Spin `node` until predicate() is true or timeout (s) passes; returns predicate()."""
    import rclpy
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        rclpy.spin_once(node, timeout_sec=period)
    return bool(predicate())


def python_node_cmd(code: str) -> list:
    return [sys.executable, '-c', code]
