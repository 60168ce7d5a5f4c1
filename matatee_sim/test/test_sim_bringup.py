"""bringup: the whole graph as separate processes; Ctrl-C stops all of them and closes the bag."""

import os
import re
import signal
import subprocess
import time

import pytest

from matatee_common import qos, testing, topics
from matatee_core.bags import read as bag_read
from matatee_msgs.msg import ProbeState, SensorArrayField

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is gone for our purpose only once reaped; bringup reaps its children
    with open(f'/proc/{pid}/stat') as f:
        return f.read().split()[2] != 'Z'


@pytest.fixture
def graph():
    with testing.probe_graph('bringup_test_probe') as g:
        yield g


def test_ctrl_c_leaves_no_process_and_a_readable_bag(graph, tmp_path):
    domain, node = graph
    fields, states = [], []
    node.create_subscription(SensorArrayField, topics.ARRAY_FIELD, fields.append, qos.SENSOR)
    node.create_subscription(ProbeState, topics.PROBE_STATE, states.append, qos.STATE)
    bag = tmp_path / 'run'
    exe = testing.executable('matatee_sim', 'bringup')
    proc = subprocess.Popen(
        [str(exe), 'line', '--no-evaluate', '--out', str(bag), '--domain-id', str(domain)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=testing.ros_env(0),
    )
    pids, lines = [], []
    deadline = time.monotonic() + 120
    while not (lines and 'subscribed to every topic' in lines[-1]) and time.monotonic() < deadline:
        line = proc.stdout.readline()
        lines.append(line)
        m = re.search(r'started \S+ \(pid (\d+)', line)
        if m:
            pids.append(int(m.group(1)))
    assert len(pids) == 5 and 'subscribed' in lines[-1], ''.join(lines)  # the graph is up
    # Let the graph run until what the bag must hold is on the wire (the recorder subscribed
    # to every topic before the sim started, so it gets what this listener gets).
    assert testing.spin_until(node, lambda: len(fields) > 100 and states, 120), ''.join(lines)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert 'SIGINT: stopping the graph' in out
    assert proc.returncode != 0  # interrupted: the run did not complete
    assert not [p for p in pids if _alive(p)]
    info = bag_read.bag_info(bag)
    assert info.message_count > 100
    assert '/array/field' in info.topics and '/probe/state' in info.topics


def test_the_bag_starts_with_the_sims_first_sample(tmp_path):
    """bringup starts the sim only once the recorder has subscribed to every topic: the bag's
    first /array/field sample is the sim's first (sequence 0, stamped at t = 0 on /clock) and
    none is missing after it; the first /clock and the latched rig description are there too.
    (How many reach the bag at the end depends on the stop, not on the start: not tested here.)"""
    from matatee_core.sim import scenarios as sim_scenarios

    scenario = tmp_path / 'short_line.yaml'
    text = (sim_scenarios.scenario_dir() / 'line.yaml').read_text()
    scenario.write_text(re.sub(r'(?m)^duration: [0-9.]+', 'duration: 2.0', text))
    bag = tmp_path / 'run'
    exe = testing.executable('matatee_sim', 'bringup')
    proc = subprocess.run(
        [
            str(exe),
            str(scenario),
            '--no-evaluate',
            '--out',
            str(bag),
            '--domain-id',
            str(testing.fresh_domain_id()),
            '--timeout',
            '600',
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=testing.ros_env(0),
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout
    assert 'recorder_node subscribed to' in proc.stdout
    data = bag_read.read_bag(bag, ['/array/field', '/clock', '/array/geometry', '/rig/magnets'])
    seq = data['/array/field']['sequence']
    assert seq[0] == 0, proc.stdout
    assert list(seq) == list(range(len(seq)))  # none lost after it either
    assert data['/array/field']['stamp'][0] < 0.011  # s of sim time: the first sample period
    assert data['/clock']['clock'][0] < 0.011
    assert len(data['/array/geometry']) == 1 and len(data['/rig/magnets']) == 1


def test_filter_choices_are_the_tracker_registry():
    from matatee_core.localization import tracker as loc_tracker
    from matatee_sim import bringup

    def choices():
        return next(a for a in bringup.build_parser()._actions if a.dest == 'filter').choices

    assert tuple(choices()) == loc_tracker.names()
    loc_tracker.register(
        'registry_probe', lambda ctx, **kw: None, 'a tracker only this test offers'
    )
    try:
        assert tuple(choices()) == loc_tracker.names() and 'registry_probe' in choices()
    finally:
        loc_tracker.unregister('registry_probe')
