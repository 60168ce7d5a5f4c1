"""Parameter declaration with units, ranges and validation, for every node.

A node declares each parameter once with a default, a description that names its unit, and
an optional range; values from `--params-file config/<node>.yaml` are checked at start (a
bad one stops the node with a message naming the parameter) and at runtime (a bad set is
rejected and nothing changes).
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

from rcl_interfaces.msg import (FloatingPointRange, ParameterDescriptor, SetParametersResult)

from matatee_core import config as core_config


class ParameterError(ValueError):
    pass


def finite_vector(name, n, minimum=None, what='numbers'):
    """A `check` for Parameters.declare: the value must be n finite numbers (each >= minimum
    when given); `what` names them in the message (e.g. 'angles in rad')."""
    bound = '' if minimum is None else f' >= {minimum:g}'

    def check(value):
        v = list(value)
        if len(v) != n or not all(isinstance(x, (int, float)) and math.isfinite(x)
                                  and (minimum is None or x >= minimum) for x in v):
            raise ParameterError(f'parameter {name!r} must be {n} finite {what}{bound}, got {v!r}')
    return check


class Parameters:
    """Declares and validates one node's parameters; read values as attributes."""

    def __init__(self, node):
        self._node = node
        self._checks = {}
        self._values = {}
        node.add_on_set_parameters_callback(self._on_set)

    def declare(self, name, default, description, *, lo=None, hi=None, choices=None,
                read_only=False, check=None):
        desc = ParameterDescriptor(description=description, read_only=read_only)
        if isinstance(default, float) and lo is not None and hi is not None:
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
        self._checks[name] = (lo, hi, choices, check, type(default))
        value = self._node.declare_parameter(name, default, desc).value
        self._validate(name, value)
        self._values[name] = value
        return value

    def __getattr__(self, name):
        try:
            return self.__dict__['_values'][name]
        except KeyError:
            raise AttributeError(name) from None

    def values(self):
        """Every declared parameter's current value, name -> value (a copy)."""
        return dict(self._values)

    def _validate(self, name, value):
        lo, hi, choices, check, kind = self._checks[name]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if kind in (int, float) and isinstance(value, (int, float)) and not isinstance(value, bool):
            if isinstance(value, float) and not math.isfinite(value):
                raise ParameterError(f'parameter {name!r} must be finite, got {value!r}')
            if lo is not None and value < lo:
                raise ParameterError(f'parameter {name!r} = {value!r} is below its minimum {lo}')
            if hi is not None and value > hi:
                raise ParameterError(f'parameter {name!r} = {value!r} is above its maximum {hi}')
        if choices is not None and value not in choices:
            raise ParameterError(f'parameter {name!r} = {value!r} is not one of {list(choices)}')
        if check is not None:
            check(value)
        return value

    def _on_set(self, params):
        for p in params:
            if p.name not in self._checks:
                continue
            try:
                self._validate(p.name, p.value)
            except (ParameterError, ValueError) as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        for p in params:
            if p.name in self._checks:
                self._values[p.name] = p.value
        return SetParametersResult(successful=True)


def config_file(path: str, default_name: str) -> Path:
    """A config file from a parameter: empty -> the repository's config/<default_name>."""
    if path:
        return Path(path)
    return core_config.default_config_dir() / default_name


def run_node(node_class, args=None):
    """main() body shared by every node: init, spin, clean shutdown on Ctrl-C / SIGTERM;
    a configuration error stops the node with its message and exit status 2."""
    import signal

    import rclpy
    from rclpy.executors import ExternalShutdownException

    from rclpy.exceptions import InvalidParameterValueException, ParameterException

    rclpy.init(args=args)
    signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
    try:
        node = node_class()
    except (ParameterError, core_config.ConfigError, ValueError,
            InvalidParameterValueException, ParameterException) as exc:
        print(f'[{node_class.__name__}] configuration error: {exc}', file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 2
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        close = getattr(node, 'close', None)
        if close is not None:
            close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
