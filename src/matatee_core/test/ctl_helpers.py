"""Shared settings of the test_ctl_* tests (not a test module): the paper's law and the former
solver limits these tests were written for. The dataclass defaults are the tuned rig's
(docs/tuning.md), so the tests name the settings they assume here."""

import math

from matatee_core.control.actuator_solver import ActuatorSolverConfig
from matatee_core.control.pd import PDGains

# Eq. 19 as written: no force or torque cap, no integral, integration zone unbounded.
PAPER_GAINS = dict(
    kp=15.0,
    kd=1.5,
    ki=0.0,
    force_limit=math.inf,
    torque_limit=math.inf,
    integral_zone=math.inf,
)
# The solver's per-cycle limits and torque weight before the rig was tuned.
FORMER_SOLVER = dict(max_speed=0.25, max_angular_speed=math.radians(90.0), torque_scale=0.005)


def paper_gains(**kw):
    """PDGains of the paper's law (PAPER_GAINS) with kw on top."""
    return PDGains(**{**PAPER_GAINS, **kw})


def former_solver(*args, **kw):
    """ActuatorSolverConfig(*args) with the former limits (FORMER_SOLVER) and kw on top."""
    return ActuatorSolverConfig(*args, **{**FORMER_SOLVER, **kw})
