"""Parameters every driver node declares alike: the doubling reconnect delay and the
/diagnostics period (matatee_common.params.Parameters)."""

from __future__ import annotations

from matatee_common.params import ParameterError, Parameters


def declare_reconnect(p: Parameters, first: float, cap: float, first_doc: str, cap_doc: str):
    """reconnect_min (`first` s) and reconnect_max (`cap` s) of the doubling reconnect delay."""
    ro = {'read_only': True}
    p.declare('reconnect_min', first, first_doc, lo=0.01, hi=60.0, **ro)
    p.declare('reconnect_max', cap, cap_doc, lo=0.01, hi=600.0, **ro)


def declare_diagnostics_period(p: Parameters):
    p.declare(
        'diagnostics_period',
        1.0,
        's between /diagnostics reports',
        lo=0.05,
        hi=60.0,
        read_only=True,
    )


def check_reconnect_order(p: Parameters):
    """The delay doubles from reconnect_min up to reconnect_max: the cap may not be below it."""
    if p.reconnect_max < p.reconnect_min:
        raise ParameterError(
            f'reconnect_max = {p.reconnect_max} s is below reconnect_min = {p.reconnect_min} s'
        )
