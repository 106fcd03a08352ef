"""Declare ROS parameters from one schema, with descriptors and ranges (so rclpy refuses
out-of-range sets), for node parameters (``NodeParam``) and model parameters
(``sim_core.params.ParamSpec``). Also: unknown keys in a params file are an error.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any, Iterable

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult

__all__ = ["NodeParam", "descriptor", "declare_node_params", "declare_model_params", "unknown_overrides",
           "choices_validator", "params_markdown", "ROS_BUILTIN_PARAMS"]

_FLOAT_MAX = sys.float_info.max
_INT_MIN, _INT_MAX = -(2 ** 63), 2 ** 63 - 1
#: parameters every rclpy node may carry; never "unknown"
ROS_BUILTIN_PARAMS = {"use_sim_time", "start_type_description_service", "qos_overrides"}


@dataclass(frozen=True)
class NodeParam:
    name: str
    default: Any
    unit: str
    description: str
    min: float | None = None
    max: float | None = None
    read_only: bool = False
    choices: tuple | None = None

    @property
    def kind(self) -> str:
        d = self.default
        return "bool" if isinstance(d, bool) else "int" if isinstance(d, int) else \
            "float" if isinstance(d, float) else "str"


def descriptor(name: str, kind: str, unit: str, text: str, lo, hi, read_only: bool, choices) -> ParameterDescriptor:
    desc = ParameterDescriptor(name=name, read_only=read_only)
    desc.description = f"{text} [{unit}]" if unit and unit != "1" else text
    desc.type = {"float": ParameterType.PARAMETER_DOUBLE, "int": ParameterType.PARAMETER_INTEGER,
                 "bool": ParameterType.PARAMETER_BOOL, "str": ParameterType.PARAMETER_STRING}[kind]
    if kind == "float" and (lo is not None or hi is not None):
        desc.floating_point_range = [FloatingPointRange(
            from_value=float(lo) if lo is not None else -_FLOAT_MAX,
            to_value=float(hi) if hi is not None else _FLOAT_MAX, step=0.0)]
    elif kind == "int" and (lo is not None or hi is not None):
        desc.integer_range = [IntegerRange(
            from_value=int(lo) if lo is not None else _INT_MIN,
            to_value=int(hi) if hi is not None else _INT_MAX, step=0)]
    if choices:
        desc.additional_constraints = "one of: " + ", ".join(str(c) for c in choices)
    return desc


def declare_node_params(node, params: Iterable[NodeParam]) -> dict[str, Any]:
    """Declare each parameter; return {name: value}. rclpy raises, naming the parameter, on a
    wrong type or an out-of-range override."""
    values = {}
    for p in params:
        d = descriptor(p.name, p.kind, p.unit, p.description, p.min, p.max, p.read_only, p.choices)
        values[p.name] = node.declare_parameter(p.name, p.default, d).value
        if p.choices and values[p.name] not in p.choices:
            raise ValueError(f"{p.name}: {values[p.name]!r} is not one of {list(p.choices)}")
    return values


def declare_model_params(node, specs) -> dict[str, Any]:
    """One read-only ROS parameter per ``ParamSpec`` (name = its path, default = the scene's value)."""
    values = {}
    for s in specs:
        kind = s.kind if s.kind in ("float", "bool", "str", "int") else "float"
        default = float(s.default) if kind == "float" else s.default
        text = s.description + " (model parameter: set at start, read-only while running)"
        d = descriptor(s.path, kind, s.unit, text, s.min, s.max, True, s.choices)
        value = node.declare_parameter(s.path, default, d).value
        if s.choices and value not in s.choices:
            raise ValueError(f"{s.path}: {value!r} is not one of {list(s.choices)}")
        values[s.path] = value
    return values


def unknown_overrides(node) -> list[str]:
    """Names given in a params file or ``-p`` that the node did not declare."""
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    declared = set(node._parameters) if hasattr(node, "_parameters") else set()
    return sorted(n for n in overrides if n not in declared and n.split(".")[0] not in ROS_BUILTIN_PARAMS)


def choices_validator(params: Iterable[NodeParam]):
    """An on-set-parameters callback refusing values outside a parameter's choices."""
    choices = {p.name: p.choices for p in params if p.choices}

    def validate(parameters) -> SetParametersResult:
        for param in parameters:
            allowed = choices.get(param.name)
            if allowed and param.value not in allowed:
                return SetParametersResult(successful=False,
                                           reason=f"{param.name}: {param.value!r} is not one of {list(allowed)}")
        return SetParametersResult(successful=True)

    return validate


def params_markdown(params: Iterable[NodeParam]) -> str:
    lines = ["| Parameter | Default | Unit | Range | Live | Description |", "|---|---|---|---|---|---|"]
    for p in params:
        rng = "" if p.min is None and p.max is None else f"[{p.min if p.min is not None else '-inf'}, " \
              f"{p.max if p.max is not None else 'inf'}]"
        if p.choices:
            rng = " \\| ".join(str(c) for c in p.choices)
        lines.append(f"| `{p.name}` | `{p.default!r}` | {p.unit or '-'} | {rng or '-'} | "
                     f"{'no' if p.read_only else 'yes'} | {p.description} |")
    return "\n".join(lines) + "\n"
