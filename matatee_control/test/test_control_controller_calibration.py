"""controller_node reads the rig calibration: the moments its eq. 20 solver and its predicted
wrench use are the calibrated ones, and a bad calibration file stops it at start with the
file and key named. Separate processes over DDS, as in test_control_controller.py."""

import time

import numpy as np
import pytest
from control_support import (
    COMMANDS,
    CONFIG,
    CONTROLLER,
    CONTROLLER_INPUTS,
    DOWN,
    MOVING,
    P_A,
    P_C,
    control_node,
    node_and_harness,
    probe_state_msg,
)

from matatee_common import conversions, testing
from matatee_core import config as core_config
from matatee_core import rotation
from matatee_core.magnetics.force_dipole import dipole_force_torque
from matatee_core.magnetics.magnets import moment_from_remanence

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

RIG = core_config.load_rig(CONFIG / 'rig.yaml')
BR = 1.35 * 1.03  # T, 3 % above rig.yaml's 1.35 T
M_C = 1.05 * RIG.capsule.moment  # A m^2, 5 % above rig.yaml's

CALIBRATION = f"""schema_version: 1
date: "2026-12-13T12:00:00+00:00"
source_bag: "test"
actuator:
  remanence: {{value: {BR!r}, std: 0.001, determined: true}}
  axis_tilt: {{value: [0.0, 0.0]}}
  magnet_offset: {{value: [0.0, 0.0, 0.1]}}
base: nominal
sensors: nominal
capsule:
  moment: {{value: {M_C!r}, std: 0.01, determined: true}}
  axis_tilt: {{value: [0.0, 0.0]}}
"""


def test_controller_uses_the_calibrated_moments(tmp_path):
    path = tmp_path / 'calibration.yaml'
    path.write_text(CALIBRATION)
    params = dict(calibration_file=str(path), target_timeout=0.0)
    with node_and_harness(CONTROLLER, tmp_path, params, CONTROLLER_INPUTS, COMMANDS) as (h, node):
        moving = []
        deadline = time.monotonic() + 20.0
        while len(moving) < 3 and time.monotonic() < deadline:
            now = time.time()
            h.publish(
                'target', conversions.target_msg(now, P_C + [0.01, 0.0, 0.0], DOWN, source='test')
            )
            h.publish('pose', conversions.pose_stamped(now, P_A, rotation.frame_from_axis(DOWN)))
            h.publish(
                'state',
                probe_state_msg(P_C, rotation.frame_from_axis(DOWN, [1.0, 0.0, 0.0]), stamp=now),
            )
            h.spin_until(lambda: False, 0.01, period=0.002)
            moving = [c for _, c in h.msgs['cmd'] if c.status in MOVING]
        assert moving, node.output()
        m_a = moment_from_remanence(BR, RIG.actuator.volume)
        for cmd in moving:
            p_a = np.array([cmd.position.x, cmd.position.y, cmd.position.z])
            u_a = np.array([cmd.magnet_axis.x, cmd.magnet_axis.y, cmd.magnet_axis.z])
            f, tau = dipole_force_torque(P_C, M_C * DOWN, p_a, m_a * u_a)
            f_pred, tau_pred = conversions.wrench_to_numpy(cmd.predicted_wrench)
            # the calibrated moments, not rig.yaml's (those give a force 1.03 * 1.05 = 8 % off)
            np.testing.assert_allclose(f_pred, f, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(tau_pred, tau, rtol=1e-9, atol=1e-15)
            f_nominal, _ = dipole_force_torque(
                P_C, RIG.capsule.moment * DOWN, p_a, RIG.actuator.moment * u_a
            )
            assert np.linalg.norm(f_nominal - f) > 0.05 * np.linalg.norm(f)
        assert 'calibration' in node.output() and str(path) in node.output()
        assert node.alive(), node.output()


@pytest.mark.parametrize(
    'text,key',
    [
        (CALIBRATION.replace(f'{BR!r}', '.nan'), 'actuator.remanence'),
        (CALIBRATION.replace('schema_version: 1', 'schema_version: 7'), 'schema_version'),
    ],
)
def test_bad_calibration_file_stops_the_node_naming_file_and_key(tmp_path, text, key):
    path = tmp_path / 'bad_calibration.yaml'
    path.write_text(text)
    domain = testing.fresh_domain_id()
    with control_node(CONTROLLER, domain, dict(calibration_file=str(path)), tmp_path) as node:
        node.proc.wait(30)
    out = node.output()
    assert node.proc.returncode != 0, out
    assert str(path) in out and key in out, out
