"""Shared by the test_sim_replay_*.py tests: replay_node as a separate process."""

from __future__ import annotations

from matatee_common import testing


def replay_node(domain, bag, **params) -> testing.NodeProcess:
    """replay_node playing `bag` on the test's domain, with these parameters besides `bag`
    (a context manager: stopped on exit)."""
    return testing.NodeProcess(
        'matatee_sim', 'replay_node', domain, params={'bag': str(bag), **params}
    )
