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
