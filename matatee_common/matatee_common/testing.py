"""Helpers for tests that run nodes as separate processes over real (loopback-only) DDS."""
from __future__ import annotations

import sys
import time

from .processes import NodeProcess, claim_domain_id, executable, ros_env  # noqa: F401 (re-exported)


def fresh_domain_id() -> int:
    """A domain id for one test that no other run on this machine holds (processes.claim_domain_id)."""
    return claim_domain_id()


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
