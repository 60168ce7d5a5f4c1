"""teleop_node: a joystick (sensor_msgs/Joy on /joy) moves /probe/target in the probe-centric
DOFs of paper Sec. IV-A: advance / withdraw along the heading, turn about the probe x axis,
ante- / retroflex about the probe y axis (matatee_core.control.teleop).

Mapping in teleop_twist_joy's style: enable_button (deadman), enable_turbo_button, axis_* and
scale_* / scale_*_turbo, deadzone. Nothing moves without the deadman: the target starts at the
probe's estimated pose (/probe/state) when the deadman is first pressed and is published at
`rate` while the deadman is held on a fresh Joy stream. On release, or when the Joy stream is
older than joy_timeout, the target stops moving (the last one is kept) and, unless
publish_when_disabled, nothing is published: the controller's target then goes stale and
the actuator holds, as teleop_twist_joy stops the robot when the deadman is let go.
"""

from __future__ import annotations

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import Joy

from matatee_common import conversions, diagnostics, qos, topics
from matatee_common.params import Parameters, config_file, config_from, declare_from, run_node
from matatee_core import config as core_config
from matatee_core.control.teleop import TeleopConfig, TeleopIntegrator
from matatee_core.param_spec import config_kwargs
from matatee_msgs.msg import ProbeState, ProbeTarget

OK, WARN = 0, 1
_USABLE = (ProbeState.STATUS_TRACKING, ProbeState.STATUS_DEGRADED)


#: The Joy layout parameters shared with keyboard_teleop (same names, same defaults).
MAPPING = ('enable_button', 'enable_turbo_button', 'axis_advance', 'axis_turn', 'axis_flex')


def declare_mapping(p, read_only=True):
    """The Joy layout parameters (MAPPING), from TeleopConfig."""
    declare_from(p, TeleopConfig, only=MAPPING, read_only=read_only)


def mapping_config(p, **kwargs) -> TeleopConfig:
    return TeleopConfig(**config_kwargs(TeleopConfig, p.values(), only=MAPPING), **kwargs)


class TeleopNode(Node):
    def __init__(self):
        super().__init__('teleop_node')
        p = Parameters(self)
        ro = {'read_only': True}
        declare_from(p, TeleopConfig)  # the Joy layout, scales and limits
        p.declare(
            'rate',
            50.0,
            'Hz, integration and publishing rate of the target',
            lo=1.0,
            hi=1000.0,
            **ro,
        )
        p.declare(
            'publish_when_disabled',
            False,
            'keep publishing the held target while the deadman '
            'is released or Joy is stale (false: publish only while enabled)',
            **ro,
        )
        p.declare(
            'state_timeout',
            0.5,
            's, the probe state used for the initial target must be younger than this',
            lo=0.001,
            hi=60.0,
            **ro,
        )
        p.declare(
            'clamp_to_workspace',
            True,
            'keep the target position inside the probe workspace '
            '(rig.yaml probe_workspace), so the controller does not refuse it',
            **ro,
        )
        p.declare(
            'rig_file', '', 'rig description (probe workspace); empty = config/rig.yaml', **ro
        )
        p.declare(
            'diagnostics_period', 1.0, 's between /diagnostics reports', lo=0.05, hi=60.0, **ro
        )
        self.p = p
        self.cfg = config_from(p, TeleopConfig)
        rig = core_config.load_rig(config_file(p.rig_file, 'rig.yaml'))
        self.lo, self.hi = rig.probe_workspace.lo, rig.probe_workspace.hi
        self.integrator = TeleopIntegrator(self.cfg)
        self.target = None  # (p_d, m_d, x_d)
        self.state = None  # (t_received, p_c, m_c, x_c, status)
        self.reason = 'no_joy'
        self.counts = {
            'joy': 0,
            'joy_rejected': 0,
            'states': 0,
            'states_rejected': 0,
            'states_not_valid': 0,
            'published': 0,
        }
        self.last_error = ''
        self._throttle = diagnostics.Throttle(2.0)
        self.pub = self.create_publisher(ProbeTarget, topics.PROBE_TARGET, qos.STATE)
        self.create_subscription(Joy, topics.JOY, self._on_joy, qos.SENSOR)
        self.create_subscription(ProbeState, topics.PROBE_STATE, self._on_state, qos.STATE)
        self.create_timer(1.0 / p.rate, self._on_timer)
        self.diagnostics = diagnostics.DiagnosticsPublisher(
            self, self._collect, p.diagnostics_period
        )
        self.get_logger().info(
            f'teleop: deadman button {p.enable_button}, turbo {p.enable_turbo_button}; axes '
            'advance '
            f'{p.axis_advance}, turn {p.axis_turn}, flex {p.axis_flex}; scales {p.scale_advance:g} '
            'm/s, '
            f'{p.scale_turn:g} rad/s, {p.scale_flex:g} rad/s'
        )

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _reject(self, what, exc):
        self.counts[f'{what}_rejected'] += 1
        self.last_error = f'{what}: {exc}'
        if self._throttle(what):
            self.get_logger().error(f'{what} message rejected: {exc}')

    def _on_joy(self, msg):
        try:
            self.integrator.on_joy(self._now(), msg.axes, msg.buttons)
        except (ValueError, TypeError) as exc:
            return self._reject('joy', exc)
        self.counts['joy'] += 1

    def _on_state(self, msg):
        if not (msg.valid and msg.status in _USABLE):
            # not valid (docs/validity.md): no initial target from it, and it may carry no axis
            self.counts['states_not_valid'] += 1
            self.state = None
            return
        try:
            _, p_c, R_c, status, _ = conversions.probe_state_to_numpy(msg)
            m_c = conversions.unit3(msg.magnet_axis, 'probe magnet_axis')
        except conversions.MessageError as exc:
            return self._reject('states', exc)
        self.counts['states'] += 1
        # heading: the probe x axis (the state's, else the pose's)
        h = np.array([msg.heading.x, msg.heading.y, msg.heading.z], dtype=float)
        x_c = h if np.all(np.isfinite(h)) and np.linalg.norm(h) > 0.5 else R_c[:, 0]
        self.state = (self._now(), p_c, m_c, x_c, status)

    def _initial_target(self, now):
        """The probe's estimated pose, if a usable state is fresh; else None (and why)."""
        st = self.state
        if st is None:
            return None, 'no valid probe state for the initial target'
        t, p_c, m_c, x_c, status = st
        if now - t > self.p.state_timeout:
            return None, f'probe state {now - t:.2f} s old'
        return (self._clamp(p_c), m_c, x_c), ''

    def _clamp(self, p):
        return np.minimum(np.maximum(p, self.lo), self.hi) if self.p.clamp_to_workspace else p

    def _on_timer(self):
        now = self._now()
        *_, reason = self.integrator.command(now)
        if self.target is None:
            if reason not in ('moving', 'idle'):
                self.reason = reason
                return
            target, why = self._initial_target(now)
            if target is None:
                self.reason = f'waiting: {why}'
                if self._throttle('initial'):
                    self.get_logger().warning(f'deadman pressed, cannot start: {why}')
                return
            # the integrator's first update has dt = 0: the target starts exactly here
            self.target = target
            self.get_logger().info(
                f'teleop started at the probe pose p = '
                f'{np.round(target[0], 4).tolist()} m, m = {np.round(target[1], 3).tolist()}'
            )
        try:
            out = self.integrator.update(now, *self.target)
        except ValueError as exc:
            return self._reject('joy', exc)
        self.reason = out.reason
        self.target = (self._clamp(out.p_d), out.m_d, out.x_d)
        if out.reason in ('moving', 'idle') or self.p.publish_when_disabled:
            self.pub.publish(
                conversions.target_msg(
                    now, self.target[0], self.target[1], heading=self.target[2], source='teleop'
                )
            )
            self.counts['published'] += 1

    def _collect(self):
        values = dict(
            self.counts,
            reason=self.reason,
            last_error=self.last_error or 'none',
            target=('none' if self.target is None else np.round(self.target[0], 4).tolist()),
        )
        enabled = self.reason in ('moving', 'idle')
        level = OK if self.reason not in ('joy_stale',) else WARN
        message = ('enabled: ' if enabled else 'holding: ') + self.reason
        return [diagnostics.make_status(f'{self.get_name()}: teleop', level, message, values)]


def main(args=None):
    return run_node(TeleopNode, args)
