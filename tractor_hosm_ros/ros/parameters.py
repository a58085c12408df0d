"""ROS parameters of the nodes: every core parameter declared with a descriptor, node options.

The core records' metadata (unit, description, source, range, choices) becomes each
parameter's descriptor, so ``ros2 param describe`` shows what ``doc/model.md`` says. Numeric
parameters are declared with dynamic typing: an integer (``-p controller.k_p_y:=10``, a YAML
``8000``) is accepted where a float is expected, and the core's own range check decides.
"""

from __future__ import annotations

import sys
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node

from ..core.errors import ConfigError
from ..core.params import Config, FieldMeta, from_mapping, parameter_specs, unflatten

# Node option shared by reference, estimator and controller.
TIMING_OPTIONS = {
    'timing': (
        'tick',
        'tick: one output per tick of the simulated clock, '
        'inputs matched by tick (lockstep, replay); by_wire: one output '
        "per bus sample with the latest inputs, checked, on the node's "
        'clock (a tractor)',
    )
}


def descriptor(name: str, meta: FieldMeta) -> ParameterDescriptor:
    unit = meta.get('unit') or ''
    text = meta.get('doc', '')
    if unit:
        text += f' [{unit}]'
    if meta.get('source'):
        text += f' ({meta["source"]})'
    numeric = 'lo' in meta
    desc = ParameterDescriptor(name=name, description=text, read_only=True, dynamic_typing=numeric)
    if 'choices' in meta:
        desc.additional_constraints = 'one of: ' + ', '.join(meta['choices'])
    elif meta.get('integer'):
        lo_i, hi_i = meta.get('lo'), meta.get('hi')  # an integer field declares both (_int)
        desc.integer_range = [
            IntegerRange(from_value=int(lo_i or 0), to_value=int(hi_i or 0), step=1)
        ]
    elif 'lo' in meta:
        lo = meta['lo'] if meta['lo'] is not None else -sys.float_info.max
        hi = meta['hi'] if meta['hi'] is not None else sys.float_info.max
        desc.floating_point_range = [
            FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)
        ]
        if meta.get('lo_open'):
            desc.additional_constraints = f'> {lo:g}'
    return desc


def declare_config(node: Node) -> Config:
    """Declare every core parameter on ``node`` (read-only, with ranges) and build Config.

    Raises
    ------
    ConfigError
        Naming the parameter, if a value is of the wrong type, out of range or inconsistent.
    """
    values: dict[str, Any] = {}
    for name, default, meta in parameter_specs():
        try:
            param = node.declare_parameter(name, default, descriptor(name, meta))
        except Exception as err:  # rclpy raises several exception types here
            raise ConfigError(f'parameter {name}: {err}') from err
        values[name] = param.value
    return from_mapping(Config, unflatten(values))


def declare_options(node: Node, options: dict[str, tuple[Any, str]]) -> dict[str, Any]:
    """Declare node-specific runtime options ``{name: (default, description)}``."""
    out = {}
    for name, (default, text) in options.items():
        try:
            out[name] = node.declare_parameter(
                name, default, ParameterDescriptor(name=name, description=text, read_only=True)
            ).value
        except Exception as err:
            raise ConfigError(f'parameter {name}: {err}') from err
    return out


def require(condition: bool, name: str, message: str) -> None:
    """Refuse to start with a message naming parameter ``name``."""
    if not condition:
        raise ConfigError(f'parameter {name}: {message}')


def split_list(text: str) -> list[str]:
    """The items of a comma- or space-separated list parameter (``'/a, /b'``)."""
    return [t.strip() for t in text.replace(' ', ',').split(',') if t.strip()]
