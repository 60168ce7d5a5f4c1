"""Small helpers shared by the matatee_control nodes."""
from __future__ import annotations

from rclpy.exceptions import ParameterException

from matatee_common.params import ParameterError


def checked(node_class):
    """A factory for node_class that turns rclpy's own parameter exceptions (the range and type
    checks of declare_parameter, e.g. a float out of its FloatingPointRange or an integer given
    for a float) into ParameterError, so run_node stops the node with its message and exit
    status 2 instead of a traceback."""
    def make():
        try:
            return node_class()
        except ParameterException as exc:
            raise ParameterError(str(exc)) from exc
    make.__name__ = node_class.__name__
    return make
