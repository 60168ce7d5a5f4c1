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

import numpy as np
import pytest
from replay_support import replay_node

from matatee_common import conversions, qos, testing, topics
from matatee_core import config as core_config
from matatee_core.bags import read as bag_read
from matatee_core.bags import synthetic as bag_synthetic
from matatee_core.evaluation import run as eval_run
from matatee_msgs.msg import ProbeState

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

LOC_PARAMS = core_config.default_config_dir() / 'localization_node.yaml'
NOT_REPLAYED = [
    topics.CLOCK,
    '/rosout',
    '/parameter_events',
    topics.DIAGNOSTICS,
    topics.PROBE_STATE,
    topics.PROBE_POSE,
]


@pytest.fixture
def graph():
    with testing.probe_graph('roundtrip_probe') as g:
        yield g


def _live(domain, node, source, out, exclude, last):
    """Play `source` to a localization node while recording everything into `out`, at a
    third of real time. The node's first global LS takes up to a second or more on a loaded
    machine: its input queues hold the whole run (queue_size), so it drops nothing meanwhile
    and estimates every sample however slow the machine (the stamps are the bag's either way)."""
    states = []
    sub = node.create_subscription(
        ProbeState,
        topics.PROBE_STATE,
        lambda m: states.append(round(conversions.stamp_to_sec(m.header.stamp), 6)),
        qos.sensor(1000),
    )
    written = testing.RecorderReports(node)
    with (
        testing.NodeProcess(
            'matatee_drivers',
            'recorder_node',
            domain,
            params={'bag_path': str(out), 'discovery_period': 0.2, 'diagnostics_period': 0.2},
        ) as rec,
        testing.NodeProcess(
            'matatee_localization',
            'localization_node',
            domain,
            params_file=LOC_PARAMS,
            params={'queue_size': 1000},
        ) as loc,
    ):
        # Playback waits for the localizer (up when it publishes /probe/state and listens to
        # /array/field), for the recorder on /probe/state (so it has the first state) and, in
        # replay_node, for the recorder on every replayed topic.
        def ready():
            recording = [
                i.node_name for i in node.get_subscriptions_info_by_topic(topics.PROBE_STATE)
            ]
            return (
                node.count_publishers(topics.PROBE_STATE) > 0
                and 'recorder_node' in recording
                and node.count_subscribers(topics.ARRAY_FIELD) > 0
            )

        assert testing.spin_until(node, ready, 30.0), loc.output()
        with replay_node(
            domain,
            source,
            wait_for_subscribers=True,
            wait_for_node='recorder_node',
            wait_for_consumers=['localization_node'],
            wait_timeout=30.0,
            delay=0.5,
            rate=0.3,
            exclude=exclude,
        ) as rep:
            assert testing.wait_exit(rep, 60.0), rep.output()
            assert rep.proc.returncode == 0, rep.output()
        # A loaded localizer works through its queue after the replay ends: wait for the state
        # of the last sample, then for the recorder to have written it.
        assert testing.spin_until(node, lambda: states and states[-1] >= last, 60.0), loc.output()
        mark = written.mark()
        assert testing.spin_until(node, lambda: written.settled(mark), 20.0), rec.output()
        assert loc.alive(), loc.output()
        assert rec.stop() == 0, rec.output()
    node.destroy_subscription(sub)
    node.destroy_subscription(written.subscription)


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
        1.0,
        seed=4,
        moment=rig.capsule.moment,
        actuator=(rig.actuator.dimensions[0], rig.actuator.dimensions[1], rig.actuator.remanence),
        noise_std=rig.array.noise_std,
    )
    source = bag_synthetic.write_bag(tmp_path / 'source', bag_synthetic.messages(run))
    bag_a, bag_b = tmp_path / 'live', tmp_path / 'replayed'
    last = round(float(run.t[-1]), 6)
    _live(domain, node, source, bag_a, [topics.CLOCK], last)
    _live(domain, node, bag_a, bag_b, NOT_REPLAYED, last)

    info_a, info_b = bag_read.bag_info(bag_a), bag_read.bag_info(bag_b)
    for t in (
        topics.ARRAY_FIELD,
        topics.IMU,
        topics.ACTUATOR_POSE,
        topics.ARRAY_GEOMETRY,
        topics.ARRAY_BACKGROUND,
        topics.RIG_MAGNETS,
        topics.GROUND_TRUTH,
    ):
        assert (
            info_a.topics[t].count
            == info_b.topics[t].count
            == bag_read.bag_info(source).topics[t].count
        ), t

    # Offline relocalization with the node's own parameters.
    ev_a = eval_run.evaluate(bag_a, 'team', params_file=LOC_PARAMS)
    ev_b = eval_run.evaluate(bag_b, 'team', params_file=LOC_PARAMS)
    ea, eb = ev_a.estimates, ev_b.estimates
    np.testing.assert_array_equal(ea.t, eb.t)
    np.testing.assert_array_equal(ea.valid, eb.valid)
    assert np.max(np.linalg.norm(ea.position[ea.valid] - eb.position[eb.valid], axis=1)) < 1e-4
    assert ev_a.metrics['valid_fraction'] > 0.9
    assert ev_a.metrics['truth']['position_error_mm']['mean'] < 1.0

    # ... is what the live node estimated, and the node on the replay estimates the same: one
    # state per array sample (nothing dropped), the valid ones equal once the filters converge
    # (the live node's first fix ran on the sample that arrived first, not necessarily the same).
    for bag in (bag_a, bag_b):
        td = bag_read.read_bag(bag, [topics.PROBE_STATE])[topics.PROBE_STATE]
        missing = np.setdiff1d(np.round(run.t, 6), np.round(td.stamp, 6))
        assert len(td.stamp) == len(run.t), (bag, np.searchsorted(np.round(run.t, 6), missing))
    t_live, p_live = _states(bag_a)
    t_rep, p_rep = _states(bag_b)
    diff, n = _compare(ea.t[ea.valid], ea.position[ea.valid], t_live, p_live, settle=0.3)
    assert n > 0.9 * len(run.t) and diff < 2e-4, (diff, n)
    diff, n = _compare(t_live, p_live, t_rep, p_rep, settle=0.3)
    assert n > 0.9 * len(run.t) and diff < 2e-4, (diff, n)
    # The bag's own estimates evaluate too (no relocalization), to the relocalization's mean.
    ev_live = eval_run.evaluate(bag_a)
    assert ev_live.metrics['estimates'] == 'bag'
    assert ev_live.metrics['truth']['position_error_mm']['mean'] == pytest.approx(
        ev_a.metrics['truth']['position_error_mm']['mean'], abs=0.1
    )
