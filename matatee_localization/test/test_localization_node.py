"""localization_node as a separate process over DDS: tracks the sim's probe, rejects malformed
messages and keeps running, calibrates the background by service."""
import math
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from std_msgs.msg import String
from std_srvs.srv import Trigger

from matatee_common import conversions as cv
from matatee_common import qos, testing, topics
from matatee_core import calib_file
from matatee_msgs.msg import BackgroundField, ProbeState, SensorArrayField
from matatee_msgs.srv import CalibrateBackground


@pytest.fixture
def graph():
    domain = testing.fresh_domain_id()
    rclpy.init(domain_id=domain)
    node = rclpy.create_node('loc_test_probe')
    yield domain, node
    node.destroy_node()
    rclpy.shutdown()


def test_tracks_the_sim_probe_and_survives_malformed_input(graph):
    domain, node = graph
    states, truth = [], []
    node.create_subscription(ProbeState, topics.PROBE_STATE, states.append, qos.STATE)
    node.create_subscription(PoseStamped, topics.GROUND_TRUTH, truth.append, qos.SENSOR)
    bad_pub = node.create_publisher(SensorArrayField, topics.ARRAY_FIELD, qos.SENSOR)
    calibrations = []
    node.create_subscription(String, topics.RIG_CALIBRATION, calibrations.append, qos.LATCHED)
    diags = []
    node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, diags.append, 10)
    with testing.NodeProcess('matatee_sim', 'sim_node', domain, params={'scenario': 'line'}) as sim, \
            testing.NodeProcess('matatee_localization', 'localization_node', domain,
                                params_file=testing.config_path('localization_node.yaml'),
                                params={'calibration_file': 'calibration_sim.yaml'}) as loc:
        tracking = lambda: sum(s.status == ProbeState.STATUS_TRACKING for s in states) > 100 and truth
        assert testing.spin_until(node, tracking, 60), loc.output() + sim.output()
        est = states[-1]
        p_est, R_est = cv.pose_to_numpy(est.pose)
        p_true, R_true = cv.pose_to_numpy(truth[-1].pose)
        assert np.linalg.norm(p_est - p_true) < 0.01  # 10 mm: the live graph, realistic sensor errors
        assert est.sensors_used >= 30 and est.filter == 'team'
        # The calibration in force is latched on /rig/calibration, so bags carry it.
        assert testing.spin_until(node, lambda: calibrations, 10)
        cal = calib_file.parse_calibration_text(calibrations[-1].data)
        assert 'sensors' not in cal.nominal and len(cal.sensor_ids) == 36
        cov = np.array(est.covariance).reshape(4, 4)
        assert np.all(np.linalg.eigvalsh(cov) > 0)
        # Malformed: wrong length, NaN on an OK sensor, unknown sensor count.
        short = cv.numpy_to_array_field(time.time(), np.zeros((36, 3)), np.zeros(36, np.uint8), 0)
        short.field = list(short.field)[:-3]
        nan = cv.numpy_to_array_field(time.time(), np.full((36, 3), math.nan), np.zeros(36, np.uint8), 0)
        few = cv.numpy_to_array_field(time.time(), np.zeros((16, 3)), np.zeros(16, np.uint8), 0)
        for m in (short, nan, few):
            bad_pub.publish(m)
        n = len(states)
        assert testing.spin_until(node, lambda: len(states) > n + 100, 10)
        assert states[-1].status == ProbeState.STATUS_TRACKING and loc.alive()
        # Reset: back through INITIALIZING to TRACKING.
        client = node.create_client(Trigger, topics.RESET_LOCALIZATION)
        assert client.wait_for_service(timeout_sec=10)
        fut = client.call_async(Trigger.Request())
        assert testing.spin_until(node, fut.done, 10) and fut.result().success
        n = len(states)
        assert testing.spin_until(node, lambda: any(s.status == ProbeState.STATUS_TRACKING for s in states[n + 5:]), 20)
        # All three counted on /diagnostics (the log line is throttled).
        assert testing.spin_until(node, lambda: _diag_value(diags, 'rejected_array') == '3', 5), diags[-1:]
    assert 'rejected array message' in loc.output()


def _diag_value(diags, key):
    for arr in reversed(diags):
        for st in arr.status:
            for kv in st.values:
                if kv.key == key:
                    return kv.value
    return None


def test_background_calibration_service(graph, tmp_path):
    """No magnets: a constant field + noise; the service averages, saves and publishes it."""
    domain, node = graph
    rng = np.random.default_rng(4)
    truth = rng.normal(0, 3e-5, (36, 3))
    pub = node.create_publisher(SensorArrayField, topics.ARRAY_FIELD, qos.SENSOR)
    backgrounds = []
    node.create_subscription(BackgroundField, topics.ARRAY_BACKGROUND, backgrounds.append, qos.LATCHED)
    with testing.NodeProcess('matatee_localization', 'localization_node', domain,
                             params={'background_source': 'collect'}) as loc:
        client = node.create_client(CalibrateBackground, topics.CALIBRATE_BACKGROUND)
        assert client.wait_for_service(timeout_sec=20), loc.output()
        testing.spin_until(node, lambda: pub.get_subscription_count() > 0, 10)
        req = CalibrateBackground.Request(samples=50, save_path=str(tmp_path / 'bg.npz'))
        fut = client.call_async(req)
        seq = 0
        deadline = time.monotonic() + 30
        while not fut.done() and time.monotonic() < deadline:
            field = truth + rng.normal(0, 3e-7, truth.shape)
            pub.publish(cv.numpy_to_array_field(time.time(), field, np.zeros(36, np.uint8), seq))
            seq += 1
            rclpy.spin_once(node, timeout_sec=0.01)
        assert fut.done(), loc.output()
        res = fut.result()
        assert res.success, res.message
        mean = np.array(res.background.field).reshape(36, 3)
        assert np.abs(mean - truth).max() < 4 * 3e-7 / math.sqrt(50) + 1e-8
        assert (tmp_path / 'bg.npz').is_file()
        assert testing.spin_until(node, lambda: backgrounds and backgrounds[-1].samples == 50, 10)


def test_team_filter_parameters_default_to_the_filter_and_are_checked():
    import inspect

    import yaml

    from matatee_core.config import default_config_dir
    from matatee_core.loc_filter_team import TeamFilter
    from matatee_localization.localization_node import TEAM_FILTER_PARAMETERS
    sig = inspect.signature(TeamFilter).parameters
    for name, (default, lo, hi, _) in TEAM_FILTER_PARAMETERS.items():
        assert sig[name].default == pytest.approx(default), name
        assert lo <= default <= hi, name
    # the node's YAML documents exactly these (values may differ from the defaults)
    node = yaml.safe_load((default_config_dir() / 'localization_node.yaml').read_text())
    assert set(node['localization_node']['ros__parameters']['team']) == set(TEAM_FILTER_PARAMETERS)


def test_out_of_range_team_parameter_stops_the_node_with_its_name():
    domain = testing.fresh_domain_id()
    with testing.NodeProcess('matatee_localization', 'localization_node', domain,
                             params={'team.accel_noise': -1.0}) as node:
        deadline = time.monotonic() + 20.0
        while node.alive() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not node.alive() and node.proc.returncode == 2
        assert 'team.accel_noise' in node.output()


def test_array_sample_waits_for_the_actuator_pose_of_its_instant(graph):
    """A sample newer than the newest /actuator/pose is localized when a pose at or after its
    stamp arrives (interpolated, not extrapolated), or once a newer sample is actuator_wait
    past it; samples keep their order."""
    domain, node = graph
    states = []
    node.create_subscription(ProbeState, topics.PROBE_STATE, states.append, qos.STATE)
    arr = node.create_publisher(SensorArrayField, topics.ARRAY_FIELD, qos.SENSOR)
    act = node.create_publisher(PoseStamped, topics.ACTUATOR_POSE, qos.SENSOR)
    bg = node.create_publisher(BackgroundField, topics.ARRAY_BACKGROUND, qos.LATCHED)
    zeros = np.zeros((36, 3))
    bg.publish(cv.background_msg(0.0, zeros, np.full_like(zeros, 3e-7), 10, 'test'))
    stamps = lambda: [round(cv.stamp_to_sec(s.header.stamp), 6) for s in states]
    R = np.diag([1.0, -1.0, -1.0])             # actuator axis -z, 300 mm above the array
    pose = lambda t: act.publish(cv.pose_stamped(t, np.array([0.0, 0.0, 0.3]), R))
    sample = lambda t: arr.publish(cv.numpy_to_array_field(t, zeros, np.zeros(36, np.uint8), 0))
    with testing.NodeProcess('matatee_localization', 'localization_node', domain,
                             params={'actuator_wait': 0.02}) as loc:
        assert testing.spin_until(node, lambda: arr.get_subscription_count() and act.get_subscription_count()
                                  and bg.get_subscription_count(), 20), loc.output()
        # the background is latched: samples are localized once it is in
        def localized(t):
            return testing.spin_until(node, lambda: t in stamps(), 10)
        k = 0
        while not states or cv.stamp_to_sec(states[-1].header.stamp) < 0.5:
            t = 0.5 + 0.01 * k if k else 0.5
            pose(t)
            sample(t)
            k += 1
            testing.spin_until(node, lambda: False, 0.05)
            assert k < 100, loc.output()
        pose(1.000)
        sample(1.000)
        assert localized(1.0), stamps()[-5:]                 # its pose is there: at once
        sample(1.004)
        testing.spin_until(node, lambda: 1.004 in stamps(), 1.0)
        assert 1.004 not in stamps()                       # newer than every pose: it waits
        pose(1.008)
        assert localized(1.004)                            # its pose came: localized
        sample(1.010)
        testing.spin_until(node, lambda: 1.010 in stamps(), 1.0)
        assert 1.010 not in stamps()
        sample(1.040)                                      # 30 ms on, past the 20 ms wait
        assert localized(1.010)
        testing.spin_until(node, lambda: 1.040 in stamps(), 1.0)
        assert 1.040 not in stamps()                       # waits for a pose in its turn
        order = [t for t in stamps() if t >= 1.0]
        assert order == sorted(order) == [1.0, 1.004, 1.010]
        assert loc.alive()

