"""Shared by the test_drivers_recorder_*.py tests: the test's probe graph, and recorder_node as
a process on its domain."""

from __future__ import annotations

import pytest

from matatee_common import testing


@pytest.fixture
def graph():
    """(domain, node) of the test's side of the ROS graph."""
    with testing.probe_graph('recorder_test_probe') as g:
        yield g


def recorder_process(domain, bag, **params):
    """recorder_node recording into `bag`, rediscovering topics every 0.2 s, `params` on top."""
    return testing.NodeProcess(
        'matatee_drivers',
        'recorder_node',
        domain,
        params={'bag_path': str(bag), 'discovery_period': 0.2, **params},
    )
