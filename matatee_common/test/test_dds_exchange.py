"""Two nodes in separate processes exchange a matatee_msgs message over loopback DDS:
proves the interface build (rosidl C + Python typesupport) and the runtime."""

import json
import subprocess
import sys

import pytest

from matatee_common import testing

pytestmark = pytest.mark.dds  # starts ROS/DDS (pytest.ini)

TALKER = r'''
import rclpy, time
from matatee_msgs.msg import SensorArrayField
rclpy.init()
node = rclpy.create_node('talker')
pub = node.create_publisher(SensorArrayField, '/array/field', 10)
deadline = time.monotonic() + 30
while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
for seq in range(5):
    msg = SensorArrayField()
    msg.sequence = 1000 + seq
    msg.field = [1e-6 * (3 * i + k) for i in range(36) for k in range(3)]
    msg.status = bytes([0] * 35 + [1])
    pub.publish(msg)
    rclpy.spin_once(node, timeout_sec=0.1)
# Stay up (reliable delivery of the last ones) until the listener, done, leaves the graph.
deadline = time.monotonic() + 30
while pub.get_subscription_count() > 0 and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
'''

LISTENER = r'''
import json, rclpy, time
from matatee_msgs.msg import SensorArrayField
rclpy.init()
node = rclpy.create_node('listener')
got = []
node.create_subscription(SensorArrayField, '/array/field', got.append, 10)
deadline = time.monotonic() + 30
while len(got) < 5 and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
print(json.dumps([[m.sequence, len(m.field), m.field[7], list(m.status)[-1]] for m in got]))
'''


def _python(code, env):
    """A separate Python process running `code`, its output captured."""
    return subprocess.Popen(
        [sys.executable, '-c', code],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_custom_message_crosses_processes():
    env = testing.ros_env(testing.fresh_domain_id())
    listener, talker = (_python(code, env) for code in (LISTENER, TALKER))
    out, err = listener.communicate(timeout=60)
    talker.communicate(timeout=60)
    assert listener.returncode == 0, err
    received = json.loads(out.strip().splitlines()[-1])
    assert [r[0] for r in received] == [1000, 1001, 1002, 1003, 1004]
    for seq, n, f7, last_status in received:
        assert n == 108
        assert abs(f7 - 7e-6) < 1e-18
        assert last_status == 1
