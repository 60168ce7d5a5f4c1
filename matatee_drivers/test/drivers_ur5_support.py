"""Shared by the test_drivers_ur5_*.py tests that talk to the loopback UR peer: ur_rtde's
fixed ports held for the test, and a peer on them at the home joints."""

from __future__ import annotations

import numpy as np
import pytest

from matatee_core.arm.actuator_arm import DEFAULT_Q_HOME
from matatee_drivers import ur_peer

Q0 = np.array(DEFAULT_Q_HOME)


@pytest.fixture
def ports():
    """ur_rtde's fixed ports, exclusively (other pytest runs on this machine wait)."""
    with ur_peer.exclusive_ports():
        yield


@pytest.fixture
def peer(ports):
    p = ur_peer.URPeer(Q0).start()
    yield p
    p.stop()
