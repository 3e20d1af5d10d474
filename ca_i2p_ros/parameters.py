"""The localizer's parameters on the ROS side: each declared with a descriptor (its description, range and
whether it may change at runtime, for ``ros2 param describe`` and rqt_reconfigure), overrides rclpy refuses
kept as errors for configure to report, and runtime changes checked against LocalizerParams.

LocalizerParams (ca_i2p_core.localization.params) holds the names, defaults, types and ranges.
"""

from __future__ import annotations

from collections.abc import Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ca_i2p_core.localization.params import LocalizerParams


def declare_all(node: Node) -> list[str]:
    """Declare every parameter; returns the overrides rclpy refused (out of range, NaN), each named with the
    reason. A refused one is declared with its default, so configure can fail naming it instead of the
    process ending in a traceback. Dynamic typing lets an int given for a double reach LocalizerParams,
    which takes it as that double (and refuses other types by name)."""
    docs, runtime = LocalizerParams.docs(), LocalizerParams.runtime()
    limits, ranges = LocalizerParams.constraints(), LocalizerParams.ranges()
    errors = []
    for name, default in LocalizerParams.defaults().items():
        descriptor = ParameterDescriptor(
            description=docs[name],
            read_only=name not in runtime,
            additional_constraints=limits.get(name, ""),
            dynamic_typing=True,
        )
        if name in ranges:
            _set_range(descriptor, default, *ranges[name])
        try:
            node.declare_parameter(name, default, descriptor)
        except (InvalidParameterValueException, InvalidParameterTypeException) as err:
            errors.append(f"parameter {name}: {err}")
            node.declare_parameter(name, default, descriptor, ignore_override=True)
    return errors


def _set_range(descriptor: ParameterDescriptor, default: object, low: float, high: float) -> None:
    """The range of a number, typed as its default (a double's or an integer's range)."""
    if isinstance(default, float):
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high))]
    else:
        descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]


def read(node: Node, errors: list[str]) -> LocalizerParams:
    """The declared values as LocalizerParams; raises ValueError naming every refused override or bad value."""
    if errors:
        raise ValueError("; ".join(errors))
    return LocalizerParams.from_ros({name: node.get_parameter(name).value for name in LocalizerParams.defaults()})


def changed(p: LocalizerParams, changes: Sequence[Parameter]) -> LocalizerParams:
    """``p`` with the runtime ``changes``; raises TypeError or ValueError when they do not validate."""
    return p.replace_ros({c.name: c.value for c in changes})


def check(p: LocalizerParams | None, changes: Sequence[Parameter]) -> SetParametersResult:
    """Whether rclpy may set ``changes``: only if the parameters still validate (read-only ones rclpy refuses
    itself); anything goes before the first configure, which validates everything."""
    if p is not None:
        try:
            changed(p, changes)
        except (TypeError, ValueError) as err:
            return SetParametersResult(successful=False, reason=str(err))
    return SetParametersResult(successful=True)
