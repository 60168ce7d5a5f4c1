"""Node parameters kept on the core config dataclasses: default, unit, range and meaning in one
place.

A field made with `param(...)` is both a dataclass field (its default is the node's default) and
a node parameter; matatee_common.params.declare_from declares them on a node and config_from
builds the dataclass from the declared values. ROS-free: tests and benches read the same
specs. Fields made with plain `field` or a default (rig values, internals) are not parameters.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection, Mapping, Sequence
from typing import Any, NamedTuple, TypeVar

__all__ = ['param', 'ParamSpec', 'param_specs', 'config_kwargs', 'config_from', 'KEY']

KEY = 'param'  # the field metadata key holding a parameter's spec
_UNSET = object()
_Config = TypeVar('_Config')


def param(
    default: Any,
    unit: str,
    doc: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    choices: Sequence[Any] | None = None,
    size: int | None = None,
    name: str | None = None,
    zero_is: Any = _UNSET,
) -> Any:
    """A dataclass field that is a node parameter too.

    unit: SI unit ('' for a count, an index or a flag); doc: what it means, with the frame of a
    vector; lo, hi: the accepted range (each element's lower bound for a vector); choices: the
    accepted values (of each element for a list); size: a list of `size` numbers; name: the
    parameter's name when not the field's; zero_is: the field value a parameter of 0 stands for
    (ROS has no None or inf: 0 = none, no limit)."""
    meta = dict(
        unit=unit, doc=doc, lo=lo, hi=hi, choices=choices, size=size, name=name, zero_is=zero_is
    )
    return dataclasses.field(default=default, metadata={KEY: meta})


class ParamSpec(NamedTuple):
    name: str  # parameter name (prefix + name)
    field: str  # dataclass field name
    default: Any  # the field's default, as the field holds it
    unit: str
    doc: str
    lo: Any
    hi: Any
    choices: Any
    size: Any
    zero_is: Any

    @property
    def description(self) -> str:
        return f'{self.unit}, {self.doc}' if self.unit else self.doc

    @property
    def param_default(self) -> Any:
        """The default as a ROS parameter value."""
        return self.to_param(self.default)

    def to_param(self, value: Any) -> Any:
        if self.zero_is is not _UNSET and value == self.zero_is:
            return 0.0
        if isinstance(value, tuple):
            return list(value)
        return value

    def from_param(self, value: Any) -> Any:
        if self.zero_is is not _UNSET and value == 0:
            return self.zero_is
        if isinstance(value, list) or hasattr(value, 'tolist'):
            return tuple(value)
        return value


def param_specs(
    cls: type, prefix: str = '', only: Collection[str] | None = None
) -> list[ParamSpec]:
    """The parameters of dataclass `cls`, in field order; only: field names to keep."""
    specs = []
    for f in dataclasses.fields(cls):
        meta = f.metadata.get(KEY)
        if meta is None or (only is not None and f.name not in only):
            continue
        specs.append(
            ParamSpec(
                name=prefix + (meta['name'] or f.name),
                field=f.name,
                default=f.default,
                unit=meta['unit'],
                doc=meta['doc'],
                lo=meta['lo'],
                hi=meta['hi'],
                choices=meta['choices'],
                size=meta['size'],
                zero_is=meta['zero_is'],
            )
        )
    return specs


def config_kwargs(
    cls: type, values: Mapping[str, Any], prefix: str = '', only: Collection[str] | None = None
) -> dict[str, Any]:
    """Field name -> value of cls's parameters from `values` (parameter name -> value, as a node
    declares them or config/<node>.yaml holds them); an absent one is the field's default."""
    return {
        s.field: s.from_param(values[s.name]) if s.name in values else s.default
        for s in param_specs(cls, prefix, only)
    }


def config_from(
    cls: type[_Config], values: Mapping[str, Any], prefix: str = '', **fixed: Any
) -> _Config:
    """cls built from parameter values (config_kwargs) and the fields given in `fixed` (rig
    values, moments: what is not a parameter)."""
    return cls(**config_kwargs(cls, values, prefix), **fixed)
