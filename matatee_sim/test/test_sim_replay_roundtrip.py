"""Record -> replay -> evaluate round trip on a short run.

Live run: a synthetic run played onto the graph (replay_node as the sensor source) with
localization_node estimating live and recorder_node recording everything -> bag A.
Then A is replayed (without the live estimates) to a fresh localization_node and recorded
again -> bag B. Offline relocalization of A gives the live run's estimates; B holds the same
inputs as A, so offline relocalization of B equals that of A (to rounding: the filter's
weakly observed yaw lets last-bit differences of vectorized sums move it by micrometres),
and the localization node fed by the replay estimates what it estimated live (once
converged: a live node skips the samples that arrive during its first global LS).
"""
import time

import numpy as np
import pytest
import rclpy

from matatee_common import testing, topics
from matatee_core import bag_read, bag_synthetic, eval_run
from matatee_core import config as core_config

LOC_PARAMS = core_config.default_config_dir() / 'localization_node.yaml'
NOT_REPLAYED = [topics.CLOCK, '/rosout', '/parameter_events', topics.DIAGNOSTICS,
                topics.PROBE_STATE, topics.PROBE_POSE]


@pytest.fixture
def graph():
    domain = testing.fresh_domain_id()
    rclpy.init(domain_id=domain)
    node = rclpy.create_node('roundtrip_probe')
    yield domain, node
    node.destroy_node()
    rclpy.shutdown()


def _wait_exit(proc, timeout):
    deadline = time.monotonic() + timeout
    while proc.alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    return not proc.alive()


def _live(domain, node, source, out, exclude):
    """Play `source` to a localization node while recording everything into `out`, at a
    third of real time: the node's first global LS takes up to a second on a loaded machine,
    and its 20-deep queue must not overflow meanwhile (the stamps are the bag's either way)."""
    with testing.NodeProcess('matatee_drivers', 'recorder_node', domain,
                             params={'bag_path': str(out), 'discovery_period': 0.2}) as rec, \
            testing.NodeProcess('matatee_localization', 'localization_node', domain,
                                params_file=LOC_PARAMS) as loc:
        # Playback waits for the localizer (up when it publishes /probe/state and listens to
        # /array/field) and for the recorder (subscribed to every replayed topic).
        assert testing.spin_until(node, lambda: node.count_publishers(topics.PROBE_STATE) > 0
                                  and node.count_subscribers(topics.ARRAY_FIELD) > 0, 30.0), loc.output()
        with testing.NodeProcess('matatee_sim', 'replay_node', domain,
                                 params={'bag': str(source), 'wait_for_subscribers': True,
                                         'wait_for_node': 'recorder_node',
                                         'wait_timeout': 30.0, 'delay': 0.5, 'rate': 0.3,
                                         'exclude': exclude}) as rep:
            assert _wait_exit(rep, 60.0), rep.output()
            assert rep.proc.returncode == 0, rep.output()
        testing.spin_until(node, lambda: False, 1.0)
        assert loc.alive(), loc.output()
        assert rec.stop() == 0, rec.output()


def _states(path):
    td = bag_read.read_bag(path, [topics.PROBE_STATE])[topics.PROBE_STATE]
    ok = np.isin(td['status'], (1, 3))
    return td.stamp[ok], td['pose.position'][ok]


def _compare(t_a, p_a, t_b, p_b, settle):
    """(max position difference over the shared stamps at least `settle` s after the first,
    number of shared stamps)."""
    common, ia, ib = np.intersect1d(np.round(t_a, 6), np.round(t_b, 6), return_indices=True)
    late = common - common[0] >= settle
    return float(np.max(np.linalg.norm(p_a[ia[late]] - p_b[ib[late]], axis=1))), len(common)


def test_record_replay_evaluate_round_trip(graph, tmp_path):
    domain, node = graph
    rig = core_config.load_rig(core_config.default_config_dir() / 'rig.yaml')
    run = bag_synthetic.synthetic_run(
        1.0, seed=4, moment=rig.capsule.moment,
        actuator=(rig.actuator.dimensions[0], rig.actuator.dimensions[1], rig.actuator.remanence),
        noise_std=rig.array.noise_std)
    source = bag_synthetic.write_bag(tmp_path / 'source', bag_synthetic.messages(run))
    bag_a, bag_b = tmp_path / 'live', tmp_path / 'replayed'
    _live(domain, node, source, bag_a, [topics.CLOCK])
    _live(domain, node, bag_a, bag_b, NOT_REPLAYED)

    info_a, info_b = bag_read.bag_info(bag_a), bag_read.bag_info(bag_b)
    for t in (topics.ARRAY_FIELD, topics.IMU, topics.ACTUATOR_POSE, topics.ARRAY_GEOMETRY,
              topics.ARRAY_BACKGROUND, topics.RIG_MAGNETS, topics.GROUND_TRUTH):
        assert info_a.topics[t].count == info_b.topics[t].count == \
            bag_read.bag_info(source).topics[t].count, t

    # Offline relocalization with the node's own parameters.
    ev_a = eval_run.evaluate(bag_a, 'team', params_file=LOC_PARAMS)
    ev_b = eval_run.evaluate(bag_b, 'team', params_file=LOC_PARAMS)
    ea, eb = ev_a.estimates, ev_b.estimates
    np.testing.assert_array_equal(ea.t, eb.t)
    np.testing.assert_array_equal(ea.valid, eb.valid)
    assert np.max(np.linalg.norm(ea.position[ea.valid] - eb.position[eb.valid], axis=1)) < 1e-4
    assert ev_a.metrics['valid_fraction'] > 0.9
    assert ev_a.metrics['truth']['position_error_mm']['mean'] < 1.0

    # ... is what the live node estimated, and the node on the replay estimates the same.
    t_live, p_live = _states(bag_a)
    t_rep, p_rep = _states(bag_b)
    # Should a live node drop samples during its first global LS all the same, it starts
    # from other data: compare once the filters have converged.
    diff, n = _compare(ea.t[ea.valid], ea.position[ea.valid], t_live, p_live, settle=0.6)
    assert n > 0.7 * len(run.t) and diff < 2e-4, (diff, n)
    diff, n = _compare(t_live, p_live, t_rep, p_rep, settle=0.6)
    assert n > 0.7 * len(run.t) and diff < 2e-4, (diff, n)
    # The bag's own estimates evaluate too (no relocalization).
    ev_live = eval_run.evaluate(bag_a)
    assert ev_live.metrics['estimates'] == 'bag'
    # Over the whole run, not only after convergence: a live node that dropped frames during
    # its first global fix (a loaded machine) starts later, so the means agree to 0.25 mm.
    assert ev_live.metrics['truth']['position_error_mm']['mean'] == pytest.approx(
        ev_a.metrics['truth']['position_error_mm']['mean'], abs=0.25)
