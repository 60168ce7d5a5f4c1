"""Helpers for tests that run nodes as separate processes over real (loopback-only) DDS."""
from __future__ import annotations

import itertools
import os
import sys
import time

from .processes import NodeProcess, executable, ros_env  # noqa: F401 (re-exported for tests)

_domains = itertools.count((os.getpid() % 40) * 2)
_held = []  # lock files kept open: a domain id stays ours until this process exits


def fresh_domain_id() -> int:
    """A domain id (10..99) no other process of this machine's test runs holds: each id is
    claimed with an exclusive lock on /tmp/matatee-domain-<id>.lock, kept until exit, so
    concurrent pytest runs never hear each other."""
    import fcntl
    for _ in range(90):
        domain = 10 + next(_domains) % 90
        f = open(f'/tmp/matatee-domain-{domain}.lock', 'w')
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _held.append(f)
        return domain
    raise RuntimeError('no free ROS domain id in 10..99 (other test runs hold them all)')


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


def config_path(name: str):
    """A file of the repository's config/ (what bringup passes as --params-file)."""
    from matatee_core.config import default_config_dir
    return default_config_dir() / name
