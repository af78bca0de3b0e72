"""The parameter table of a node: :class:`Param` rows declare the parameters in rclpy (type,
default, description, read-only, checked values) and write ``--help``, ``config/<node>.yaml``
and the README reference tables from the same rows.  rclpy is imported only to declare.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

from .errors import StartupError

__all__ = ['Param', 'check_value', 'declare_parameters', 'render_help', 'render_markdown',
           'render_yaml']


@dataclass(frozen=True)
class Param:
    name: str
    type: str                 # 'string' | 'int' | 'double' | 'bool' | 'string_array'
    default: Any
    description: str
    units: str = ''
    read_only: bool = True    # False: may be changed at runtime (ros2 param set)
    choices: tuple = ()
    positive: bool = False    # numbers: > 0 (else >= 0)


_PTYPE = {'string': 4, 'int': 2, 'double': 3, 'bool': 1, 'string_array': 9,
          'double_array': 8, 'int_array': 7}


def _fmt(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return repr(value) if value == '' or any(c in value for c in ':#{}[],&*!|>%@`') else value
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_fmt(v) for v in value) + ']'
    return repr(value)


def render_yaml(node: str, table: Sequence[Param], intro: str) -> str:
    """A ROS 2 parameter file with every parameter at its default, documented."""
    lines = [f'# {line}'.rstrip() for line in intro.strip().splitlines()]
    lines += ['#', f'# Generated from the parameter table of star_ros.nodes.{node}:',
              f'#   python -m star_ros.nodes.{node} --write-config config/{node}.yaml',
              '# `/**` applies to the node under any name or namespace.', '/**:',
              '  ros__parameters:']
    for p in table:
        extra = []
        if p.units:
            extra.append(p.units)
        if p.choices:
            extra.append('one of ' + ' | '.join(map(str, p.choices)))
        extra.append('read-only' if p.read_only else 'changeable at runtime')
        lines.append(f'    # {p.description} ({p.type}; {"; ".join(extra)})')
        lines.append(f'    {p.name}: {_fmt(p.default)}')
    return '\n'.join(lines) + '\n'


def render_markdown(table: Sequence[Param]) -> str:
    rows = ['| parameter | type | default | units | runtime | description |',
            '|---|---|---|---|---|---|']
    for p in table:
        desc = p.description + (f' One of: {", ".join(f"`{c}`" for c in p.choices)}.'
                                if p.choices else '')
        rows.append(f'| `{p.name}` | {p.type} | `{_fmt(p.default)}` | {p.units or "-"} | '
                    f'{"read-only" if p.read_only else "changeable"} | {desc} |')
    return '\n'.join(rows) + '\n'


def render_help(prog: str, summary: str, table: Sequence[Param], topics: str) -> str:
    out = [f'usage: ros2 run star_ros {prog} [--ros-args -p NAME:=VALUE ... '
           f'--params-file FILE -r FROM:=TO]', '', summary.strip(), '', 'parameters:']
    for p in table:
        out.append(f'  {p.name} ({p.type}, default {_fmt(p.default)}'
                   f'{", " + p.units if p.units else ""}'
                   f'{", runtime" if not p.read_only else ""})')
        out.append(f'      {p.description}')
    out += ['', topics.strip(), '']
    return '\n'.join(out)


def declare_parameters(node, table: Sequence[Param]) -> dict:
    """Declare the table's parameters; returns {name: value} (validated against the table)."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.exceptions import ParameterUninitializedException
    from rclpy.parameter import Parameter
    values = {}
    for p in table:
        # dynamic typing lets a double take an integer (`-p real_time_factor:=2`)
        desc = ParameterDescriptor(name=p.name, type=_PTYPE[p.type], description=p.description,
                                   read_only=p.read_only, dynamic_typing=p.type == 'double',
                                   additional_constraints=(f'one of {", ".join(p.choices)}'
                                                           if p.choices else ''))
        try:
            if p.type.endswith('_array') and not p.default:
                # rclpy types an empty list as a byte array: declare by type instead
                kind = {'string_array': Parameter.Type.STRING_ARRAY,
                        'double_array': Parameter.Type.DOUBLE_ARRAY,
                        'int_array': Parameter.Type.INTEGER_ARRAY}[p.type]
                node.declare_parameter(p.name, kind, desc)
            else:
                node.declare_parameter(p.name, p.default, desc)
            v = node.get_parameter(p.name).value
        except ParameterUninitializedException:
            v = list(p.default)
        except Exception as exc:  # e.g. -p name:=value of the wrong type
            raise StartupError(f'parameter {p.name} ({p.type}): {exc}') from exc
        if p.type.endswith('_array'):
            v = list(v) if v is not None else []
        if p.type == 'double':
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise StartupError(f'parameter {p.name} (double): {v!r} is not a number')
            v = float(v)
        values[p.name] = v
        err = check_value(p, v)
        if err:
            raise StartupError(err)
    return values


def check_value(p: Param, v) -> str | None:
    if p.choices and v not in p.choices:
        return f'parameter {p.name}: {v!r} is not one of {", ".join(map(str, p.choices))}'
    if p.type in ('int', 'double') and isinstance(v, (int, float)):
        if p.positive and not v > 0:
            return f'parameter {p.name}: must be > 0, not {v}'
        if v < 0:
            return f'parameter {p.name}: must be >= 0, not {v}'
    return None
